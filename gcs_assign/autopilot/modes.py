"""Flight-mode tables of the autopilot dialects (pure data and decoding, no protocol machinery).

ArduCopter numbers its modes in HEARTBEAT.custom_mode; PX4 packs a main mode in byte 2 and a sub mode in byte 3 of
custom_mode (PX4's px4_custom_mode.h: a union of {uint16 reserved, uint8 main_mode, uint8 sub_mode} and a uint32).
"""

from __future__ import annotations

ARDUCOPTER_MODES: dict[str, int] = {
    "STABILIZE": 0,
    "ACRO": 1,
    "ALT_HOLD": 2,
    "AUTO": 3,
    "GUIDED": 4,
    "LOITER": 5,
    "RTL": 6,
    "CIRCLE": 7,
    "LAND": 9,
    "DRIFT": 11,
    "SPORT": 13,
    "FLIP": 14,
    "AUTOTUNE": 15,
    "POSHOLD": 16,
    "BRAKE": 17,
    "THROW": 18,
    "AVOID_ADSB": 19,
    "GUIDED_NOGPS": 20,
    "SMART_RTL": 21,
    "FLOWHOLD": 22,
    "FOLLOW": 23,
    "ZIGZAG": 24,
    "SYSTEMID": 25,
    "AUTOROTATE": 26,
    "AUTO_RTL": 27,
}
"""ArduCopter custom_mode numbers (ArduCopter's mode.h Mode::Number)."""

ARDUCOPTER_MODE_NAMES: dict[int, str] = {num: name for name, num in ARDUCOPTER_MODES.items()}

PX4_MAIN_MODES: dict[int, str] = {
    1: "MANUAL",
    2: "ALTCTL",
    3: "POSCTL",
    4: "AUTO",
    5: "ACRO",
    6: "OFFBOARD",
    7: "STABILIZED",
    8: "RATTITUDE",
    9: "SIMPLE",
    10: "TERMINATION",
}
"""PX4_CUSTOM_MAIN_MODE values."""

PX4_AUTO_SUB_MODES: dict[int, str] = {
    1: "READY",
    2: "TAKEOFF",
    3: "LOITER",
    4: "MISSION",
    5: "RTL",
    6: "LAND",
    7: "RTGS",
    8: "FOLLOW_TARGET",
    9: "PRECLAND",
    10: "VTOL_TAKEOFF",
}
"""PX4_CUSTOM_SUB_MODE_AUTO values (sub modes of main mode AUTO)."""

PX4_POSCTL_SUB_MODES: dict[int, str] = {0: "POSCTL", 1: "ORBIT", 2: "SLOW"}
"""PX4_CUSTOM_SUB_MODE_POSCTL values (sub modes of main mode POSCTL)."""


def px4_split(custom_mode: int) -> tuple[int, int]:
    """(main_mode, sub_mode) from a PX4 HEARTBEAT.custom_mode: bytes 2 and 3 of the little-endian uint32."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def px4_pack(main_mode: int, sub_mode: int = 0) -> int:
    """The PX4 custom_mode uint32 for (main_mode, sub_mode), as a vehicle puts it in its HEARTBEAT."""
    if not (0 <= main_mode <= 255 and 0 <= sub_mode <= 255):
        raise ValueError(f"PX4 main/sub mode must be bytes, got {main_mode}/{sub_mode}")
    return (main_mode << 16) | (sub_mode << 24)


def px4_mode_name(custom_mode: int | None) -> str | None:
    """PX4 mode name (AUTO.MISSION, AUTO.RTL, POSCTL, POSCTL.ORBIT, MANUAL, ...) or None when not a known mode."""
    if custom_mode is None or custom_mode <= 0:
        return None
    main, sub = px4_split(custom_mode)
    base = PX4_MAIN_MODES.get(main)
    if base is None:
        return None
    if main == 4:
        name = PX4_AUTO_SUB_MODES.get(sub)
        return None if name is None else f"AUTO.{name}"
    if main == 3:
        name = PX4_POSCTL_SUB_MODES.get(sub)
        return None if name is None else ("POSCTL" if sub == 0 else f"POSCTL.{name}")
    return base


def px4_mode_number(name: str) -> tuple[int, int]:
    """(main_mode, sub_mode) for a PX4 mode name (case-insensitive, e.g. "AUTO.MISSION", "posctl")."""
    key = name.strip().upper()
    for main, base in PX4_MAIN_MODES.items():
        if key == base and main not in (4,):
            return main, 0
    head, _, tail = key.partition(".")
    table = {"AUTO": (4, PX4_AUTO_SUB_MODES), "POSCTL": (3, PX4_POSCTL_SUB_MODES)}.get(head)
    if table is not None and tail:
        for sub, sub_name in table[1].items():
            if sub_name == tail:
                return table[0], sub
    known = [px4_mode_name(px4_pack(4, s)) for s in PX4_AUTO_SUB_MODES] + [
        b for m, b in PX4_MAIN_MODES.items() if m != 4
    ]
    raise ValueError(f"unknown PX4 mode {name!r}; known: {', '.join(str(k) for k in known)}")
