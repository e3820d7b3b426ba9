"""`gcs-assign goals` and `gcs-assign status` against a live ControlServer on 127.0.0.1 with fake callbacks."""

from __future__ import annotations

import json
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest
from test_control_server import TOKEN, FakeStation  # tests/ is on sys.path (rootdir-less test modules)

from gcs_assign.cli import main
from gcs_assign.control import ControlServer, remove_runtime_file, write_runtime_file


@pytest.fixture
def station() -> FakeStation:
    return FakeStation()


@pytest.fixture
def server(station: FakeStation, state_dir: Path) -> Iterator[ControlServer]:
    srv = ControlServer(
        token=TOKEN, get_status=station.get_status, get_goals=station.get_goals, set_goal=station.set_goal
    )
    with srv:
        write_runtime_file(state_dir, srv.url, srv.token)  # as the station does
        yield srv


def _hostport(server: ControlServer) -> str:
    host, port = server.address
    return f"{host}:{port}"


def _err(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    return err


def test_goals_list_table_and_json(server: ControlServer, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["goals", "list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["goal", "region", "priority", "achieved", "assigned"]
    assert lines[1].split() == ["1", "2", "high", "no", "UAV", "3"]
    assert lines[3].split() == ["3", "5", "none", "yes", "-"]
    assert main(["goals", "list", "--json", "--control", _hostport(server)]) == 0
    assert [g["id"] for g in json.loads(capsys.readouterr().out)] == [1, 2, 3]


def test_goals_set_uses_the_runtime_file_token(
    server: ControlServer, station: FakeStation, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["goals", "set", "2", "high"]) == 0
    assert capsys.readouterr().out.strip() == "goal 2: priority high"
    assert station.set_calls == [(2, 2)]
    assert main(["goals", "set", "1", "0", "--control", _hostport(server)]) == 0  # same URL: file token used
    assert station.set_calls == [(2, 2), (1, 0)]


def test_goals_set_wrong_or_missing_token(
    server: ControlServer, station: FakeStation, state_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["goals", "set", "2", "high", "--token", "wrong"]) == 2
    err = _err(capsys)
    assert err.startswith("gcs-assign goals: error:") and "403" in err and "wrong token" in err
    remove_runtime_file(state_dir, server.url)
    assert main(["goals", "set", "2", "high", "--control", _hostport(server)]) == 2
    assert "401" in _err(capsys)
    assert main(["goals", "set", "2", "high", "--control", _hostport(server), "--token", TOKEN]) == 0
    assert station.set_calls == [(2, 2)]


def test_goals_set_token_from_environment(
    server: ControlServer, station: FakeStation, state_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    remove_runtime_file(state_dir, server.url)
    monkeypatch.setenv("GCS_ASSIGN_TOKEN", TOKEN)
    assert main(["goals", "set", "3", "low", "--control", _hostport(server)]) == 0
    assert station.set_calls == [(3, 1)]


def test_goals_set_bad_input_is_exit_2(
    server: ControlServer, station: FakeStation, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["goals", "set", "2", "urgent"]) == 2
    assert "bad priority" in _err(capsys)
    assert main(["goals", "set", "9", "low"]) == 2
    assert "404" in _err(capsys)
    assert main(["goals", "set", "0", "low"]) == 2
    assert "numbered from 1" in _err(capsys)
    assert station.set_calls == []


def test_status_table_and_json(server: ControlServer, station: FakeStation, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["status"]) == 0
    out = capsys.readouterr().out
    vehicle_block = out.split("\n\n")[0].splitlines()
    assert vehicle_block[0] == (
        "station sysid 254 compid 191  sim time 12.5 s  decision epoch 4  uploads ok 2, failed 1, retried 0"
    )
    assert vehicle_block[1].split() == [
        "sysid", "soc", "range", "fault", "avail", "region", "mode", "assignment", "hb", "age"
    ]  # fmt: skip
    rows = {line.split()[0]: line.split() for line in vehicle_block[2:]}
    assert rows["3"] == ["3", "0.81", "110", "1", "yes", "2", "AUTO", "goal", "1", "0.4", "s"]
    assert rows["7"] == ["7", "-", "000", "10", "no", "0", "-", "none", "-"]  # NaN SOC, no mode, inf age: "-"
    goal_rows = {line.split()[0]: line.split() for line in out.split("\n\n")[1].splitlines()[1:]}
    assert goal_rows["1"] == ["1", "2", "high", "no", "UAV", "3"] and goal_rows["3"] == ["3", "5", "none", "yes", "-"]
    assert "link: received 1234; rejected: unsigned 0, bad_signature 1, unknown_sysid 2, malformed 3" in out
    assert main(["status", "--json", "--control", _hostport(server)]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["vehicles"]["3"]["assignment"] == 1 and data["vehicles"]["7"]["soc"] is None
    assert data["goals"] == station.get_goals()


def test_no_station_running(state_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["status"]) == 2
    err = _err(capsys)
    assert "no running station found" in err and "control-HOST-PORT.json" in err
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert main(["status", "--control", f"127.0.0.1:{port}"]) == 2
    assert "connection refused" in _err(capsys)
    write_runtime_file(state_dir, f"http://127.0.0.1:{port}", "stale")  # a station that died
    assert main(["goals", "list"]) == 2
    assert "connection refused" in _err(capsys)
    assert main(["status", "--control", "nonsense"]) == 2
    assert "bad control address" in _err(capsys)


def test_station_callback_failure_is_reported(
    server: ControlServer, station: FakeStation, capsys: pytest.CaptureFixture[str]
) -> None:
    station.fail_status = RuntimeError("estimator exploded")
    assert main(["status"]) == 2
    assert "HTTP 500" in _err(capsys)
    station.fail_status = None
    assert main(["status"]) == 0
