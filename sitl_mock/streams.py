"""Which messages a mock vehicle streams and how often: the per-message interval table the fleet schedules.

A leaf component (imports only mav): commands change it, the fleet reads it and reschedules on a new version.
In "request" mode (ArduPilot's behaviour, the default) only HEARTBEAT flows after boot until a GCS asks with
MAV_CMD_SET_MESSAGE_INTERVAL or REQUEST_DATA_STREAM; "always" streams today's default set from boot.
"""

from __future__ import annotations

from sitl_mock.mav import mavlink

M = mavlink

#: Messages the mock can stream and their default intervals in simulated seconds (rates scale with --speed):
#: the rate SET_MESSAGE_INTERVAL with interval 0 restores, and the "always" mode streams from boot.
DEFAULT_INTERVALS: dict[int, float | None] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.25,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_EKF_STATUS_REPORT: 1.0,
}
#: What "always" streams from boot: the old mock's set (EKF_STATUS_REPORT is new and waits to be asked).
ALWAYS = frozenset(DEFAULT_INTERVALS) - {M.MAVLINK_MSG_ID_EKF_STATUS_REPORT}

#: ArduPilot's REQUEST_DATA_STREAM groups (GCS_MAVLINK STREAM_*_msgs, ArduCopter/GCS_Mavlink.cpp), restricted to
#: the messages the mock builds; EXTENDED_SYS_STATE and HEARTBEAT belong to no group (docs/mock.md).
STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    M.MAV_DATA_STREAM_RAW_SENSORS: (),
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (
        M.MAVLINK_MSG_ID_SYS_STATUS,
        M.MAVLINK_MSG_ID_GPS_RAW_INT,
        M.MAVLINK_MSG_ID_MISSION_CURRENT,
    ),
    M.MAV_DATA_STREAM_RC_CHANNELS: (),
    M.MAV_DATA_STREAM_POSITION: (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,),
    M.MAV_DATA_STREAM_EXTRA1: (),
    M.MAV_DATA_STREAM_EXTRA2: (),
    M.MAV_DATA_STREAM_EXTRA3: (M.MAVLINK_MSG_ID_BATTERY_STATUS, M.MAVLINK_MSG_ID_EKF_STATUS_REPORT),
}
STREAM_GROUPS[M.MAV_DATA_STREAM_ALL] = tuple(m for g in STREAM_GROUPS.values() for m in g)
MAX_RATE_HZ = 50.0  # ArduPilot caps a stream rate at 50 Hz


class Streams:
    """msg id -> interval (sim s) or None (off); `version` grows on every change."""

    def __init__(self, mode: str = "request") -> None:
        if mode not in ("request", "always"):
            raise ValueError(f"streams must be 'request' or 'always', not {mode!r}")
        self.mode = mode
        self.intervals: dict[int, float | None] = {}
        self.version = 0
        self.reset()

    def reset(self) -> None:
        """The boot state: HEARTBEAT only ("request") or the default set ("always")."""
        if self.mode == "always":
            self.intervals = {m: (iv if m in ALWAYS else None) for m, iv in DEFAULT_INTERVALS.items()}
        else:
            self.intervals = dict.fromkeys(DEFAULT_INTERVALS)
            self.intervals[M.MAVLINK_MSG_ID_HEARTBEAT] = DEFAULT_INTERVALS[M.MAVLINK_MSG_ID_HEARTBEAT]
        self.version += 1

    def known(self, mid: int) -> bool:
        """A message this vehicle can stream."""
        return mid in DEFAULT_INTERVALS

    def set_interval_us(self, mid: int, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL: < 0 off, 0 default, else microseconds (10 ms at least); False if unknown."""
        if mid not in DEFAULT_INTERVALS:
            return False
        if interval_us < 0:
            self.intervals[mid] = None
        elif interval_us == 0:
            self.intervals[mid] = DEFAULT_INTERVALS[mid]
        else:
            self.intervals[mid] = max(interval_us / 1e6, 0.01)
        self.version += 1
        return True

    def request_stream(self, stream_id: int, rate_hz: int, start: bool) -> bool:
        """REQUEST_DATA_STREAM: every message of the group at rate_hz, or off (start 0 or rate 0).

        False for an unknown stream id (ArduPilot ignores it; REQUEST_DATA_STREAM has no ACK)."""
        group = STREAM_GROUPS.get(stream_id)
        if group is None:
            return False
        interval = 1.0 / min(float(rate_hz), MAX_RATE_HZ) if start and rate_hz > 0 else None
        for mid in group:
            self.intervals[mid] = interval
        self.version += 1
        return True

    def interval_us(self, mid: int) -> int:
        """MESSAGE_INTERVAL.interval_us: -1 when off."""
        iv = self.intervals.get(mid)
        return -1 if iv is None else round(iv * 1e6)
