"""Autopilot dialects: what a flight mode number means and how a vehicle is launched, sent home or landed.

One module per dialect (`ardupilot`, `px4`, `generic`) behind the small `Autopilot` interface, as MAVSDK keeps
one plugin per concern; the station picks one per vehicle from HEARTBEAT.autopilot (`for_heartbeat`) and never
handles mode numbers itself. Mode tables are in `modes`; the protocol machinery (command trackers, sequences,
mission transfer) is in `gcs_assign.mavlink`. See docs/link.md ("Autopilot dialects").
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:  # the dialects import gcs_assign.mavlink.commands, which imports .modes from this package
    from gcs_assign.mavlink.commands import Command, Sequence, Step

MAV_AUTOPILOT_GENERIC = 0
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12


class Autopilot(Protocol):
    """One autopilot dialect: mode names, failsafe modes and the command sequences the station needs."""

    name: str
    failsafe_modes: frozenset[str]  # modes the vehicle enters by itself on a failsafe (LAND, RTL, ...)
    home_item: bool  # item 0 of a mission is a home placeholder the vehicle overwrites (ArduPilot)
    mission_modes: frozenset[str]  # the mode(s) in which the vehicle flies its uploaded mission
    returning_modes: frozenset[str]  # modes in which it is going home or landing (no RTL to send)

    def mode_name(self, mav_type: int | None, base_mode: int | None, custom_mode: int | None) -> str | None:
        """The flight mode's name (upper case, e.g. AUTO, RTL, LAND, AUTO.MISSION), or None when it is not known."""
        ...

    def set_mode(self, mode: str) -> Command:
        """The command that switches the vehicle to the named mode (ValueError for a mode the dialect lacks)."""
        ...

    def mission_items(
        self,
        home: tuple[float, float, float],
        waypoints: list[tuple[float, float, float]],
        alt_m: float,
        *,
        takeoff: bool,
    ) -> list[Any]:
        """The MISSION_ITEM_INTs of a sweep in this dialect's layout; the last one is the sweep's end."""
        ...

    def same_mission(self, read_back: list[Any], planned: list[Any]) -> bool:
        """Whether a mission read back from the vehicle is `planned` (then it need not be uploaded again)."""
        ...

    def launch_sequence(
        self, upload: Step, target_sysid: int, takeoff_alt_m: float, *, airborne: bool, **tracker_kw: Any
    ) -> Sequence:
        """Upload, then fly the mission: from the ground (arm, take off, start) or re-tasked in the air."""
        ...

    def rtl_sequence(self, target_sysid: int, **tracker_kw: Any) -> Sequence:
        """Return to launch and land there (serv / charge)."""
        ...

    def land_sequence(self, target_sysid: int, **tracker_kw: Any) -> Sequence:
        """Land where the vehicle is (when RTL is refused)."""
        ...


def for_heartbeat(autopilot: int | None) -> Autopilot:
    """The dialect for a HEARTBEAT.autopilot value (MAV_AUTOPILOT_*): ArduPilot (3, and before any heartbeat),
    PX4 (12), plain MAVLink for every other autopilot."""
    if autopilot is None or autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        from gcs_assign.autopilot.ardupilot import ARDUPILOT

        return ARDUPILOT
    if autopilot == MAV_AUTOPILOT_PX4:
        from gcs_assign.autopilot.px4 import PX4

        return PX4
    from gcs_assign.autopilot.generic import GENERIC

    return GENERIC
