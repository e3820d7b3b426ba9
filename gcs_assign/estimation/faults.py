"""SYS_STATUS sensor/controller health bits and camera health -> the paper's fault index 1..18.

Table 1 of the paper crosses controllability (controllable / stabilizable / unstabilizable, set by
the actuators and control loops) with observability (observable / detectable / undetectable, set by
the sensors). Index 1..9 are Table 1's rows with a healthy camera, 10..18 the same rows with the
camera failed. A bit counts as failed only if it is present AND enabled AND not healthy (MAVLink:
health 0 = error); a sensor that is absent or disabled says nothing. The default map and the
reasons for it are in docs/estimation.md; a mission's [faults] table overrides it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as _mav

CONTROLLABLE, STABILIZABLE, UNSTABILIZABLE = "controllable", "stabilizable", "unstabilizable"
OBSERVABLE, DETECTABLE, UNDETECTABLE = "observable", "detectable", "undetectable"
CONTROL_LEVELS = (CONTROLLABLE, STABILIZABLE, UNSTABILIZABLE)
OBSERVE_LEVELS = (OBSERVABLE, DETECTABLE, UNDETECTABLE)

# Table 1: (controllability, observability) -> index 1..9.
TABLE1: dict[tuple[str, str], int] = {
    (CONTROLLABLE, OBSERVABLE): 1,
    (CONTROLLABLE, DETECTABLE): 2,
    (STABILIZABLE, OBSERVABLE): 3,
    (STABILIZABLE, DETECTABLE): 4,
    (CONTROLLABLE, UNDETECTABLE): 5,
    (STABILIZABLE, UNDETECTABLE): 6,
    (UNSTABILIZABLE, OBSERVABLE): 7,
    (UNSTABILIZABLE, DETECTABLE): 8,
    (UNSTABILIZABLE, UNDETECTABLE): 9,
}
TABLE1_INVERSE: dict[int, tuple[str, str]] = {v: k for k, v in TABLE1.items()}


def _bit_names() -> dict[str, int]:
    """Bit name (MAVLink enum name without its prefix) -> bit number 0..63 (32.. = *_extended)."""
    out: dict[str, int] = {}
    for enum_name, offset in (("MAV_SYS_STATUS_SENSOR", 0), ("MAV_SYS_STATUS_SENSOR_EXTENDED", 32)):
        for value, entry in _mav.enums[enum_name].items():
            if entry.name.endswith("ENUM_END") or value <= 0 or value & (value - 1):
                continue
            name = entry.name.removeprefix("MAV_SYS_STATUS_SENSOR_").removeprefix("MAV_SYS_STATUS_")
            out[name] = offset + value.bit_length() - 1
    out.pop("EXTENSION_USED", None)  # a flag about the message, not a sensor
    return out


# e.g. "3D_GYRO" -> 0, "MOTOR_OUTPUTS" -> 15, "PROPULSION" -> 30, "RECOVERY_SYSTEM" -> 32, "LEAK" -> 33
SENSOR_BITS: dict[str, int] = _bit_names()
MAV_STATE_NAMES: dict[str, int] = {
    e.name.removeprefix("MAV_STATE_"): v for v, e in _mav.enums["MAV_STATE"].items() if not e.name.endswith("ENUM_END")
}

DEFAULT_CONTROL: dict[str, str] = {
    "MOTOR_OUTPUTS": UNSTABILIZABLE,
    "PROPULSION": STABILIZABLE,
    "REVERSE_MOTOR": STABILIZABLE,
    "ANGULAR_RATE_CONTROL": STABILIZABLE,
    "ATTITUDE_STABILIZATION": STABILIZABLE,
    "YAW_POSITION": STABILIZABLE,
    "Z_ALTITUDE_CONTROL": STABILIZABLE,
    "XY_POSITION_CONTROL": STABILIZABLE,
}
# Level when every unit of the sensor is lost (for a redundant pair: both units).
DEFAULT_SENSORS: dict[str, str] = {
    "3D_GYRO": UNDETECTABLE,
    "3D_ACCEL": UNDETECTABLE,
    "3D_MAG": DETECTABLE,
    "GPS": DETECTABLE,
    "ABSOLUTE_PRESSURE": DETECTABLE,
    "AHRS": DETECTABLE,
}
# primary -> (second unit, level when exactly one of the two present units is lost)
DEFAULT_REDUNDANT: dict[str, tuple[str, str]] = {
    "3D_GYRO": ("3D_GYRO2", DETECTABLE),
    "3D_ACCEL": ("3D_ACCEL2", DETECTABLE),
    "3D_MAG": ("3D_MAG2", OBSERVABLE),
}
DEFAULT_CAMERA_COMPIDS: tuple[int, ...] = (_mav.MAV_COMP_ID_CAMERA,)
DEFAULT_CAMERA_FAIL_STATES: tuple[int, ...] = (_mav.MAV_STATE_CRITICAL, _mav.MAV_STATE_EMERGENCY)


class FaultConfigError(ValueError):
    """A bad [faults] table entry: `field` (dotted path inside [faults]), `why`, `value`."""

    def __init__(self, field: str, why: str, value: Any) -> None:
        super().__init__(f"{field}: {why} ({value!r})")
        self.field, self.why, self.value = field, why, value


def fault_index(controllability: str, observability: str, camera_ok: bool) -> int:
    """Table 1 row for (controllability, observability), plus 9 if the camera has failed."""
    return TABLE1[(controllability, observability)] + (0 if camera_ok else 9)


def decompose_index(index: int) -> tuple[str, str, bool]:
    """Inverse of fault_index: 1..18 -> (controllability, observability, camera_ok)."""
    if not (isinstance(index, int) and 1 <= index <= 18):
        raise ValueError(f"fault index not in 1..18: {index!r}")
    c, o = TABLE1_INVERSE[(index - 1) % 9 + 1]
    return c, o, index <= 9


@dataclass(frozen=True, slots=True)
class Classification:
    """Result of classifying one SYS_STATUS: the two Table 1 axes and the failed bits by name."""

    controllability: str
    observability: str
    failed: frozenset[str]

    def index(self, camera_ok: bool) -> int:
        """Fault index 1..18 for this classification and the given camera health."""
        return fault_index(self.controllability, self.observability, camera_ok)


def _worse(levels: tuple[str, ...], a: str, b: str) -> str:
    return a if levels.index(a) >= levels.index(b) else b


@dataclass(frozen=True, slots=True)
class FaultMap:
    """Which failed SYS_STATUS bits degrade which Table 1 axis, and what counts as a camera failure."""

    control: tuple[tuple[str, str], ...] = tuple(DEFAULT_CONTROL.items())
    sensors: tuple[tuple[str, str], ...] = tuple(DEFAULT_SENSORS.items())
    redundant: tuple[tuple[str, str, str], ...] = tuple((p, s, lvl) for p, (s, lvl) in DEFAULT_REDUNDANT.items())
    camera_compids: tuple[int, ...] = DEFAULT_CAMERA_COMPIDS
    camera_fail_states: tuple[int, ...] = DEFAULT_CAMERA_FAIL_STATES

    def __post_init__(self) -> None:
        for name, lvl in self.control:
            if name not in SENSOR_BITS or lvl not in (STABILIZABLE, UNSTABILIZABLE):
                raise ValueError(f"bad control entry {name}={lvl}")
        for name, lvl in self.sensors:
            if name not in SENSOR_BITS or lvl not in (DETECTABLE, UNDETECTABLE):
                raise ValueError(f"bad sensor entry {name}={lvl}")
        sensor_names = {n for n, _ in self.sensors}
        for p, s, lvl in self.redundant:
            if p not in sensor_names or s not in SENSOR_BITS or lvl not in OBSERVE_LEVELS:
                raise ValueError(f"bad redundant entry {p}/{s}={lvl}")

    @classmethod
    def default(cls) -> FaultMap:
        """The documented default map (docs/estimation.md)."""
        return cls()

    @classmethod
    def from_table(cls, table: Mapping[str, Any]) -> FaultMap:
        """Build from a mission [faults] table (merged over the defaults); raises FaultConfigError."""
        if not isinstance(table, Mapping):
            raise FaultConfigError("faults", "must be a table", table)
        allowed = {"replace_defaults", "control", "sensors", "redundant", "camera_compids", "camera_fail_states"}
        for key in table:
            if key not in allowed:
                raise FaultConfigError(key, f"unknown key (allowed: {', '.join(sorted(allowed))})", table[key])
        replace = table.get("replace_defaults", False)
        if not isinstance(replace, bool):
            raise FaultConfigError("replace_defaults", "must be true or false", replace)
        control = {} if replace else dict(DEFAULT_CONTROL)
        sensors = {} if replace else dict(DEFAULT_SENSORS)
        redundant = {} if replace else dict(DEFAULT_REDUNDANT)
        _merge_levels(table.get("control", {}), "control", control, (STABILIZABLE, UNSTABILIZABLE))
        _merge_levels(table.get("sensors", {}), "sensors", sensors, (DETECTABLE, UNDETECTABLE))
        red_t = table.get("redundant", {})
        if not isinstance(red_t, Mapping):
            raise FaultConfigError("redundant", "must be a table of {second, one_lost}", red_t)
        for name, spec in red_t.items():
            path = f"redundant.{name}"
            if name not in SENSOR_BITS:
                raise FaultConfigError(path, "unknown SYS_STATUS bit name", name)
            if spec == "ignore":
                redundant.pop(name, None)
                continue
            if not isinstance(spec, Mapping) or set(spec) - {"second", "one_lost"} or "second" not in spec:
                raise FaultConfigError(path, 'must be {second = "NAME", one_lost = "LEVEL"} or "ignore"', spec)
            second, lvl = spec["second"], spec.get("one_lost", DETECTABLE)
            if second not in SENSOR_BITS or second == name:
                raise FaultConfigError(f"{path}.second", "unknown or same SYS_STATUS bit name", second)
            if lvl not in OBSERVE_LEVELS:
                raise FaultConfigError(f"{path}.one_lost", f"must be one of {', '.join(OBSERVE_LEVELS)}", lvl)
            redundant[name] = (second, lvl)
        for name in redundant:
            if name not in sensors:
                raise FaultConfigError(f"redundant.{name}", "primary unit must also be listed in sensors", name)
        compids = _int_list(table, "camera_compids", 1, 255, DEFAULT_CAMERA_COMPIDS)
        states_raw = table.get("camera_fail_states")
        if states_raw is None:
            states = DEFAULT_CAMERA_FAIL_STATES
        else:
            if not isinstance(states_raw, list):
                raise FaultConfigError("camera_fail_states", "must be a list of MAV_STATE names", states_raw)
            out = []
            for i, s in enumerate(states_raw):
                if not isinstance(s, str) or s.upper().removeprefix("MAV_STATE_") not in MAV_STATE_NAMES:
                    raise FaultConfigError(f"camera_fail_states[{i}]", "unknown MAV_STATE name", s)
                out.append(MAV_STATE_NAMES[s.upper().removeprefix("MAV_STATE_")])
            states = tuple(out)
        return cls(
            control=tuple(control.items()),
            sensors=tuple(sensors.items()),
            redundant=tuple((p, s, lvl) for p, (s, lvl) in redundant.items()),
            camera_compids=compids,
            camera_fail_states=states,
        )

    def failed_bits(
        self,
        present: int,
        enabled: int,
        health: int,
        present_ext: int = 0,
        enabled_ext: int = 0,
        health_ext: int = 0,
    ) -> frozenset[str]:
        """Names of bits that are present, enabled and not healthy (extended fields give bits 32..63)."""
        bad = _mask64(present, present_ext) & _mask64(enabled, enabled_ext) & ~_mask64(health, health_ext)
        if not bad:
            return frozenset()
        return frozenset(name for name, bit in SENSOR_BITS.items() if bad >> bit & 1)

    def classify_bits(
        self,
        present: int,
        enabled: int,
        health: int,
        present_ext: int = 0,
        enabled_ext: int = 0,
        health_ext: int = 0,
    ) -> Classification:
        """Classify raw SYS_STATUS masks into (controllability, observability, failed bit names)."""
        failed = self.failed_bits(present, enabled, health, present_ext, enabled_ext, health_ext)
        active = _mask64(present, present_ext) & _mask64(enabled, enabled_ext)
        c = CONTROLLABLE
        for name, lvl in self.control:
            if name in failed:
                c = _worse(CONTROL_LEVELS, c, lvl)
        o = OBSERVABLE
        pairs = {prim: (sec, lvl) for prim, sec, lvl in self.redundant}
        for name, lvl_all in self.sensors:
            pair = pairs.get(name)
            if pair is None:
                if name in failed:
                    o = _worse(OBSERVE_LEVELS, o, lvl_all)
                continue
            second, lvl_one = pair
            units = [n for n in (name, second) if active >> SENSOR_BITS[n] & 1]
            lost = [n for n in units if n in failed]
            if not lost:
                continue
            level = lvl_all if len(lost) == len(units) else lvl_one
            o = _worse(OBSERVE_LEVELS, o, level)
        return Classification(c, o, failed)

    def camera_failed_state(self, system_status: int | None) -> bool:
        """True if a camera heartbeat's system_status counts as a camera failure."""
        return system_status is not None and system_status in self.camera_fail_states

    def is_camera(self, compid: int | None, mav_type: int | None) -> bool:
        """True if a heartbeat from this component is the payload camera this map watches."""
        if compid is not None:
            return compid in self.camera_compids
        return mav_type == _mav.MAV_TYPE_CAMERA


