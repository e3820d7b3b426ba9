"""Plain MAVLink dialect for any other autopilot: standard commands first, standard modes as the fallback.

Nothing autopilot-specific is assumed: modes are named from HEARTBEAT.base_mode's standard flags only; missions have
no home placeholder (the mission protocol's item 0 is a real item); the mission starts with MAV_CMD_MISSION_START,
else MAV_CMD_DO_SET_STANDARD_MODE(MISSION), else MAV_CMD_DO_SET_MODE(MAV_MODE_AUTO_ARMED); RTL and land are their
NAV commands, else the standard modes SAFE_RECOVERY and LAND.
"""

from __future__ import annotations

import math
from typing import Any

from gcs_assign.mavlink.commands import (
    Command,
    CommandTracker,
    Fallback,
    Sequence,
    Step,
    cmd_arm,
    cmd_land,
    cmd_mission_start,
    cmd_rtl,
    cmd_set_mission_current,
    cmd_set_mode_raw,
    cmd_set_standard_mode,
)
from gcs_assign.mavlink.link import mavlink
from gcs_assign.mavlink.mission_transfer import MissionItem, _check_latlon, _deg_e7, same_mission, sweep_waypoints

STANDARD_MODES: dict[str, int] = {
    "POSITION_HOLD": mavlink.MAV_STANDARD_MODE_POSITION_HOLD,
    "ORBIT": mavlink.MAV_STANDARD_MODE_ORBIT,
    "CRUISE": mavlink.MAV_STANDARD_MODE_CRUISE,
    "ALTITUDE_HOLD": mavlink.MAV_STANDARD_MODE_ALTITUDE_HOLD,
    "SAFE_RECOVERY": mavlink.MAV_STANDARD_MODE_SAFE_RECOVERY,
    "MISSION": mavlink.MAV_STANDARD_MODE_MISSION,
    "LAND": mavlink.MAV_STANDARD_MODE_LAND,
    "TAKEOFF": mavlink.MAV_STANDARD_MODE_TAKEOFF,
}
"""MAV_STANDARD_MODE values by name (MAV_CMD_DO_SET_STANDARD_MODE)."""


def plain_items(
    home: tuple[float, float, float],
    waypoints: list[tuple[float, float, float]],
    alt_m: float,
    *,
    takeoff: bool,
) -> list[MissionItem]:
    """A sweep in the mission protocol's plain layout (no home placeholder; PX4's and generic autopilots'):
    NAV_TAKEOFF above home (on the ground), then the NAV_WAYPOINTs, altitudes relative to home; yaw NaN (keep
    the autopilot's heading), as QGC writes for PX4."""
    if not math.isfinite(alt_m) or alt_m <= 0:
        raise ValueError(f"altitude must be > 0, got {alt_m}")
    _check_latlon(home[0], home[1], "home")
    frame = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    items: list[MissionItem] = []
    if takeoff:
        items.append(
            MissionItem(
                command=mavlink.MAV_CMD_NAV_TAKEOFF,
                frame=frame,
                param4=math.nan,
                x=_deg_e7(home[0]),
                y=_deg_e7(home[1]),
                z=float(alt_m),
            )
        )
    return items + sweep_waypoints(waypoints, alt_m, frame, yaw=math.nan)


class Generic:
    """An autopilot the station has no dialect for, driven by standard MAVLink only."""

    name = "generic"
    failsafe_modes: frozenset[str] = frozenset()  # base_mode flags cannot tell a failsafe from a commanded mode
    home_item = False
    mission_modes = frozenset({"AUTO"})
    returning_modes: frozenset[str] = frozenset()  # base_mode flags do not show RTL or LAND

    def mode_name(self, mav_type: int | None, base_mode: int | None, custom_mode: int | None) -> str | None:
        """AUTO, GUIDED, STABILIZE or MANUAL from base_mode's standard flags (the first that is set), else None."""
        if not base_mode:
            return None
        for flag, name in (
            (mavlink.MAV_MODE_FLAG_AUTO_ENABLED, "AUTO"),
            (mavlink.MAV_MODE_FLAG_GUIDED_ENABLED, "GUIDED"),
            (mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED, "STABILIZE"),
            (mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED, "MANUAL"),
        ):
            if base_mode & flag:
                return name
        return None

    def set_mode(self, mode: str) -> Command:
        """MAV_CMD_DO_SET_STANDARD_MODE for a standard mode name; "AUTO" is MAV_CMD_DO_SET_MODE(MAV_MODE_AUTO_ARMED)."""
        key = mode.strip().upper()
        if key == "AUTO":
            return cmd_set_mode_raw("AUTO", mavlink.MAV_MODE_AUTO_ARMED)
        if key not in STANDARD_MODES:
            raise ValueError(f"unknown standard mode {mode!r}; known: AUTO, {', '.join(STANDARD_MODES)}")
        return cmd_set_standard_mode(key, STANDARD_MODES[key])

    def mission_items(
        self,
        home: tuple[float, float, float],
        waypoints: list[tuple[float, float, float]],
        alt_m: float,
        *,
        takeoff: bool,
    ) -> list[Any]:
        """Takeoff (on the ground) as item 0, then the waypoints, as the mission protocol lays them out."""
        return plain_items(home, waypoints, alt_m, takeoff=takeoff)

    def same_mission(self, read_back: list[Any], planned: list[Any]) -> bool:
        """Every item counts."""
        return same_mission(read_back, planned, home_item=False)

    def _tracker(self, target_sysid: int, cmd: Command, **kw: Any) -> CommandTracker:
        return CommandTracker(target_sysid, cmd, mavlink.MAV_COMP_ID_AUTOPILOT1, **kw)

    def _ways(self, target_sysid: int, name: str, cmds: list[Command], **kw: Any) -> Fallback:
        return Fallback([lambda c=c: self._tracker(target_sysid, c, **kw) for c in cmds], name=name)

    def launch_sequence(
        self, upload: Step, target_sysid: int, takeoff_alt_m: float, *, airborne: bool, **tracker_kw: Any
    ) -> Sequence:
        """Upload, arm (on the ground) or continue at item 0 (airborne), then start the mission."""
        start = self._ways(
            target_sysid,
            "start mission",
            [cmd_mission_start(), self.set_mode("MISSION"), self.set_mode("AUTO")],
            **tracker_kw,
        )
        first = self._tracker(target_sysid, cmd_set_mission_current(0) if airborne else cmd_arm(), **tracker_kw)
        return Sequence([upload, first, start], name="retask" if airborne else "launch")

    def rtl_sequence(self, target_sysid: int, **tracker_kw: Any) -> Sequence:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH, else the standard SAFE_RECOVERY mode."""
        rtl = self._ways(target_sysid, "rtl", [cmd_rtl(), self.set_mode("SAFE_RECOVERY")], **tracker_kw)
        return Sequence([rtl], name="rtl")

    def land_sequence(self, target_sysid: int, **tracker_kw: Any) -> Sequence:
        """MAV_CMD_NAV_LAND where it is, else the standard LAND mode."""
        land = self._ways(target_sysid, "land", [cmd_land(), self.set_mode("LAND")], **tracker_kw)
        return Sequence([land], name="land")


GENERIC = Generic()
