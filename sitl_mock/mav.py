"""pymavlink's generated ArduPilot dialect (MAVLink 2 forced) and the constants the mock uses."""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"  # before any pymavlink import: MAVLink 2 always

from enum import IntEnum

from pymavlink.dialects.v20 import ardupilotmega as mavlink

COMP_AP = mavlink.MAV_COMP_ID_AUTOPILOT1
COMP_CAMERA = mavlink.MAV_COMP_ID_CAMERA
UINT16_MAX = 0xFFFF
INT16_MAX = 0x7FFF


class CopterMode(IntEnum):
    """ArduCopter custom_mode numbers (the subset the mock flies)."""

    STABILIZE = 0
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    LAND = 9
    POSHOLD = 16
    BRAKE = 17


#: Modes that need a position estimate (GPS): refused without one, like ArduPilot.
GPS_MODES = frozenset(
    {CopterMode.AUTO, CopterMode.GUIDED, CopterMode.LOITER, CopterMode.RTL, CopterMode.POSHOLD, CopterMode.BRAKE}
)
#: Modes ArduPilot arms in by default (AUTO is not armable unless AUTO_OPTIONS allows it).
ARMABLE_MODES = frozenset(
    {CopterMode.STABILIZE, CopterMode.ALT_HOLD, CopterMode.GUIDED, CopterMode.LOITER, CopterMode.POSHOLD}
)
#: Modes PX4 arms in (Hold and Mission included: MISSION_START after arming takes off from the ground).
PX4_ARMABLE_MODES = ARMABLE_MODES | {CopterMode.AUTO, CopterMode.LOITER}
#: Modes whose base_mode carries MAV_MODE_FLAG_GUIDED_ENABLED (as ArduCopter computes it).
GUIDED_FLAG_MODES = frozenset(
    {CopterMode.AUTO, CopterMode.GUIDED, CopterMode.LOITER, CopterMode.RTL, CopterMode.POSHOLD, CopterMode.BRAKE}
)

ARDUPILOT_FORCE_MAGIC = 21196  # param2 of COMPONENT_ARM_DISARM that forces arm/disarm


def mode_name(mode: int) -> str:
    """Name of an ArduCopter custom mode number, or MODE<n> for unknown ones."""
    try:
        return CopterMode(mode).name
    except ValueError:
        return f"MODE{mode}"


def parse_mode(value: str | int) -> CopterMode:
    """A CopterMode from a name ("GUIDED") or number; raises ValueError."""
    if isinstance(value, int):
        return CopterMode(value)
    try:
        return CopterMode[value.strip().upper()]
    except KeyError:
        raise ValueError(f"unknown copter mode {value!r}") from None
