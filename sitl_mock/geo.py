"""Flat-earth conversion between lat/lon and local east/north metres about an origin."""

from __future__ import annotations

import math

EARTH_RADIUS_M = 6378137.0


class LocalFrame:
    """East/north metres about (lat0, lon0), equirectangular: exact enough for a few km."""

    __slots__ = ("_m_per_deg_lat", "_m_per_deg_lon", "lat0", "lon0")

    def __init__(self, lat0: float, lon0: float) -> None:
        self.lat0 = lat0
        self.lon0 = lon0
        self._m_per_deg_lat = math.pi * EARTH_RADIUS_M / 180.0
        self._m_per_deg_lon = self._m_per_deg_lat * math.cos(math.radians(lat0))

    def to_latlon(self, east: float, north: float) -> tuple[float, float]:
        """(lat, lon) degrees of a local point."""
        return self.lat0 + north / self._m_per_deg_lat, self.lon0 + east / self._m_per_deg_lon

    def to_local(self, lat: float, lon: float) -> tuple[float, float]:
        """(east, north) metres of a lat/lon point."""
        return (lon - self.lon0) * self._m_per_deg_lon, (lat - self.lat0) * self._m_per_deg_lat
