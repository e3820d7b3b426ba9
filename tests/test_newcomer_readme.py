"""The README can be followed: its mission template loads, its quick start stays two commands, the commands it
shows exist with the flags it uses, and CI installs as it says."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from gcs_assign.cli import build_parser
from gcs_assign.mission import default_mission, load_mission
from gcs_assign.provision import mission_model

ROOT = Path(__file__).parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", README, re.S)


def test_mission_template_loads_and_matches_the_paper_model(tmp_path: Path) -> None:
    [template] = _blocks("toml")
    path = tmp_path / "my-mission.toml"
    path.write_text(template, encoding="utf-8")
    mission = load_mission(path)
    assert (mission.k, mission.q, mission.z) == (3, 8, 2)
    assert mission_model(mission).hash == mission_model(default_mission()).hash  # `solve --preset paper` fits it


def test_quick_start_is_two_commands_and_ci_installs_the_same_way() -> None:
    quick = README.split("## Quick start", 1)[1].split("```bash\n", 1)[1].split("```", 1)[0]
    lines = [line for line in quick.splitlines() if line.strip()]
    assert len(lines) == 2
    assert lines[1].split("#")[0].strip() == "pip install '.[test]' && pytest"
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    installs = [line for line in ci.splitlines() if "pip install" in line and not line.lstrip().startswith("#")]
    assert installs[-1].strip() == "pip install '.[test]'" and not any("-c " in line for line in installs)
    assert "ruff check ." in ci and "\npytest\n" in ci


def _session_commands() -> list[list[str]]:
    out = []
    for block in _blocks("console"):
        text = block.replace("\\\n", " ")
        out += [shlex.split(line[2:].split("  #")[0]) for line in text.splitlines() if line.startswith("$ ")]
    return out


def test_every_session_command_parses() -> None:
    commands = _session_commands()
    names = {c[1] for c in commands if c[0] == "gcs-assign"}
    assert {"solve", "key", "run", "status", "goals", "vehicle", "review"} <= names
    assert any(c[0] == "sitl-mock" for c in commands)
    parser = build_parser()
    for argv in commands:
        if argv[0] == "gcs-assign":
            parser.parse_args(argv[1:])  # SystemExit(2) on an unknown flag or a missing argument


def test_figures_and_placeholders() -> None:
    import re

    assert "1.5-2 s" not in README  # one solver figure, the one bench_solver.py prints, wherever it is quoted
    figures = set(re.findall(r"both (?:MDP )?levels[^0-9]{0,20}?about ([0-9.]+) s", README))
    assert len(figures) == 1, figures
    sitl = README.split("## Flying ArduPilot SITL\n", 1)[1].split("\n## ", 1)[0]
    assert "../shared/sitl/arducopter" in sitl and "gcs-assign run --connect" in sitl and "docs/sitl.md" in sitl
    assert "about 8 minutes" in README
    assert "pip install '.[serial]'" in README


@pytest.mark.parametrize("doc", ["docs/control.md"])
def test_control_doc_names_the_per_station_file(doc: str) -> None:
    text = (ROOT / doc).read_text(encoding="utf-8")
    assert "control-HOST-PORT.json" in text and "POST /vehicles/{sysid}/charged" in text
