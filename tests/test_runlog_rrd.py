"""RunLog writes an .rrd that reads back (RrdReader / summarise) with the logged entities and values."""

from __future__ import annotations

import contextlib
import json
import math
import os
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import pyarrow as pa
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from gcs_assign.cli import main
from gcs_assign.runlog import RunLog, RunLogError, summarise

ORIGIN = (24.0, 54.0)
D = 0.001  # about 100 m of latitude


def _square(lat: float, lon: float) -> list[tuple[float, float]]:
    return [(lat, lon), (lat, lon + D), (lat + D, lon + D), (lat + D, lon)]


def write_run(path: Path) -> None:
    """A small scripted run: 2 regions/goals, UAVs 3 and 7, two decisions, uploads, a fault and an achievement."""
    with RunLog(path, meta={"mission": "unit", "model_hash": "h123"}) as log:
        log.log_layout(
            [
                (1, _square(*ORIGIN), (ORIGIN[0] + D / 2, ORIGIN[1] + D / 2)),
                (2, _square(ORIGIN[0] + D, ORIGIN[1]), (ORIGIN[0] + 1.5 * D, ORIGIN[1] + D / 2)),
            ],
            [(1, 1, 2), (2, 2, 1)],
            base=ORIGIN,
            origin=ORIGIN,
            sysids=[3, 7],
        )
        log.log_decision(1, "start", {"goals": [2, 1], "soc": [1.0, float("nan")]}, (1, 2))
        log.log_upload(3, 1, 12, "ok", 0)
        log.log_upload(7, 2, 14, "failed", 5)
        for i in range(41):
            log.set_time(i * 2.0)
            for sid in (3, 7):
                fault = 10 if (sid == 7 and i >= 20) else 1
                log.log_vehicle(
                    sid,
                    ORIGIN[0] + i * 1e-4,
                    ORIGIN[1],
                    30.0,
                    0.0,
                    i * 11.1,
                    1.0 - 0.01 * i * (sid / 3),
                    [1, 0, 1],
                    fault,
                    True,
                    1,
                    "AUTO",
                )
            log.log_link({"received": i * 10, "rejected": {"unsigned": i, "bad_signature": 0}})
            if i == 20:
                log.log_bids(7, {"goal1": 0.5, "goal2": 0.1, "serv": 2.0, "charge": 0.0, "continue": -1.0}, "serv")
                log.log_decision(2, "fault", {"faults": [1, 10]}, (1, 0))
                log.log_upload(7, 2, 14, "ok", 1)
            if i == 35:
                log.log_goal(1, 0, True)
                log.log_goal(2, 2, False)
        log.log_event("run finished", "warn")


