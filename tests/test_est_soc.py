"""SocFilter: OCV curve, convergence on a noisy synthetic discharge, unknown fields, resets, fallbacks."""

from __future__ import annotations

import itertools
import math
import random

import pytest

from gcs_assign.estimation.soc import OCV_CELL_V, OCV_SOC, SocFilter, ocv_cell_v, ocv_slope, soc_from_ocv
from gcs_assign.telemetry import MAV_BATTERY_CHARGE_STATE_CHARGING, BatteryStatus, SysStatus

CAP, CELLS, RINT = 5000.0, 4, 0.02


def bs(
    remaining: float | None = None,
    voltage: float | None = None,
    current: float | None = None,
    consumed: float | None = None,
    battery_id: int | None = 0,
    charge_state: int | None = None,
) -> BatteryStatus:
    return BatteryStatus(
        1, 1, battery_id, voltage, (), current, consumed, None, remaining, None, None, charge_state, None, None
    )


def ss(remaining: float | None = None, voltage: float | None = None, current: float | None = None) -> SysStatus:
    return SysStatus(1, 1, 1, 1, 1, 0, 0, 0, voltage, current, remaining)


def test_ocv_curve_shape() -> None:
    assert OCV_CELL_V[0] == 3.3 and OCV_CELL_V[-1] == 4.2
    assert all(b > a for a, b in itertools.pairwise(OCV_CELL_V))
    assert all(b > a for a, b in itertools.pairwise(OCV_SOC))
    for s in (0.0, 0.03, 0.25, 0.5, 0.77, 1.0):
        assert soc_from_ocv(ocv_cell_v(s)) == pytest.approx(s)
    assert soc_from_ocv(4.35) == 1.0 and soc_from_ocv(3.0) == 0.0
    assert ocv_cell_v(0.5) == pytest.approx(3.81)
    assert ocv_slope(0.45) == pytest.approx((3.81 - 3.77) / 0.1)
    assert ocv_slope(1.0) == pytest.approx((4.20 - 4.09) / 0.1)


def _discharge(
    seed: int,
    *,
    remaining: bool = True,
    voltage: bool = True,
    current: bool = True,
    consumed: bool = True,
    steps: int = 700,
    amps: float = 15.0,
    soc0: float = 0.95,
    ocv_shift: float = 0.0,
) -> tuple[SocFilter, list[float], list[float]]:
    """1 Hz BATTERY_STATUS from a pack drawing `amps` with noise; returns the filter and error traces."""
    rnd = random.Random(seed)
    f = SocFilter(CAP, CELLS, RINT)
    true = soc0
    used = 0.0
    errs, rem_errs = [], []
    for t in range(steps):
        i_true = amps * (1.0 + 0.2 * math.sin(t / 40.0))
        if t:
            true -= i_true / (CAP * 3.6)
            used += i_true / 3.6
        rem = min(100, max(0, round(100 * true + rnd.gauss(0, 3)))) / 100
        v = CELLS * (ocv_cell_v(true) + ocv_shift) - i_true * RINT + rnd.gauss(0, 0.06)
        f.update_battery_status(
            bs(
                remaining=rem if remaining else None,
                voltage=v if voltage else None,
                current=i_true + rnd.gauss(0, 0.3) if current else None,
                consumed=float(round(used)) if consumed else None,
            ),
            float(t),
        )
        if f.soc is not None:
            errs.append(f.soc - true)
        rem_errs.append(rem - true)
    errs.append(f.soc - true)
    return f, errs, rem_errs


def _rms(xs: list[float]) -> float:
    return math.sqrt(sum(x * x for x in xs) / len(xs))


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_converges_on_noisy_discharge(seed: int) -> None:
    f, errs, rem_errs = _discharge(seed)
    assert abs(errs[-1]) < 0.02
    tail = errs[100:]
    assert _rms(tail) < 0.015
    assert _rms(tail) < 0.5 * _rms(rem_errs[100:])  # better than the raw 3 %-noise percentage
    assert 0.0 <= f.soc <= 1.0 and f.variance < 0.03**2


