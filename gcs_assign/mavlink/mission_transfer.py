"""Mission upload, download and clear as pure state machines (no sockets), per the MAVLink mission protocol.

Drive each one with start(now), on_message(msg, now) for every frame from its vehicle, and tick(now); each call
returns the messages to send to that vehicle (Link.send(target_sysid, m)). Timeouts follow the spec and QGC:
1500 ms waiting for a reply, 250 ms per requested item on download, 5 retries. See docs/link.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

from gcs_assign.mavlink.link import DEFAULT_COMPID, DEFAULT_SYSID, mavlink

ACK_TIMEOUT_S = 1.5
ITEM_TIMEOUT_S = 0.25
MAX_RETRIES = 5
MAX_REREQUESTS = 10  # answered re-requests of one seq before giving up on a vehicle stuck in a loop

_ENCODER = mavlink.MAVLink(None, DEFAULT_SYSID, DEFAULT_COMPID)

# float-frame -> int-frame for legacy MISSION_ITEM downloads
_INT_FRAME = {
    mavlink.MAV_FRAME_GLOBAL: mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
_GLOBAL_INT_FRAMES = set(_INT_FRAME.values())
_LOCAL_FRAMES = {
    mavlink.MAV_FRAME_LOCAL_NED,
    mavlink.MAV_FRAME_LOCAL_ENU,
    mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
    mavlink.MAV_FRAME_BODY_NED,
    mavlink.MAV_FRAME_BODY_OFFSET_NED,
}


def mission_result_name(value: int) -> str:
    """MAV_MISSION_RESULT value -> its enum name (e.g. 4 -> 'MAV_MISSION_NO_SPACE')."""
    entry = mavlink.enums["MAV_MISSION_RESULT"].get(value)
    return entry.name if entry is not None and not entry.name.endswith("_ENUM_END") else f"MAV_MISSION_RESULT_{value}"


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One MISSION_ITEM_INT payload without addressing and seq (seq is the position in the list)."""

    command: int
    frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    autocontinue: int = 1
    current: int = 0

    def as_dict(self) -> dict[str, Any]:
        """Plain dict of the fields."""
        return asdict(self)

    @classmethod
    def from_mapping(cls, m: Mapping[str, Any]) -> MissionItem:
        """Build from a dict of MISSION_ITEM_INT fields (addressing, seq and mission_type are ignored)."""
        return cls(
            command=int(m["command"]),
            frame=int(m.get("frame", mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)),
            param1=float(m.get("param1", 0.0)),
            param2=float(m.get("param2", 0.0)),
            param3=float(m.get("param3", 0.0)),
            param4=float(m.get("param4", 0.0)),
            x=int(m.get("x", 0)),
            y=int(m.get("y", 0)),
            z=float(m.get("z", 0.0)),
            autocontinue=int(m.get("autocontinue", 1)),
            current=int(m.get("current", 0)),
        )

    @classmethod
    def from_msg(cls, msg: Any) -> MissionItem:
        """From a MISSION_ITEM_INT, or a legacy float MISSION_ITEM (converted to the _INT frame and 1e7 ints)."""
        frame, x, y = int(msg.frame), msg.x, msg.y
        if msg.get_type() == "MISSION_ITEM":
            if frame in _INT_FRAME:
                frame = _INT_FRAME[frame]
                x, y = _deg_e7(x), _deg_e7(y)
            elif frame in _LOCAL_FRAMES:
                x, y = _clamp_i32(round(x * 1e4)), _clamp_i32(round(y * 1e4))
            else:
                x, y = _clamp_i32(round(x)), _clamp_i32(round(y))
        return cls(
            command=int(msg.command),
            frame=frame,
            param1=float(msg.param1),
            param2=float(msg.param2),
            param3=float(msg.param3),
            param4=float(msg.param4),
            x=int(x),
            y=int(y),
            z=float(msg.z),
            autocontinue=int(msg.autocontinue),
            current=int(msg.current),
        )


def _clamp_i32(v: float) -> int:
    if not math.isfinite(v):
        return 0
    return int(max(-(2**31), min(2**31 - 1, v)))


def _deg_e7(deg: float) -> int:
    return _clamp_i32(round(deg * 1e7))


def normalise_items(items: Iterable[MissionItem | Mapping[str, Any]]) -> list[MissionItem]:
    """Accept MissionItem objects or dicts of MISSION_ITEM_INT fields."""
    return [it if isinstance(it, MissionItem) else MissionItem.from_mapping(it) for it in items]


