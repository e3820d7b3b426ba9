"""Which messages a mock vehicle streams and how often: the per-message interval table the fleet schedules.

A leaf component (imports only mav): commands change it, the fleet reads it and reschedules on a new version.
"""

from __future__ import annotations

from sitl_mock.mav import mavlink

M = mavlink

#: Streamed messages and their default intervals in simulated seconds (rates scale with --speed).
DEFAULT_INTERVALS: dict[int, float | None] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.25,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
}


class Streams:
    """msg id -> interval (sim s) or None (off); `version` grows on every change."""

    def __init__(self) -> None:
        self.intervals: dict[int, float | None] = dict(DEFAULT_INTERVALS)
        self.version = 0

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

    def interval_us(self, mid: int) -> int:
        """MESSAGE_INTERVAL.interval_us: -1 when off."""
        iv = self.intervals.get(mid)
        return -1 if iv is None else round(iv * 1e6)
