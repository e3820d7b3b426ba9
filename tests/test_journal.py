"""The station journal survives a hard kill and refuses another mission's file."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from gcs_assign.journal import Journal, JournalError


def test_round_trip_and_events(tmp_path) -> None:
    j = Journal(tmp_path / "j.sqlite", "mission-A")
    assert j.resume() is None
    j.save_goals([2, 0, 1], [0, 1, 0])
    j.save_assignment((3, 0), epoch=4)
    j.record("decision", 12.5, assignment=[3, 0], trigger="goal")
    j.record("operator", 13.0, goal=1, priority=1)
    j.close()
    j2 = Journal(tmp_path / "j.sqlite", "mission-A")
    r = j2.resume()
    assert r is not None
    assert r.priorities == (2, 0, 1) and r.achieved == (0, 1, 0) and r.assignment == (3, 0) and r.epoch == 4
    assert r.events == 2
    assert [e["kind"] for e in j2.events()] == ["decision", "operator"]
    assert j2.events("operator")[0]["goal"] == 1


def test_other_mission_and_garbage_refused(tmp_path) -> None:
    Journal(tmp_path / "j.sqlite", "mission-A").close()
    with pytest.raises(JournalError, match="another mission"):
        Journal(tmp_path / "j.sqlite", "mission-B")
    bad = tmp_path / "bad.sqlite"
    bad.write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(JournalError, match="not a usable journal"):
        Journal(bad, "mission-A")


def test_state_survives_kill_9(tmp_path) -> None:
    """A writer killed with SIGKILL right after a save leaves that save readable."""
    path = tmp_path / "j.sqlite"
    code = textwrap.dedent(
        f"""
        import os, signal
        from gcs_assign.journal import Journal
        j = Journal({str(path)!r}, "m")
        j.save_goals([0, 2], [1, 0])
        j.save_assignment((2, 1), epoch=7)
        j.record("decision", 1.0, assignment=[2, 1])
        os.kill(os.getpid(), signal.SIGKILL)
        """
    )
    res = subprocess.run([sys.executable, "-c", code], timeout=60)
    assert res.returncode == -9
    r = Journal(path, "m").resume()
    assert r is not None and r.priorities == (0, 2) and r.assignment == (2, 1) and r.epoch == 7 and r.events == 1
