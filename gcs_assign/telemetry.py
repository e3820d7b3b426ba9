"""Parse MAVLink telemetry (pymavlink messages or duck-typed objects) into typed, unit-converted readings.

Every field is checked: a documented "unknown" sentinel (e.g. battery_remaining -1, voltage
UINT16_MAX, current -1) becomes None silently; a value that is malformed (wrong type, NaN/inf,
out of the field's range) also becomes None and adds a line to the reading's `issues`, so the
caller can count rejections. Parsers never raise. Units: volts, amperes, mAh, joules, metres,
m/s, degrees, fractions 0..1. The mappings are listed in docs/estimation.md.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as _apm

UINT8_MAX, UINT16_MAX, UINT32_MAX = 0xFF, 0xFFFF, 0xFFFFFFFF
INT8, INT16, INT32 = (-128, 127), (-32768, 32767), (-(2**31), 2**31 - 1)

MAV_TYPE_CAMERA = _apm.MAV_TYPE_CAMERA
MAV_TYPE_GCS = _apm.MAV_TYPE_GCS
MAV_AUTOPILOT_INVALID = _apm.MAV_AUTOPILOT_INVALID
MAV_AUTOPILOT_ARDUPILOTMEGA = _apm.MAV_AUTOPILOT_ARDUPILOTMEGA
MAV_MODE_FLAG_SAFETY_ARMED = _apm.MAV_MODE_FLAG_SAFETY_ARMED
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = _apm.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
MAV_BATTERY_CHARGE_STATE_CHARGING = _apm.MAV_BATTERY_CHARGE_STATE_CHARGING
MAV_LANDED_STATE_ON_GROUND = _apm.MAV_LANDED_STATE_ON_GROUND
MAV_STATE_MAX = _apm.MAV_STATE_FLIGHT_TERMINATION
CAMERA_COMPIDS = range(_apm.MAV_COMP_ID_CAMERA, _apm.MAV_COMP_ID_CAMERA6 + 1)

# ArduCopter custom_mode -> name, from pymavlink's COPTER_MODE enum ("AUTO", "RTL", "LAND", ...).
COPTER_MODES: dict[int, str] = {
    v: e.name.removeprefix("COPTER_MODE_")
    for v, e in _apm.enums["COPTER_MODE"].items()
    if not e.name.endswith("ENUM_END")
}
COPTER_MODE_NUMBERS: dict[str, int] = {name: num for num, name in COPTER_MODES.items()}
# MAV_TYPEs that ArduCopter reports (multirotors, helicopter, coaxial).
COPTER_TYPES: frozenset[int] = frozenset(
    getattr(_apm, n)
    for n in (
        "MAV_TYPE_QUADROTOR",
        "MAV_TYPE_COAXIAL",
        "MAV_TYPE_HELICOPTER",
        "MAV_TYPE_HEXAROTOR",
        "MAV_TYPE_OCTOROTOR",
        "MAV_TYPE_TRICOPTER",
        "MAV_TYPE_DODECAROTOR",
        "MAV_TYPE_DECAROTOR",
    )
    if hasattr(_apm, n)
)


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """HEARTBEAT: who sent it (`kind`: autopilot / camera / gcs / other), mode, armed, system_status."""

    sysid: int | None
    compid: int | None
    kind: str
    mav_type: int | None
    autopilot: int | None
    base_mode: int | None
    custom_mode: int | None
    system_status: int | None
    armed: bool | None
    mode: str | None
    issues: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class SysStatus:
    """SYS_STATUS: sensor bitmasks (None if malformed; *_ext 0 if the extension is not sent) and battery."""

    sysid: int | None
    compid: int | None
    present: int | None
    enabled: int | None
    health: int | None
    present_ext: int
    enabled_ext: int
    health_ext: int
    voltage_v: float | None
    current_a: float | None
    remaining: float | None
    issues: tuple[str, ...] = ()

    @property
    def masks_valid(self) -> bool:
        """True if the three base bitmasks parsed."""
        return self.present is not None and self.enabled is not None and self.health is not None


@dataclass(frozen=True, slots=True)
class BatteryStatus:
    """BATTERY_STATUS: pack voltage (sum of reported cells), current (negative = charging), consumption."""

    sysid: int | None
    compid: int | None
    battery_id: int | None
    voltage_v: float | None
    cell_voltages_v: tuple[float, ...]
    current_a: float | None
    consumed_mah: float | None
    energy_j: float | None
    remaining: float | None
    temperature_c: float | None
    time_remaining_s: float | None
    charge_state: int | None
    mode: int | None
    fault_bitmask: int | None
    issues: tuple[str, ...] = ()

    @property
    def charging(self) -> bool:
        """True if charge_state says MAV_BATTERY_CHARGE_STATE_CHARGING."""
        return self.charge_state == MAV_BATTERY_CHARGE_STATE_CHARGING


@dataclass(frozen=True, slots=True)
class GlobalPosition:
    """GLOBAL_POSITION_INT: lat/lon (None if no fix or invalid), altitudes (m), velocity (m/s), heading."""

    sysid: int | None
    compid: int | None
    time_boot_s: float | None
    lat: float | None
    lon: float | None
    alt_msl_m: float | None
    relative_alt_m: float | None
    vn_mps: float | None
    ve_mps: float | None
    vd_mps: float | None
    heading_deg: float | None
    issues: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class ExtendedSysState:
    """EXTENDED_SYS_STATE: landed_state (MAV_LANDED_STATE, None if undefined)."""

    sysid: int | None
    compid: int | None
    landed_state: int | None
    issues: tuple[str, ...] = ()

    @property
    def on_ground(self) -> bool | None:
        """True on the ground, False in the air / taking off / landing, None if unknown."""
        return None if self.landed_state is None else self.landed_state == MAV_LANDED_STATE_ON_GROUND


@dataclass(frozen=True, slots=True)
class GpsRaw:
    """GPS_RAW_INT: fix_type (GPS_FIX_TYPE, 3 = 3D), satellites visible (None if unknown), eph (HDOP, None)."""

    sysid: int | None
    compid: int | None
    fix_type: int | None
    satellites: int | None
    hdop: float | None
    issues: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class EkfStatus:
    """EKF_STATUS_REPORT (ArduPilot): EKF_STATUS_FLAGS and the normalised innovation variances (1.0 = at limit)."""

    sysid: int | None
    compid: int | None
    flags: int | None
    velocity_variance: float | None
    pos_horiz_variance: float | None
    pos_vert_variance: float | None
    compass_variance: float | None
    issues: tuple[str, ...] = ()


Reading = Heartbeat | SysStatus | BatteryStatus | GlobalPosition | ExtendedSysState | GpsRaw | EkfStatus


def slot_constructor(cls: type) -> Callable[..., Any]:
    """A positional constructor (every field, in order) for a frozen slots dataclass without __post_init__: it
    sets each slot through its descriptor, which is what the generated __init__ does through object.__setattr__,
    at about a third of the cost. Same class, same values: equality, repr and immutability are unchanged."""
    names = [f.name for f in dataclasses.fields(cls)]
    if hasattr(cls, "__post_init__") or list(getattr(cls, "__slots__", ())) != names:
        raise TypeError(f"{cls.__name__}: not a plain slots dataclass")
    ns: dict[str, Any] = {"_new": object.__new__, "_cls": cls}
    ns.update({f"_set{i}": cls.__dict__[n].__set__ for i, n in enumerate(names)})
    body = "".join(f"    _set{i}(o, {n})\n" for i, n in enumerate(names))
    exec(f"def make({', '.join(names)}):\n    o = _new(_cls)\n{body}    return o\n", ns)
    return ns["make"]


_new_heartbeat = slot_constructor(Heartbeat)
_new_sys_status = slot_constructor(SysStatus)
_new_battery_status = slot_constructor(BatteryStatus)
_new_global_position = slot_constructor(GlobalPosition)
_new_extended_sys_state = slot_constructor(ExtendedSysState)
_NO_ISSUES: tuple[str, ...] = ()


class _Fields:
    """Reads attributes off a message, collecting issues instead of raising."""

    __slots__ = ("issues", "msg")

    def __init__(self, msg: Any) -> None:
        self.msg = msg
        self.issues: list[str] = []

    def bad(self, name: str, why: str, value: Any) -> None:
        try:
            shown = repr(value)
        except Exception:
            shown = "<unprintable>"
        if len(shown) > 40:
            shown = shown[:37] + "..."
        self.issues.append(f"{name}: {why} ({shown})")

    def raw(self, name: str, extension: bool = False) -> tuple[bool, Any]:
        try:
            return True, getattr(self.msg, name)
        except AttributeError:
            if not extension:
                self.issues.append(f"{name}: missing")
            return False, None
        except Exception as exc:  # a duck-typed object whose attribute access fails
            self.issues.append(f"{name}: unreadable ({type(exc).__name__})")
            return False, None

    def int_(
        self,
        name: str,
        lo: int,
        hi: int,
        unknown: tuple[int, ...] = (),
        extension: bool = False,
        value: Any = None,
        have: bool = False,
    ) -> int | None:
        if not have:
            ok, value = self.raw(name, extension)
            if not ok:
                return None
        v = _as_int(value)
        if v is None:
            self.bad(name, "not an integer", value)
            return None
        if v in unknown:
            return None
        if not lo <= v <= hi:
            self.bad(name, f"out of range {lo}..{hi}", value)
            return None
        return v


def _as_int(value: Any) -> int | None:
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, int):
        return value
    if isinstance(value, float) and math.isfinite(value) and value.is_integer():
        return int(value)
    return None


def _src(msg: Any, name: str) -> int | None:
    fn = getattr(msg, name, None)
    if not callable(fn):
        return None
    try:
        v = _as_int(fn())
    except Exception:
        return None
    return v if v is not None and 1 <= v <= 255 else None  # 0 is broadcast, never a sender


def _guard(kind: str, build: Callable[[_Fields], Reading], empty: Callable[[list[str]], Reading]) -> Callable:
    def parse(msg: Any) -> Reading:
        f = _Fields(msg)
        try:
            return build(f)
        except Exception as exc:  # never raise on telemetry; report instead
            f.issues.append(f"{kind}: unparseable ({type(exc).__name__})")
            return empty(f.issues)

    return parse


# ----------------------------------------------------------------------------- HEARTBEAT


def classify_component(compid: int | None, mav_type: int | None, autopilot: int | None) -> str:
    """'camera', 'gcs', 'autopilot' or 'other' from the heartbeat's MAV_TYPE, autopilot and compid."""
    if mav_type == MAV_TYPE_CAMERA or (compid is not None and compid in CAMERA_COMPIDS):
        return "camera"
    if mav_type == MAV_TYPE_GCS:
        return "gcs"
    if autopilot is not None and autopilot != MAV_AUTOPILOT_INVALID:
        return "autopilot"
    return "other"