@pytest.fixture(scope="module")
def run_rrd(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("rrd") / "run.rrd"
    write_run(path)
    return path


def _chunks(path: Path) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = {}
    for chunk in RrdReader(str(path)).stream():
        out.setdefault(chunk.entity_path, []).append(chunk)
    return out


def _column(chunks: list[Any], name: str) -> list[Any]:
    values: list[Any] = []
    for c in chunks:
        batch = c.to_record_batch()
        if name in batch.schema.names:
            col = batch.column(name)
            if pa.types.is_duration(col.type):
                col = col.cast(pa.int64())
            values.extend(col.to_pylist())
    return values


def test_summary_has_logged_decisions_uploads_goals_faults(run_rrd: Path) -> None:
    s = summarise(run_rrd)
    assert s["complete"] is True
    assert s["application_id"] == "gcs-assign"
    assert s["meta"] == {"mission": "unit", "model_hash": "h123"}
    assert [(d["epoch"], d["trigger"], d["assignment"], d["sim_time"]) for d in s["decisions"]] == [
        (1, "start", [1, 2], 0.0),
        (2, "fault", [1, 0], 40.0),
    ]
    assert s["decisions"][0]["inputs"] == {"goals": [2, 1], "soc": [1.0, None]}  # NaN -> null
    assert [(u["sysid"], u["goal"], u["n_items"], u["result"], u["retries"], u["sim_time"]) for u in s["uploads"]] == [
        (3, 1, 12, "ok", 0, 0.0),
        (7, 2, 14, "failed", 5, 0.0),
        (7, 2, 14, "ok", 1, 40.0),
    ]
    assert s["goals_achieved"] == [{"goal": 1, "sim_time": 70.0}]
    assert [(g["goal"], g["priority"], g["achieved"]) for g in s["goal_events"]] == [(1, 0, True), (2, 2, False)]
    assert s["faults"] == [{"sim_time": 40.0, "sysid": 7, "fault_index": 10, "previous": 1}]
    assert s["sim_seconds"] == pytest.approx(80.0)
    assert s["link"] == {"received": 400, "rejected": {"bad_signature": 0, "unsigned": 40}}
    v3, v7 = s["vehicles"]
    assert (v3["sysid"], v7["sysid"]) == (3, 7)
    assert v3["samples"] == v7["samples"] == 41
    assert v3["soc_first"] == pytest.approx(1.0)
    assert v3["soc_last"] == pytest.approx(0.6)
    assert v7["soc_min"] == pytest.approx(1.0 - 0.01 * 40 * 7 / 3)
    assert v7["fault_index_last"] == 10 and v3["fault_index_last"] == 1
    assert v3["distance_m"] == pytest.approx(40 * 11.1)
    json.dumps(s, allow_nan=False)  # strict JSON


def test_entities_timelines_and_blueprint(run_rrd: Path) -> None:
    reader = RrdReader(str(run_rrd))
    assert len(reader.recordings()) == 1
    assert len(reader.blueprints()) == 1  # the default blueprint travels with the file
    chunks = _chunks(run_rrd)
    expected = {
        "/map/regions/1",
        "/map/regions/2",
        "/map/base",
        "/map/goals/1",
        "/map/goals/2",
        "/map/vehicles/3",
        "/map/tracks/3",
        "/geo/regions/1",
        "/geo/base",
        "/geo/goals/1",
        "/geo/vehicles/7",
        "/geo/tracks/7",
        "/vehicles/3",
        "/vehicles/7",
        "/series/soc/3",
        "/series/soc/7",
        "/series/fault_index/7",
        "/series/available/3",
        "/series/range_flags/3/0",
        "/series/range_flags/3/2",
        "/series/assignment/3",
        "/series/assignment/7",
        "/series/bids/7/serv",
        "/series/priority/1",
        "/series/link/rejected/unsigned",
        "/bids/7",
        "/events/decisions",
        "/events/uploads",
        "/events/goals",
        "/events/log",
        "/link",
    }
    assert expected <= set(chunks), sorted(expected - set(chunks))
    for entity in ("/series/soc/3", "/events/decisions", "/map/vehicles/3"):
        temporal = [c for c in chunks[entity] if not c.is_static]
        assert temporal and all({"sim_time", "decision"} <= set(c.timeline_names) for c in temporal)
    assert all(c.is_static for c in chunks["/map/regions/1"])


def test_series_and_map_values(run_rrd: Path) -> None:
    chunks = _chunks(run_rrd)
    soc = [v[0] for v in _column(chunks["/series/soc/3"], "Scalars:scalars") if v]
    assert soc == pytest.approx([1.0 - 0.01 * i for i in range(41)])
    times = _column(chunks["/series/soc/3"], "sim_time")
    assert [t / 1e9 for t in times] == pytest.approx([2.0 * i for i in range(41)])
    assignment_7 = [v[0] for v in _column(chunks["/series/assignment/7"], "Scalars:scalars") if v]
    assert assignment_7 == [2.0, 0.0]
    epochs = _column(chunks["/series/assignment/7"], "decision")
    assert epochs == [1, 2]
    # 2-D map: east right, north up (logged as -y); the last position of UAV 3 is 40 * 11.1 m north.
    pos = [v for v in _column(chunks["/map/vehicles/3"], "Points2D:positions") if v][-1][0]
    assert pos == pytest.approx([0.0, -40 * 11.1])
    track = [v for v in _column(chunks["/map/tracks/3"], "LineStrips2D:strips") if v][-1][0]
    assert len(track) == 41 and track[0] == pytest.approx([0.0, 0.0])
    geo = [v for v in _column(chunks["/geo/vehicles/7"], "GeoPoints:positions") if v][-1][0]
    assert geo == pytest.approx([ORIGIN[0] + 40e-4, ORIGIN[1]])
    region = _column(chunks["/map/regions/1"], "LineStrips2D:strips")[0][0]
    assert len(region) == 5  # closed ring
    assert region[2][0] == pytest.approx(101.7, abs=1.0)  # 0.001 deg lon at 24 N is ~101.7 m east
    assert region[2][1] == pytest.approx(-110.7, abs=1.0)  # 0.001 deg lat is ~110.7 m north, drawn up
    text = [t[0] for t in _column(chunks["/events/decisions"], "TextLog:text")]
    assert text[1] == "decision 2 (fault): assignment (1, 0)"
    levels = [t[0] for t in _column(chunks["/events/log"], "TextLog:level")]
    assert levels == ["WARN"]


def test_sim_time_applies_to_logs_from_another_thread(tmp_path: Path) -> None:
    path = tmp_path / "threads.rrd"
    log = RunLog(path)
    log.set_time(12.5)  # Rerun's own set_time is per thread; RunLog stamps it on every call
    worker = threading.Thread(target=lambda: log.log_upload(1, 1, 3, "ok", 0))
    worker.start()
    worker.join()
    log.close()
    assert [u["sim_time"] for u in summarise(path)["uploads"]] == [12.5]


def test_track_is_decimated_and_capped(tmp_path: Path) -> None:
    path = tmp_path / "track.rrd"
    with RunLog(path, track_step_m=5.0, max_track_points=50) as log:
        for i in range(400):
            log.set_time(float(i))
            log.log_vehicle(1, ORIGIN[0], ORIGIN[1], 10.0, 0.0, i * 1.0, 0.5, [], 1, True, 1, "AUTO")
    strips = [v for v in _column(_chunks(path)["/map/tracks/1"], "LineStrips2D:strips") if v]
    last = strips[-1][0]
    assert len(last) <= 50
    assert last[-1] == pytest.approx([0.0, -395.0])  # points every 5 m, newest kept
    assert len(strips) < 100  # not one strip per sample


def test_close_is_idempotent_and_later_calls_are_ignored(tmp_path: Path) -> None:
    path = tmp_path / "closed.rrd"
    log = RunLog(path)
    log.log_event("one")
    log.close()
    log.close()
    log.log_event("after close")
    log.log_vehicle(1, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, [], 1, True, 1, "X")
    assert not log.enabled
    assert summarise(path)["complete"] is True
    assert [c[0] for c in _column(_chunks(path)["/events/log"], "TextLog:text")] == ["one"]


def test_disabled_log_is_a_no_op(tmp_path: Path) -> None:
    log = RunLog(None)
    assert not log.enabled
    log.log_layout([], [], ORIGIN, ORIGIN)
    log.log_decision(1, "x", {}, (0,))
    log.log_vehicle(1, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, [], 1, True, 1, "X")
    log.close()
    assert list(tmp_path.iterdir()) == []


def test_bad_destinations_are_clean_errors(tmp_path: Path) -> None:
    with pytest.raises(RunLogError, match="does not exist"):
        RunLog(tmp_path / "no" / "such" / "dir.rrd")
    with pytest.raises(RunLogError, match="bad Rerun viewer URL"):
        RunLog(None, rerun_connect="http://127.0.0.1:9876")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.monotonic()
    with pytest.raises(RunLogError, match="no Rerun viewer reachable"):
        RunLog(tmp_path / "x.rrd", rerun_connect=f"rerun+http://127.0.0.1:{port}/proxy")
    assert time.monotonic() - t0 < 3.0


def test_streams_to_a_live_grpc_server_and_still_writes_the_file(tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = rr.RecordingStream("viewer-stand-in", recording_id=uuid.uuid4())
    server.serve_grpc(grpc_port=port)
    try:
        path = tmp_path / "both.rrd"
        t0 = time.monotonic()
        with RunLog(path, rerun_connect=f"rerun+http://127.0.0.1:{port}/proxy") as log:
            log.log_decision(1, "start", {}, (1,))
        assert time.monotonic() - t0 < 5.0
        assert [d["epoch"] for d in summarise(path)["decisions"]] == [1]
    finally:
        server.disconnect()


def test_missing_dir_and_garbage_files_are_clean_errors(tmp_path: Path) -> None:
    with pytest.raises(RunLogError, match="no such file"):
        summarise(tmp_path / "missing.rrd")
    with pytest.raises(RunLogError, match="directory"):
        summarise(tmp_path)
    for name, data in {"empty.rrd": b"", "text.rrd": b"hello world\n" * 50, "zeros.rrd": bytes(4096)}.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(RunLogError, match="not a readable"):
            summarise(tmp_path / name)


def test_truncated_and_corrupted_files_never_raise_anything_else(run_rrd: Path, tmp_path: Path) -> None:
    # rerun-sdk <= 0.41 refuses most truncated files; 0.46 reads them up to the last complete message. Either is
    # fine, as long as it is a one-line RunLogError or a summary marked incomplete that holds only what was logged.
    data = run_rrd.read_bytes()
    full = summarise(run_rrd)
    bad = tmp_path / "bad.rrd"
    outcomes = []
    for cut in [8, 100, len(data) // 3, len(data) // 2, len(data) - 200, len(data) - 1]:
        bad.write_bytes(data[:cut])
        try:
            s = summarise(bad)
        except RunLogError as exc:
            assert str(bad) in str(exc) and "\n" not in str(exc)
            outcomes.append("error")
        else:
            assert s["complete"] is False  # the footer (at least) was lost, and the summary says so
            assert s["decisions"] == full["decisions"][: len(s["decisions"])]
            assert s["uploads"] == full["uploads"][: len(s["uploads"])]
            outcomes.append("partial")
    assert outcomes[0] == "error"  # 8 bytes: not even a header
    assert outcomes[-1] == "partial"  # only the footer's last byte is missing: everything logged is there
    for offset in range(200, len(data) - 100, max(1, len(data) // 25)):
        mutated = bytearray(data)
        for k in range(8):
            mutated[offset + k] ^= 0xA5
        bad.write_bytes(bytes(mutated))
        with contextlib.suppress(RunLogError):  # an error is fine; any other exception fails the test
            summarise(bad)


def test_review_of_a_truncated_file_prints_no_stray_rerun_warning(run_rrd: Path, tmp_path: Path) -> None:
    # Rerun's logger is set up when rerun is first imported, so only a fresh process shows what a user sees.
    data = run_rrd.read_bytes()
    bad = tmp_path / "cut.rrd"
    bad.write_bytes(data[: len(data) // 2])
    env = {k: v for k, v in os.environ.items() if k != "RUST_LOG"}
    proc = subprocess.run(
        [sys.executable, "-m", "gcs_assign", "review", str(bad)], capture_output=True, text=True, timeout=60, env=env
    )
    if proc.returncode == 0:  # rerun-sdk >= 0.46 reads up to the cut; the summary says the file is incomplete
        assert "no footer" in proc.stdout
        assert proc.stderr == "", proc.stderr
    else:  # older rerun-sdk refuse the file: one line, ours
        assert proc.returncode == 2
        assert proc.stderr.startswith("gcs-assign review: error:") and proc.stderr.count("\n") == 1, proc.stderr


def test_unwritable_recording_path_is_one_clean_line(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k != "RUST_LOG"}
    code = "from gcs_assign.runlog import RunLog\ntry:\n    RunLog('/proc/x.rrd')\nexcept Exception as e:\n    print(e)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env)
    assert proc.stdout.strip().startswith("/proc/x.rrd: cannot write recording")
    assert proc.stderr == ""  # no "Dropping data in MemorySink" from a half-built stream
    with pytest.raises(RunLogError, match="is a directory"):
        RunLog(tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_review_cli_prints_summary_and_json(run_rrd: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["review", str(run_rrd)]) == 0
    out = capsys.readouterr().out
    assert "decisions (2):" in out and "assignment (1, 0)" in out
    assert "uploads (3, 1 not ok):" in out
    assert "goal 1 at t=" in out and "UAV 7: fault index 1 -> 10" in out
    assert main(["review", str(run_rrd), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert [d["assignment"] for d in data["decisions"]] == [[1, 2], [1, 0]]
    assert math.isclose(data["sim_seconds"], 80.0)


def test_review_cli_bad_file_is_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "corrupt.rrd"
    bad.write_bytes(b"RRF2" + bytes(100))
    assert main(["review", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("gcs-assign review: error:") and "\n" not in err
    assert main(["review", str(tmp_path / "nope.rrd")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_vehicle_throttle_keeps_changes(tmp_path: Path) -> None:
    path = tmp_path / "throttle.rrd"
    with RunLog(path, vehicle_interval_s=1.0) as log:
        for i in range(40):  # 4 Hz for 10 s; the fault appears at 4.5 s
            log.set_time(i * 0.25)
            fault = 10 if i >= 18 else 1
            log.log_vehicle(1, ORIGIN[0], ORIGIN[1], 10.0, 0.0, float(i), 0.9, [1], fault, True, 1, "AUTO")
    s = summarise(path)
    assert s["vehicles"][0]["samples"] == 11  # 0 1 2 3 4, 4.5 (the fault), 5.5 6.5 7.5 8.5 9.5
    assert s["faults"] == [{"sim_time": 4.5, "sysid": 1, "fault_index": 10, "previous": 1}]


def test_bad_arguments_never_raise_and_are_counted(tmp_path: Path) -> None:
    path = tmp_path / "bad_args.rrd"
    with RunLog(path) as log:
        log.log_vehicle(1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5, [1], None, True, 1, "X")  # type: ignore[arg-type]
        log.log_decision(1, "x", {}, ("a",))  # type: ignore[arg-type]
        log.log_upload(1, 1, 5, "ok", 0)
        assert log.errors == 2
    assert [u["n_items"] for u in summarise(path)["uploads"]] == [5]


def test_sim_clock_stamps_rows_logged_before_set_time(tmp_path: Path) -> None:
    path = tmp_path / "clock.rrd"
    now = [12.5]
    with RunLog(path) as log:
        log.sim_clock = lambda: now[0]
        log.log_decision(1, "start", {}, (1,))  # no set_time before it: the clock gives the time
        now[0] = float("nan")  # a clock without a time yet keeps the last one
        log.log_decision(2, "goal1:achieved", {}, (0,))
        log.sim_clock = lambda: 1 / 0  # a failing clock never raises out of a log call
        log.log_decision(3, "x", {}, (0,))
    assert [d["sim_time"] for d in summarise(path)["decisions"]] == [12.5, 12.5, 12.5]
