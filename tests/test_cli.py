"""The console scripts start, list their subcommands and answer --help and --version."""

from __future__ import annotations

import shutil
import subprocess
import sys

import pytest

from gcs_assign.cli import COMMANDS, main


def _run(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(list(argv), capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("script", ["gcs-assign", "sitl-mock"])
def test_console_script_help(script: str) -> None:
    exe = shutil.which(script)
    assert exe, f"{script} is not installed on PATH"
    res = _run(exe, "--help")
    assert res.returncode == 0, res.stderr
    assert "usage:" in res.stdout


def test_gcs_assign_lists_every_subcommand() -> None:
    res = _run(sys.executable, "-m", "gcs_assign", "--help")
    assert res.returncode == 0
    names = {"solve", "policy", "simulate", "run", "demo", "goals", "status", "review", "key", "vehicle"}
    for name in names:
        assert name in res.stdout
    assert set(COMMANDS) >= names  # other helpers add theirs (mission, ...)


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_each_subcommand_has_help(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main([name, "--help"])
    assert exc.value.code == 0
    assert "usage: gcs-assign " + name in capsys.readouterr().out


def test_version() -> None:
    res = _run(sys.executable, "-m", "gcs_assign", "--version")
    assert res.returncode == 0
    assert res.stdout.startswith("gcs-assign ")


def test_no_subcommand_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2