def _check_latlon(lat: float, lon: float, what: str) -> None:
    if not (math.isfinite(lat) and math.isfinite(lon) and -90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise ValueError(f"{what}: bad lat/lon ({lat}, {lon})")


def waypoint_items(
    home: Sequence[float],
    waypoints: Iterable[Sequence[float]],
    altitude: float,
    takeoff: bool = True,
    frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    *,
    rtl_at_end: bool = False,
    hold_s: float = 0.0,
    acceptance_m: float = 0.0,
) -> list[MissionItem]:
    """Mission items: seq 0 home (ArduPilot), optional NAV_TAKEOFF, NAV_WAYPOINTs (lat, lon[, alt]), optional RTL."""
    altitude = float(altitude)
    if not math.isfinite(altitude):
        raise ValueError(f"altitude must be finite, got {altitude}")
    hlat, hlon = float(home[0]), float(home[1])
    halt = float(home[2]) if len(home) > 2 else 0.0
    _check_latlon(hlat, hlon, "home")
    items = [
        MissionItem(
            command=mavlink.MAV_CMD_NAV_WAYPOINT,
            frame=mavlink.MAV_FRAME_GLOBAL_INT,
            x=_deg_e7(hlat),
            y=_deg_e7(hlon),
            z=halt,
            current=1,
        )
    ]
    if takeoff:
        items.append(
            MissionItem(command=mavlink.MAV_CMD_NAV_TAKEOFF, frame=frame, x=_deg_e7(hlat), y=_deg_e7(hlon), z=altitude)
        )
    items += sweep_waypoints(waypoints, altitude, frame, hold_s=hold_s, acceptance_m=acceptance_m)
    if rtl_at_end:
        items.append(MissionItem(command=mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=mavlink.MAV_FRAME_MISSION))
    return items


def sweep_waypoints(
    waypoints: Iterable[Sequence[float]],
    altitude: float,
    frame: int,
    *,
    hold_s: float = 0.0,
    acceptance_m: float = 0.0,
    yaw: float = 0.0,
) -> list[MissionItem]:
    """The NAV_WAYPOINTs of a sweep, one per (lat, lon[, alt]) (alt defaults to `altitude`), each checked: the
    loop every dialect's mission layout shares (ArduPilot's waypoint_items, the plain layout of PX4/generic)."""
    out = []
    for i, wp in enumerate(waypoints):
        lat, lon = float(wp[0]), float(wp[1])
        alt = float(wp[2]) if len(wp) > 2 else float(altitude)
        _check_latlon(lat, lon, f"waypoint {i}")
        if not math.isfinite(alt):
            raise ValueError(f"waypoint {i}: altitude must be finite, got {alt}")
        out.append(
            MissionItem(
                command=mavlink.MAV_CMD_NAV_WAYPOINT,
                frame=frame,
                param1=hold_s,
                param2=acceptance_m,
                param4=yaw,
                x=_deg_e7(lat),
                y=_deg_e7(lon),
                z=alt,
            )
        )
    return out


class _Transfer:
    """Shared machinery: addressing checks, one pending timeout with a resend action, retry counting."""

    kind = "transfer"

    def __init__(
        self,
        target_sysid: int,
        target_compid: int = mavlink.MAV_COMP_ID_AUTOPILOT1,
        mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
        *,
        gcs_sysid: int | None = None,
        gcs_compid: int | None = None,
        ack_timeout_s: float = ACK_TIMEOUT_S,
        item_timeout_s: float = ITEM_TIMEOUT_S,
        max_retries: int = MAX_RETRIES,
        encoder: Any = None,
        name: str | None = None,
    ) -> None:
        self.target_sysid = target_sysid
        self.target_compid = target_compid
        self.mission_type = mission_type
        self.gcs_sysid = gcs_sysid
        self.gcs_compid = gcs_compid
        self.ack_timeout_s = ack_timeout_s
        self.item_timeout_s = item_timeout_s
        self.max_retries = max_retries
        if encoder is None:
            encoder = (
                _ENCODER
                if gcs_sysid is None
                else mavlink.MAVLink(None, gcs_sysid, gcs_compid if gcs_compid is not None else DEFAULT_COMPID)
            )
        self.enc = encoder
        self.name = name or self.kind
        self.state = "idle"
        self.error: str | None = None
        self.result: str | None = None
        self.retries = 0
        self.started_at: float | None = None
        self.finished_at: float | None = None
        self._consecutive = 0
        self._deadline: float | None = None
        self._timeout = ack_timeout_s
        self._resend: Callable[[float], list[Any]] = lambda _now: []
        self._waiting_for = ""

    # ------------------------------------------------------------ helpers

    @property
    def finished(self) -> bool:
        """True once done or failed."""
        return self.state in ("done", "failed")

    def _accepts(self, msg: Any) -> bool:
        """Running, and msg is from our vehicle, addressed to us (or broadcast), of our mission type."""
        return self.state == "running" and self._addressed(msg)

    def _addressed(self, msg: Any) -> bool:
        hdr = msg.get_header()
        if hdr.srcSystem != self.target_sysid:
            return False
        if self.target_compid and hdr.srcComponent != self.target_compid:
            return False
        if self.gcs_sysid is not None and getattr(msg, "target_system", 0) not in (0, self.gcs_sysid):
            return False
        if self.gcs_compid is not None and getattr(msg, "target_component", 0) not in (0, self.gcs_compid):
            return False
        return getattr(msg, "mission_type", self.mission_type) == self.mission_type

    def _arm(self, now: float, timeout: float, resend: Callable[[float], list[Any]], waiting_for: str) -> None:
        self._deadline = now + timeout
        self._timeout = timeout
        self._resend = resend
        self._waiting_for = waiting_for

    def _progress(self) -> None:
        self._consecutive = 0

    def _finish(self, now: float, state: str, result: str, error: str | None = None) -> None:
        self.state = state
        self.result = result
        self.error = error
        self.finished_at = now
        self._deadline = None

    def _fail(self, now: float, result: str, error: str) -> list[Any]:
        self._finish(now, "failed", result, f"{result}: {error}")
        return []

    def _ack(self, result: int) -> Any:
        return self.enc.mission_ack_encode(self.target_sysid, self.target_compid, result, self.mission_type)

    # ------------------------------------------------------------ driving

    def tick(self, now: float) -> list[Any]:
        """Handle an expired timeout: resend, or fail after max_retries."""
        if self.state != "running" or self._deadline is None or now < self._deadline:
            return []
        if self._consecutive >= self.max_retries:
            self._fail(now, "TIMEOUT", f"no {self._waiting_for} after {self._consecutive} retries")
            return self._abandon_msgs()
        self._consecutive += 1
        self.retries += 1
        self._deadline = now + self._timeout
        return self._resend(now)

    def _abandon_msgs(self) -> list[Any]:
        """What tells the vehicle we gave up mid-transaction: MISSION_ACK(OPERATION_CANCELLED), so that it leaves
        its transfer state at once instead of waiting for its own timeout (none for a clear: no transaction)."""
        return [self._ack(mavlink.MAV_MISSION_OPERATION_CANCELLED)]

    def cancel(self, now: float, reason: str = "cancelled by station") -> list[Any]:
        """Abort: tell the vehicle (MISSION_ACK OPERATION_CANCELLED) and fail with result CANCELLED."""
        if self.state != "running":
            return []
        self._finish(now, "failed", "CANCELLED", f"CANCELLED: {reason}")
        return self._abandon_msgs()

    def _begin(self, now: float) -> None:
        if self.state != "idle":
            raise RuntimeError(f"{self.name} already started")
        self.state = "running"
        self.started_at = now

    def _vehicle_error(self, now: float, msg: Any, during: str) -> list[Any]:
        name = mission_result_name(int(msg.type))
        return self._fail_named(now, name, f"vehicle answered {name} {during}")

    def _fail_named(self, now: float, name: str, error: str) -> list[Any]:
        self._finish(now, "failed", name, f"{name}: {error}")
        return []

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name} sysid={self.target_sysid} {self.state} retries={self.retries}>"