def mode_name(autopilot: int | None, mav_type: int | None, custom_mode: int | None) -> str | None:
    """ArduCopter flight mode name for an ArduPilot copter's custom_mode, else None."""
    if autopilot != MAV_AUTOPILOT_ARDUPILOTMEGA or mav_type not in COPTER_TYPES or custom_mode is None:
        return None
    return COPTER_MODES.get(custom_mode)


def _heartbeat(f: _Fields) -> Heartbeat:
    sysid, compid = _src(f.msg, "get_srcSystem"), _src(f.msg, "get_srcComponent")
    mav_type = f.int_("type", 0, UINT8_MAX)
    autopilot = f.int_("autopilot", 0, UINT8_MAX)
    base_mode = f.int_("base_mode", 0, UINT8_MAX)
    custom_mode = f.int_("custom_mode", 0, UINT32_MAX)
    status = f.int_("system_status", 0, MAV_STATE_MAX)
    armed = None if base_mode is None else bool(base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
    kind = classify_component(compid, mav_type, autopilot)
    mode = mode_name(autopilot, mav_type, custom_mode)
    issues = tuple(f.issues)
    return Heartbeat(sysid, compid, kind, mav_type, autopilot, base_mode, custom_mode, status, armed, mode, issues)


parse_heartbeat: Callable[[Any], Heartbeat] = _guard(
    "HEARTBEAT",
    _heartbeat,
    lambda issues: Heartbeat(None, None, "other", None, None, None, None, None, None, None, tuple(issues)),
)
parse_heartbeat.__doc__ = "Parse a HEARTBEAT into a Heartbeat reading (never raises)."


# ----------------------------------------------------------------------------- SYS_STATUS


def _battery_remaining(f: _Fields, name: str = "battery_remaining") -> float | None:
    ok, value = f.raw(name)
    if not ok:
        return None
    v = _as_int(value)
    if v is None:
        f.bad(name, "not an integer", value)
        return None
    if v == -1:
        return None
    if not 0 <= v <= 100:
        f.bad(name, "out of range 0..100 (rejected)", value)
        return None
    return v / 100.0


def _current(f: _Fields, name: str = "current_battery") -> float | None:
    v = f.int_(name, INT16[0], INT16[1], unknown=(-1,))
    return None if v is None else v / 100.0


def _sys_status(f: _Fields) -> SysStatus:
    sysid, compid = _src(f.msg, "get_srcSystem"), _src(f.msg, "get_srcComponent")
    present = f.int_("onboard_control_sensors_present", 0, UINT32_MAX)
    enabled = f.int_("onboard_control_sensors_enabled", 0, UINT32_MAX)
    health = f.int_("onboard_control_sensors_health", 0, UINT32_MAX)
    ext = []
    for name in ("present", "enabled", "health"):
        ext.append(f.int_(f"onboard_control_sensors_{name}_extended", 0, UINT32_MAX, extension=True) or 0)
    mv = f.int_("voltage_battery", 0, UINT16_MAX, unknown=(UINT16_MAX,))
    voltage = None if mv is None else mv / 1000.0
    current = _current(f)
    remaining = _battery_remaining(f)
    return SysStatus(
        sysid, compid, present, enabled, health, ext[0], ext[1], ext[2], voltage, current, remaining, tuple(f.issues)
    )


parse_sys_status: Callable[[Any], SysStatus] = _guard(
    "SYS_STATUS",
    _sys_status,
    lambda issues: SysStatus(None, None, None, None, None, 0, 0, 0, None, None, None, tuple(issues)),
)
parse_sys_status.__doc__ = "Parse a SYS_STATUS into a SysStatus reading (never raises)."


# ----------------------------------------------------------------------------- BATTERY_STATUS


def _cells(f: _Fields, name: str, absent: tuple[int, ...], extension: bool) -> list[float]:
    ok, value = f.raw(name, extension)
    if not ok or (value is None and extension):
        return []
    if isinstance(value, str | bytes) or not hasattr(value, "__iter__"):
        f.bad(name, "not an array", value)
        return []
    out: list[float] = []
    try:
        items = list(value)[:16]
    except Exception:
        f.bad(name, "not an array", value)
        return []
    for i, item in enumerate(items):
        v = f.int_(f"{name}[{i}]", 0, UINT16_MAX, unknown=absent, value=item, have=True)
        if v is not None:
            out.append(v / 1000.0)
    return out


def _battery_status(f: _Fields) -> BatteryStatus:
    sysid, compid = _src(f.msg, "get_srcSystem"), _src(f.msg, "get_srcComponent")
    bid = f.int_("id", 0, UINT8_MAX)
    cells = _cells(f, "voltages", (UINT16_MAX,), extension=False)
    cells += _cells(f, "voltages_ext", (0, UINT16_MAX), extension=True)
    voltage = sum(cells) if cells else None
    current = _current(f)
    consumed = f.int_("current_consumed", INT32[0], INT32[1], unknown=(-1,))
    if consumed is not None and consumed < 0:
        f.bad("current_consumed", "negative consumption (rejected)", consumed)
        consumed = None
    energy = f.int_("energy_consumed", INT32[0], INT32[1], unknown=(-1,))
    if energy is not None and energy < 0:
        f.bad("energy_consumed", "negative energy (rejected)", energy)
        energy = None
    remaining = _battery_remaining(f)
    temp = f.int_("temperature", INT16[0], INT16[1], unknown=(INT16[1],))
    t_rem = f.int_("time_remaining", INT32[0], INT32[1], unknown=(0,), extension=True)
    if t_rem is not None and t_rem < 0:
        f.bad("time_remaining", "negative (rejected)", t_rem)
        t_rem = None
    charge = f.int_("charge_state", 0, _apm.MAV_BATTERY_CHARGE_STATE_CHARGING, extension=True)
    charge = None if charge == _apm.MAV_BATTERY_CHARGE_STATE_UNDEFINED else charge
    mode = f.int_("mode", 0, UINT8_MAX, extension=True)
    faults = f.int_("fault_bitmask", 0, UINT32_MAX, extension=True)
    return BatteryStatus(
        sysid,
        compid,
        bid,
        voltage,
        tuple(cells),
        current,
        None if consumed is None else float(consumed),
        None if energy is None else energy * 100.0,
        remaining,
        None if temp is None else temp / 100.0,
        None if t_rem is None else float(t_rem),
        charge,
        mode,
        faults,
        tuple(f.issues),
    )


parse_battery_status: Callable[[Any], BatteryStatus] = _guard(
    "BATTERY_STATUS",
    _battery_status,
    lambda issues: BatteryStatus(
        None, None, None, None, (), None, None, None, None, None, None, None, None, None, tuple(issues)
    ),
)
parse_battery_status.__doc__ = "Parse a BATTERY_STATUS into a BatteryStatus reading (never raises)."


# ----------------------------------------------------------------------------- GLOBAL_POSITION_INT


def _global_position(f: _Fields) -> GlobalPosition:
    sysid, compid = _src(f.msg, "get_srcSystem"), _src(f.msg, "get_srcComponent")
    tb = f.int_("time_boot_ms", 0, UINT32_MAX)
    lat_i = f.int_("lat", INT32[0], INT32[1])
    lon_i = f.int_("lon", INT32[0], INT32[1])
    lat = lon = None
    if lat_i is not None and lon_i is not None and not (lat_i == 0 and lon_i == 0):
        if not -900_000_000 <= lat_i <= 900_000_000:
            f.bad("lat", "out of range -90..90 deg", lat_i)
        elif not -1_800_000_000 <= lon_i <= 1_800_000_000:
            f.bad("lon", "out of range -180..180 deg", lon_i)
        else:
            lat, lon = lat_i / 1e7, lon_i / 1e7
    alt = f.int_("alt", INT32[0], INT32[1])
    rel = f.int_("relative_alt", INT32[0], INT32[1])
    vx = f.int_("vx", INT16[0], INT16[1])
    vy = f.int_("vy", INT16[0], INT16[1])
    vz = f.int_("vz", INT16[0], INT16[1])
    hdg = f.int_("hdg", 0, 35999, unknown=(UINT16_MAX,))
    return GlobalPosition(
        sysid,
        compid,
        None if tb is None else tb / 1000.0,
        lat,
        lon,
        None if alt is None else alt / 1000.0,
        None if rel is None else rel / 1000.0,
        None if vx is None else vx / 100.0,
        None if vy is None else vy / 100.0,
        None if vz is None else vz / 100.0,
        None if hdg is None else hdg / 100.0,
        tuple(f.issues),
    )


parse_global_position_int: Callable[[Any], GlobalPosition] = _guard(
    "GLOBAL_POSITION_INT",
    _global_position,
    lambda issues: GlobalPosition(None, None, None, None, None, None, None, None, None, None, None, tuple(issues)),
)
parse_global_position_int.__doc__ = "Parse a GLOBAL_POSITION_INT into a GlobalPosition reading (never raises)."


# ----------------------------------------------------------------------------- EXTENDED_SYS_STATE


def _extended_sys_state(f: _Fields) -> ExtendedSysState:
    sysid, compid = _src(f.msg, "get_srcSystem"), _src(f.msg, "get_srcComponent")
    ls = f.int_("landed_state", 0, _apm.MAV_LANDED_STATE_LANDING)
    ls = None if ls == _apm.MAV_LANDED_STATE_UNDEFINED else ls
    return ExtendedSysState(sysid, compid, ls, tuple(f.issues))


parse_extended_sys_state: Callable[[Any], ExtendedSysState] = _guard(
    "EXTENDED_SYS_STATE",
    _extended_sys_state,
    lambda issues: ExtendedSysState(None, None, None, tuple(issues)),
)
parse_extended_sys_state.__doc__ = "Parse an EXTENDED_SYS_STATE into an ExtendedSysState reading (never raises)."


# ----------------------------------------------------------------------------- GPS_RAW_INT, EKF_STATUS_REPORT


def _gps_raw(f: _Fields) -> GpsRaw:
    sysid, compid = _src(f.msg, "get_srcSystem"), _src(f.msg, "get_srcComponent")
    fix = f.int_("fix_type", 0, _apm.GPS_FIX_TYPE_PPP)
    sats = f.int_("satellites_visible", 0, UINT8_MAX, unknown=(UINT8_MAX,))
    eph = f.int_("eph", 0, UINT16_MAX, unknown=(UINT16_MAX,))
    return GpsRaw(sysid, compid, fix, sats, None if eph is None else eph / 100.0, tuple(f.issues))


parse_gps_raw_int: Callable[[Any], GpsRaw] = _guard(
    "GPS_RAW_INT", _gps_raw, lambda issues: GpsRaw(None, None, None, None, None, tuple(issues))
)
parse_gps_raw_int.__doc__ = "Parse a GPS_RAW_INT into a GpsRaw reading (never raises)."


def _variance(f: _Fields, name: str) -> float | None:
    ok, value = f.raw(name)
    if not ok:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
        f.bad(name, "not a finite non-negative number", value)
        return None
    return float(value)


def _ekf_status(f: _Fields) -> EkfStatus:
    sysid, compid = _src(f.msg, "get_srcSystem"), _src(f.msg, "get_srcComponent")
    flags = f.int_("flags", 0, UINT16_MAX)
    v = [_variance(f, n) for n in ("velocity_variance", "pos_horiz_variance", "pos_vert_variance", "compass_variance")]
    return EkfStatus(sysid, compid, flags, v[0], v[1], v[2], v[3], tuple(f.issues))


parse_ekf_status_report: Callable[[Any], EkfStatus] = _guard(
    "EKF_STATUS_REPORT", _ekf_status, lambda issues: EkfStatus(None, None, None, None, None, None, None, tuple(issues))
)
parse_ekf_status_report.__doc__ = "Parse an EKF_STATUS_REPORT into an EkfStatus reading (never raises)."


PARSERS: dict[str, Callable[[Any], Reading]] = {
    "GPS_RAW_INT": parse_gps_raw_int,
    "EKF_STATUS_REPORT": parse_ekf_status_report,
    "HEARTBEAT": parse_heartbeat,
    "SYS_STATUS": parse_sys_status,
    "BATTERY_STATUS": parse_battery_status,
    "GLOBAL_POSITION_INT": parse_global_position_int,
    "EXTENDED_SYS_STATE": parse_extended_sys_state,
}


# ----------------------------------------------------------------------------- fast path
#
# For genuine pymavlink messages (the station's whole input) the fields are plain ints: these read them directly
# and return a reading only when every field is an int inside its range, which is exactly the case where the
# generic parsers above add no issue. Anything else (a wrong type, an out-of-range value, a missing attribute,
# a getter that raises) returns None and the generic parser handles the message, so readings and issues are
# the same either way.


def _fast_src(msg: Any) -> tuple[int | None, int | None]:
    sysid = msg.get_srcSystem()
    compid = msg.get_srcComponent()
    if type(sysid) is not int or not 1 <= sysid <= 255:
        sysid = _src(msg, "get_srcSystem")
    if type(compid) is not int or not 1 <= compid <= 255:
        compid = _src(msg, "get_srcComponent")
    return sysid, compid


def _fast_heartbeat(msg: Any) -> Heartbeat | None:
    mav_type, autopilot, base_mode = msg.type, msg.autopilot, msg.base_mode
    custom_mode, status = msg.custom_mode, msg.system_status
    if not (
        type(mav_type) is int
        and type(autopilot) is int
        and type(base_mode) is int
        and type(custom_mode) is int
        and type(status) is int
        and 0 <= mav_type <= UINT8_MAX
        and 0 <= autopilot <= UINT8_MAX
        and 0 <= base_mode <= UINT8_MAX
        and 0 <= custom_mode <= UINT32_MAX
        and 0 <= status <= MAV_STATE_MAX
    ):
        return None
    sysid, compid = _fast_src(msg)
    return _new_heartbeat(
        sysid,
        compid,
        classify_component(compid, mav_type, autopilot),
        mav_type,
        autopilot,
        base_mode,
        custom_mode,
        status,
        bool(base_mode & MAV_MODE_FLAG_SAFETY_ARMED),
        mode_name(autopilot, mav_type, custom_mode),
        _NO_ISSUES,
    )


def _fast_sys_status(msg: Any) -> SysStatus | None:
    present = msg.onboard_control_sensors_present
    enabled = msg.onboard_control_sensors_enabled
    health = msg.onboard_control_sensors_health
    present_ext = msg.onboard_control_sensors_present_extended
    enabled_ext = msg.onboard_control_sensors_enabled_extended
    health_ext = msg.onboard_control_sensors_health_extended
    mv, ca, rem = msg.voltage_battery, msg.current_battery, msg.battery_remaining
    if not (
        type(present) is int
        and type(enabled) is int
        and type(health) is int
        and type(present_ext) is int
        and type(enabled_ext) is int
        and type(health_ext) is int
        and type(mv) is int
        and type(ca) is int
        and type(rem) is int
        and 0 <= present <= UINT32_MAX
        and 0 <= enabled <= UINT32_MAX
        and 0 <= health <= UINT32_MAX
        and 0 <= present_ext <= UINT32_MAX
        and 0 <= enabled_ext <= UINT32_MAX
        and 0 <= health_ext <= UINT32_MAX
        and 0 <= mv <= UINT16_MAX
        and INT16[0] <= ca <= INT16[1]
        and -1 <= rem <= 100
    ):
        return None
    sysid, compid = _fast_src(msg)
    return _new_sys_status(
        sysid,
        compid,
        present,
        enabled,
        health,
        present_ext,
        enabled_ext,
        health_ext,
        None if mv == UINT16_MAX else mv / 1000.0,
        None if ca == -1 else ca / 100.0,
        None if rem == -1 else rem / 100.0,
        _NO_ISSUES,
    )


def _fast_cells(value: Any, absent0: bool) -> list[float] | None:
    if type(value) is not list:
        return None
    out: list[float] = []
    for item in value[:16]:
        if type(item) is not int or not 0 <= item <= UINT16_MAX:
            return None
        if item == UINT16_MAX or (absent0 and item == 0):
            continue
        out.append(item / 1000.0)
    return out


def _fast_battery_status(msg: Any) -> BatteryStatus | None:
    bid, ca, consumed, energy = msg.id, msg.current_battery, msg.current_consumed, msg.energy_consumed
    rem, temp, t_rem = msg.battery_remaining, msg.temperature, msg.time_remaining
    charge, mode, faults = msg.charge_state, msg.mode, msg.fault_bitmask
    if not (
        type(bid) is int
        and type(ca) is int
        and type(consumed) is int
        and type(energy) is int
        and type(rem) is int
        and type(temp) is int
        and type(t_rem) is int
        and type(charge) is int
        and type(mode) is int
        and type(faults) is int
        and 0 <= bid <= UINT8_MAX
        and INT16[0] <= ca <= INT16[1]
        and (consumed == -1 or 0 <= consumed <= INT32[1])
        and (energy == -1 or 0 <= energy <= INT32[1])
        and -1 <= rem <= 100
        and INT16[0] <= temp <= INT16[1]
        and 0 <= t_rem <= INT32[1]
        and 0 <= charge <= _apm.MAV_BATTERY_CHARGE_STATE_CHARGING
        and 0 <= mode <= UINT8_MAX
        and 0 <= faults <= UINT32_MAX
    ):
        return None
    cells = _fast_cells(msg.voltages, False)
    if cells is None:
        return None
    ext = msg.voltages_ext
    if ext is not None:
        more = _fast_cells(ext, True)
        if more is None:
            return None
        cells += more
    sysid, compid = _fast_src(msg)
    return _new_battery_status(
        sysid,
        compid,
        bid,
        sum(cells) if cells else None,
        tuple(cells),
        None if ca == -1 else ca / 100.0,
        None if consumed == -1 else float(consumed),
        None if energy == -1 else energy * 100.0,
        None if rem == -1 else rem / 100.0,
        None if temp == INT16[1] else temp / 100.0,
        None if t_rem == 0 else float(t_rem),
        None if charge == _apm.MAV_BATTERY_CHARGE_STATE_UNDEFINED else charge,
        mode,
        faults,
        _NO_ISSUES,
    )


def _fast_global_position(msg: Any) -> GlobalPosition | None:
    tb, lat_i, lon_i, alt, rel = msg.time_boot_ms, msg.lat, msg.lon, msg.alt, msg.relative_alt
    vx, vy, vz, hdg = msg.vx, msg.vy, msg.vz, msg.hdg
    if not (
        type(tb) is int
        and type(lat_i) is int
        and type(lon_i) is int
        and type(alt) is int
        and type(rel) is int
        and type(vx) is int
        and type(vy) is int
        and type(vz) is int
        and type(hdg) is int
        and 0 <= tb <= UINT32_MAX
        and -900_000_000 <= lat_i <= 900_000_000
        and -1_800_000_000 <= lon_i <= 1_800_000_000
        and INT32[0] <= alt <= INT32[1]
        and INT32[0] <= rel <= INT32[1]
        and INT16[0] <= vx <= INT16[1]
        and INT16[0] <= vy <= INT16[1]
        and INT16[0] <= vz <= INT16[1]
        and (0 <= hdg <= 35999 or hdg == UINT16_MAX)
    ):
        return None
    sysid, compid = _fast_src(msg)
    fix = not (lat_i == 0 and lon_i == 0)
    return _new_global_position(
        sysid,
        compid,
        tb / 1000.0,
        lat_i / 1e7 if fix else None,
        lon_i / 1e7 if fix else None,
        alt / 1000.0,
        rel / 1000.0,
        vx / 100.0,
        vy / 100.0,
        vz / 100.0,
        None if hdg == UINT16_MAX else hdg / 100.0,
        _NO_ISSUES,
    )


def _fast_extended_sys_state(msg: Any) -> ExtendedSysState | None:
    ls = msg.landed_state
    if type(ls) is not int or not 0 <= ls <= _apm.MAV_LANDED_STATE_LANDING:
        return None
    sysid, compid = _fast_src(msg)
    return _new_extended_sys_state(sysid, compid, None if ls == _apm.MAV_LANDED_STATE_UNDEFINED else ls, _NO_ISSUES)


_FAST: dict[type, tuple[str, Callable[[Any], Reading | None]]] = {
    _apm.MAVLink_heartbeat_message: ("HEARTBEAT", _fast_heartbeat),
    _apm.MAVLink_sys_status_message: ("SYS_STATUS", _fast_sys_status),
    _apm.MAVLink_battery_status_message: ("BATTERY_STATUS", _fast_battery_status),
    _apm.MAVLink_global_position_int_message: ("GLOBAL_POSITION_INT", _fast_global_position),
    _apm.MAVLink_extended_sys_state_message: ("EXTENDED_SYS_STATE", _fast_extended_sys_state),
}


def parse(msg: Any, msg_type: str | None = None) -> Reading | None:
    """Parse any supported message by its type name (msg.get_type(), or msg_type); None if unsupported."""
    name = msg_type
    if name is None:
        try:
            fn = getattr(msg, "get_type", None)
            name = fn() if callable(fn) else getattr(msg, "msgname", None)
        except Exception:
            return None
    fast = _FAST.get(type(msg))
    if fast is not None and fast[0] == name:
        try:
            reading = fast[1](msg)
        except Exception:  # e.g. a field deleted off the message: the generic parser says what is wrong
            reading = None
        if reading is not None:
            return reading
    parser = PARSERS.get(name) if isinstance(name, str) else None
    return parser(msg) if parser is not None else None
