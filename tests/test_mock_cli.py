"""The `sitl-mock` console script: runs a fleet, stops on --duration and SIGTERM, one-line errors."""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_mock_support import Gcs, free_port

from sitl_mock.cli import main

pytestmark = pytest.mark.integration


def exe() -> list[str]:
    path = shutil.which("sitl-mock")
    return [path] if path else [sys.executable, "-m", "sitl_mock.cli"]


def test_duration_two_outs_and_clean_exit() -> None:
    a, b = Gcs(), Gcs()
    try:
        proc = subprocess.Popen(
            [
                *exe(),
                "--vehicles",
                "2",
                "--out",
                a.url,
                "--out",
                b.url,
                "--speed",
                "10",
                "--duration",
                "15",
                "--status",
                "0.5",
                "--scenario",
                "builtin:case3",
                "--streams",
                "always",
            ],
            stderr=subprocess.PIPE,
            text=True,
        )
        a.discover([1, 2], timeout=10)
        b.discover([1, 2], timeout=10)
        batt = a.expect("BATTERY_STATUS", 1)
        assert batt.battery_remaining == 25  # case 3: UAV 1 at 25 %
        _, err = proc.communicate(timeout=20)
        assert proc.returncode == 0, err
        assert "2 vehicle(s)" in err and "1:STABILIZE/landed/25%" in err and "stopped after" in err
    finally:
        a.close()
        b.close()


def test_sigterm_stops_cleanly() -> None:
    g = Gcs()
    try:
        proc = subprocess.Popen([*exe(), "--vehicles", "1", "--out", g.url], stderr=subprocess.PIPE, text=True)
        g.discover([1], timeout=10)
        proc.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        _, err = proc.communicate(timeout=10)
        assert proc.returncode == 0, err
        assert time.monotonic() - t0 < 5
    finally:
        g.close()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--out", "serial:/dev/ttyS0"], "bad link URL"),
        (["--scenario", "builtin:nope"], "no such built-in scenario"),
        (["--vehicles", "0"], "--vehicles"),
        (["--speed", "0"], "--speed"),
    ],
)
def test_errors_exit_2_with_one_line(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("sitl-mock: error:") and message in err and "\n" not in err


def test_scenario_file_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "x.toml"
    p.write_text("[flight]\nspeedy = 1\n")
    assert main(["--scenario", str(p), "--duration", "0"]) == 2
    assert "speedy" in capsys.readouterr().err


def test_help_names_defaults_units_and_every_option(capsys: pytest.CaptureFixture[str]) -> None:
    from sitl_mock.cli import build_parser

    parser = build_parser()
    for action in parser._actions:
        assert action.help, f"{action.option_strings} has no help"
    with pytest.raises(SystemExit):
        main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "(default: udpout:127.0.0.1:14550)" in text
    assert "simulated seconds" in text and "--camera none|COMPID" in text and "--autopilot {ardupilot,px4}" in text


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--out", "udpout:127.0.0.1:99999"], "port out of range"),
        (["--out", "udpin:0.0.0.0:65535", "--vehicles", "2"], "above 65535"),
        (["--out", "udpout:127.0.0.1:port"], "not a number"),
        (["--camera", "7"], "camera must be"),
        (["--ready-s", "-1"], "--ready-s"),
    ],
)
def test_bad_port_and_options_exit_2_with_one_line(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([*argv, "--duration", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("sitl-mock: error:") and message in err and "\n" not in err


def test_duration_counts_simulated_seconds(capsys: pytest.CaptureFixture[str]) -> None:
    port = free_port()
    assert main(["--out", f"udpout:127.0.0.1:{port}", "--speed", "20", "--duration", "10", "--camera", "none"]) == 0
    err = capsys.readouterr().err
    simulated = float(err.rsplit("stopped after ", 1)[1].split()[0])
    assert 10.0 <= simulated < 12.0  # 10 simulated s at speed 20 (half a wall second), not 10 wall s