class MissionUpload(_Transfer):
    """Upload items: MISSION_COUNT, answer MISSION_REQUEST_INT / legacy MISSION_REQUEST, end on MISSION_ACK."""

    kind = "mission upload"

    def __init__(
        self,
        target_sysid: int,
        target_compid: int = mavlink.MAV_COMP_ID_AUTOPILOT1,
        items: Iterable[MissionItem | Mapping[str, Any]] = (),
        mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
        **kw: Any,
    ) -> None:
        super().__init__(target_sysid, target_compid, mission_type, **kw)
        self.items = normalise_items(items)
        if len(self.items) > 65535:
            raise ValueError(f"too many mission items: {len(self.items)}")
        if self.name == self.kind:
            self.name = f"mission upload ({len(self.items)} items)"
        self.requested: set[int] = set()
        self.legacy_requests = 0
        self.ignored_acks = 0
        self.restarts = 0
        self.ignored_requests = 0
        self._last_sent: int | None = None
        self._rerequests: dict[int, int] = {}
        self._synced = False

    @property
    def count(self) -> int:
        """Number of items (seq 0 included)."""
        return len(self.items)

    @property
    def progress(self) -> float:
        """Fraction of items requested so far."""
        return 1.0 if not self.items else len(self.requested) / len(self.items)

    def item_msg(self, seq: int) -> Any:
        """MISSION_ITEM_INT for seq (current=1 on seq 0, as QGC does)."""
        it = self.items[seq]
        return self.enc.mission_item_int_encode(
            self.target_sysid,
            self.target_compid,
            seq,
            it.frame,
            it.command,
            1 if seq == 0 else 0,
            it.autocontinue,
            it.param1,
            it.param2,
            it.param3,
            it.param4,
            it.x,
            it.y,
            it.z,
            self.mission_type,
        )

    def _count_msg(self) -> Any:
        return self.enc.mission_count_encode(self.target_sysid, self.target_compid, self.count, self.mission_type)

    def _send_count(self, now: float = 0.0) -> list[Any]:
        """(Re)start the transaction: requests count again only from the vehicle's seq-0 request on."""
        self.requested.clear()
        self._rerequests.clear()
        self._last_sent = None
        self._synced = False
        self._waiting_for = "MISSION_REQUEST after MISSION_COUNT"
        self._resend = self._send_count
        return [self._count_msg()]

    def _resend_after_item(self, now: float = 0.0) -> list[Any]:
        if len(self.requested) == self.count:
            # every item went out but the final MISSION_ACK never came: restart (ArduPilot answers a stray
            # item with MAV_MISSION_ERROR once it is idle, so resending the last item cannot tell us anything)
            if self.restarts >= self.max_retries:
                self._fail(now, "TIMEOUT", f"no final MISSION_ACK after {self.restarts} restarts")
                return self._abandon_msgs()
            self.restarts += 1
            return self._send_count(now)
        assert self._last_sent is not None
        return [self.item_msg(self._last_sent)]

    def start(self, now: float) -> list[Any]:
        """Send MISSION_COUNT and wait for the first request."""
        self._begin(now)
        self._arm(now, self.ack_timeout_s, self._send_count, "MISSION_REQUEST after MISSION_COUNT")
        return self._send_count(now)

    def on_message(self, msg: Any, now: float) -> list[Any]:
        """React to one message from the vehicle."""
        if not self._accepts(msg):
            return []
        mtype = msg.get_type()
        if mtype in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            return self._on_request(int(msg.seq), mtype == "MISSION_REQUEST", now)
        if mtype == "MISSION_ACK":
            result = int(msg.type)
            if result == mavlink.MAV_MISSION_ACCEPTED:
                if len(self.requested) == self.count:
                    self._finish(now, "done", mission_result_name(result))
                else:
                    self.ignored_acks += 1  # stale ack from an earlier attempt
                return []
            if result == mavlink.MAV_MISSION_INVALID_SEQUENCE:
                self.ignored_acks += 1  # ArduPilot answers duplicated items so; recoverable per spec
                return []
            if (
                result == mavlink.MAV_MISSION_ERROR
                and len(self.requested) == self.count
                and self.restarts < self.max_retries
            ):
                # ArduPilot answers a duplicated last item with MAV_MISSION_ERROR once it is idle: if its
                # ACCEPTED was lost we cannot tell, so restart the transaction (bounded like the ack timeout)
                self.restarts += 1
                self.retries += 1
                self.ignored_acks += 1
                self._arm(now, self.ack_timeout_s, self._send_count, "MISSION_REQUEST after MISSION_COUNT")
                return self._send_count(now)
            return self._vehicle_error(now, msg, f"during upload (after {len(self.requested)}/{self.count} items)")
        return []

    def _on_request(self, seq: int, legacy: bool, now: float) -> list[Any]:
        if not self._synced:
            if seq != 0:
                # left over from an older transaction (a lost restart, or an earlier upload): answering it
                # could splice two missions together, so wait for the vehicle to start again at seq 0
                self.ignored_requests += 1
                return []
            self._synced = True
        if seq >= self.count:
            out = [self._ack(mavlink.MAV_MISSION_OPERATION_CANCELLED)]
            self._fail_named(now, "PROTOCOL", f"vehicle requested item {seq} of a {self.count}-item mission")
            return out
        if legacy:
            self.legacy_requests += 1
        if seq in self.requested:
            n = self._rerequests.get(seq, 0) + 1
            self._rerequests[seq] = n
            if n > MAX_REREQUESTS:
                out = [self._ack(mavlink.MAV_MISSION_OPERATION_CANCELLED)]
                self._fail_named(now, "PROTOCOL", f"vehicle re-requested item {seq} {n} times")
                return out
        else:
            self.requested.add(seq)
            self._progress()
        self._last_sent = seq
        waiting = "MISSION_ACK" if len(self.requested) == self.count else f"MISSION_REQUEST after item {seq}"
        self._arm(now, self.ack_timeout_s, self._resend_after_item, waiting)
        return [self.item_msg(seq)]


