"""Battery model: OCV curve, sag under load, coulomb counting, failsafe levels, replacement."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sitl_mock.battery import DEFAULT_OCV_CURVE, Battery, BatteryParams, cell_ocv, load_current


def test_ocv_curve_end_points_and_interpolation() -> None:
    assert cell_ocv(DEFAULT_OCV_CURVE, 0.0) == pytest.approx(3.30)
    assert cell_ocv(DEFAULT_OCV_CURVE, 1.0) == pytest.approx(4.20)
    assert cell_ocv(DEFAULT_OCV_CURVE, 0.45) == pytest.approx((3.80 + 3.84) / 2)
    assert cell_ocv(DEFAULT_OCV_CURVE, -1.0) == pytest.approx(3.30)  # clamped
    assert cell_ocv(DEFAULT_OCV_CURVE, 2.0) == pytest.approx(4.20)


@given(st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_ocv_is_monotone(a: float, b: float) -> None:
    lo, hi = sorted((a, b))
    assert cell_ocv(DEFAULT_OCV_CURVE, lo) <= cell_ocv(DEFAULT_OCV_CURVE, hi)


@given(st.floats(10.0, 20.0), st.floats(0.0, 0.2), st.floats(0.0, 400.0))
def test_load_current_delivers_the_power(ocv: float, r: float, p: float) -> None:
    i = load_current(ocv, r, p)
    assert i >= 0.0
    if ocv * ocv > 4 * r * p:  # within the transferable power the terminals deliver exactly p
        assert (ocv - i * r) * i == pytest.approx(p, rel=1e-9, abs=1e-9)


def test_sag_under_load_and_counters() -> None:
    b = Battery(BatteryParams(cells=4, capacity_mah=5000, r_internal_ohm=0.06), soc=1.0)
    assert b.voltage_v == pytest.approx(16.8)
    b.draw(200.0, 1.0)
    i = load_current(16.8, 0.06, 200.0)
    assert b.current_a == pytest.approx(i)
    assert b.voltage_v < b.ocv()  # sag
    assert b.voltage_v == pytest.approx(b.ocv() - i * 0.06)
    assert b.consumed_mah == pytest.approx(i / 3.6)
    assert b.energy_j == pytest.approx(200.0)
    assert b.soc == pytest.approx(1.0 - i / (5000 * 3.6))


def test_cells_and_time_remaining() -> None:
    b = Battery(BatteryParams(cells=6), soc=0.5)
    b.draw(300.0, 0.1)
    cells = b.cell_voltages_mv()
    assert len(cells) == 6
    assert sum(cells) == pytest.approx(b.voltage_v * 1000, abs=6)
    assert b.time_remaining_s() == int(b.soc * 5000 * 3.6 / b.current_a)
    b.set_idle()
    assert b.time_remaining_s() == 0  # unknown without load


def test_levels_and_replace() -> None:
    p = BatteryParams(low_soc=0.2, critical_soc=0.1)
    assert Battery(p, 0.5).level() == 0
    assert Battery(p, 0.2).level() == 1
    assert Battery(p, 0.05).level() == 2
    b = Battery(p, 0.05)
    b.draw(100, 10)
    b.replace()
    assert (b.soc, b.consumed_mah, b.energy_j, b.current_a) == (1.0, 0.0, 0.0, 0.0)


def test_soc_never_negative() -> None:
    b = Battery(BatteryParams(capacity_mah=1.0), soc=0.01)
    b.draw(500.0, 100.0)
    assert b.soc == 0.0
    assert math.isfinite(b.voltage_v)


@pytest.mark.parametrize(
    "kw",
    [{"cells": 0}, {"capacity_mah": 0}, {"low_soc": 0.1, "critical_soc": 0.2}, {"ocv_curve": ((0.1, 3.3), (1.0, 4.2))}],
)
def test_invalid_params(kw: dict) -> None:
    with pytest.raises(ValueError):
        BatteryParams(**kw)
