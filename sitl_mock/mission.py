"""Mission protocol, vehicle side: a pure state machine over pymavlink message objects (no sockets).

ArduPilot conventions: seq 0 of a flight plan is home (ignored on upload, the current home on download);
uploads are atomic here (ArduPilot writes items as they come). See docs/mavlink.md for the full behaviour.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable
from dataclasses import dataclass, replace
from typing import Any

from sitl_mock.mav import mavlink

M = mavlink
MISSION = M.MAV_MISSION_TYPE_MISSION
FENCE = M.MAV_MISSION_TYPE_FENCE
RALLY = M.MAV_MISSION_TYPE_RALLY
ALL_TYPES = M.MAV_MISSION_TYPE_ALL
STORED_TYPES = (MISSION, FENCE, RALLY)

#: Frames whose x/y are latitude/longitude; the *_INT ones carry degrees * 1e7.
GLOBAL_FRAMES = frozenset(
    {
        M.MAV_FRAME_GLOBAL,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        M.MAV_FRAME_GLOBAL_INT,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
        M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
)
TERRAIN_FRAMES = frozenset({M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})
RELATIVE_FRAMES = frozenset({M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
#: NAV commands the mock flies; every other NAV command is refused with MAV_MISSION_UNSUPPORTED.
FLOWN_NAV = frozenset(
    {
        M.MAV_CMD_NAV_WAYPOINT,
        M.MAV_CMD_NAV_LOITER_UNLIM,
        M.MAV_CMD_NAV_LOITER_TIME,
        M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
        M.MAV_CMD_NAV_LAND,
        M.MAV_CMD_NAV_TAKEOFF,
    }
)
POSITIONAL_NAV = frozenset(
    {
        M.MAV_CMD_NAV_WAYPOINT,
        M.MAV_CMD_NAV_LOITER_UNLIM,
        M.MAV_CMD_NAV_LOITER_TIME,
        M.MAV_CMD_NAV_LAND,
    }
)
FENCE_COMMANDS = frozenset(range(5000, 5005))
RALLY_COMMANDS = frozenset({M.MAV_CMD_NAV_RALLY_POINT})
KNOWN_COMMANDS = frozenset(M.enums["MAV_CMD"].keys())

Out = tuple[Any, Any]  # (link token, pymavlink message) to send


@dataclass(frozen=True)
class MissionItem:
    """One stored item in MISSION_ITEM_INT form (x, y = degrees * 1e7 for global frames)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = MISSION

    @classmethod
    def from_msg(cls, msg: Any) -> MissionItem:
        """From a MISSION_ITEM_INT or a legacy MISSION_ITEM (float degrees are scaled to 1e7)."""
        if msg.get_type() == "MISSION_ITEM":
            scale = 1e7 if msg.frame in GLOBAL_FRAMES else 1.0
            x = _finite_int(msg.x * scale)
            y = _finite_int(msg.y * scale)
        else:
            x, y = int(msg.x), int(msg.y)
        return cls(
            msg.seq,
            msg.frame,
            msg.command,
            msg.current,
            msg.autocontinue,
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            x,
            y,
            msg.z,
            getattr(msg, "mission_type", MISSION),
        )

    @property
    def lat(self) -> float:
        """Latitude in degrees (global frames)."""
        return self.x / 1e7

    @property
    def lon(self) -> float:
        """Longitude in degrees (global frames)."""
        return self.y / 1e7

    def to_int_msg(self, target_system: int, target_component: int) -> Any:
        """As a MISSION_ITEM_INT message."""
        return M.MAVLink_mission_item_int_message(
            target_system,
            target_component,
            self.seq,
            self.frame,
            self.command,
            self.current,
            self.autocontinue,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x,
            self.y,
            self.z,
            self.mission_type,
        )

    def to_float_msg(self, target_system: int, target_component: int) -> Any:
        """As a legacy MISSION_ITEM message (degrees as floats)."""
        scale = 1e-7 if self.frame in GLOBAL_FRAMES else 1.0
        return M.MAVLink_mission_item_message(
            target_system,
            target_component,
            self.seq,
            self.frame,
            self.command,
            self.current,
            self.autocontinue,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x * scale,
            self.y * scale,
            self.z,
            self.mission_type,
        )