def _mask64(low: int, ext: int) -> int:
    """One 64-bit sensor mask from a SYS_STATUS field (bits 0..31) and its *_extended twin (bits 32..63)."""
    return (low & 0xFFFFFFFF) | ((ext & 0xFFFFFFFF) << 32)


def _merge_levels(raw: Any, field: str, into: dict[str, str], levels: tuple[str, ...]) -> None:
    if not isinstance(raw, Mapping):
        raise FaultConfigError(field, "must be a table of NAME = LEVEL", raw)
    for name, lvl in raw.items():
        path = f"{field}.{name}"
        if name not in SENSOR_BITS:
            raise FaultConfigError(path, "unknown SYS_STATUS bit name (e.g. 3D_GYRO, MOTOR_OUTPUTS)", name)
        if lvl == "ignore":
            into.pop(name, None)
        elif lvl in levels:
            into[name] = lvl
        else:
            raise FaultConfigError(path, f"must be one of {', '.join((*levels, 'ignore'))}", lvl)


def _int_list(table: Mapping[str, Any], key: str, lo: int, hi: int, default: tuple[int, ...]) -> tuple[int, ...]:
    raw = table.get(key)
    if raw is None:
        return default
    if not isinstance(raw, list) or not raw:
        raise FaultConfigError(key, "must be a non-empty list of integers", raw)
    for i, v in enumerate(raw):
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise FaultConfigError(f"{key}[{i}]", f"must be an integer {lo}..{hi}", v)
    return tuple(raw)