class MissionDownload(_Transfer):
    """Download: MISSION_REQUEST_LIST, MISSION_COUNT, MISSION_REQUEST_INT per item, then our MISSION_ACK."""

    kind = "mission download"

    def __init__(
        self,
        target_sysid: int,
        target_compid: int = mavlink.MAV_COMP_ID_AUTOPILOT1,
        mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
        **kw: Any,
    ) -> None:
        super().__init__(target_sysid, target_compid, mission_type, **kw)
        self.count: int | None = None
        self.items: list[MissionItem] = []
        self.legacy_items = 0

    @property
    def progress(self) -> float:
        """Fraction of items received."""
        if self.count is None:
            return 0.0
        return 1.0 if self.count == 0 else len(self.items) / self.count

    def _abandon_msgs(self) -> list[Any]:
        """Cancel only once the vehicle is sending (it answered with MISSION_COUNT)."""
        return super()._abandon_msgs() if self.count else []

    def _send_list(self, now: float = 0.0) -> list[Any]:
        return [self.enc.mission_request_list_encode(self.target_sysid, self.target_compid, self.mission_type)]

    def _request_next(self, now: float = 0.0) -> list[Any]:
        seq = len(self.items)
        return [self.enc.mission_request_int_encode(self.target_sysid, self.target_compid, seq, self.mission_type)]

    def start(self, now: float) -> list[Any]:
        """Send MISSION_REQUEST_LIST."""
        self._begin(now)
        self._arm(now, self.ack_timeout_s, self._send_list, "MISSION_COUNT after MISSION_REQUEST_LIST")
        return self._send_list(now)

    def on_message(self, msg: Any, now: float) -> list[Any]:
        """React to one message from the vehicle."""
        mtype = msg.get_type()
        if self.state == "done" and mtype in ("MISSION_ITEM_INT", "MISSION_ITEM") and self.count:
            if self._addressed(msg) and int(msg.seq) == self.count - 1:
                return [self._ack(mavlink.MAV_MISSION_ACCEPTED)]  # our final ack was lost: say it again
            return []
        if not self._accepts(msg):
            return []
        if mtype == "MISSION_COUNT":
            if self.count is not None:
                return []  # duplicate answer to a resent MISSION_REQUEST_LIST
            self.count = int(msg.count)
            self._progress()
            if self.count == 0:
                self._finish(now, "done", "MAV_MISSION_ACCEPTED")
                return [self._ack(mavlink.MAV_MISSION_ACCEPTED)]
            self._arm(now, self.item_timeout_s, self._request_next, "MISSION_ITEM_INT 0")
            return self._request_next(now)
        if mtype in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            if self.count is None:
                return []
            seq, expected = int(msg.seq), len(self.items)
            if seq < expected or seq >= self.count:
                return []  # late duplicate or nonsense: ignore
            if seq > expected:
                self._arm(now, self.item_timeout_s, self._request_next, f"MISSION_ITEM_INT {expected}")
                return self._request_next(now)  # out of sequence: re-request the expected one
            if mtype == "MISSION_ITEM":
                self.legacy_items += 1
            self.items.append(MissionItem.from_msg(msg))
            self._progress()
            if len(self.items) == self.count:
                self._finish(now, "done", "MAV_MISSION_ACCEPTED")
                return [self._ack(mavlink.MAV_MISSION_ACCEPTED)]
            self._arm(now, self.item_timeout_s, self._request_next, f"MISSION_ITEM_INT {len(self.items)}")
            return self._request_next(now)
        if mtype == "MISSION_ACK" and int(msg.type) != mavlink.MAV_MISSION_ACCEPTED:
            return self._vehicle_error(now, msg, "during download")
        return []