def _finite_int(v: float) -> int:
    if not math.isfinite(v):
        return 0
    return max(-(2**31), min(2**31 - 1, round(v)))


def validate_item(item: MissionItem, home_item: bool = True) -> int:
    """MAV_MISSION_ACCEPTED or the MAV_MISSION_RESULT error for one uploaded item (ArduPilot: seq 0 is home)."""
    if item.mission_type == MISSION:
        if item.seq == 0 and home_item:
            return M.MAV_MISSION_ACCEPTED  # home: ArduPilot ignores its content
        if item.command not in KNOWN_COMMANDS or item.command in FENCE_COMMANDS | RALLY_COMMANDS:
            return M.MAV_MISSION_UNSUPPORTED
        is_nav = 16 <= item.command < 100
        if is_nav and item.command not in FLOWN_NAV:
            return M.MAV_MISSION_UNSUPPORTED
        if is_nav:
            if item.frame in TERRAIN_FRAMES:
                return M.MAV_MISSION_UNSUPPORTED_FRAME
            if item.frame not in GLOBAL_FRAMES and item.frame != M.MAV_FRAME_MISSION:
                return M.MAV_MISSION_UNSUPPORTED_FRAME
            if item.command in POSITIONAL_NAV and item.frame in GLOBAL_FRAMES:
                if not -90e7 <= item.x <= 90e7:
                    return M.MAV_MISSION_INVALID_PARAM5_X
                if not -180e7 <= item.y <= 180e7:
                    return M.MAV_MISSION_INVALID_PARAM6_Y
            if not math.isfinite(item.z):
                return M.MAV_MISSION_INVALID_PARAM7
        return M.MAV_MISSION_ACCEPTED
    allowed = FENCE_COMMANDS if item.mission_type == FENCE else RALLY_COMMANDS
    return M.MAV_MISSION_ACCEPTED if item.command in allowed else M.MAV_MISSION_UNSUPPORTED


@dataclass
class _Upload:
    sender: tuple[int, int]
    link: Hashable
    mission_type: int
    count: int
    items: list[MissionItem]
    t_rx: float
    t_req: float
    legacy: bool = False

    @property
    def expected(self) -> int:
        return len(self.items)


