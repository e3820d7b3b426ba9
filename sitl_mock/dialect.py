"""How each autopilot personality numbers its flight modes on the wire (HEARTBEAT, SET_MODE, DO_SET_MODE).

The vehicle core flies ArduCopter's modes (CopterMode); this leaf module translates them. ArduPilot sends the
mode number itself as custom_mode. PX4 packs a main mode in byte 2 and a sub mode in byte 3 of custom_mode
(union px4_custom_mode in PX4's src/modules/commander/px4_custom_mode.h: uint16 reserved, uint8 main_mode,
uint8 sub_mode); MAV_CMD_DO_SET_MODE carries them as param2 (main) and param3 (sub).
"""

from __future__ import annotations

from enum import IntEnum

from sitl_mock.mav import CopterMode, mavlink

M = mavlink


class Px4Main(IntEnum):
    """PX4_CUSTOM_MAIN_MODE."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class Px4Auto(IntEnum):
    """PX4_CUSTOM_SUB_MODE_AUTO."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


#: PX4 (main, sub) of each mode the core flies; BRAKE has no PX4 twin and shows as Hold (AUTO_LOITER).
PX4_OF_COPTER: dict[CopterMode, tuple[int, int]] = {
    CopterMode.STABILIZE: (Px4Main.MANUAL, 0),
    CopterMode.ALT_HOLD: (Px4Main.ALTCTL, 0),
    CopterMode.POSHOLD: (Px4Main.POSCTL, 0),
    CopterMode.LOITER: (Px4Main.AUTO, Px4Auto.LOITER),
    CopterMode.BRAKE: (Px4Main.AUTO, Px4Auto.LOITER),
    CopterMode.AUTO: (Px4Main.AUTO, Px4Auto.MISSION),
    CopterMode.RTL: (Px4Main.AUTO, Px4Auto.RTL),
    CopterMode.LAND: (Px4Main.AUTO, Px4Auto.LAND),
    CopterMode.GUIDED: (Px4Main.OFFBOARD, 0),
}
COPTER_OF_PX4: dict[tuple[int, int], CopterMode] = {v: k for k, v in PX4_OF_COPTER.items() if k is not CopterMode.BRAKE}
#: PX4 AUTO_TAKEOFF: climb to the takeoff altitude, then hold (the core flies it as LOITER with a climb).
PX4_TAKEOFF = (int(Px4Main.AUTO), int(Px4Auto.TAKEOFF))


def px4_custom_mode(main: int, sub: int) -> int:
    """HEARTBEAT/SET_MODE custom_mode of a PX4 (main, sub) mode: main in byte 2, sub in byte 3."""
    return ((main & 0xFF) << 16) | ((sub & 0xFF) << 24)


def px4_split(custom_mode: int) -> tuple[int, int]:
    """(main, sub) from a PX4 custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


class Dialect:
    """Mode numbering of one autopilot personality."""

    name = "ardupilot"
    autopilot_type = M.MAV_AUTOPILOT_ARDUPILOTMEGA

    def custom_mode(self, mode: CopterMode, taking_off: bool = False) -> int:
        """HEARTBEAT.custom_mode for the core's mode."""
        return int(mode)

    def decode(self, custom_mode: int) -> CopterMode | str | None:
        """The mode a SET_MODE custom_mode asks for: a CopterMode, "TAKEOFF" (PX4), or None when unknown."""
        try:
            return CopterMode(custom_mode)
        except ValueError:
            return None

    def decode_command(self, param2: float, param3: float) -> CopterMode | str | None:
        """The mode MAV_CMD_DO_SET_MODE asks for (ArduPilot: param2 is the mode number)."""
        return self.decode(int(param2))


class Px4Dialect(Dialect):
    """PX4: main/sub modes; ArduCopter's numbers (e.g. GUIDED = 4 = main mode 0) are refused."""

    name = "px4"
    autopilot_type = M.MAV_AUTOPILOT_PX4

    def custom_mode(self, mode: CopterMode, taking_off: bool = False) -> int:
        """PX4 custom_mode; LOITER while climbing after a takeoff request shows as AUTO_TAKEOFF."""
        if taking_off and mode is CopterMode.LOITER:
            return px4_custom_mode(*PX4_TAKEOFF)
        return px4_custom_mode(*PX4_OF_COPTER[mode])

    def decode(self, custom_mode: int) -> CopterMode | str | None:
        """From the packed custom_mode (SET_MODE)."""
        return self._lookup(*px4_split(custom_mode))

    def decode_command(self, param2: float, param3: float) -> CopterMode | str | None:
        """From DO_SET_MODE's main (param2) and sub (param3) mode."""
        return self._lookup(int(param2), int(param3))

    @staticmethod
    def _lookup(main: int, sub: int) -> CopterMode | str | None:
        if (main, sub) == PX4_TAKEOFF:
            return "TAKEOFF"
        if main != Px4Main.AUTO:
            sub = 0  # sub modes only qualify AUTO here
        return COPTER_OF_PX4.get((main, sub))


def dialect_for(autopilot: str) -> Dialect:
    """The Dialect of an AutopilotParams.autopilot name."""
    return Px4Dialect() if autopilot == "px4" else Dialect()
