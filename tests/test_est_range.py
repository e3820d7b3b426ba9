"""Eq. 4-8 with hand-computed numbers for the paper vehicle (5000 mAh, 14.8 V, 295 W, 10 m/s, reserve 0.2)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from gcs_assign.estimation.range import (
    RangeModel,
    feasible,
    flight_time_s,
    goal_distance_m,
    max_flight_duration_s,
    p_uav_w,
    range_flags,
    range_m,
    route_distance_m,
    vertical_equivalent_m,
)
from gcs_assign.mission import default_mission

M = default_mission()
V = M.vehicle(1)
FD_MAX = 5000 * 3.6 * 14.8 / 295  # 903.0508... s
R_PER_SOC = FD_MAX * 10.0  # metres of range per unit of usable SOC
VERT = 30 / 1.5 * 10 + 30 / 2.5 * 10  # descent 20 s + climb 12 s at 10 m/s -> 320 m
# Regions 2 and 5 from the base corner: nearest entry (275, 25) / (25, 275) = sqrt(76250), sweep 1200,
# exit after 5 lanes at the far corner (475, 225) / (225, 475) = sqrt(276250) back to base.
D1 = math.sqrt(76250) + 1200 + math.sqrt(276250) + VERT  # 2321.73 m
D2 = D1
# Region 6: entry (275, 275) = 275*sqrt(2), exit (475, 475) = 475*sqrt(2).
D3 = 275 * math.sqrt(2) + 1200 + 475 * math.sqrt(2) + VERT  # 2580.66 m


def test_eq4_to_eq7_numbers() -> None:
    assert p_uav_w(V) == 295.0
    assert max_flight_duration_s(V) == pytest.approx(903.0508474576271)
    assert flight_time_s(1.0, V) == pytest.approx(0.8 * 903.0508474576271)
    assert flight_time_s(0.5, V) == pytest.approx(0.3 * 903.0508474576271)
    assert range_m(1.0, V) == pytest.approx(7224.406779661017)
    assert range_m(0.5, V) == pytest.approx(2709.152542372881)
    # at or below the reserve nothing is usable; above 1 is clamped; NaN is nothing
    assert flight_time_s(0.2, V) == 0.0 and flight_time_s(0.1, V) == 0.0
    assert flight_time_s(1.3, V) == flight_time_s(1.0, V)
    assert flight_time_s(float("nan"), V) == 0.0


def test_eq8_feasibility() -> None:
    assert feasible(100.0, 100.0) == 1
    assert feasible(99.9, 100.0) == 0


def test_vertical_legs() -> None:
    assert vertical_equivalent_m(V, airborne=False) == pytest.approx(VERT)
    assert vertical_equivalent_m(V, airborne=True) == pytest.approx(200.0)


def test_goal_distances_from_base() -> None:
    assert round(D1, 3) == 2321.729 and round(D3, 3) == 2580.660
    assert goal_distance_m(1, (0.0, 0.0), M, V) == pytest.approx(D1)
    assert goal_distance_m(2, (0.0, 0.0), M, V) == pytest.approx(D2)
    assert goal_distance_m(3, (0.0, 0.0), M, V) == pytest.approx(D3)


def test_goal_distance_airborne_inside_the_region() -> None:
    # At (300, 300) in region 6 and airborne: best order enters at (475, 475) (247.49 m), sweeps
    # 1200 m and leaves at (275, 275), 388.91 m from base; plus the 200 m descent equivalent.
    expect = math.hypot(175, 175) + 1200 + 275 * math.sqrt(2) + 200
    assert goal_distance_m(3, (300.0, 300.0), M, V, airborne=True) == pytest.approx(expect)
    # entering at the nearest corner (275, 275) would cost more: the exit is then the far corner
    worse = math.hypot(25, 25) + 1200 + 475 * math.sqrt(2) + 200
    assert worse > expect


def test_route_distance_picks_the_minimum() -> None:
    variants = [[(0.0, 0.0), (10.0, 0.0)], [(10.0, 0.0), (0.0, 0.0)]]
    d, i = route_distance_m((12.0, 0.0), variants, (-3.0, 0.0))
    assert d == pytest.approx(2 + 10 + 3) and i == 1
    d, i = route_distance_m((-5.0, 0.0), variants, (20.0, 0.0))
    assert d == pytest.approx(5 + 10 + 10) and i == 0


@pytest.mark.parametrize(
    ("soc", "flags"),
    [
        (1.0, (1, 1, 1)),
        (0.5, (1, 1, 1)),  # r = 2709.15 >= 2580.66
        (0.47, (1, 1, 0)),  # r = 0.27 * 9030.5 = 2438.24: goals 1, 2 (2321.73) yes, goal 3 no
        (0.45, (0, 0, 0)),  # r = 2257.63 < 2321.73
        (0.2, (0, 0, 0)),
    ],
)
def test_range_flags_from_base(soc: float, flags: tuple[int, ...]) -> None:
    assert range_flags(soc, (0.0, 0.0), M, V) == flags


def test_range_flag_thresholds_are_exact() -> None:
    soc_edge = 0.2 + D1 / R_PER_SOC  # r == d1 exactly
    assert range_flags(soc_edge + 1e-9, (0.0, 0.0), M, V)[0] == 1
    assert range_flags(soc_edge - 1e-6, (0.0, 0.0), M, V)[0] == 0


def test_unknown_inputs_give_no_flags() -> None:
    assert range_flags(None, (0.0, 0.0), M, V) == (0, 0, 0)
    assert range_flags(0.9, None, M, V) == (0, 0, 0)
    assert range_flags(float("nan"), (0.0, 0.0), M, V) == (0, 0, 0)


def test_reserve_and_speed_change_the_range() -> None:
    v2 = dataclasses.replace(V, reserve=0.4, cruise_speed_mps=5.0)
    model = RangeModel(M, v2)
    assert range_m(1.0, v2) == pytest.approx(0.6 * FD_MAX * 5.0)
    # slower cruise also makes the vertical legs cheaper in distance: 32 s at 5 m/s
    assert model.goal_distance_m(1, (0.0, 0.0)) == pytest.approx(D1 - VERT + 160.0)
    assert model.sweep_length_m(3) == pytest.approx(1200.0)
