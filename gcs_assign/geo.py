"""Local east/north metres about a mission origin (ENU tangent plane), and plane geometry.

`LocalFrame.to_en` is the exact WGS84 geodetic -> ECEF -> ENU rotation about the origin, keeping
the east and north components of points on the ellipsoid surface; `to_latlon` inverts it by a
few fixed-point steps. A naive equirectangular "flat earth" (north = M*dlat, east = N*cos(lat0)*dlon)
is off by ~3 m at 5 km at the CMAC latitude; the tangent plane keeps distances between any two
points within 5 km of the origin within a few millimetres of the 3-D chord (tests/test_est_geo.py).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)

Point = tuple[float, float]


@dataclass(frozen=True, slots=True)
class LocalFrame:
    """Local tangent plane about (lat0, lon0) in degrees: x = east metres, y = north metres.

    Points are taken on the WGS84 ellipsoid surface (height 0); altitude is carried separately.
    """

    lat0: float
    lon0: float
    _k: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (isinstance(self.lat0, int | float) and math.isfinite(self.lat0) and -89.0 <= self.lat0 <= 89.0):
            raise ValueError(f"origin latitude out of range: {self.lat0}")
        if not (isinstance(self.lon0, int | float) and math.isfinite(self.lon0) and -180.0 <= self.lon0 <= 180.0):
            raise ValueError(f"origin longitude out of range: {self.lon0}")
        p, lam = math.radians(self.lat0), math.radians(self.lon0)
        sp, cp, sl, cl = math.sin(p), math.cos(p), math.sin(lam), math.cos(lam)
        w = 1.0 - WGS84_E2 * sp * sp
        n = WGS84_A / math.sqrt(w)
        m = WGS84_A * (1.0 - WGS84_E2) / (w * math.sqrt(w))
        x0, y0, z0 = _ecef(p, lam)
        object.__setattr__(self, "_k", (sp, cp, sl, cl, x0, y0, z0, m, n * cp))

    def to_en(self, lat: float, lon: float) -> Point:
        """Latitude/longitude (degrees) -> (east, north) metres from the origin."""
        sp, cp, sl, cl, x0, y0, z0, _, _ = self._k
        x, y, z = _ecef(math.radians(lat), math.radians(lon))
        dx, dy, dz = x - x0, y - y0, z - z0
        east = -sl * dx + cl * dy
        north = -sp * cl * dx - sp * sl * dy + cp * dz
        return east, north

    def to_latlon(self, east: float, north: float) -> Point:
        """(east, north) metres from the origin -> latitude/longitude in degrees (inverse of to_en)."""
        _, _, _, _, _, _, _, m, ncp = self._k
        lat = math.radians(self.lat0) + north / m
        lon = math.radians(self.lon0) + east / ncp
        for _ in range(10):
            e, n = self.to_en(math.degrees(lat), math.degrees(lon))
            de, dn = east - e, north - n
            lat += dn / m
            lon += de / ncp
            if abs(de) < 1e-7 and abs(dn) < 1e-7:
                break
        return math.degrees(lat), (math.degrees(lon) + 180.0) % 360.0 - 180.0


def _ecef(p: float, lam: float) -> tuple[float, float, float]:
    sp, cp = math.sin(p), math.cos(p)
    n = WGS84_A / math.sqrt(1.0 - WGS84_E2 * sp * sp)
    return n * cp * math.cos(lam), n * cp * math.sin(lam), n * (1.0 - WGS84_E2) * sp


def distance(a: Sequence[float], b: Sequence[float]) -> float:
    """Euclidean distance between two (east, north) points in metres."""
    return math.hypot(a[0] - b[0], a[1] - b[1])


def path_length(points: Sequence[Sequence[float]]) -> float:
    """Sum of the legs between consecutive (east, north) points, metres."""
    return sum(distance(points[i], points[i + 1]) for i in range(len(points) - 1))


def haversine_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Great-circle distance in metres on a sphere of the WGS84 mean radius (for sanity checks)."""
    r = 6371008.8
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dp, dl = p2 - p1, math.radians(lon2 - lon1)
    h = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * r * math.asin(min(1.0, math.sqrt(h)))


def point_in_polygon(p: Sequence[float], poly: Sequence[Sequence[float]]) -> bool:
    """True if p lies inside the simple polygon or on its boundary (even-odd rule)."""
    x, y = p[0], p[1]
    n = len(poly)
    inside = False
    for i in range(n):
        x1, y1 = poly[i][0], poly[i][1]
        x2, y2 = poly[(i + 1) % n][0], poly[(i + 1) % n][1]
        if _dist_point_segment(p, (x1, y1), (x2, y2)) <= 1e-9:
            return True
        if (y1 > y) != (y2 > y):
            xc = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
            if x < xc:
                inside = not inside
    return inside


def _dist_point_segment(p: Sequence[float], a: Sequence[float], b: Sequence[float]) -> float:
    ax, ay, bx, by = a[0], a[1], b[0], b[1]
    dx, dy = bx - ax, by - ay
    ll = dx * dx + dy * dy
    if ll == 0.0:
        return math.hypot(p[0] - ax, p[1] - ay)
    t = max(0.0, min(1.0, ((p[0] - ax) * dx + (p[1] - ay) * dy) / ll))
    return math.hypot(p[0] - (ax + t * dx), p[1] - (ay + t * dy))


def distance_to_polygon(p: Sequence[float], poly: Sequence[Sequence[float]]) -> float:
    """0 inside or on the polygon, else the distance to its nearest edge (metres)."""
    if point_in_polygon(p, poly):
        return 0.0
    n = len(poly)
    return min(_dist_point_segment(p, poly[i], poly[(i + 1) % n]) for i in range(n))


def polygon_area(poly: Sequence[Sequence[float]]) -> float:
    """Signed shoelace area (positive for counter-clockwise vertices), square metres."""
    n = len(poly)
    s = 0.0
    for i in range(n):
        x1, y1 = poly[i][0], poly[i][1]
        x2, y2 = poly[(i + 1) % n][0], poly[(i + 1) % n][1]
        s += x1 * y2 - x2 * y1
    return 0.5 * s
