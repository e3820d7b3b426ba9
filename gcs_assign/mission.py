"""Mission file (TOML): search area and regions, goals, base, vehicles, model reference, link, faults.

`load_mission(path)` validates every field and raises `MissionError` with one line
"FILE: field.path: why (value)"; unknown keys are rejected. `default_mission()` loads the packaged
paper layout (gcs_assign/missions/paper.toml). The file format is described in docs/estimation.md.
"""

from __future__ import annotations

import importlib.resources
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs_assign.estimation.faults import MAV_STATE_NAMES, FaultConfigError, FaultMap
from gcs_assign.geo import LocalFrame, distance_to_polygon, point_in_polygon, polygon_area

PRIORITY_VALUES: dict[str, int] = {"none": 0, "low": 1, "high": 2}
DEFAULT_CAMERA_COMPID = 100  # MAV_COMP_ID_CAMERA
# [streams]: message -> rate in Hz the station asks each vehicle for (docs/estimation.md). HEARTBEAT comes anyway.
# Asked for in this order: the readiness inputs first, so that they are flowing by the time the estimate is ready.
DEFAULT_STREAM_RATES: dict[str, float] = {
    "EKF_STATUS_REPORT": 1.0,
    "GPS_RAW_INT": 1.0,
    "SYS_STATUS": 2.0,
    "BATTERY_STATUS": 1.0,
    "GLOBAL_POSITION_INT": 4.0,
    "MISSION_CURRENT": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
}
STREAM_MESSAGES: tuple[str, ...] = (*DEFAULT_STREAM_RATES, "ATTITUDE", "VFR_HUD", "HOME_POSITION", "STATUSTEXT")
DEFAULT_UNAVAILABLE_STATES: tuple[str, ...] = ("BOOT", "CALIBRATING", "POWEROFF", "FLIGHT_TERMINATION")
Point = tuple[float, float]


class MissionError(Exception):
    """A bad mission file: one line "FILE: field.path: why (value)"."""

    def __init__(self, file: str, field_path: str, why: str, value: Any = None) -> None:
        shown = "" if value is None else f" ({_short(value)})"
        where = f"{field_path}: " if field_path else ""
        super().__init__(f"{file}: {where}{why}{shown}")
        self.file, self.field, self.why, self.value = file, field_path, why, value


def _short(v: Any) -> str:
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


@dataclass(frozen=True)
class Grid:
    """Regular grid of square cells, numbered row-major from the south-west corner."""

    rows: int
    cols: int
    cell_m: float


@dataclass(frozen=True)
class Region:
    """One search region: id 1..q and its polygon in (east, north) metres (counter-clockwise)."""

    id: int
    polygon: tuple[Point, ...]
    frame: LocalFrame = field(compare=False, repr=False)

    @property
    def bbox(self) -> tuple[float, float, float, float]:
        """(min_east, min_north, max_east, max_north) in metres."""
        xs = [p[0] for p in self.polygon]
        ys = [p[1] for p in self.polygon]
        return min(xs), min(ys), max(xs), max(ys)

    @property
    def centroid(self) -> Point:
        """Area centroid in (east, north) metres."""
        a = polygon_area(self.polygon)
        cx = cy = 0.0
        n = len(self.polygon)
        for i in range(n):
            x1, y1 = self.polygon[i]
            x2, y2 = self.polygon[(i + 1) % n]
            c = x1 * y2 - x2 * y1
            cx += (x1 + x2) * c
            cy += (y1 + y2) * c
        return cx / (6 * a), cy / (6 * a)

    def contains(self, east: float, north: float) -> bool:
        """True if the point is inside or on the boundary."""
        return point_in_polygon((east, north), self.polygon)


@dataclass(frozen=True)
class Area:
    """Search area: origin (lat/lon degrees), the regions, and the grid if it was defined as one."""

    origin_lat: float
    origin_lon: float
    regions: tuple[Region, ...]
    grid: Grid | None
    frame: LocalFrame = field(compare=False, repr=False)


@dataclass(frozen=True)
class Goal:
    """Search goal j (1..k): its region and priority; recurring goals come back after recur_after_s."""

    id: int
    region: int
    priority: str
    recurring: bool = False
    recur_after_s: float | None = None
    recur_priority: str | None = None

    @property
    def priority_value(self) -> int:
        """0 = none, 1 = low, 2 = high (eq. 13)."""
        return PRIORITY_VALUES[self.priority]