@pytest.mark.parametrize("shift", [0.05, -0.05])
def test_robust_to_a_pack_whose_ocv_curve_differs(shift: float) -> None:
    # the real pack's curve is 50 mV per cell off ours: battery_remaining + coulombs keep it within 2 %
    _, errs, _ = _discharge(7, ocv_shift=shift)
    assert max(abs(e) for e in errs[100:]) < 0.02


def test_current_only_integration_when_consumed_unknown() -> None:
    _f, errs, _ = _discharge(4, consumed=False)
    assert _rms(errs[100:]) < 0.02


def test_voltage_and_current_only_when_remaining_unknown() -> None:
    # battery_remaining -1 and consumed -1 (None): OCV + sag correction + current integration only
    f, errs, _ = _discharge(5, remaining=False, consumed=False)
    assert f.soc is not None
    assert _rms(errs[200:]) < 0.05


def test_remaining_only() -> None:
    _f, errs, _ = _discharge(6, voltage=False, current=False, consumed=False)
    assert _rms(errs[100:]) < 0.03


def test_no_fields_no_estimate() -> None:
    f = SocFilter(CAP, CELLS, RINT)
    for t in range(5):
        f.update_battery_status(bs(), float(t))
    assert f.soc is None and f.variance is None


def test_sag_correction_matters() -> None:
    # true SOC 0.5 at 30 A: the terminal voltage sags 0.6 V; uncorrected it would read ~0.23
    v = CELLS * ocv_cell_v(0.5) - 30.0 * RINT
    f = SocFilter(CAP, CELLS, RINT)
    f.update_battery_status(bs(voltage=v, current=30.0), 0.0)
    assert f.soc == pytest.approx(0.5, abs=0.01)
    assert soc_from_ocv(v / CELLS) < 0.3
    g = SocFilter(CAP, CELLS, RINT)
    g.update_battery_status(bs(voltage=v), 0.0)  # no current known: biased, and weakly weighted
    h = SocFilter(CAP, CELLS, RINT)
    h.update_battery_status(bs(remaining=0.5), 0.0)
    h.update_battery_status(bs(voltage=v), 0.0)
    assert g.variance > f.variance and abs(h.soc - 0.5) < 0.01


def test_clamped_to_unit_interval() -> None:
    f = SocFilter(CAP, CELLS, RINT)
    f.update_battery_status(bs(remaining=0.02, current=100.0), 0.0)
    for t in range(1, 30):
        f.update_battery_status(bs(current=100.0), float(t))
    assert f.soc == 0.0
    g = SocFilter(CAP, CELLS, RINT)
    g.update_battery_status(bs(remaining=0.99, current=-50.0), 0.0)
    for t in range(1, 30):
        g.update_battery_status(bs(current=-50.0), float(t))
    assert g.soc == 1.0


def test_charging_current_raises_soc() -> None:
    f = SocFilter(CAP, CELLS, RINT)
    f.update_battery_status(bs(remaining=0.3, current=-10.0, charge_state=MAV_BATTERY_CHARGE_STATE_CHARGING), 0.0)
    for t in range(1, 181):
        f.update_battery_status(bs(current=-10.0), float(t))
    assert f.soc == pytest.approx(0.3 + 10.0 * 180 / (CAP * 3.6), abs=1e-6)


def test_time_going_backwards_resets() -> None:
    f = SocFilter(CAP, CELLS, RINT)
    f.update_battery_status(bs(remaining=0.6, current=10.0), 100.0)
    f.update_battery_status(bs(current=10.0), 101.0)
    assert f.resets == 0
    f.update_battery_status(bs(remaining=0.97, current=5.0), 3.0)  # reboot / new clock
    assert f.resets == 1 and f.soc == pytest.approx(0.97)
    f.update_battery_status(bs(current=5.0), 4.0)
    assert f.soc == pytest.approx(0.97 - 5.0 / (CAP * 3.6))


def test_consumed_counter_reset_does_not_jump() -> None:
    f = SocFilter(CAP, CELLS, RINT)
    f.update_battery_status(bs(remaining=0.8, consumed=1000.0), 0.0)
    f.update_battery_status(bs(consumed=1050.0), 1.0)
    assert f.soc == pytest.approx(0.8 - 50 / CAP)
    before = f.soc
    f.update_battery_status(bs(consumed=0.0), 2.0)  # counter reset
    assert f.soc == pytest.approx(before)
    f.update_battery_status(bs(consumed=25.0), 3.0)
    assert f.soc == pytest.approx(before - 25 / CAP)


