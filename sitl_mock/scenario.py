"""Scenario TOML: origin, vehicle/battery/power parameters, per-vehicle overrides, faults and impairment.

`load_scenario(None | path | "builtin:NAME")`; built-ins live in sitl_mock/scenarios/*.toml and may
`extends = "NAME"` another built-in (tables merge, arrays replace). Unknown keys are errors.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import random
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sitl_mock.battery import BatteryParams
from sitl_mock.faults import CAMERA_HEARTBEAT_MODES, Fault, FaultKind, RandomFaultRates
from sitl_mock.impairment import NO_IMPAIRMENT, ImpairmentParams
from sitl_mock.params import (
    AutopilotParams,
    FlightParams,
    MaintenanceParams,
    PowerParams,
    ScheduledFault,
    VehicleSpec,
    parse_camera,
)

#: ArduPilot SITL's default location (CMAC, Canberra).
CMAC = (-35.363261, 149.165230, 584.0)
ROW_LENGTH = 10  # vehicles per row when lining them up at home


class ScenarioError(ValueError):
    """A scenario file that cannot be used: one line saying where and why."""


@dataclass(frozen=True)
class LinkImpairment:
    """Impairment for both directions: up = GCS -> vehicle (on receive), down = vehicle -> GCS (on send)."""

    up: ImpairmentParams = NO_IMPAIRMENT
    down: ImpairmentParams = NO_IMPAIRMENT


@dataclass
class VehicleOverride:
    """Per-sysid differences from the scenario defaults."""

    initial_soc: float | None = None
    home_offset_m: tuple[float, float] | None = None
    tables: dict[str, dict[str, Any]] = field(default_factory=dict)  # flight/power/battery/maintenance
    impairment: LinkImpairment | None = None


@dataclass
class Scenario:
    """A parsed scenario; `vehicle_specs(n)` turns it into per-vehicle build specs."""

    name: str = "default"
    description: str = ""
    origin: tuple[float, float, float] = CMAC
    vehicles: int = 2
    spacing_m: float = 3.0
    home_offset_m: tuple[float, float] = (0.0, 0.0)
    initial_soc: float = 1.0
    flight: FlightParams = field(default_factory=FlightParams)
    power: PowerParams = field(default_factory=PowerParams)
    battery: BatteryParams = field(default_factory=BatteryParams)
    maintenance: MaintenanceParams = field(default_factory=MaintenanceParams)
    autopilot: AutopilotParams = field(default_factory=AutopilotParams)
    impairment: LinkImpairment = field(default_factory=LinkImpairment)
    random_faults: RandomFaultRates | None = None
    overrides: dict[int, VehicleOverride] = field(default_factory=dict)
    faults: list[tuple[int, ScheduledFault]] = field(default_factory=list)
    layout: dict[str, Any] = field(default_factory=dict)
    signing_key_file: str | None = None  # [signing] key_file (relative paths: to the scenario file's folder)
    require_signing: bool = False  # [signing] require

    def home_of(self, index: int) -> tuple[float, float]:
        """Default home (east, north metres from the origin) of the index-th vehicle (0-based)."""
        e0, n0 = self.home_offset_m
        return e0 + (index % ROW_LENGTH) * self.spacing_m, n0 + (index // ROW_LENGTH) * self.spacing_m

    def impairment_for(self, sysid: int) -> LinkImpairment:
        """The link impairment of one vehicle."""
        ov = self.overrides.get(sysid)
        return ov.impairment if ov and ov.impairment else self.impairment

    def vehicle_specs(self, n: int | None = None, sysid_base: int = 1) -> list[VehicleSpec]:
        """Build specs for n vehicles with sysids sysid_base.. (n defaults to the scenario's count)."""
        n = self.vehicles if n is None else n
        specs = []
        for i in range(n):
            sysid = sysid_base + i
            ov = self.overrides.get(sysid, VehicleOverride())
            try:
                flight = _merge(self.flight, ov.tables.get("flight", {}), f"vehicle {sysid} flight")
                power = _merge(self.power, ov.tables.get("power", {}), f"vehicle {sysid} power")
                battery = _merge(self.battery, ov.tables.get("battery", {}), f"vehicle {sysid} battery")
                maint = _merge(self.maintenance, ov.tables.get("maintenance", {}), f"vehicle {sysid} maintenance")
                ap = _merge_autopilot(self.autopilot, ov.tables.get("autopilot", {}), f"vehicle {sysid} autopilot")
            except ValueError as e:
                raise ScenarioError(f"{self.name}: {e}") from None
            home = ov.home_offset_m if ov.home_offset_m is not None else self.home_of(i)
            soc = ov.initial_soc if ov.initial_soc is not None else self.initial_soc
            faults = [sf for vid, sf in self.faults if vid == sysid]
            specs.append(
                VehicleSpec(
                    sysid=sysid,
                    home_en=home,
                    initial_soc=soc,
                    flight=flight,
                    power=power,
                    battery=battery,
                    maintenance=maint,
                    faults=faults,
                    random_faults=self.random_faults,
                    autopilot=ap,
                )
            )
        return specs


# ----------------------------------------------------------------------------------------------
def _convert(value: Any, like: Any, where: str) -> Any:
    if isinstance(like, bool):
        if not isinstance(value, bool):
            raise ValueError(f"{where}: expected true/false, got {value!r}")
        return value
    if isinstance(like, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if isinstance(like, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where}: expected an integer, got {value!r}")
        return value
    if isinstance(like, str):
        if not isinstance(value, str):
            raise ValueError(f"{where}: expected a string, got {value!r}")
        return value
    if isinstance(like, tuple):  # ocv_curve: [[soc, volts], ...]
        try:
            return tuple((float(a), float(b)) for a, b in value)
        except (TypeError, ValueError):
            raise ValueError(f"{where}: expected [[soc, volts], ...]") from None
    return value


def _merge(base: Any, table: Mapping[str, Any], where: str) -> Any:
    """dataclasses.replace(base, **table) with key and type checking."""
    if not table:
        return base
    known = {f.name: getattr(base, f.name) for f in dataclasses.fields(base)}
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; known: {sorted(known)}")
    values = {k: _convert(v, known[k], f"{where}.{k}") for k, v in table.items()}
    return dataclasses.replace(base, **values)


def _merge_autopilot(base: AutopilotParams, table: Mapping[str, Any], where: str) -> AutopilotParams:
    """_merge for [autopilot]: camera may be "none" or a compid number."""
    if "camera" in table:
        table = {**table, "camera": parse_camera(table["camera"])}
    return _merge(base, table, where)


def _pair(value: Any, where: str) -> tuple[float, float]:
    if not (isinstance(value, list) and len(value) == 2 and all(isinstance(v, int | float) for v in value)):
        raise ValueError(f"{where}: expected [east_m, north_m]")
    return float(value[0]), float(value[1])


def _impairment(table: Mapping[str, Any], where: str) -> LinkImpairment:
    unknown = sorted(set(table) - {"up", "down"})
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; use [{where}.up] and [{where}.down]")
    return LinkImpairment(
        up=ImpairmentParams.from_mapping(table.get("up", {}), f"{where}.up"),
        down=ImpairmentParams.from_mapping(table.get("down", {}), f"{where}.down"),
    )


def _fault(table: Mapping[str, Any], where: str) -> tuple[int, ScheduledFault]:
    known = {"t", "vehicle", "kind", "redundant", "camera", "duration"}
    unknown = sorted(set(table) - known)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; known: {sorted(known)}")
    try:
        kind = FaultKind(table["kind"])
    except KeyError:
        raise ValueError(f"{where}: missing kind") from None
    except ValueError:
        raise ValueError(f"{where}: unknown kind {table['kind']!r}; known: {[k.value for k in FaultKind]}") from None
    if "vehicle" not in table or not isinstance(table["vehicle"], int):
        raise ValueError(f"{where}: vehicle (a sysid) is required")
    camera = table.get("camera", "critical")
    if camera not in CAMERA_HEARTBEAT_MODES:
        raise ValueError(f"{where}: camera must be one of {CAMERA_HEARTBEAT_MODES}")
    t = _convert(table.get("t", 0.0), 0.0, f"{where}.t")
    duration = _convert(table.get("duration", 0.0), 0.0, f"{where}.duration")
    redundant = _convert(table.get("redundant", False), False, f"{where}.redundant")
    return table["vehicle"], ScheduledFault(t, Fault(kind, redundant=redundant, camera=camera), duration)


def _random_faults(table: Mapping[str, Any], where: str) -> RandomFaultRates | None:
    unknown = sorted(set(table) - {"rates_per_hour", "redundant", "airborne_only"})
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}")
    rates: dict[FaultKind, float] = {}
    for k, v in table.get("rates_per_hour", {}).items():
        try:
            rates[FaultKind(k)] = _convert(v, 0.0, f"{where}.rates_per_hour.{k}")
        except ValueError as e:
            if "expected" in str(e):
                raise
            raise ValueError(f"{where}.rates_per_hour: unknown kind {k!r}") from None
    if not any(r > 0 for r in rates.values()):
        return None
    return RandomFaultRates(
        rates,
        redundant=_convert(table.get("redundant", True), True, f"{where}.redundant"),
        airborne_only=_convert(table.get("airborne_only", True), True, f"{where}.airborne_only"),
    )


TOP_KEYS = {
    "name",
    "description",
    "extends",
    "origin",
    "fleet",
    "flight",
    "power",
    "battery",
    "maintenance",
    "autopilot",
    "impairment",
    "random_faults",
    "vehicle",
    "fault",
    "layout",
    "signing",
}


def from_dict(data: Mapping[str, Any], name: str = "scenario") -> Scenario:
    """Build a Scenario from parsed TOML (after `extends` merging)."""
    try:
        return _from_dict(data, name)
    except ValueError as e:
        raise ScenarioError(f"{name}: {e}") from None


def _from_dict(data: Mapping[str, Any], name: str) -> Scenario:
    unknown = sorted(set(data) - TOP_KEYS)
    if unknown:
        raise ValueError(f"unknown top-level key(s) {unknown}; known: {sorted(TOP_KEYS)}")
    sc = Scenario(name=str(data.get("name", name)), description=str(data.get("description", "")))
    origin = data.get("origin", {})
    if set(origin) - {"lat", "lon", "alt"}:
        raise ValueError("origin: keys are lat, lon, alt")
    lat = _convert(origin.get("lat", CMAC[0]), 0.0, "origin.lat")
    lon = _convert(origin.get("lon", CMAC[1]), 0.0, "origin.lon")
    alt = _convert(origin.get("alt", CMAC[2]), 0.0, "origin.alt")
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise ValueError("origin: lat/lon out of range")
    sc.origin = (lat, lon, alt)
    fleet = dict(data.get("fleet", {}))
    if set(fleet) - {"vehicles", "spacing_m", "home_offset_m", "initial_soc"}:
        raise ValueError("fleet: keys are vehicles, spacing_m, home_offset_m, initial_soc")
    sc.vehicles = _convert(fleet.get("vehicles", sc.vehicles), 1, "fleet.vehicles")
    if not 1 <= sc.vehicles <= 250:
        raise ValueError("fleet.vehicles must be 1..250")
    sc.spacing_m = _convert(fleet.get("spacing_m", sc.spacing_m), 0.0, "fleet.spacing_m")
    if "home_offset_m" in fleet:
        sc.home_offset_m = _pair(fleet["home_offset_m"], "fleet.home_offset_m")
    sc.initial_soc = _soc(fleet.get("initial_soc", sc.initial_soc), "fleet.initial_soc")
    sc.flight = _merge(sc.flight, data.get("flight", {}), "flight")
    sc.power = _merge(sc.power, data.get("power", {}), "power")
    sc.battery = _merge(sc.battery, data.get("battery", {}), "battery")
    sc.maintenance = _merge(sc.maintenance, data.get("maintenance", {}), "maintenance")
    sc.autopilot = _merge_autopilot(sc.autopilot, data.get("autopilot", {}), "autopilot")
    if "impairment" in data:
        sc.impairment = _impairment(data["impairment"], "impairment")
    if "random_faults" in data:
        sc.random_faults = _random_faults(data["random_faults"], "random_faults")
    for i, v in enumerate(data.get("vehicle", [])):
        where = f"vehicle[{i}]"
        if "sysid" not in v or not isinstance(v["sysid"], int) or not 1 <= v["sysid"] <= 255:
            raise ValueError(f"{where}: sysid 1..255 is required")
        extra = sorted(
            set(v)
            - {"sysid", "initial_soc", "home_offset_m", "flight", "power", "battery", "maintenance", "autopilot"}
            - {"impairment"}
        )
        if extra:
            raise ValueError(f"{where}: unknown key(s) {extra}")
        ov = VehicleOverride()
        if "initial_soc" in v:
            ov.initial_soc = _soc(v["initial_soc"], f"{where}.initial_soc")
        if "home_offset_m" in v:
            ov.home_offset_m = _pair(v["home_offset_m"], f"{where}.home_offset_m")
        for t in ("flight", "power", "battery", "maintenance", "autopilot"):
            if t in v:
                ov.tables[t] = dict(v[t])
        if "impairment" in v:
            ov.impairment = _impairment(v["impairment"], f"{where}.impairment")
        sc.overrides[v["sysid"]] = ov
    for i, f in enumerate(data.get("fault", [])):
        sc.faults.append(_fault(f, f"fault[{i}]"))
    sc.layout = dict(data.get("layout", {}))
    if "signing" in data:
        sc.signing_key_file, sc.require_signing = _signing(data["signing"], "signing")
    sc.vehicle_specs()  # validate the per-vehicle merges now
    return sc


def _signing(table: Any, where: str) -> tuple[str | None, bool]:
    if not isinstance(table, Mapping):
        raise ValueError(f"{where}: expected a table with key_file and require")
    unknown = sorted(set(table) - {"key_file", "require"})
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; known: ['key_file', 'require']")
    key_file = table.get("key_file")
    if key_file is not None and (not isinstance(key_file, str) or not key_file.strip()):
        raise ValueError(f"{where}.key_file: expected a file path")
    require = _convert(table.get("require", False), False, f"{where}.require")
    return key_file, require


def _soc(v: Any, where: str) -> float:
    x = _convert(v, 0.0, where)
    if not 0.0 <= x <= 1.0:
        raise ValueError(f"{where}: must be within 0..1")
    return x


def _deep_merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _deep_merge(dict(out[k]), v)
        else:
            out[k] = v
    return out


def builtin_names() -> list[str]:
    """Names usable as builtin:NAME."""
    root = importlib.resources.files("sitl_mock") / "scenarios"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def _read_builtin(name: str, seen: tuple[str, ...] = ()) -> dict[str, Any]:
    if name in seen:
        raise ScenarioError(f"builtin:{name}: extends loop {' -> '.join((*seen, name))}")
    res = importlib.resources.files("sitl_mock") / "scenarios" / f"{name}.toml"
    if not res.is_file():
        raise ScenarioError(f"builtin:{name}: no such built-in scenario (have: {', '.join(builtin_names())})")
    return _resolve(tomllib.loads(res.read_text(encoding="utf-8")), f"builtin:{name}", (*seen, name))


def _resolve(data: dict[str, Any], where: str, seen: tuple[str, ...] = ()) -> dict[str, Any]:
    base_name = data.get("extends")
    if base_name is None:
        return data
    if not isinstance(base_name, str):
        raise ScenarioError(f"{where}: extends must be a built-in scenario name")
    merged = _deep_merge(_read_builtin(base_name, seen), {k: v for k, v in data.items() if k != "extends"})
    return merged


def load_scenario(source: str | Path | Scenario | None) -> Scenario:
    """A Scenario from None (defaults), a TOML path, or builtin:NAME."""
    if source is None:
        return Scenario()
    if isinstance(source, Scenario):
        return source
    text = str(source)
    if text.startswith("builtin:"):
        name = text.split(":", 1)[1]
        return from_dict(_read_builtin(name), f"builtin:{name}")
    path = Path(text)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such scenario file") from None
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{path}: invalid TOML: {e}") from None
    except OSError as e:
        raise ScenarioError(f"{path}: cannot read: {e.strerror}") from None
    sc = from_dict(_resolve(raw, str(path)), path.stem)
    if sc.signing_key_file is not None and not Path(sc.signing_key_file).expanduser().is_absolute():
        sc.signing_key_file = str(path.parent / sc.signing_key_file)
    elif sc.signing_key_file is not None:
        sc.signing_key_file = str(Path(sc.signing_key_file).expanduser())
    return sc


def rng_for(seed: int, sysid: int, purpose: str) -> random.Random:
    """A deterministic RNG per (seed, vehicle, purpose): e.g. 'faults', 'up:0', 'down:1'."""
    return random.Random(f"sitl_mock:{seed}:{sysid}:{purpose}")