@dataclass(frozen=True)
class Base:
    """Base / home: position in local metres and lat/lon, and the region it counts as."""

    east_m: float
    north_m: float
    lat: float
    lon: float
    region: int

    @property
    def en(self) -> Point:
        """(east, north) metres."""
        return self.east_m, self.north_m


@dataclass(frozen=True)
class Vehicle:
    """One UAV by MAVLink sysid; index = its position in the mission's vehicle list (0..z-1)."""

    sysid: int
    index: int
    name: str
    capacity_mah: float
    voltage_nominal: float
    cells: int
    internal_resistance_ohm: float
    p_m_w: float
    p_p_w: float
    p_e_w: float
    cruise_speed_mps: float
    reserve: float
    altitude_m: float
    spacing_m: float
    climb_rate_mps: float = 2.5
    descent_rate_mps: float = 1.5
    # The payload camera's MAVLink compid, or None for a vehicle without one (`camera = "none"`): its fault index
    # then comes from the autopilot's health alone. camera_declared is False when the file did not say, and the
    # [faults] table's camera_compids are watched as before.
    camera: int | None = DEFAULT_CAMERA_COMPID
    camera_declared: bool = False

    @property
    def p_uav_w(self) -> float:
        """Eq. 4: p_UAV = p_m + p_p + p_e (watts)."""
        return self.p_m_w + self.p_p_w + self.p_e_w

    @property
    def capacity_as(self) -> float:
        """bc of eq. 5: full capacity in ampere-seconds (mAh * 3.6)."""
        return self.capacity_mah * 3.6


@dataclass(frozen=True)
class ModelRef:
    """The decision model: a policies preset name, or a model file path (resolved, not loaded here)."""

    preset: str | None = None
    model_file: Path | None = None


@dataclass(frozen=True)
class LinkConfig:
    """Link-loss and camera timeouts (station wall-clock seconds) and the unavailable MAV_STATEs."""

    heartbeat_timeout_s: float = 3.5
    camera_timeout_s: float = 5.0
    unavailable_states: tuple[str, ...] = DEFAULT_UNAVAILABLE_STATES

    @property
    def unavailable_state_values(self) -> frozenset[int]:
        """The unavailable states as MAV_STATE integers."""
        return frozenset(MAV_STATE_NAMES[s] for s in self.unavailable_states)


@dataclass(frozen=True)
class StreamConfig:
    """What the station asks each vehicle to send: message name -> Hz; when to ask again (docs/estimation.md)."""

    rates: tuple[tuple[str, float], ...] = tuple(DEFAULT_STREAM_RATES.items())
    stale_after_s: float = 5.0  # a requested message silent this long while heartbeats go on: ask again
    request: bool = True  # false: never ask (a hub such as MAVProxy already does)


@dataclass(frozen=True)
class Mission:
    """A validated mission. Goals are sorted by id, regions by id, vehicles in file order."""

    name: str
    source: str
    area: Area
    base: Base
    goals: tuple[Goal, ...]
    vehicles: tuple[Vehicle, ...]
    model: ModelRef
    link: LinkConfig
    faults: FaultMap
    streams: StreamConfig = field(default_factory=StreamConfig)

    @property
    def k(self) -> int:
        """Number of goals."""
        return len(self.goals)

    @property
    def q(self) -> int:
        """Number of regions."""
        return len(self.area.regions)

    @property
    def z(self) -> int:
        """Number of UAVs."""
        return len(self.vehicles)

    @property
    def frame(self) -> LocalFrame:
        """The local east/north frame about the area origin."""
        return self.area.frame

    @property
    def sysids(self) -> tuple[int, ...]:
        """Vehicle sysids in UAV-index order."""
        return tuple(v.sysid for v in self.vehicles)

    @property
    def initial_priorities(self) -> tuple[int, ...]:
        """Initial goal priorities 0/1/2, goal 1 first."""
        return tuple(g.priority_value for g in self.goals)

    def region(self, region_id: int) -> Region:
        """Region by id 1..q (KeyError if unknown)."""
        if not 1 <= region_id <= len(self.area.regions):
            raise KeyError(region_id)
        return self.area.regions[region_id - 1]

    def goal(self, goal_id: int) -> Goal:
        """Goal by id 1..k (KeyError if unknown)."""
        if not 1 <= goal_id <= len(self.goals):
            raise KeyError(goal_id)
        return self.goals[goal_id - 1]

    def vehicle(self, sysid: int) -> Vehicle:
        """Vehicle by MAVLink sysid (KeyError if not in the mission)."""
        for v in self.vehicles:
            if v.sysid == sysid:
                return v
        raise KeyError(sysid)

    def region_of(self, east: float, north: float) -> tuple[int, bool]:
        """(region id, inside): the region containing the point, else the nearest one and False."""
        return region_of(self.area, east, north)


