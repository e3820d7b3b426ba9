"""The CLI as a newcomer meets it: every option explained, examples in --help, `key new`, one --policies
behaviour, the demo's legend and per-epoch JSON."""

from __future__ import annotations

import argparse
import json
import stat
from pathlib import Path
from typing import Any

import pytest

from gcs_assign import provision
from gcs_assign.cli import build_parser, main
from gcs_assign.commands.demo import LEGEND, decision_epochs, short_trigger, summary_text
from gcs_assign.mavlink.signing import load_key


def _parsers(parser: argparse.ArgumentParser, name: str = "gcs-assign") -> list[tuple[str, argparse.ArgumentParser]]:
    out = [(name, parser)]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub_name, sub in action.choices.items():
                out.extend(_parsers(sub, f"{name} {sub_name}"))
    return out


def _option(parser: argparse.ArgumentParser, flag: str) -> argparse.Action:
    return next(a for a in parser._actions if flag in a.option_strings)


def _sub(path: str) -> argparse.ArgumentParser:
    return dict(_parsers(build_parser()))[path]


def test_every_option_has_help_text() -> None:
    missing = [
        f"{name} {'/'.join(a.option_strings) or a.dest}"
        for name, parser in _parsers(build_parser())
        for a in parser._actions
        if not isinstance(a, argparse._HelpAction | argparse._SubParsersAction | argparse._VersionAction)
        and not (a.help and a.help.strip())
    ]
    assert missing == []


def test_top_level_help_has_examples(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert "examples:" in out
    for line in ("gcs-assign demo", "gcs-assign key new fleet.key", "gcs-assign run --connect", "gcs-assign status"):
        assert line in out


def test_duration_serial_and_token_help_say_what_they_are() -> None:
    run = _sub("gcs-assign run")
    assert "wall-clock" in _option(run, "--duration").help
    assert "serial extra" in _option(run, "--connect").help and "pip install 'gcs-assign[serial]'" in run.epilog
    assert isinstance(_option(run, "--connect"), argparse._AppendAction)  # repeatable
    assert "simulated" in _option(_sub("gcs-assign demo"), "--max-sim-s").help
    assert "wall-clock" in _option(_sub("gcs-assign demo"), "--max-wall-s").help
    read = _option(_sub("gcs-assign status"), "--token").help
    change = _option(_sub("gcs-assign goals set"), "--token").help
    assert "for changes" not in read and "beyond loopback" in read
    assert "needed for this change" in change
    assert "needed for this change" in _option(_sub("gcs-assign vehicle charged"), "--token").help


def test_serial_extra_is_declared() -> None:
    import tomllib

    project = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())["project"]
    assert any(dep.startswith("pyserial") for dep in project["optional-dependencies"]["serial"])


def test_key_new_writes_32_private_random_bytes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    key = tmp_path / "fleet.key"
    assert main(["key", "new", str(key)]) == 0
    assert f"--signing-key {key}" in capsys.readouterr().out
    data = key.read_bytes()
    assert len(data) == 32 and stat.S_IMODE(key.stat().st_mode) == 0o600
    assert load_key(key) == data  # the station reads it as a raw key, not a passphrase
    assert main(["key", "new", str(key)]) == 2  # never overwritten silently
    err = capsys.readouterr().err
    assert "exists" in err and "--force" in err and err.count("\n") == 1
    assert key.read_bytes() == data
    assert main(["key", "new", str(key), "--force"]) == 0
    assert key.read_bytes() != data and len(key.read_bytes()) == 32
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fleet.key"]  # no temporary files left
    assert main(["key", "new", str(tmp_path / "no" / "dir.key")]) == 2
    assert "does not exist" in capsys.readouterr().err


@pytest.mark.parametrize("action", ["query", "trends"])
def test_policy_commands_fall_back_to_the_cache(
    action: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    seen: list[Any] = []

    def obtain(mission: Any, policies_dir: Any = None, *a: Any, **kw: Any) -> Any:
        seen.append((mission.name, policies_dir))
        raise provision.ProvisionError("stand-in: cache consulted")

    monkeypatch.setattr(provision, "obtain_policies", obtain)
    monkeypatch.setattr("sys.stdin", __import__("io").StringIO("{}"))
    assert main(["policy", action]) == 2  # no "--policies is required" from argparse: the cache is used
    assert "stand-in: cache consulted" in capsys.readouterr().err
    assert len(seen) == 1 and seen[0][1] is None


def _decision_event(epoch: int, sim: float, goals: list[int], assignment: list[int]) -> dict[str, Any]:
    return {"sim": sim, "level": "INFO", "kind": "decision", "text": "", "epoch": epoch, "trigger": "start",
            "goals": goals, "assignment": assignment, "previous": [0, 0]}  # fmt: skip


def test_demo_epochs_and_legend() -> None:
    events = [
        _decision_event(1, 3.25, [2, 2, 1], [1, 2]),
        {"sim": 5.0, "level": "INFO", "kind": "goal", "goal": 1},
        _decision_event(2, 150.0, [0, 2, 1], [3, 2]),
    ]
    epochs = decision_epochs(events)
    assert epochs == [
        {"epoch": 1, "sim_s": 3.25, "trigger": "start", "goals": [2, 2, 1], "assignment": [1, 2]},
        {"epoch": 2, "sim_s": 150.0, "trigger": "start", "goals": [0, 2, 1], "assignment": [3, 2]},
    ]
    res = {"case": 1, "all_goals_achieved": True, "assignments": [[1, 2], [3, 2]], "decisions": 2, "uploads": 3,
           "rrd": "/tmp/x.rrd", "sim_seconds": 151.0, "wall_seconds": 9.0, "epochs": epochs}  # fmt: skip
    text = summary_text(res)
    assert "#1   t=    3.2  start              goals [2, 2, 1]  assignment [1, 2]" in text
    assert LEGEND in text
    assert "2 high, 1 low, 0 none" in LEGEND and "UAV 1 first" in LEGEND and "same assignment repeats" in LEGEND
    json.dumps(res)  # the --json document stays plain JSON


def test_long_triggers_are_shortened_in_the_table_only() -> None:
    long = "start,uav2:fault,uav2:range,uav2:available,uav2:region,uav1:fault"
    assert short_trigger(long) == "start +5"
    assert short_trigger("goal1:achieved") == "goal1:achieved"
    assert short_trigger("a,b,c") == "a,b,c"
    epochs = decision_epochs([_decision_event(1, 1.0, [2], [1]) | {"trigger": long}])
    assert epochs[0]["trigger"] == long  # the JSON keeps every cause
