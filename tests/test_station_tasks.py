"""The station's task pieces alone: refusal back-off, mission comparison, read-back before upload."""

from __future__ import annotations

import math
import os

os.environ.setdefault("MAVLINK20", "1")

from gcs_assign.mavlink.mission_transfer import MissionItem, waypoint_items
from gcs_assign.tasks import EnsureMission, RefusalBook, refusal_reason, same_mission


def test_refusals_mark_after_three_in_a_row_then_back_off_exponentially_capped_and_bounded() -> None:
    book = RefusalBook(repeat=3, backoff_s=20.0, cap_s=300.0, max_marks=6)
    assert not book.refused("goal1", "MISSION_DENIED", 0.0)
    assert not book.refused("goal1", "MISSION_DENIED", 3.0)
    assert book.refused("goal1", "MISSION_DENIED", 6.0)
    assert book.blocked(6.0) == "refused: MISSION_DENIED (retry in 20 s)" and book.blocked(26.0) is None
    lengths = []
    t = 26.0
    for _ in range(6):  # after the first mark, one more refusal of the same kind marks again
        assert book.refused("goal1", "MISSION_DENIED", t)
        lengths.append(book.until - t)
        t = book.until
    assert lengths[:4] == [40.0, 80.0, 160.0, 300.0] and lengths[4] == 300.0
    assert math.isinf(lengths[5]) and "given up" in (book.blocked(1e9) or "")
    book.reset()
    assert book.blocked(0.0) is None and book.marks == 0


def test_a_different_reason_or_a_success_starts_the_count_again() -> None:
    book = RefusalBook(repeat=3)
    book.refused("goal1", "MISSION_DENIED", 0.0)
    book.refused("goal1", "MISSION_DENIED", 1.0)
    assert not book.refused("goal1", "arm: FAILED", 2.0)
    book.succeeded()
    assert not book.refused("goal1", "arm: FAILED", 3.0) and book.blocked(3.0) is None


class _Seq:
    def __init__(self, result: str, step: str | None) -> None:
        self.result, self.failed_step_name = result, step


def test_refusal_reasons_are_the_vehicles_answers_not_timeouts() -> None:
    assert refusal_reason(_Seq("MAV_MISSION_DENIED", "upload")) == "MISSION_DENIED"
    assert refusal_reason(_Seq("MAV_MISSION_NO_SPACE", "upload")) == "MISSION_NO_SPACE"
    assert refusal_reason(_Seq("MAV_RESULT_FAILED", "arm")) == "arm: FAILED"
    assert refusal_reason(_Seq("MAV_RESULT_DENIED", "set mode GUIDED")) == "set mode GUIDED: DENIED"
    assert refusal_reason(_Seq("TIMEOUT", "arm")) is None
    assert refusal_reason(_Seq("CANCELLED", "upload")) is None
    assert refusal_reason(_Seq("MAV_MISSION_OPERATION_CANCELLED", "upload")) is None


def _items() -> list[MissionItem]:
    return waypoint_items((-35.36, 149.16, 0.0), [(-35.361, 149.161, 30.0), (-35.362, 149.162, 30.0)], 30.0,
                          takeoff=True)  # fmt: skip


def test_same_mission_ignores_item_zero_and_rounding_but_not_a_moved_waypoint() -> None:
    a = _items()
    home = MissionItem(a[0].command, a[0].frame, x=a[0].x + 5000, y=a[0].y - 3000, z=584.0)
    assert same_mission([home, *a[1:]], a)
    assert not same_mission([home, *a[1:]], a, ignore_first=False)
    nudged = MissionItem(a[2].command, a[2].frame, a[2].param1, a[2].param2, a[2].param3, a[2].param4,
                         a[2].x + 1, a[2].y, a[2].z + 0.05)  # fmt: skip
    assert same_mission([a[0], a[1], nudged, *a[3:]], a)
    moved = MissionItem(a[2].command, a[2].frame, x=a[2].x + 100, y=a[2].y, z=a[2].z)
    assert not same_mission([a[0], a[1], moved, *a[3:]], a)
    assert not same_mission(a[:-1], a)
    from dataclasses import replace

    from pymavlink.dialects.v20 import ardupilotmega as mav

    plain = [a[0], *(replace(it, frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT) for it in a[1:])]
    assert same_mission(plain, a)  # ArduPilot answers with the plain frame for an _INT one
    assert not same_mission([a[0], *(replace(it, frame=mav.MAV_FRAME_GLOBAL) for it in a[1:])], a)


class _Transfer:
    """A transfer that finishes on the first tick with a scripted outcome."""

    def __init__(self, state: str, items=None) -> None:
        self.final, self.items, self.state, self.retries = state, items or [], "idle", 0
        self.result = self.error = None

    @property
    def finished(self) -> bool:
        return self.state in ("done", "failed")

    def start(self, now):
        self.state = "running"
        return ["start"]

    def on_message(self, msg, now):
        return []

    def tick(self, now):
        self.state = self.final
        self.result = "MAV_MISSION_ACCEPTED" if self.final == "done" else "TIMEOUT"
        return []

    def cancel(self, now, reason=""):
        return []


def test_ensure_mission_uploads_only_when_the_read_back_differs() -> None:
    a = _items()
    uploads: list[int] = []
    held = EnsureMission(a, lambda: _Transfer("done"), lambda: _Transfer("done", list(a)),
                         on_upload=lambda: uploads.append(1))  # fmt: skip
    held.start(0.0)
    held.tick(0.1)
    assert held.state == "done" and held.held and not held.uploaded and not uploads
    other = EnsureMission(a, lambda: _Transfer("done"), lambda: _Transfer("done", a[:-1]),
                          on_upload=lambda: uploads.append(1))  # fmt: skip
    other.start(0.0)
    other.tick(0.1)  # read back: different; the upload starts
    other.tick(0.2)
    assert other.state == "done" and other.uploaded and not other.held and uploads == [1]
    unreadable = EnsureMission(a, lambda: _Transfer("done"), lambda: _Transfer("failed"))
    unreadable.start(0.0)
    unreadable.tick(0.1)
    unreadable.tick(0.2)
    assert unreadable.state == "done" and unreadable.uploaded