class MissionClear(_Transfer):
    """MISSION_CLEAR_ALL until MISSION_ACK."""

    kind = "mission clear"

    def _abandon_msgs(self) -> list[Any]:
        """A clear is one request, not a transaction: nothing to cancel."""
        return []

    def _send_clear(self, now: float = 0.0) -> list[Any]:
        return [self.enc.mission_clear_all_encode(self.target_sysid, self.target_compid, self.mission_type)]

    def start(self, now: float) -> list[Any]:
        """Send MISSION_CLEAR_ALL."""
        self._begin(now)
        self._arm(now, self.ack_timeout_s, self._send_clear, "MISSION_ACK after MISSION_CLEAR_ALL")
        return self._send_clear(now)

    def on_message(self, msg: Any, now: float) -> list[Any]:
        """Done on ACCEPTED, failed on any other result."""
        if not self._accepts(msg) or msg.get_type() != "MISSION_ACK":
            return []
        if int(msg.type) == mavlink.MAV_MISSION_ACCEPTED:
            self._finish(now, "done", "MAV_MISSION_ACCEPTED")
            return []
        return self._vehicle_error(now, msg, "to MISSION_CLEAR_ALL")


_FLOAT_FRAME = {v: k for k, v in _INT_FRAME.items()}
POS_TOL_E7 = 2  # 1e-7 degrees (about 1 cm at the equator): int32 storage round trip
ALT_TOL_M = 0.02  # ArduPilot stores altitudes in whole centimetres
PARAM_TOL = 1e-3


