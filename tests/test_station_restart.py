"""kill -9 of the station mid-mission and a restart from its journal: missions in flight are re-read, not redone."""

from __future__ import annotations

import json
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _events(path) -> list[dict]:
    try:
        with sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=1) as db:
            rows = db.execute("SELECT kind, data FROM events ORDER BY id").fetchall()
    except sqlite3.Error:
        return []
    return [{"kind": k, **json.loads(d)} for k, d in rows]


def _wait(pred, timeout_s: float) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(0.2)
    return False


def test_kill9_and_restart_resumes_mission(tmp_path) -> None:
    env = dict(os.environ, GCS_ASSIGN_CACHE=str(tmp_path / "cache"), GCS_ASSIGN_STATE_DIR=str(tmp_path / "state"))
    port = _free_port()
    journal = tmp_path / "journal.sqlite"
    mock = subprocess.Popen(
        [sys.executable, "-m", "sitl_mock.cli", "--vehicles", "2", "--out", f"udpout:127.0.0.1:{port}",
         "--scenario", "builtin:case1", "--speed", "15", "--duration", "3000"],  # simulated s (200 wall s at speed 15)
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    station_cmd = [sys.executable, "-m", "gcs_assign", "run", "--connect", f"udpin:127.0.0.1:{port}",
                   "--journal", str(journal), "--duration", "150"]  # fmt: skip
    try:
        st1 = subprocess.Popen(station_cmd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)  # fmt: skip
        # wait until both UAVs have their goal missions uploaded and are flying them
        assert _wait(lambda: sum(e["kind"] == "upload" and e["result"] == "ok" for e in _events(journal)) >= 2, 90)
        time.sleep(2.0)
        st1.send_signal(signal.SIGKILL)
        st1.wait(timeout=10)
        before = _events(journal)
        uploads_before = sum(e["kind"] == "upload" for e in before)
        assert not any(e["kind"] == "goal" and e["reason"] == "achieved" for e in before)

        st2 = subprocess.Popen(station_cmd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                               stderr=subprocess.PIPE)  # fmt: skip

        def all_done() -> bool:
            ach = {e["goal"] for e in _events(journal) if e["kind"] == "goal" and e["reason"] == "achieved"}
            return ach == {1, 2, 3}

        assert _wait(all_done, 140), _events(journal)[-10:]
        st2.send_signal(signal.SIGTERM)
        st2.wait(timeout=20)
    finally:
        for p in (mock,):
            p.kill()
            p.wait(timeout=10)
    ev = _events(journal)
    kinds = [e["kind"] for e in ev]
    assert "resume" in kinds
    rereads = [e for e in ev if e["kind"] == "reread"]
    assert len(rereads) == 2 and all(e["adopted"] for e in rereads), rereads
    # after the restart, the missions in flight were not uploaded again before they finished
    after = ev[len(before) :]
    first_achieved = next(i for i, e in enumerate(after) if e["kind"] == "goal" and e["reason"] == "achieved")
    assert not any(e["kind"] == "upload" for e in after[:first_achieved])
    assert uploads_before >= 2
    # no goal achieved twice
    achieved = [e["goal"] for e in ev if e["kind"] == "goal" and e["reason"] == "achieved"]
    assert sorted(achieved) == [1, 2, 3]
