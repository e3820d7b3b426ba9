"""`gcs-assign status`, `goals` and `vehicle charged` against what a real Station sends through its control API,
and the control file per station (keyed by control address)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from test_control_server import TOKEN, FakeStation  # tests/ is on sys.path (rootdir-less test modules)

from gcs_assign.cli import main
from gcs_assign.commands.review import format_summary
from gcs_assign.control import (
    ControlServer,
    read_runtime_file,
    remove_runtime_file,
    runtime_file_name,
    station_views,
    validate_status,
    write_runtime_file,
)
from gcs_assign.mavlink.link import Link, MemoryTransport
from gcs_assign.mission import default_mission
from gcs_assign.station import Station

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def station() -> Station:
    """A real Station of the built-in mission on an in-memory link (no policy needed: it never decides here)."""
    return Station(default_mission(), None, Link(transport=MemoryTransport()))


@pytest.fixture
def served(station: Station, state_dir: Path) -> Iterator[ControlServer]:
    with ControlServer(token=TOKEN, **station_views(station)) as srv:
        write_runtime_file(state_dir, srv.url, srv.token)
        yield srv


def _tables(out: str) -> tuple[list[str], list[list[str]]]:
    vehicles, goals = out.split("\n\n")[:2]
    return vehicles.splitlines(), [line.split() for line in goals.splitlines()]


def test_status_of_a_real_station_fills_every_column(
    station: Station, served: ControlServer, capsys: pytest.CaptureFixture[str]
) -> None:
    station.assignment = (1, 0)  # UAV 1 on goal 1 (what a decision would do)
    assert main(["status"]) == 0
    vehicles, goals = _tables(capsys.readouterr().out)
    assert vehicles[0] == (
        "station sysid 254 compid 191  sim time 0.0 s  decision epoch 0  "
        "uploads ok 0, failed 0, launch_failed 0, retried 0, held 0, sent 0"
    )
    assert vehicles[1].split()[:7] == ["sysid", "soc", "range", "fault", "avail", "region", "mode"]
    regions = [g.region for g in station.mission.goals]
    assert goals[0] == ["goal", "region", "priority", "achieved", "assigned"]
    assert goals[1] == ["1", str(regions[0]), "high", "no", "UAV", "1"]  # region and vehicle from the server
    assert goals[2] == ["2", str(regions[1]), "high", "no", "-"]
    assert goals[3] == ["3", str(regions[2]), "low", "no", "-"]
    assert main(["status", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert validate_status(data) == []
    assert [g["assigned"] for g in data["goals"]] == [[1], [], []]
    assert data["station"] == {"sysid": 254, "compid": 191}


def test_achieved_goal_and_vehicle_state_and_mode(
    station: Station, served: ControlServer, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    station.goals.achieve(2, 0.0)
    real_status = station.status

    def with_state() -> dict[str, Any]:  # what the station helper's branch adds: "state" and "ready"
        status = real_status()
        status["vehicles"]["1"].update(state="waiting for battery swap", ready=False, mode="RTL")
        status["vehicles"]["2"].update(state="not ready: PreArm: Need Position Estimate", ready=False)
        return status

    monkeypatch.setattr(station, "status", with_state)
    assert main(["status"]) == 0
    vehicles, goals = _tables(capsys.readouterr().out)
    assert vehicles[1].split()[-1] == "state"
    row1 = next(line for line in vehicles if line.split()[0] == "1")
    row2 = next(line for line in vehicles if line.split()[0] == "2")
    assert " RTL " in row1 and row1.endswith("waiting for battery swap")
    assert row2.endswith("not ready: PreArm: Need Position Estimate") and row2.split()[6] == "-"  # no mode yet
    assert goals[2][3] == "yes"  # achieved, as the vehicle table says yes/no


def test_goals_list_shows_region_and_assigned(
    station: Station, served: ControlServer, capsys: pytest.CaptureFixture[str]
) -> None:
    station.assignment = (3, 3)
    assert main(["goals", "list"]) == 0
    rows = [line.split() for line in capsys.readouterr().out.splitlines()]
    assert rows[3][-4:] == ["UAV", "1,", "UAV", "2"]
    assert main(["goals", "set", "3", "high", "--json"]) == 0
    goal = json.loads(capsys.readouterr().out)
    assert goal["priority"] == "high" and goal["assigned"] == [1, 2]
    assert goal["region"] == station.mission.goals[2].region


@pytest.fixture
def fake() -> FakeStation:
    return FakeStation()


@pytest.fixture
def charged_server(fake: FakeStation, state_dir: Path) -> Iterator[ControlServer]:
    srv = ControlServer(
        token=TOKEN,
        get_status=fake.get_status,
        get_goals=fake.get_goals,
        set_goal=fake.set_goal,
        mark_charged=fake.mark_charged,
    )
    with srv:
        write_runtime_file(state_dir, srv.url, srv.token)
        yield srv


def test_vehicle_charged_calls_mark_charged(
    fake: FakeStation, charged_server: ControlServer, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["vehicle", "charged", "3"]) == 0
    assert capsys.readouterr().out.strip() == "vehicle 3: battery swap recorded"
    assert fake.charged == [3]
    assert main(["vehicle", "charged", "9"]) == 2  # KeyError in the station -> 404, one line
    err = capsys.readouterr().err
    assert "404" in err and "no vehicle 9" in err and err.count("\n") == 1
    assert main(["vehicle", "charged", "0"]) == 2
    assert "1..255" in capsys.readouterr().err
    host, port = charged_server.address
    assert main(["vehicle", "charged", "7", "--control", f"{host}:{port}", "--token", "wrong"]) == 2
    assert "403" in capsys.readouterr().err
    assert fake.charged == [3]


def test_vehicle_charged_on_a_station_without_it(
    fake: FakeStation, state_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with ControlServer(token=TOKEN, get_status=fake.get_status, get_goals=fake.get_goals, set_goal=fake.set_goal) as s:
        write_runtime_file(state_dir, s.url, s.token)
        assert main(["vehicle", "charged", "3"]) == 2
    assert "does not support marking a battery swap" in capsys.readouterr().err


def test_station_views_passes_mark_charged_through(station: Station) -> None:
    assert ("mark_charged" in station_views(station)) == callable(getattr(station, "mark_charged", None))
    calls: list[int] = []
    station.mark_charged = lambda sysid: calls.append(sysid) or {"sysid": sysid}  # type: ignore[attr-defined]
    views = station_views(station)
    assert views["mark_charged"](2) == {"sysid": 2} and calls == [2]


def test_control_file_per_station_and_choosing_one(
    fake: FakeStation, state_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    callbacks = {"get_status": fake.get_status, "get_goals": fake.get_goals, "set_goal": fake.set_goal}
    with ControlServer(token="tok-a", **callbacks) as a, ControlServer(token="tok-b", **callbacks) as b:
        pa = write_runtime_file(state_dir, a.url, a.token)
        pb = write_runtime_file(state_dir, b.url, b.token)
        host, port = a.address
        assert pa.name == f"control-{host}-{port}.json" == runtime_file_name(a.url) and pa != pb
        assert main(["status"]) == 2  # two live stations: which one?
        err = capsys.readouterr().err
        assert "2 stations are running" in err and a.url in err and b.url in err and "--control" in err
        for srv in (a, b):  # --control picks one, and its token comes from its own file
            h, p = srv.address
            assert main(["goals", "set", "1", "low", "--control", f"{h}:{p}"]) == 0
        assert read_runtime_file(state_dir, b.url)["token"] == "tok-b"
    capsys.readouterr()


def test_a_live_holder_of_the_control_file_is_warned_about(state_dir: Path) -> None:
    url = "http://127.0.0.1:8571"
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        path = state_dir / runtime_file_name(url)
        state_dir.mkdir(parents=True)
        path.write_text(json.dumps({"url": url, "token": "theirs", "pid": holder.pid}))
        warnings: list[str] = []
        write_runtime_file(state_dir, url, "mine", warn=warnings.append)
        assert len(warnings) == 1 and f"pid {holder.pid}" in warnings[0] and str(path) in warnings[0]
        write_runtime_file(state_dir, url, "again", warn=warnings.append)  # our own file: no warning
        assert len(warnings) == 1
        path.write_text(json.dumps({"url": url, "token": "theirs", "pid": holder.pid}))  # taken over again
        remove_runtime_file(state_dir, url)  # our shutdown leaves the new holder's file alone
        assert read_runtime_file(state_dir, url)["token"] == "theirs"
    finally:
        holder.kill()
        holder.wait(timeout=10)
    path.write_text(json.dumps({"url": url, "token": "dead", "pid": holder.pid}))  # its holder has exited
    write_runtime_file(state_dir, url, "mine", warn=warnings.append)
    assert len(warnings) == 1 and read_runtime_file(state_dir)["pid"] == os.getpid()


def test_review_names_an_unknown_fault_index() -> None:
    summary = {
        "recording_id": "r",
        "application_id": "gcs-assign",
        "sim_seconds": 10.0,
        "complete": True,
        "faults": [
            {"sim_time": 0.0, "sysid": 2, "fault_index": 0, "previous": None},
            {"sim_time": 3.0, "sysid": 2, "fault_index": 10, "previous": 0},
            {"sim_time": 5.0, "sysid": 2, "fault_index": 1, "previous": 10},
        ],
    }
    text = format_summary("x.rrd", summary)
    assert "UAV 2: fault index unknown (0: not yet estimated) at its first sample" in text
    assert "UAV 2: fault index unknown (0: not yet estimated) -> 10" in text
    assert "UAV 2: fault index 10 -> 1" in text
    assert "- ->" not in text and "1..18" in text


def test_files_of_dead_stations_are_pruned(state_dir: Path) -> None:
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait(timeout=30)
    state_dir.mkdir(parents=True)
    stale = state_dir / runtime_file_name("http://127.0.0.1:40001")  # a station killed with -9
    stale.write_text(json.dumps({"url": "http://127.0.0.1:40001", "token": "t", "pid": dead.pid}))
    odd = state_dir / "control-127.0.0.1-40002.json"  # unreadable: not ours to judge, kept
    odd.write_text("{broken")
    mine = write_runtime_file(state_dir, "http://127.0.0.1:40003", "tok")
    assert sorted(p.name for p in state_dir.iterdir()) == sorted([odd.name, mine.name])
