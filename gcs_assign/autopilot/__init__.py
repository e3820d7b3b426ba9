"""Autopilot dialects: what a flight mode number means and how a vehicle is launched, sent home or landed.

One module per dialect (`ardupilot`, later `px4` and `generic`) behind the small `Autopilot` interface; the
station picks one per vehicle from HEARTBEAT.autopilot (`for_heartbeat`) and never handles mode numbers
itself. The protocol machinery (command trackers, sequences, mission transfer) is in `gcs_assign.mavlink`.
"""

from __future__ import annotations

from typing import Any, Protocol

from gcs_assign.mavlink.commands import Sequence, Step


class Autopilot(Protocol):
    """One autopilot dialect: mode names, failsafe modes and the command sequences the station needs."""

    name: str
    failsafe_modes: frozenset[str]  # modes the vehicle enters by itself on a failsafe (LAND, RTL, ...)

    def mode_name(self, mav_type: int | None, base_mode: int | None, custom_mode: int | None) -> str | None:
        """The flight mode's name (upper case, e.g. AUTO, RTL, LAND), or None when it is not known."""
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
    """The dialect for a HEARTBEAT.autopilot value (MAV_AUTOPILOT_*); ArduPilot until the others exist."""
    from gcs_assign.autopilot.ardupilot import ARDUPILOT

    return ARDUPILOT
