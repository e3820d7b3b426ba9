"""Local ENU frame accuracy, plane geometry helpers, and the lawnmower sweep."""

from __future__ import annotations

import math
import random

import pytest

from gcs_assign.geo import (
    WGS84_A,
    WGS84_E2,
    LocalFrame,
    distance,
    distance_to_polygon,
    haversine_m,
    path_length,
    point_in_polygon,
)
from gcs_assign.mission import default_mission
from gcs_assign.sweep import lanes, lawnmower, sweep_length_m, sweep_path_en, sweep_variants

CMAC = (-35.363261, 149.165230)


def _ecef(lat: float, lon: float) -> tuple[float, float, float]:
    p, lam = math.radians(lat), math.radians(lon)
    n = WGS84_A / math.sqrt(1 - WGS84_E2 * math.sin(p) ** 2)
    return n * math.cos(p) * math.cos(lam), n * math.cos(p) * math.sin(lam), n * (1 - WGS84_E2) * math.sin(p)


@pytest.mark.parametrize("lat0", [CMAC[0], 0.0, 47.4, 70.0, -80.0])
def test_local_frame_distances_match_the_3d_chord_within_5km(lat0: float) -> None:
    f = LocalFrame(lat0, CMAC[1])
    rnd = random.Random(7)
    worst = 0.0
    for _ in range(300):
        a = (rnd.uniform(-3500, 3500), rnd.uniform(-3500, 3500))
        b = (rnd.uniform(-3500, 3500), rnd.uniform(-3500, 3500))
        la, lb = f.to_latlon(*a), f.to_latlon(*b)
        chord = math.dist(_ecef(*la), _ecef(*lb))
        worst = max(worst, abs(chord - distance(a, b)))
        back = f.to_en(*la)
        assert math.dist(back, a) < 1e-6
    assert worst < 0.5
    assert worst < 0.05  # in fact millimetres


def test_local_frame_known_offsets() -> None:
    f = LocalFrame(*CMAC)
    assert f.to_en(*CMAC) == pytest.approx((0.0, 0.0), abs=1e-9)
    # 0.001 deg of latitude at -35.36: the meridional radius of curvature gives ~110.94 m
    e, n = f.to_en(CMAC[0] + 0.001, CMAC[1])
    assert n == pytest.approx(110.946, abs=0.01) and abs(e) < 1e-6
    e, n = f.to_en(CMAC[0], CMAC[1] + 0.001)
    assert e == pytest.approx(90.887, abs=0.01)  # N * cos(lat) * 1e-3 deg
    lat, lon = f.to_latlon(1000.0, -2000.0)
    assert haversine_m(*CMAC, lat, lon) == pytest.approx(math.hypot(1000, 2000), rel=3e-3)
    with pytest.raises(ValueError):
        LocalFrame(95.0, 0.0)
    with pytest.raises(ValueError):
        LocalFrame(float("nan"), 0.0)


def test_antimeridian_wraps() -> None:
    f = LocalFrame(10.0, 179.999)
    lat, lon = f.to_latlon(500.0, 0.0)
    assert lon < -179.99
    assert f.to_en(lat, lon) == pytest.approx((500.0, 0.0), abs=1e-6)


def test_polygon_helpers() -> None:
    sq = [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)]
    assert point_in_polygon((5, 5), sq) and point_in_polygon((10, 5), sq) and point_in_polygon((0, 0), sq)
    assert not point_in_polygon((10.01, 5), sq)
    assert distance_to_polygon((13.0, 14.0), sq) == pytest.approx(5.0)
    assert distance_to_polygon((5.0, 5.0), sq) == 0.0
    assert path_length([(0, 0), (3, 4), (3, 0)]) == 9.0


def test_cell_sweep_lanes_and_length() -> None:
    m = default_mission()
    r6 = m.region(6)  # east [250, 500], north [250, 500]
    ls = lanes(r6, 50.0)
    assert [round(a[1]) for a, _ in ls] == [275, 325, 375, 425, 475]
    assert all(a[0] == 275.0 and b[0] == 475.0 for a, b in ls)
    # 5 lanes of 200 m + 4 turns of 50 m
    assert sweep_length_m(r6, 50.0) == pytest.approx(1200.0)
    # 60 m spacing: still 5 lanes (250/60 -> 5, 50 m apart), each 250 - 60 = 190 m
    assert sweep_length_m(r6, 60.0) == pytest.approx(5 * 190 + 4 * 50)
    # a spacing wider than the cell: one point in the middle, no length
    assert sweep_variants(r6, 300.0) == [[(375.0, 375.0)]]
    assert sweep_length_m(r6, 300.0) == 0.0


def test_sweep_variants_are_the_four_corners() -> None:
    m = default_mission()
    vs = sweep_variants(m.region(6), 50.0)
    assert len(vs) == 4
    assert {v[0] for v in vs} == {(275.0, 275.0), (475.0, 275.0), (275.0, 475.0), (475.0, 475.0)}
    for v in vs:
        assert path_length(v) == pytest.approx(1200.0)
        assert len(v) == 10
    first = sweep_path_en(m.region(6), 50.0, start=(1000.0, 1000.0))
    assert first[0] == (475.0, 475.0)
    # with an end point the whole start -> sweep -> end is minimised
    start, end = (480.0, 480.0), (480.0, 260.0)
    best = sweep_path_en(m.region(6), 50.0, start=start, end=end)
    cost = distance(start, best[0]) + path_length(best) + distance(best[-1], end)
    assert all(cost <= distance(start, v[0]) + path_length(v) + distance(v[-1], end) + 1e-9 for v in vs)


def test_tall_region_sweeps_north_south() -> None:
    tall = [(0.0, 0.0), (100.0, 0.0), (100.0, 400.0), (0.0, 400.0)]
    ls = lanes(tall, 50.0)
    assert len(ls) == 2 and all(a[0] == b[0] for a, b in ls)
    assert sweep_length_m(tall, 50.0) == pytest.approx(2 * 350 + 50)


def test_triangle_sweep_uses_the_outer_extent() -> None:
    tri = [(0.0, 0.0), (300.0, 0.0), (0.0, 100.0)]
    ls = lanes(tri, 50.0)
    assert ls[0] == ((25.0, 25.0), (200.0, 25.0))
    assert ls[1] == ((25.0, 75.0), (50.0, 75.0))
    assert sweep_length_m(tri, 50.0) == pytest.approx(175 + 50 + 25)


def test_lawnmower_waypoints() -> None:
    m = default_mission()
    wps = lawnmower(m.region(2), 50.0, 30.0, start=(m.base.lat, m.base.lon))
    assert len(wps) == 10 and all(alt == 30.0 for _, _, alt in wps)
    e, n = m.frame.to_en(wps[0][0], wps[0][1])
    assert (e, n) == pytest.approx((275.0, 25.0), abs=1e-6)  # corner nearest the base
    pts = [m.frame.to_en(la, lo) for la, lo, _ in wps]
    assert path_length(pts) == pytest.approx(1200.0, abs=1e-6)
    with pytest.raises(ValueError):
        lawnmower([(0, 0), (10, 0), (0, 10)], 5.0, 30.0)  # polygon without a frame
    wps2 = lawnmower([(0, 0), (100, 0), (100, 100), (0, 100)], 50.0, 20.0, frame=m.frame)
    assert len(wps2) == 4
    with pytest.raises(ValueError):
        lanes(m.region(1), 0.0)
