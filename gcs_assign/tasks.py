"""The pieces of a vehicle task that are the station's own choices: upload only what is not already on board, and
stop asking a vehicle that keeps refusing.

* `EnsureMission` is the upload step of a launch sequence: when the station has reason to think the vehicle
  already holds the sweep (it uploaded it before: an arm refused, a reboot, a retry), it first reads the mission
  back (MissionDownload) and compares it, item 0 ignored for ArduPilot (it replaces it with home); the upload
  happens only if they differ. Every accepted upload is a flash write on a real board.
* `RefusalBook` counts a vehicle's refusals of the same task for the same reason (MISSION_ACK DENIED / NO_SPACE /
  ERROR, a mode or arm refused). After `repeat` in a row the vehicle is marked "refused: REASON", unavailable
  to the next decision, for a back-off that doubles with each mark (capped); after `max_marks` marks it stays
  refused until a reboot or the operator (`Station.mark_charged`). Timeouts are the link's business, not refusals.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from gcs_assign.mavlink.link import mavlink
from gcs_assign.mavlink.mission_transfer import MissionDownload, MissionItem, MissionUpload

REFUSE_REPEAT = 3
REFUSE_BACKOFF_S = 20.0
REFUSE_BACKOFF_CAP_S = 300.0
REFUSE_MAX_MARKS = 6


# A frame and its deprecated _INT twin mean the same (ArduPilot answers a download with the plain ones).
_SAME_FRAME = {
    mavlink.MAV_FRAME_GLOBAL_INT: mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
}


def same_mission(held: list[MissionItem], wanted: list[Any], ignore_first: bool = True) -> bool:
    """True if a downloaded mission is the one wanted: same commands, frames (an _INT frame equals its plain twin),
    params and positions (1e-7 deg ints within 2, altitude within 0.1 m); item 0 ignored when `ignore_first`
    (ArduPilot's home)."""
    if len(held) != len(wanted):
        return False
    start = 1 if ignore_first else 0
    for a, b in zip(held[start:], wanted[start:], strict=True):
        if a.command != b.command or a.autocontinue != b.autocontinue:
            return False
        if _SAME_FRAME.get(a.frame, a.frame) != _SAME_FRAME.get(b.frame, b.frame):
            return False
        if abs(a.x - b.x) > 2 or abs(a.y - b.y) > 2 or abs(a.z - b.z) > 0.1:
            return False
        for p in ("param1", "param2", "param3", "param4"):
            pa, pb = getattr(a, p), getattr(b, p)
            if not (pa == pb or (math.isnan(pa) and math.isnan(pb)) or abs(pa - pb) <= 1e-3):
                return False
    return True


class EnsureMission:
    """A Sequence step: make the vehicle hold `items`, reading its mission back first when `check` is set.

    `held` is True when the read-back matched and nothing was uploaded; `uploaded` when an upload ran.
    `on_upload()` is called when an upload actually starts (the station's mission log)."""

    def __init__(
        self,
        items: list[Any],
        make_upload: Callable[[], MissionUpload],
        make_download: Callable[[], MissionDownload] | None = None,
        *,
        ignore_first: bool = True,
        on_upload: Callable[[], None] | None = None,
    ) -> None:
        self.name = "upload"
        self.items = items
        self.make_upload, self.make_download = make_upload, make_download
        self.ignore_first = ignore_first
        self.on_upload = on_upload
        self.state = "idle"
        self.error: str | None = None
        self.result: str | None = None
        self.retries = 0
        self.held = False
        self.uploaded = False
        self.current: MissionUpload | MissionDownload | None = None
        self.phase = "idle"  # "read back" | "upload"

    @property
    def finished(self) -> bool:
        """True once done or failed."""
        return self.state in ("done", "failed")

    def start(self, now: float) -> list[Any]:
        """Read back first (when asked to), else upload."""
        self.state = "running"
        if self.make_download is not None:
            self.current = self.make_download()
            self.phase = "read back"
            return self.current.start(now)
        return self._upload(now)

    def _upload(self, now: float) -> list[Any]:
        self.current = self.make_upload()
        self.phase = "upload"
        self.uploaded = True
        if self.on_upload is not None:
            self.on_upload()
        return self.current.start(now)

    def _follow(self, out: list[Any], now: float) -> list[Any]:
        cur = self.current
        if cur is None or not cur.finished:
            return out
        self.retries = getattr(cur, "retries", 0)
        if self.phase == "read back":
            if cur.state == "done" and same_mission(cur.items, self.items, self.ignore_first):
                self.held = True
                self.state, self.result = "done", "HELD"
                return out
            return out + self._upload(now)  # different, empty, or unreadable: upload
        self.state, self.result, self.error = cur.state, cur.result, cur.error
        return out

    def on_message(self, msg: Any, now: float) -> list[Any]:
        """Feed the running transfer."""
        if self.state != "running" or self.current is None:
            return []
        return self._follow(list(self.current.on_message(msg, now)), now)

    def tick(self, now: float) -> list[Any]:
        """Time the running transfer."""
        if self.state != "running" or self.current is None:
            return []
        return self._follow(list(self.current.tick(now)), now)

    def cancel(self, now: float, reason: str = "cancelled by station") -> list[Any]:
        """Abandon the transfer (the upload tells the vehicle when it can)."""
        out: list[Any] = []
        if self.state == "running" and self.current is not None:
            out = list(self.current.cancel(now, reason))
        if self.state == "running":
            self.state, self.result, self.error = "failed", "CANCELLED", f"CANCELLED: {reason}"
        return out


class RefusalBook:
    """One vehicle's refusals: when to mark it refused, for how long, and the operator phrase (module docstring)."""

    def __init__(
        self,
        repeat: int = REFUSE_REPEAT,
        backoff_s: float = REFUSE_BACKOFF_S,
        cap_s: float = REFUSE_BACKOFF_CAP_S,
        max_marks: int = REFUSE_MAX_MARKS,
    ) -> None:
        self.repeat, self.backoff_s, self.cap_s, self.max_marks = repeat, backoff_s, cap_s, max_marks
        self.key: tuple[str, str] | None = None  # (task, reason) of the current run of refusals
        self.run = 0
        self.marks = 0
        self.until: float | None = None  # refused (unavailable) until this station time
        self.reason: str | None = None
        self.total = 0  # refusals counted since the last reset

    def refused(self, task: str, reason: str, now: float) -> bool:
        """Count one refusal; True when it (newly) marks the vehicle refused."""
        self.total += 1
        key = (task, reason)
        self.run = self.run + 1 if key == self.key else 1
        self.key = key
        # after a first mark, one more refusal of the same kind marks again at once
        need = 1 if self.marks and self.reason == reason else self.repeat
        if self.run < need:
            return False
        self.marks += 1
        self.reason = reason
        self.run = 0
        if self.marks > self.max_marks:
            self.until = math.inf
        else:
            self.until = now + min(self.cap_s, self.backoff_s * 2 ** (self.marks - 1))
        return True

    def succeeded(self) -> None:
        """The vehicle did what it was asked: its run of refusals ends (the escalation level stays)."""
        self.run, self.key = 0, None

    def reset(self) -> None:
        """A reboot or the operator: forget everything."""
        self.__init__(self.repeat, self.backoff_s, self.cap_s, self.max_marks)  # type: ignore[misc]

    def blocked(self, now: float) -> str | None:
        """The state phrase while refused ("refused: MISSION_DENIED (retry in 40 s)"), None when free."""
        if self.until is None or now >= self.until:
            return None
        if math.isinf(self.until):
            return f"refused: {self.reason} (given up after {self.marks - 1} back-offs; reboot or mark it charged)"
        return f"refused: {self.reason} (retry in {math.ceil(self.until - now)} s)"


def refusal_reason(seq: Any) -> str | None:
    """The vehicle's refusal in a failed task sequence ("MISSION_DENIED", "arm: MAV_RESULT_FAILED"), or None when
    the failure was not the vehicle saying no (timeouts, cancellation)."""
    result = getattr(seq, "result", None) or ""
    if not result or "TIMEOUT" in result or result in ("CANCELLED", "FAILED"):
        return None
    step = getattr(seq, "failed_step_name", None)
    if result.startswith("MAV_MISSION_"):
        if result == "MAV_MISSION_OPERATION_CANCELLED":
            return None
        return result.removeprefix("MAV_")
    if result.startswith("MAV_RESULT_"):
        return f"{step}: {result.removeprefix('MAV_RESULT_')}" if step else result.removeprefix("MAV_RESULT_")
    return None