def region_of(area: Area, east: float, north: float) -> tuple[int, bool]:
    """(region id, inside) for a point in metres; outside every region -> nearest region, False."""
    g = area.grid
    if g is not None:
        col = math.floor(east / g.cell_m)
        row = math.floor(north / g.cell_m)
        if 0 <= col < g.cols and 0 <= row < g.rows:
            return row * g.cols + col + 1, True
        # on the outer east/north edge: still inside the last cell
        col_c = min(max(col, 0), g.cols - 1)
        row_c = min(max(row, 0), g.rows - 1)
        inside = -1e-9 <= east <= g.cols * g.cell_m + 1e-9 and -1e-9 <= north <= g.rows * g.cell_m + 1e-9
        return row_c * g.cols + col_c + 1, inside
    best, best_d = 1, math.inf
    for r in area.regions:
        d = distance_to_polygon((east, north), r.polygon)
        if d == 0.0:
            return r.id, True
        if d < best_d:
            best, best_d = r.id, d
    return best, False


# ----------------------------------------------------------------------------- loading


_VEHICLE_FIELDS: dict[str, tuple[type, float | None, float | None, bool]] = {
    # name: (type, lo, hi, lo_inclusive) ; hi inclusive
    "capacity_mah": (float, 0.0, 1e6, False),
    "voltage_nominal": (float, 0.0, 200.0, False),
    "cells": (int, 1, 14, True),
    "internal_resistance_ohm": (float, 0.0, 10.0, True),
    "p_m_w": (float, 0.0, 1e5, False),
    "p_p_w": (float, 0.0, 1e5, True),
    "p_e_w": (float, 0.0, 1e5, True),
    "cruise_speed_mps": (float, 0.0, 100.0, False),
    "reserve": (float, 0.0, 0.95, True),
    "altitude_m": (float, 0.0, 1000.0, False),
    "spacing_m": (float, 0.0, 10000.0, False),
    "climb_rate_mps": (float, 0.0, 50.0, False),
    "descent_rate_mps": (float, 0.0, 50.0, False),
}
_VEHICLE_OPTIONAL = {"climb_rate_mps": 2.5, "descent_rate_mps": 1.5}


class _Ctx:
    def __init__(self, file: str) -> None:
        self.file = file

    def err(self, path: str, why: str, value: Any = None) -> MissionError:
        return MissionError(self.file, path, why, value)

    def table(
        self, v: Any, path: str, allowed: set[str], required: frozenset[str] | set[str] = frozenset()
    ) -> Mapping[str, Any]:
        if not isinstance(v, Mapping):
            raise self.err(path, "must be a table", v)
        for key in v:
            if key not in allowed:
                raise self.err(_join(path, key), f"unknown key (allowed: {', '.join(sorted(allowed))})", v[key])
        for key in sorted(required):
            if key not in v:
                raise self.err(_join(path, key), "missing")
        return v

    def num(self, v: Any, path: str, lo: float | None = None, hi: float | None = None, lo_incl: bool = True) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.err(path, "must be a number", v)
        x = float(v)
        if not math.isfinite(x):
            raise self.err(path, "must be finite", v)
        if lo is not None and (x < lo or (x == lo and not lo_incl)):
            raise self.err(path, f"must be {'>=' if lo_incl else '>'} {lo:g}", v)
        if hi is not None and x > hi:
            raise self.err(path, f"must be <= {hi:g}", v)
        return x

    def int_(self, v: Any, path: str, lo: int | None = None, hi: int | None = None) -> int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.err(path, "must be an integer", v)
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise self.err(path, f"must be in {lo}..{hi}", v)
        return v

    def str_(self, v: Any, path: str, choices: tuple[str, ...] | None = None) -> str:
        if not isinstance(v, str):
            raise self.err(path, "must be a string", v)
        if choices is not None and v not in choices:
            raise self.err(path, f"must be one of {', '.join(choices)}", v)
        return v

    def bool_(self, v: Any, path: str) -> bool:
        if not isinstance(v, bool):
            raise self.err(path, "must be true or false", v)
        return v