def _close(a: float, b: float, tol: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return abs(a - b) <= tol + 1e-6 * max(abs(a), abs(b))


def same_item(
    a: MissionItem, b: MissionItem, *, pos_tol_e7: int = POS_TOL_E7, alt_tol_m: float = ALT_TOL_M,
    param_tol: float = PARAM_TOL,
) -> bool:  # fmt: skip
    """Whether two mission items mean the same: command, frame (float and _INT frames alike), autocontinue, params and
    position within the tolerances (NaN equals NaN); `current` is the vehicle's business and is not compared."""
    if a.command != b.command or a.autocontinue != b.autocontinue:
        return False
    if _INT_FRAME.get(a.frame, a.frame) != _INT_FRAME.get(b.frame, b.frame):
        return False
    params = ((a.param1, b.param1), (a.param2, b.param2), (a.param3, b.param3), (a.param4, b.param4))
    if not all(_close(p, q, param_tol) for p, q in params):
        return False
    if abs(a.x - b.x) > pos_tol_e7 or abs(a.y - b.y) > pos_tol_e7:
        return False
    return _close(a.z, b.z, alt_tol_m)


def same_mission(
    a_items: Iterable[MissionItem | Mapping[str, Any]],
    b_items: Iterable[MissionItem | Mapping[str, Any]],
    *,
    home_item: bool = True,
    pos_tol_e7: int = POS_TOL_E7,
    alt_tol_m: float = ALT_TOL_M,
    param_tol: float = PARAM_TOL,
) -> bool:
    """Whether a mission read back from a vehicle is the one that would be uploaded, so that it need not be sent
    again (every accepted upload is a flash write on ArduPilot). With `home_item` (ArduPilot) item 0 is ignored:
    the vehicle replaces it with its home. Floats compare within the tolerances (see same_item)."""
    a, b = normalise_items(a_items), normalise_items(b_items)
    if len(a) != len(b):
        return False
    start = 1 if home_item else 0
    return all(
        same_item(x, y, pos_tol_e7=pos_tol_e7, alt_tol_m=alt_tol_m, param_tol=param_tol)
        for x, y in zip(a[start:], b[start:], strict=True)
    )


def with_items(upload: MissionUpload, items: Iterable[MissionItem | Mapping[str, Any]]) -> MissionUpload:
    """A fresh (idle) upload with the same settings and new items, e.g. to retry a failed one."""
    new = MissionUpload(
        upload.target_sysid,
        upload.target_compid,
        items,
        upload.mission_type,
        gcs_sysid=upload.gcs_sysid,
        gcs_compid=upload.gcs_compid,
        ack_timeout_s=upload.ack_timeout_s,
        item_timeout_s=upload.item_timeout_s,
        max_retries=upload.max_retries,
        encoder=upload.enc,
    )
    return new


def retry_of(upload: MissionUpload) -> MissionUpload:
    """A fresh copy of upload (same items and settings) for a later retry of a failed transfer."""
    return with_items(upload, [replace(it) for it in upload.items])
