"""Bad configuration and artifacts: a one-line error naming the file and field, exit status 2, no traceback."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from gcs_assign.cli import main
from gcs_assign.mission import default_mission
from gcs_assign.provision import mission_model
from policies.artifacts import solve_to_dir
from policies.config import preset


@pytest.fixture(scope="module")
def tiny_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("tiny")
    solve_to_dir(preset("tiny"), out)
    return out


def _err(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err
    return err.splitlines()[-1]


RUN = ["run", "--connect", "udpin:127.0.0.1:0", "--control", "off", "--duration", "0"]


def test_truncated_artifact_is_refused(tmp_path, tiny_dir, capsys) -> None:
    bad = tmp_path / "pol"
    shutil.copytree(tiny_dir, bad)
    npy = sorted(bad.glob("*.npy"))[0]
    npy.write_bytes(npy.read_bytes()[:40])
    line = _err(capsys, ["policy", "query", "--policies", str(bad)])
    assert npy.name in line


def test_artifact_of_another_model_is_refused(tiny_dir, capsys) -> None:
    line = _err(capsys, [*RUN, "--policies", str(tiny_dir)])
    assert "hash" in line.lower() or "model" in line.lower()
    assert mission_model(default_mission()).hash[:8] in line or "does not match" in line or "mismatch" in line


def test_mission_missing_field_names_it(tmp_path, capsys) -> None:
    m = tmp_path / "m.toml"
    m.write_text('name = "x"\n[area]\norigin_lat = -35.0\norigin_lon = 149.0\n')
    line = _err(capsys, [*RUN, "--mission", str(m)])
    assert str(m) in line and ("grid" in line or "regions" in line or "base" in line)


def test_unknown_preset_in_mission_names_it(tmp_path, capsys) -> None:
    text = (Path(__file__).parents[1] / "gcs_assign/missions/paper.toml").read_text()
    m = tmp_path / "m.toml"
    m.write_text(text.replace('preset = "paper"', 'preset = "nonesuch"'))
    line = _err(capsys, [*RUN, "--mission", str(m)])
    assert "nonesuch" in line and "preset" in line


def test_bad_signing_key_and_missing_files(tmp_path, capsys) -> None:
    key = tmp_path / "k"
    key.write_bytes(b"")
    assert str(key) in _err(capsys, [*RUN, "--signing-key", str(key)])
    assert "nope.toml" in _err(capsys, [*RUN, "--mission", str(tmp_path / "nope.toml")])
    assert "--signing-key" in _err(capsys, [*RUN, "--require-signing"])