def _join(path: str, key: Any) -> str:
    return f"{path}.{key}" if path else str(key)


def load_mission(path: str | Path) -> Mission:
    """Load and validate a mission TOML file; raises MissionError naming the file and field."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise MissionError(str(p), "", f"cannot read: {exc.strerror or exc}") from None
    return _parse_bytes(data, str(p), base_dir=p.parent)


def default_mission() -> Mission:
    """The built-in paper case-study mission (gcs_assign/missions/paper.toml)."""
    res = importlib.resources.files("gcs_assign").joinpath("missions/paper.toml")
    return _parse_bytes(res.read_bytes(), "paper.toml", base_dir=None)


def parse_mission(text: str, file: str = "<mission>", base_dir: Path | None = None) -> Mission:
    """Validate mission TOML given as text (file names the source in errors)."""
    return _parse_bytes(text.encode("utf-8"), file, base_dir)


def _parse_bytes(data: bytes, file: str, base_dir: Path | None) -> Mission:
    ctx = _Ctx(file)
    try:
        doc = tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise MissionError(file, "", f"not UTF-8 text: {exc.reason}") from None
    except tomllib.TOMLDecodeError as exc:
        raise MissionError(file, "", f"TOML syntax error: {exc}") from None
    top = ctx.table(
        doc,
        "",
        {"name", "area", "base", "goals", "vehicles", "vehicle_defaults", "model", "link", "faults", "streams"},
        {"area", "base", "goals", "vehicles", "model"},
    )
    name = ctx.str_(top.get("name", Path(file).stem), "name")
    area = _parse_area(ctx, top["area"])
    base = _parse_base(ctx, top["base"], area)
    goals = _parse_goals(ctx, top["goals"], area)
    vehicles = _parse_vehicles(ctx, top["vehicles"], top.get("vehicle_defaults", {}))
    model = _parse_model(ctx, top["model"], base_dir)
    link = _parse_link(ctx, top.get("link", {}))
    try:
        faults = FaultMap.from_table(top.get("faults", {}))
    except FaultConfigError as exc:
        raise ctx.err(f"faults.{exc.field}", exc.why, exc.value) from None
    streams = _parse_streams(ctx, top.get("streams", {}))
    return Mission(name, file, area, base, goals, vehicles, model, link, faults, streams)


def _parse_streams(ctx: _Ctx, raw: Any) -> StreamConfig:
    t = ctx.table(raw, "streams", {*STREAM_MESSAGES, "stale_after_s", "request"})
    rates = dict(DEFAULT_STREAM_RATES)
    for key, v in t.items():
        if key in ("stale_after_s", "request"):
            continue
        rates[key] = ctx.num(v, f"streams.{key}", 0.0, 50.0)  # 0: do not ask for it
    stale = ctx.num(t.get("stale_after_s", 5.0), "streams.stale_after_s", 0.0, 3600.0, lo_incl=False)
    request = ctx.bool_(t.get("request", True), "streams.request")
    return StreamConfig(tuple((k, r) for k, r in rates.items() if r > 0), stale, request)


def _camera(ctx: _Ctx, v: Any, path: str) -> int | None:
    if v == "none":
        return None
    if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 255:
        raise ctx.err(path, 'must be "none" or a MAVLink camera compid 1..255', v)
    return v


def _parse_area(ctx: _Ctx, raw: Any) -> Area:
    t = ctx.table(raw, "area", {"origin_lat", "origin_lon", "grid", "regions"}, {"origin_lat", "origin_lon"})
    lat0 = ctx.num(t["origin_lat"], "area.origin_lat", -89.0, 89.0)
    lon0 = ctx.num(t["origin_lon"], "area.origin_lon", -180.0, 180.0)
    frame = LocalFrame(lat0, lon0)
    if ("grid" in t) == ("regions" in t):
        raise ctx.err("area", "give exactly one of [area.grid] or [[area.regions]]")
    regions: list[Region] = []
    grid: Grid | None = None
    if "grid" in t:
        g = ctx.table(t["grid"], "area.grid", {"rows", "cols", "cell_m"}, {"rows", "cols", "cell_m"})
        rows = ctx.int_(g["rows"], "area.grid.rows", 1, 100)
        cols = ctx.int_(g["cols"], "area.grid.cols", 1, 100)
        cell = ctx.num(g["cell_m"], "area.grid.cell_m", 0.0, 100000.0, lo_incl=False)
        grid = Grid(rows, cols, cell)
        for rid in range(1, rows * cols + 1):
            row, col = (rid - 1) // cols, (rid - 1) % cols
            x0, y0, x1, y1 = col * cell, row * cell, (col + 1) * cell, (row + 1) * cell
            regions.append(Region(rid, ((x0, y0), (x1, y0), (x1, y1), (x0, y1)), frame))
    else:
        raw_regions = t["regions"]
        if not isinstance(raw_regions, list) or not raw_regions:
            raise ctx.err("area.regions", "must be a non-empty array of tables", raw_regions)
        seen: dict[int, int] = {}
        for i, rr in enumerate(raw_regions):
            path = f"area.regions[{i}]"
            r = ctx.table(rr, path, {"id", "polygon", "latlon"}, {"id"})
            rid = ctx.int_(r["id"], f"{path}.id", 1, 10000)
            if rid in seen:
                raise ctx.err(f"{path}.id", f"duplicate region id (also area.regions[{seen[rid]}])", rid)
            seen[rid] = i
            if ("polygon" in r) == ("latlon" in r):
                raise ctx.err(path, "give exactly one of polygon = [[east, north], ...] or latlon = [[lat, lon], ...]")
            key = "polygon" if "polygon" in r else "latlon"
            pts = _parse_points(ctx, r[key], f"{path}.{key}")
            if key == "latlon":
                for j, (la, lo) in enumerate(pts):
                    ctx.num(la, f"{path}.latlon[{j}][0]", -90.0, 90.0)
                    ctx.num(lo, f"{path}.latlon[{j}][1]", -180.0, 180.0)
                pts = [frame.to_en(la, lo) for la, lo in pts]
            if _self_intersects(pts):
                raise ctx.err(f"{path}.{key}", "polygon edges cross each other", r[key])
            signed = polygon_area(pts)
            if abs(signed) < 1.0:
                raise ctx.err(f"{path}.{key}", "polygon has (nearly) zero area", r[key])
            if signed < 0:
                pts = pts[::-1]
            regions.append(Region(rid, tuple((float(x), float(y)) for x, y in pts), frame))
        ids = sorted(seen)
        if ids != list(range(1, len(ids) + 1)):
            raise ctx.err("area.regions", "region ids must be exactly 1..q", ids)
        regions.sort(key=lambda rg: rg.id)
    return Area(lat0, lon0, tuple(regions), grid, frame)


def _parse_points(ctx: _Ctx, raw: Any, path: str) -> list[tuple[float, float]]:
    if not isinstance(raw, list) or len(raw) < 3:
        raise ctx.err(path, "must be a list of at least 3 [x, y] pairs", raw)
    pts = []
    for j, pt in enumerate(raw):
        if not isinstance(pt, list) or len(pt) != 2:
            raise ctx.err(f"{path}[{j}]", "must be a [x, y] pair", pt)
        pts.append((ctx.num(pt[0], f"{path}[{j}][0]"), ctx.num(pt[1], f"{path}[{j}][1]")))
    return pts


def _self_intersects(pts: list[tuple[float, float]]) -> bool:
    n = len(pts)

    def cross(o: Point, a: Point, b: Point) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    for i in range(n):
        a, b = pts[i], pts[(i + 1) % n]
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue  # adjacent through the closing edge
            c, d = pts[j], pts[(j + 1) % n]
            if cross(c, d, a) * cross(c, d, b) < 0 and cross(a, b, c) * cross(a, b, d) < 0:
                return True
    return False


def _parse_base(ctx: _Ctx, raw: Any, area: Area) -> Base:
    t = ctx.table(raw, "base", {"east_m", "north_m", "lat", "lon", "region"})
    has_en = "east_m" in t or "north_m" in t
    has_ll = "lat" in t or "lon" in t
    if has_en == has_ll:
        raise ctx.err("base", "give either east_m and north_m, or lat and lon")
    if has_en:
        for key in ("east_m", "north_m"):
            if key not in t:
                raise ctx.err(f"base.{key}", "missing")
        e = ctx.num(t["east_m"], "base.east_m", -1e5, 1e5)
        n = ctx.num(t["north_m"], "base.north_m", -1e5, 1e5)
        lat, lon = area.frame.to_latlon(e, n)
    else:
        for key in ("lat", "lon"):
            if key not in t:
                raise ctx.err(f"base.{key}", "missing")
        lat = ctx.num(t["lat"], "base.lat", -90.0, 90.0)
        lon = ctx.num(t["lon"], "base.lon", -180.0, 180.0)
        e, n = area.frame.to_en(lat, lon)
        if math.hypot(e, n) > 1e5:
            raise ctx.err("base", "more than 100 km from the area origin", (lat, lon))
    found, inside = region_of(area, e, n)
    if "region" in t:
        rid = ctx.int_(t["region"], "base.region", 1, len(area.regions))
        if inside and not area.regions[rid - 1].contains(e, n):
            raise ctx.err("base.region", f"the base position lies in region {found}, not this one", rid)
    else:
        rid = found
    return Base(e, n, lat, lon, rid)


def _parse_goals(ctx: _Ctx, raw: Any, area: Area) -> tuple[Goal, ...]:
    if not isinstance(raw, list) or not raw:
        raise ctx.err("goals", "must be a non-empty array of tables ([[goals]])", raw)
    goals: dict[int, Goal] = {}
    prios = tuple(PRIORITY_VALUES)
    for i, gr in enumerate(raw):
        path = f"goals[{i}]"
        t = ctx.table(
            gr,
            path,
            {"id", "region", "priority", "recurring", "recur_after_s", "recur_priority"},
            {"id", "region", "priority"},
        )
        gid = ctx.int_(t["id"], f"{path}.id", 1, 1000)
        if gid in goals:
            raise ctx.err(f"{path}.id", "duplicate goal id", gid)
        region = ctx.int_(t["region"], f"{path}.region", 1, None)
        if region > len(area.regions):
            raise ctx.err(f"{path}.region", f"no such region (the area has regions 1..{len(area.regions)})", region)
        prio = ctx.str_(t["priority"], f"{path}.priority", prios)
        recurring = ctx.bool_(t.get("recurring", False), f"{path}.recurring")
        after = prio_r = None
        if recurring:
            after = ctx.num(t.get("recur_after_s", 0.0), f"{path}.recur_after_s", 0.0, 1e7)
            prio_r = ctx.str_(t.get("recur_priority", prio), f"{path}.recur_priority", ("low", "high"))
        else:
            for key in ("recur_after_s", "recur_priority"):
                if key in t:
                    raise ctx.err(f"{path}.{key}", "only allowed with recurring = true", t[key])
        goals[gid] = Goal(gid, region, prio, recurring, after, prio_r)
    ids = sorted(goals)
    if ids != list(range(1, len(ids) + 1)):
        raise ctx.err("goals", "goal ids must be exactly 1..k", ids)
    return tuple(goals[i] for i in ids)


def _parse_vehicles(ctx: _Ctx, raw: Any, defaults_raw: Any) -> tuple[Vehicle, ...]:
    allowed = set(_VEHICLE_FIELDS) | {"camera"}
    defaults = ctx.table(defaults_raw, "vehicle_defaults", allowed)
    dvals: dict[str, Any] = {
        k: _vehicle_field(ctx, k, v, f"vehicle_defaults.{k}") for k, v in defaults.items() if k != "camera"
    }
    if "camera" in defaults:
        dvals["camera"] = _camera(ctx, defaults["camera"], "vehicle_defaults.camera")
        dvals["camera_declared"] = True
    if not isinstance(raw, list) or not raw:
        raise ctx.err("vehicles", "must be a non-empty array of tables ([[vehicles]])", raw)
    out: list[Vehicle] = []
    seen: dict[int, int] = {}
    for i, vr in enumerate(raw):
        path = f"vehicles[{i}]"
        t = ctx.table(vr, path, allowed | {"sysid", "name"}, {"sysid"})
        sysid = ctx.int_(t["sysid"], f"{path}.sysid", 1, 255)
        if sysid in seen:
            raise ctx.err(f"{path}.sysid", f"duplicate sysid (also vehicles[{seen[sysid]}])", sysid)
        seen[sysid] = i
        name = ctx.str_(t.get("name", f"uav{sysid}"), f"{path}.name")
        vals = dict(_VEHICLE_OPTIONAL)
        vals.update(dvals)
        for k, v in t.items():
            if k in _VEHICLE_FIELDS:
                vals[k] = _vehicle_field(ctx, k, v, f"{path}.{k}")
        if "camera" in t:
            vals["camera"] = _camera(ctx, t["camera"], f"{path}.camera")
            vals["camera_declared"] = True
        for k in _VEHICLE_FIELDS:
            if k not in vals:
                raise ctx.err(f"{path}.{k}", "missing (set it here or in [vehicle_defaults])")
        per_cell = vals["voltage_nominal"] / vals["cells"]
        if not 2.5 <= per_cell <= 4.5:
            raise ctx.err(
                f"{path}.voltage_nominal",
                f"{per_cell:.2f} V per cell with cells = {vals['cells']} is not a lithium cell (2.5..4.5 V)",
                vals["voltage_nominal"],
            )
        out.append(Vehicle(sysid=sysid, index=i, name=name, **vals))
    return tuple(out)


def _vehicle_field(ctx: _Ctx, key: str, v: Any, path: str) -> float | int:
    typ, lo, hi, lo_incl = _VEHICLE_FIELDS[key]
    if typ is int:
        return ctx.int_(v, path, int(lo), int(hi))
    return ctx.num(v, path, lo, hi, lo_incl)


def _parse_model(ctx: _Ctx, raw: Any, base_dir: Path | None) -> ModelRef:
    t = ctx.table(raw, "model", {"preset", "model_file"})
    if ("preset" in t) == ("model_file" in t):
        raise ctx.err("model", 'give exactly one of preset = "NAME" or model_file = "PATH"')
    if "preset" in t:
        preset = ctx.str_(t["preset"], "model.preset")
        if not preset or not preset.replace("_", "").replace("-", "").isalnum():
            raise ctx.err("model.preset", "must be a simple name such as paper", preset)
        return ModelRef(preset=preset)
    mf = ctx.str_(t["model_file"], "model.model_file")
    if not mf:
        raise ctx.err("model.model_file", "must not be empty", mf)
    mp = Path(mf)
    if not mp.is_absolute() and base_dir is not None:
        mp = base_dir / mp
    return ModelRef(model_file=mp)


def _parse_link(ctx: _Ctx, raw: Any) -> LinkConfig:
    t = ctx.table(raw, "link", {"heartbeat_timeout_s", "camera_timeout_s", "unavailable_states"})
    hb = ctx.num(t.get("heartbeat_timeout_s", 3.5), "link.heartbeat_timeout_s", 0.0, 3600.0, lo_incl=False)
    cam = ctx.num(t.get("camera_timeout_s", 5.0), "link.camera_timeout_s", 0.0, 3600.0, lo_incl=False)
    states_raw = t.get("unavailable_states", list(DEFAULT_UNAVAILABLE_STATES))
    if not isinstance(states_raw, list):
        raise ctx.err("link.unavailable_states", "must be a list of MAV_STATE names", states_raw)
    states = []
    for i, s in enumerate(states_raw):
        name = ctx.str_(s, f"link.unavailable_states[{i}]").upper().removeprefix("MAV_STATE_")
        if name not in MAV_STATE_NAMES:
            raise ctx.err(
                f"link.unavailable_states[{i}]", f"unknown MAV_STATE (one of {', '.join(MAV_STATE_NAMES)})", s
            )
        states.append(name)
    return LinkConfig(hb, cam, tuple(states))
