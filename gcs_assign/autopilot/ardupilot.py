"""ArduPilot (ArduCopter) dialect: custom-mode numbers, GUIDED/arm/takeoff/AUTO launch, RTL, LAND."""

from __future__ import annotations

from typing import Any

from gcs_assign import telemetry
from gcs_assign.mavlink.commands import CommandTracker, Sequence, Step, cmd_land, launch_sequence, rtl_sequence
from gcs_assign.mavlink.mission_transfer import waypoint_items


class ArduPilot:
    """ArduCopter as the station drives it (docs/link.md)."""

    name = "ardupilot"
    failsafe_modes = frozenset({"LAND", "RTL", "SMART_RTL", "BRAKE"})

    def mode_name(self, mav_type: int | None, base_mode: int | None, custom_mode: int | None) -> str | None:
        """ArduCopter's mode name for custom_mode."""
        return telemetry.mode_name(telemetry.MAV_AUTOPILOT_ARDUPILOTMEGA, mav_type, custom_mode)

    def mission_items(
        self,
        home: tuple[float, float, float],
        waypoints: list[tuple[float, float, float]],
        alt_m: float,
        *,
        takeoff: bool,
    ) -> list[Any]:
        """Item 0 a home placeholder (ArduPilot replaces it), then takeoff (on the ground) and the waypoints."""
        return waypoint_items(home, waypoints, alt_m, takeoff=takeoff)

    def launch_sequence(
        self, upload: Step, target_sysid: int, takeoff_alt_m: float, *, airborne: bool, **tracker_kw: Any
    ) -> Sequence:
        """GUIDED, arm, takeoff, AUTO, mission start; airborne: jump to item 1, AUTO."""
        return launch_sequence(upload, target_sysid, takeoff_alt_m, airborne=airborne, **tracker_kw)

    def rtl_sequence(self, target_sysid: int, **tracker_kw: Any) -> Sequence:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH (ArduCopter lands at home)."""
        return rtl_sequence(target_sysid, **tracker_kw)

    def land_sequence(self, target_sysid: int, **tracker_kw: Any) -> Sequence:
        """MAV_CMD_NAV_LAND where it is."""
        return Sequence([CommandTracker(target_sysid, cmd_land(), 1, **tracker_kw)], name="land")


ARDUPILOT = ArduPilot()