class MissionServer:
    """The vehicle's mission store and transfer state machine; every method returns the messages to send."""

    resend_s = 1.0  # re-request the expected item after this long without it (ArduPilot: 1 s)
    timeout_s = 8.0  # give up (OPERATION_CANCELLED) after this long without a valid item (ArduPilot: 8 s)

    def __init__(
        self,
        sysid: int,
        compid: int,
        home: Callable[[], MissionItem],
        capacity: int = 700,
        on_change: Callable[[int], None] | None = None,
        can_clear: Callable[[], bool] | None = None,
        home_item: bool = True,
        deny_uploads: bool = False,
    ) -> None:
        self.sysid = sysid
        self.home_item = home_item  # ArduPilot: seq 0 of a flight plan is home; PX4: seq 0 is the first item
        self.deny_uploads = deny_uploads  # answer every MISSION_COUNT with MAV_MISSION_DENIED
        self.uploads_denied = 0
        self.compid = compid
        self.capacity = capacity
        self._home = home
        self._on_change = on_change
        self._can_clear = can_clear
        self._stores: dict[int, list[MissionItem]] = {t: [] for t in STORED_TYPES}  # MISSION: seq >= 1 only
        self.upload: _Upload | None = None
        self._last_done: tuple[tuple[int, int], int, int, int, float, Hashable] | None = None
        self.uploads_accepted = 0

    # ----- store access -----
    @property
    def first_seq(self) -> int:
        """Seq of the first flown flight-plan item: 1 after ArduPilot's home placeholder, else 0."""
        return 1 if self.home_item else 0

    def _with_home(self, mission_type: int) -> bool:
        return self.home_item and mission_type == MISSION

    def items(self, mission_type: int = MISSION) -> list[MissionItem]:
        """The stored items as a download returns them (an ArduPilot flight plan includes home at seq 0)."""
        if self._with_home(mission_type):
            return [self._home_item(), *self._stores[MISSION]]
        return list(self._stores[mission_type])

    def count(self, mission_type: int = MISSION) -> int:
        """MISSION_COUNT.count for a download (an ArduPilot flight plan counts home)."""
        n = len(self._stores[mission_type])
        return n + 1 if self._with_home(mission_type) else n

    def item(self, seq: int) -> MissionItem | None:
        """Flight-plan item by seq (ArduPilot: 0 = home), or None."""
        if self.home_item and seq == 0:
            return self._home_item()
        plan = self._stores[MISSION]
        i = seq - self.first_seq
        return plan[i] if 0 <= i < len(plan) else None

    def set_items(self, items: list[MissionItem], mission_type: int = MISSION) -> None:
        """Replace a store directly (tests, scenarios); an ArduPilot flight plan's seq 0 is dropped as home."""
        first = self.first_seq if mission_type == MISSION else 0
        if self._with_home(mission_type):
            items = [it for it in items if it.seq != 0]
        self._stores[mission_type] = [replace(it, seq=i + first, current=0) for i, it in enumerate(items)]
        if self._on_change:
            self._on_change(mission_type)

    def _home_item(self) -> MissionItem:
        return replace(self._home(), seq=0, current=1)

    # ----- message helpers -----
    def _ack(self, link: Hashable, to: tuple[int, int], result: int, mission_type: int) -> Out:
        return link, M.MAVLink_mission_ack_message(to[0], to[1], result, mission_type)

    def _request(self, up: _Upload) -> Out:
        cls = M.MAVLink_mission_request_message if up.legacy else M.MAVLink_mission_request_int_message
        return up.link, cls(up.sender[0], up.sender[1], up.expected, up.mission_type)

    # ----- inputs -----
    def handle(self, msg: Any, link: Hashable, now: float) -> list[Out]:
        """Handle one mission-protocol message from (msg.srcSystem, msg.srcComponent) arriving on link."""
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        t = msg.get_type()
        mtype = getattr(msg, "mission_type", MISSION)
        if t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._on_item(msg, sender, link, now)
        if t == "MISSION_ACK":
            return self._on_gcs_ack(sender, link, mtype)
        valid_types = (*STORED_TYPES, ALL_TYPES) if t == "MISSION_CLEAR_ALL" else STORED_TYPES
        if mtype not in valid_types:
            return [self._ack(link, sender, M.MAV_MISSION_UNSUPPORTED, mtype)]
        if t == "MISSION_COUNT":
            return self._on_count(msg.count, mtype, sender, link, now)
        if t == "MISSION_REQUEST_LIST":
            if self.upload is not None:
                return [self._ack(link, sender, M.MAV_MISSION_DENIED, mtype)]
            return [(link, M.MAVLink_mission_count_message(sender[0], sender[1], self.count(mtype), mtype))]
        if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if self.upload is not None:
                return [self._ack(link, sender, M.MAV_MISSION_DENIED, mtype)]
            items = self.items(mtype)
            if not 0 <= msg.seq < len(items):
                return [self._ack(link, sender, M.MAV_MISSION_INVALID_SEQUENCE, mtype)]
            it = items[msg.seq]
            out = it.to_int_msg(*sender) if t == "MISSION_REQUEST_INT" else it.to_float_msg(*sender)
            return [(link, out)]
        if t == "MISSION_CLEAR_ALL":
            return self._on_clear(mtype, sender, link)
        return []

    def _on_count(self, count: int, mtype: int, sender: tuple[int, int], link: Hashable, now: float) -> list[Out]:
        up = self.upload
        if up is not None and (up.sender != sender or up.mission_type != mtype):
            return [self._ack(link, sender, M.MAV_MISSION_DENIED, mtype)]
        self.upload = None  # the same uploader may restart
        if self.deny_uploads:
            self.uploads_denied += 1
            return [self._ack(link, sender, M.MAV_MISSION_DENIED, mtype)]
        if count > self.capacity:
            return [self._ack(link, sender, M.MAV_MISSION_NO_SPACE, mtype)]
        if count == 0:
            self._commit(mtype, [])
            return [self._ack(link, sender, M.MAV_MISSION_ACCEPTED, mtype)]
        up = _Upload(sender, link, mtype, count, [], now, now)
        self.upload = up
        return [self._request(up)]

    def _on_item(self, msg: Any, sender: tuple[int, int], link: Hashable, now: float) -> list[Out]:
        up = self.upload
        mtype = getattr(msg, "mission_type", MISSION)
        if up is None:
            done = self._last_done
            fresh = done is not None and now - done[4] < self.timeout_s
            if fresh and done[0] == sender and done[1] == mtype and done[2] == msg.seq:
                return [self._ack(link, sender, done[3], mtype)]  # our final ACK was lost: repeat it
            return []  # stray item (late duplicate): ignored
        if sender != up.sender:
            return [self._ack(link, sender, M.MAV_MISSION_DENIED, mtype)]
        if mtype != up.mission_type:
            return []
        if msg.get_type() == "MISSION_ITEM":
            up.legacy = True
        if msg.seq < up.expected:
            return []  # duplicate of an item already stored; the pending request stands
        if msg.seq != up.expected:
            up.t_req = now
            return [self._ack(link, sender, M.MAV_MISSION_INVALID_SEQUENCE, mtype), self._request(up)]
        item = MissionItem.from_msg(msg)
        result = validate_item(item, self.home_item)
        if result != M.MAV_MISSION_ACCEPTED:
            self.upload = None
            return [self._ack(link, sender, result, mtype)]
        up.items.append(item)
        up.t_rx = now
        if up.expected < up.count:
            up.t_req = now
            return [self._request(up)]
        self.upload = None
        self._commit(mtype, up.items)
        self._last_done = (sender, mtype, up.count - 1, M.MAV_MISSION_ACCEPTED, now, link)
        self.uploads_accepted += 1
        return [self._ack(link, sender, M.MAV_MISSION_ACCEPTED, mtype)]

    def _on_gcs_ack(self, sender: tuple[int, int], link: Hashable, mtype: int) -> list[Out]:
        up = self.upload
        if up is not None and up.sender == sender:
            self.upload = None  # the uploader cancelled: the stored mission is unchanged
            return [self._ack(link, sender, M.MAV_MISSION_OPERATION_CANCELLED, up.mission_type)]
        return []  # end of a download (or an unrelated ack): nothing to do

    def _on_clear(self, mtype: int, sender: tuple[int, int], link: Hashable) -> list[Out]:
        if self.upload is not None:
            return [self._ack(link, sender, M.MAV_MISSION_ERROR, mtype)]
        types = STORED_TYPES if mtype == ALL_TYPES else (mtype,)
        if MISSION in types and self._stores[MISSION] and self._can_clear and not self._can_clear():
            return [self._ack(link, sender, M.MAV_MISSION_ERROR, mtype)]  # ArduPilot: not while running AUTO
        for t in types:
            self._commit(t, [])
        return [self._ack(link, sender, M.MAV_MISSION_ACCEPTED, mtype)]

    def _commit(self, mtype: int, items: list[MissionItem]) -> None:
        if self._with_home(mtype):
            items = items[1:]  # seq 0 is home
            self._stores[MISSION] = [replace(it, current=0) for it in items]
        else:
            self._stores[mtype] = [replace(it, current=0) for it in items]
        if self._on_change:
            self._on_change(mtype)

    def poll(self, now: float) -> list[Out]:
        """Timeouts: re-request the expected item, or cancel a stalled upload."""
        up = self.upload
        if up is None:
            return []
        if now - up.t_rx > self.timeout_s:
            self.upload = None
            return [self._ack(up.link, up.sender, M.MAV_MISSION_OPERATION_CANCELLED, up.mission_type)]
        if now - up.t_req > self.resend_s:
            up.t_req = now
            return [self._request(up)]
        return []
