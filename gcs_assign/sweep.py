"""Boustrophedon ("lawnmower") sweeps over a region, in local metres and as lat/lon/alt waypoints.

Lanes run along the longer side of the region's bounding box (east-west on a tie), `spacing_m`
apart, the first and last lane spacing/2 inside the region, and each lane is trimmed by
spacing/2 at both ends (the camera footprint covers the rest). For a 250 m square cell and 50 m
spacing: 5 lanes of 200 m and 4 turns of 50 m, 1200 m in all. A lane is the outer extent of the
polygon along its line (exact for convex regions; for concave ones the turns may cut across a notch).
There are four orders over the same lanes (first lane south or north / west or east, and their
reverses); `lawnmower` picks the one whose first waypoint is nearest `start`, or, given `end`,
the one that minimises start -> sweep -> end.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

from gcs_assign.geo import LocalFrame, distance, path_length

if TYPE_CHECKING:
    from gcs_assign.mission import Region

Point = tuple[float, float]
Waypoint = tuple[float, float, float]


def _polygon_of(region: Region | Sequence[Sequence[float]]) -> tuple[tuple[Point, ...], LocalFrame | None]:
    poly = getattr(region, "polygon", None)
    if poly is not None:
        return tuple(poly), getattr(region, "frame", None)
    pts = [tuple(map(float, p)) for p in region]  # type: ignore[union-attr]
    if len(pts) < 3 or any(len(p) != 2 for p in pts):
        raise ValueError("region must be a Region or a polygon of at least 3 (east, north) points")
    return tuple((p[0], p[1]) for p in pts), None


def _scan_extent(poly: Sequence[Point], y: float) -> tuple[float, float] | None:
    """Min and max x where the horizontal line at y meets the polygon, or None."""
    xs: list[float] = []
    n = len(poly)
    for i in range(n):
        x1, y1 = poly[i]
        x2, y2 = poly[(i + 1) % n]
        if y1 == y2:
            if y1 == y:
                xs += [x1, x2]
            continue
        lo, hi = (y1, y2) if y1 < y2 else (y2, y1)
        if lo <= y <= hi:
            xs.append(x1 + (y - y1) * (x2 - x1) / (y2 - y1))
    if not xs:
        return None
    return min(xs), max(xs)


def lanes(region: Region | Sequence[Sequence[float]], spacing_m: float) -> list[tuple[Point, Point]]:
    """The sweep lanes, first to last across the region, each as (start, end) in (east, north) metres."""
    if not (isinstance(spacing_m, int | float) and math.isfinite(spacing_m) and spacing_m > 0):
        raise ValueError(f"spacing_m must be a positive number: {spacing_m!r}")
    poly, _ = _polygon_of(region)
    xs = [p[0] for p in poly]
    ys = [p[1] for p in poly]
    width, height = max(xs) - min(xs), max(ys) - min(ys)
    swap = height > width  # lanes run north-south: work in (north, east) coordinates
    work = [(p[1], p[0]) for p in poly] if swap else list(poly)
    wy = [p[1] for p in work]
    y0, y1 = min(wy), max(wy)
    n = max(1, math.ceil((y1 - y0) / spacing_m - 1e-9))
    step = (y1 - y0) / n
    out: list[tuple[Point, Point]] = []
    half = spacing_m / 2.0
    for i in range(n):
        y = y0 + (i + 0.5) * step
        ext = _scan_extent(work, y)
        if ext is None:
            continue
        a, b = ext
        if b - a > spacing_m:
            a, b = a + half, b - half
        else:
            a = b = 0.5 * (a + b)
        p, q = (a, y), (b, y)
        if swap:
            p, q = (p[1], p[0]), (q[1], q[0])
        out.append((p, q))
    return out


def _order(ls: list[tuple[Point, Point]], reverse_lanes: bool, flip_first: bool) -> list[Point]:
    seq = ls[::-1] if reverse_lanes else ls
    pts: list[Point] = []
    for i, (a, b) in enumerate(seq):
        fwd = (i % 2 == 0) != flip_first
        first, second = (a, b) if fwd else (b, a)
        pts.append(first)
        if second != first:
            pts.append(second)
    return pts


def sweep_variants(region: Region | Sequence[Sequence[float]], spacing_m: float) -> list[list[Point]]:
    """The four boustrophedon orders over the region's lanes, as (east, north) waypoint lists."""
    ls = lanes(region, spacing_m)
    if not ls:
        return []
    out: list[list[Point]] = []
    for rev in (False, True):
        for flip in (False, True):
            path = _order(ls, rev, flip)
            if path not in out:
                out.append(path)
    return out


def sweep_length_m(region: Region | Sequence[Sequence[float]], spacing_m: float) -> float:
    """Length of the sweep itself (lanes plus turns), metres; the shortest of the four orders."""
    vs = sweep_variants(region, spacing_m)
    return min(path_length(v) for v in vs) if vs else 0.0


def sweep_path_en(
    region: Region | Sequence[Sequence[float]],
    spacing_m: float,
    start: Sequence[float] | None = None,
    end: Sequence[float] | None = None,
) -> list[Point]:
    """The chosen sweep order in (east, north) metres: nearest entry to `start`, or best start->end."""
    vs = sweep_variants(region, spacing_m)
    if not vs:
        return []
    if start is None and end is None:
        return vs[0]

    if end is None:
        return min(vs, key=lambda v: distance(start, v[0]))  # type: ignore[arg-type]

    def cost(v: list[Point]) -> float:
        c = path_length(v) + distance(v[-1], end)
        return c + (distance(start, v[0]) if start is not None else 0.0)

    return min(vs, key=cost)


def lawnmower(
    region: Region | Sequence[Sequence[float]],
    spacing_m: float,
    altitude_m: float,
    start: Sequence[float] | None = None,
    *,
    end: Sequence[float] | None = None,
    frame: LocalFrame | None = None,
) -> list[Waypoint]:
    """Sweep waypoints (lat, lon, alt): alt is altitude_m above home (MAV_FRAME_GLOBAL_RELATIVE_ALT).

    `start` / `end` are (lat, lon); the sweep enters at the corner nearest `start` (or minimises
    start -> sweep -> end when `end` is given, the order the range check assumes). A plain polygon
    in metres needs `frame`; a mission Region carries its own.
    """
    if not (isinstance(altitude_m, int | float) and math.isfinite(altitude_m)):
        raise ValueError(f"altitude_m must be a finite number: {altitude_m!r}")
    _, own = _polygon_of(region)
    fr = frame or own
    if fr is None:
        raise ValueError("a polygon in metres needs frame= (the mission's LocalFrame)")
    s = fr.to_en(start[0], start[1]) if start is not None else None
    e = fr.to_en(end[0], end[1]) if end is not None else None
    path = sweep_path_en(region, spacing_m, s, e)
    out = []
    for east, north in path:
        lat, lon = fr.to_latlon(east, north)
        out.append((lat, lon, float(altitude_m)))
    return out