def test_outlier_rejected_then_swap_reinitialises() -> None:
    f = SocFilter(CAP, CELLS, RINT)
    for t in range(20):
        f.update_battery_status(bs(remaining=0.8), float(t))
    f.update_battery_status(bs(remaining=0.1), 20.0)  # one wild value
    assert f.rejected == 1 and f.soc == pytest.approx(0.8, abs=0.01)
    f.update_battery_status(bs(remaining=0.8), 21.0)
    for t in range(22, 25):  # battery swapped for a full one: consistent jump
        f.update_battery_status(bs(remaining=1.0), float(t))
    assert f.soc == pytest.approx(1.0, abs=0.01) and f.resets == 1


def test_sys_status_fallback_and_holdoff() -> None:
    f = SocFilter(CAP, CELLS, RINT)
    f.update_sys_status(ss(remaining=0.7, current=10.0), 0.0)  # no BATTERY_STATUS: used
    assert f.soc == pytest.approx(0.7)
    f.update_battery_status(bs(remaining=0.72), 1.0)
    s_after_bs = f.soc
    f.update_sys_status(ss(remaining=0.2), 2.0)  # BATTERY_STATUS is fresh: ignored
    assert f.soc == s_after_bs and f.rejected == 0
    for t in range(8, 12):  # BATTERY_STATUS silent > 5 s: SYS_STATUS used again
        f.update_sys_status(ss(remaining=0.6), float(t))
    assert f.soc == pytest.approx(0.6, abs=0.05)


def test_only_first_battery_id_is_used() -> None:
    f = SocFilter(CAP, CELLS, RINT)
    f.update_battery_status(bs(remaining=0.5, battery_id=0), 0.0)
    f.update_battery_status(bs(remaining=0.9, battery_id=1), 1.0)
    assert f.soc == pytest.approx(0.5) and f.battery_id == 0


def test_implausible_voltage_is_rejected() -> None:
    f = SocFilter(CAP, CELLS, RINT)
    f.update_battery_status(bs(voltage=3.9), 0.0)  # one cell's worth on a 4S pack
    assert f.soc is None and f.rejected == 1
    f.update_battery_status(bs(voltage=float("nan")), 1.0)
    assert f.rejected == 2
    f.update_battery_status(bs(remaining=0.5), float("nan"))  # bad clock: ignored
    assert f.soc is None


def test_constructor_validates() -> None:
    with pytest.raises(ValueError):
        SocFilter(0.0, 4)
    with pytest.raises(ValueError):
        SocFilter(5000.0, 0)


def test_a_voltage_that_disagrees_with_remaining_is_set_aside_instead_of_flipping_the_soc() -> None:
    # ArduPilot SITL's plain "+" frame: 12.6 V (4.2 V per cell of a 3S pack) while battery_remaining falls
    f = SocFilter(5000, 3, 0.02)
    socs = []
    for i in range(600):
        rem = round(1.0 - i / 1000, 2)
        f.update_battery_status(BatteryStatus(1, 1, 0, 12.6, (12.6,), 10.0, None, None, rem, None, None, None, None,
                                              None), float(i))  # fmt: skip
        socs.append(f.soc)
    jumps = sum(abs(a - b) > 0.05 for a, b in itertools.pairwise(socs))
    assert jumps == 0 and f.resets == 0
    assert not f.voltage_trusted and f.voltage_ignored > 0
    assert abs(socs[-1] - 0.40) < 0.05  # it follows the autopilot's battery_remaining
    # a real swap still re-initialises: battery_remaining jumps to full and the voltage agrees again
    for i in range(600, 620):
        f.update_battery_status(BatteryStatus(1, 1, 0, 12.6, (12.6,), 1.0, None, None, 1.0, None, None, None, None,
                                              None), float(i))  # fmt: skip
    assert f.soc is not None and f.soc > 0.95 and f.voltage_trusted
