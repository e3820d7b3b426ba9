"""ArduPilot (ArduCopter) dialect: custom-mode numbers, GUIDED/arm/takeoff/AUTO launch, RTL, LAND."""

from __future__ import annotations

from typing import Any

from gcs_assign.autopilot.modes import ARDUCOPTER_MODE_NAMES, ARDUCOPTER_MODES
from gcs_assign.mavlink.commands import (
    Command,
    CommandTracker,
    Sequence,
    Step,
    cmd_land,
    cmd_set_mode,
    launch_sequence,
    rtl_sequence,
)
from gcs_assign.mavlink.mission_transfer import same_mission, waypoint_items

# MAV_TYPEs ArduCopter reports (quad, coaxial, heli, hexa, octo, tri, dodeca, deca, heli-quad...)
COPTER_TYPES = frozenset({2, 3, 4, 13, 14, 15, 29, 35})
PARAM_TOL = 0.5  # AP_Mission keeps a waypoint's delay in whole seconds and its acceptance radius in whole metres


class ArduPilot:
    """ArduCopter as the station drives it (docs/link.md)."""

    name = "ardupilot"
    failsafe_modes = frozenset({"LAND", "RTL", "SMART_RTL", "BRAKE", "AUTO_RTL"})
    home_item = True
    mission_modes = frozenset({"AUTO"})
    returning_modes = frozenset({"RTL", "LAND", "SMART_RTL", "AUTO_RTL"})
    modes = ARDUCOPTER_MODES

    def mode_name(self, mav_type: int | None, base_mode: int | None, custom_mode: int | None) -> str | None:
        """ArduCopter's mode name for custom_mode (None for other vehicle types: their numbers differ)."""
        if custom_mode is None or (mav_type is not None and mav_type not in COPTER_TYPES):
            return None
        return ARDUCOPTER_MODE_NAMES.get(custom_mode)

    def set_mode(self, mode: str) -> Command:
        """MAV_CMD_DO_SET_MODE with the ArduCopter mode number in param2."""
        return cmd_set_mode(mode)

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

    def same_mission(self, read_back: list[Any], planned: list[Any]) -> bool:
        """Item 0 (the vehicle's home) ignored; params within AP_Mission's storage rounding."""
        return same_mission(read_back, planned, home_item=True, param_tol=PARAM_TOL)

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
