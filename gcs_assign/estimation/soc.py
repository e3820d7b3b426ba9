"""Battery state of charge: a one-state Kalman filter (filterpy) over SOC in [0, 1].

Predict: coulomb counting. The consumed-charge counter of BATTERY_STATUS (current_consumed, mAh) is
used when present (its deltas need no clock); otherwise current (A) times dt. Positive current
discharges; a negative current is taken as charging and raises the SOC.
Update 1: the autopilot's battery_remaining (R = 0.03^2 + 0.01^2/12, the last term the 1 % quantisation).
Update 2: the loaded pack voltage corrected for sag, V_oc = V + I * R_int, per cell through the
inverse of a LiPo open-circuit-voltage curve (OCV_CELL_V below). Its R is (sigma_V / slope)^2 with
sigma_V = 0.05 V per cell (curve mismatch between packs, temperature, ageing; 0.15 V if the current
is unknown, so no sag correction is possible), never below 0.08^2: the voltage is the weaker
measurement, and carries the most weight where the OCV curve is steep (near full and near empty).
SYS_STATUS's battery fields are used only when no BATTERY_STATUS arrived for `holdoff_s`.
Without any coulomb input (no current, no consumed) the process noise rises to
`no_input_var_per_s` so the estimate follows battery_remaining / voltage instead of lagging.
Outliers beyond `gate_sigma` are rejected and counted; `gate_count` rejections in a row
re-initialise from the measurement (a battery swap). Time going backwards, or the consumed
counter going down, resets the filter.
The two measurements of one BATTERY_STATUS are gated in sequence (the voltage against the posterior
after battery_remaining); when both pass and the intermediate estimate needs no clamping they go into
one filterpy update with a 2-row H and diagonal R, which is the same posterior as the two scalar
updates in a row (up to float rounding), otherwise they are applied one after the other.
Disagreeing sources: when the voltage's SOC and battery_remaining of the same message differ by more than
`disagree` (0.3) for `disagree_count` (5) messages in a row (ArduPilot SITL's plain frame holds 12.6 V while
battery_remaining falls), the voltage is set aside (`voltage_trusted` False, `voltage_ignored` counts) until
they agree again for `agree_count` (10) messages (a trust that flipped per message would make the estimate
jump between the two equilibria); and a run of gated-out voltages never re-initialises the filter
while battery_remaining is arriving. So the estimate follows the autopilot's own figure instead of flipping
between the two.
"""

from __future__ import annotations

import bisect
import math

import numpy as np
from filterpy.kalman import KalmanFilter

from gcs_assign.telemetry import BatteryStatus, SysStatus

# LiPo open-circuit voltage per cell against SOC, piecewise linear between these points.
OCV_SOC: tuple[float, ...] = (0.00, 0.05, 0.10, 0.20, 0.30, 0.40, 0.50, 0.60, 0.70, 0.80, 0.90, 1.00)
OCV_CELL_V: tuple[float, ...] = (3.30, 3.50, 3.60, 3.68, 3.73, 3.77, 3.81, 3.86, 3.92, 4.00, 4.09, 4.20)


_H2 = np.ones((2, 1))  # two direct measurements of the one state


def _inv_small(s: np.ndarray) -> np.ndarray:
    """Inverse of the innovation covariance (filterpy's `KalmanFilter.inv` hook) without the LAPACK call: for
    1x1 its reciprocal, exactly what numpy.linalg.inv returns; for the 2x2 of a fused update the adjugate over
    the determinant (S = p + diag(r) is symmetric positive definite)."""
    if s.shape == (1, 1):
        return 1.0 / s
    if s.shape == (2, 2):
        a, b, c, d = s[0, 0], s[0, 1], s[1, 0], s[1, 1]
        det = a * d - b * c
        return np.array([[d / det, -b / det], [-c / det, a / det]])
    return np.linalg.inv(s)


def _interp(x: float, xp: tuple[float, ...], fp: tuple[float, ...]) -> float:
    """numpy.interp for one point, in plain floats: the same case order and the same arithmetic
    (slope * (x - xp[j]) + fp[j]), so the same result to the bit, at a fraction of the call overhead."""
    x = float(x)
    if x != x:
        return x
    if x < xp[0]:
        return fp[0]
    if x > xp[-1]:
        return fp[-1]
    j = bisect.bisect_right(xp, x) - 1
    if j == len(xp) - 1 or xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    return slope * (x - xp[j]) + fp[j]


def ocv_cell_v(soc: float) -> float:
    """Open-circuit voltage of one LiPo cell at this SOC (clamped to 0..1), volts."""
    return _interp(min(1.0, max(0.0, soc)), OCV_SOC, OCV_CELL_V)


def soc_from_ocv(v_cell: float) -> float:
    """Inverse OCV curve: SOC 0..1 for an open-circuit cell voltage (clamped at 3.3 / 4.2 V)."""
    return _interp(v_cell, OCV_CELL_V, OCV_SOC)


def ocv_slope(soc: float) -> float:
    """dV/dSOC of the OCV curve at this SOC, volts per unit SOC (segment slope)."""
    s = min(1.0, max(0.0, soc))
    i = bisect.bisect_right(OCV_SOC, s) - 1
    i = min(max(i, 0), len(OCV_SOC) - 2)
    return (OCV_CELL_V[i + 1] - OCV_CELL_V[i]) / (OCV_SOC[i + 1] - OCV_SOC[i])


class SocFilter:
    """SOC estimate for one battery pack; feed readings with a monotonic time t (seconds)."""

    def __init__(
        self,
        capacity_mah: float,
        cells: int,
        internal_resistance_ohm: float = 0.0,
        *,
        remaining_sigma: float = 0.03,
        voltage_sigma_cell: float = 0.05,
        voltage_sigma_no_current: float = 0.15,
        voltage_min_sigma: float = 0.08,
        current_rel_sigma: float = 0.05,
        drift_var_per_s: float = 4e-7,
        no_input_var_per_s: float = 1e-5,
        max_gap_s: float = 30.0,
        holdoff_s: float = 5.0,
        gate_sigma: float = 5.0,
        gate_count: int = 3,
        disagree: float = 0.3,
        disagree_count: int = 5,
        agree_count: int = 10,
    ) -> None:
        if not (capacity_mah > 0 and cells >= 1 and internal_resistance_ohm >= 0):
            raise ValueError("capacity_mah > 0, cells >= 1 and internal_resistance_ohm >= 0 are required")
        self.capacity_mah = float(capacity_mah)
        self.cells = int(cells)
        self.r_int = float(internal_resistance_ohm)
        self.remaining_var = remaining_sigma**2 + 0.01**2 / 12.0
        self.v_sigma = voltage_sigma_cell
        self.v_sigma_nc = voltage_sigma_no_current
        self.v_min_var = voltage_min_sigma**2
        self.cur_rel = current_rel_sigma
        self.drift = drift_var_per_s
        self.no_input_var = no_input_var_per_s
        self.max_gap_s = max_gap_s
        self.holdoff_s = holdoff_s
        self.gate2 = gate_sigma**2
        self.gate_count = gate_count
        self.disagree = disagree
        self.disagree_count = disagree_count
        self.agree_count = agree_count
        self.voltage_trusted = True
        self.voltage_ignored = 0
        self._disagree_run = 0
        self._agree_run = 0
        self._remaining_t: float | None = None  # time of the last valid battery_remaining
        self.rejected = 0
        self.resets = 0
        self.battery_id: int | None = None
        kf = KalmanFilter(dim_x=1, dim_z=1)
        kf.F = np.eye(1)
        kf.H = np.eye(1)
        kf.B = np.eye(1)
        kf.inv = _inv_small
        self._kf = kf
        self._clear()

    def _clear(self) -> None:
        self._init = False
        self._t_last: float | None = None
        self._t_seen: float | None = None
        self._consumed_last: float | None = None
        self._last_bs_t: float | None = None
        self._runs = {"remaining": 0, "voltage": 0}
        self._kf.x = np.zeros((1, 1))
        self._kf.P = np.eye(1)

    # ------------------------------------------------------------------ state

    @property
    def soc(self) -> float | None:
        """Filtered SOC 0..1, or None before the first measurement."""
        return float(self._kf.x[0, 0]) if self._init else None

    @property
    def variance(self) -> float | None:
        """Variance of the SOC estimate, or None before the first measurement."""
        return float(self._kf.P[0, 0]) if self._init else None

    def reset(self) -> None:
        """Forget everything (new battery, vehicle reboot); the next measurement re-initialises."""
        self._clear()
        self.resets += 1

    def rebase_time(self) -> None:
        """The caller switched clocks: forget the last time so no dt spans the two clocks."""
        self._t_last = None
        self._t_seen = None

    # ------------------------------------------------------------------ inputs

    def update_battery_status(self, b: BatteryStatus, t: float) -> None:
        """Fuse one BATTERY_STATUS (only the first battery id seen is used) at time t."""
        if b.battery_id is not None:
            if self.battery_id is None:
                self.battery_id = b.battery_id
            elif b.battery_id != self.battery_id:
                return
        if not self._clock(t):
            return
        self._last_bs_t = t
        self._predict(b.current_a, b.consumed_mah, t)
        use_voltage = self._consistent(b.remaining, b.voltage_v, b.current_a, t)
        if b.remaining is not None and use_voltage and self._measure_both(b):
            return
        if b.remaining is not None:
            self._measure_remaining(b.remaining)
        if use_voltage:
            assert b.voltage_v is not None
            self._measure_voltage(b.voltage_v, b.current_a)

    def update_sys_status(self, s: SysStatus, t: float) -> None:
        """Fuse SYS_STATUS battery fields, only if BATTERY_STATUS has been silent for holdoff_s."""
        if self._last_bs_t is not None and t - self._last_bs_t <= self.holdoff_s and t >= self._last_bs_t:
            return
        if not self._clock(t):
            return
        self._predict(s.current_a, None, t)
        use_voltage = self._consistent(s.remaining, s.voltage_v, s.current_a, t)
        if s.remaining is not None:
            self._measure_remaining(s.remaining)
        if use_voltage:
            assert s.voltage_v is not None
            self._measure_voltage(s.voltage_v, s.current_a)

    def _consistent(self, remaining: float | None, voltage_v: float | None, current_a: float | None, t: float) -> bool:
        """Whether to use this message's voltage: False while it has disagreed with battery_remaining (above)."""
        if remaining is not None and math.isfinite(remaining) and 0.0 <= remaining <= 1.0:
            self._remaining_t = t
        if voltage_v is None:
            return False
        zr = self._voltage_measurement(voltage_v, current_a)
        if zr is not None and remaining is not None and math.isfinite(remaining):
            if abs(zr[0] - remaining) > self.disagree:
                self._disagree_run += 1
                self._agree_run = 0
                if self._disagree_run >= self.disagree_count:
                    self.voltage_trusted = False
            else:
                self._agree_run += 1
                self._disagree_run = 0
                if self._agree_run >= self.agree_count:
                    self.voltage_trusted = True
        if not self.voltage_trusted:
            self.voltage_ignored += 1
            return False
        return True

    def predict_current(self, current_a: float, t: float) -> None:
        """Coulomb-count a current (A, positive = discharge) held since the last input, up to t."""
        if self._clock(t):
            self._predict(current_a, None, t)

    def update_remaining(self, fraction: float) -> None:
        """Measurement update from a remaining-capacity fraction 0..1."""
        self._measure_remaining(fraction)

    def update_voltage(self, voltage_v: float, current_a: float | None) -> None:
        """Measurement update from the loaded pack voltage and current (for the sag correction)."""
        self._measure_voltage(voltage_v, current_a)

    # ------------------------------------------------------------------ internals

    def _clock(self, t: float) -> bool:
        if not math.isfinite(t):
            return False
        if self._t_seen is not None and t < self._t_seen - 1e-6:
            self.reset()
        self._t_seen = t
        return True

    def _predict(self, current_a: float | None, consumed_mah: float | None, t: float) -> None:
        dsoc: float | None = None
        dt = None if self._t_last is None else t - self._t_last
        extra_var = 0.0
        if consumed_mah is not None:
            if self._consumed_last is not None:
                d = consumed_mah - self._consumed_last
                if d < 0 or d > self.capacity_mah:
                    extra_var = 0.1**2  # counter reset or jump: re-baseline, trust coulombs less
                else:
                    dsoc = d / self.capacity_mah
            self._consumed_last = consumed_mah
        elif current_a is not None and dt is not None and 0 < dt <= self.max_gap_s:
            dsoc = current_a * dt / (self.capacity_mah * 3.6)
        if dt is not None and dt > self.max_gap_s:
            extra_var += self.drift * dt * 10.0
        self._t_last = t
        if not self._init:
            return
        dt_ok = max(0.0, min(dt or 0.0, self.max_gap_s))
        q = extra_var + self.drift * dt_ok
        if dsoc is not None:
            q += (self.cur_rel * dsoc) ** 2
        else:
            q += self.no_input_var * dt_ok  # no coulomb input: let the SOC move with the measurements
        if dsoc is None and q == 0.0:
            return
        self._kf.predict(u=np.array([[-(dsoc or 0.0)]]), Q=np.array([[q]]))
        self._clamp()

    def _measure(self, z: float, r: float, which: str) -> None:
        if not self._init:
            self._kf.x = np.array([[z]])
            self._kf.P = np.array([[r]])
            self._init = True
            return
        x, p = float(self._kf.x[0, 0]), float(self._kf.P[0, 0])
        y = z - x
        if y * y > self.gate2 * (p + r):
            self.rejected += 1
            self._runs[which] += 1
            remaining_live = (
                self._remaining_t is not None
                and self._t_seen is not None
                and self._t_seen - self._remaining_t <= self.holdoff_s
            )
            if which == "voltage" and remaining_live:
                return  # the voltage alone never overrules a live battery_remaining (a swap moves both)
            if self._runs[which] >= self.gate_count:
                self._kf.x = np.array([[z]])
                self._kf.P = np.array([[r]])
                self._runs = dict.fromkeys(self._runs, 0)
                self.resets += 1
            return
        self._runs[which] = 0
        # z as a float with H given: filterpy skips reshape_z and its deepcopy of z is trivial (same arithmetic)
        self._kf.update(z, R=np.array([[r]]), H=self._kf.H)
        self._clamp()

    def _measure_both(self, b: BatteryStatus) -> bool:
        """battery_remaining then the voltage of one BATTERY_STATUS in one update, when that changes nothing.

        Returns False, having changed nothing, unless the filter is initialised, both values are valid, both pass
        their gates as they would in sequence (the voltage gated against the posterior after battery_remaining,
        computed here with filterpy's scalar arithmetic) and that intermediate estimate lies in [0, 1] (no clamp
        between the two updates); then one filterpy update with a 2-row H fuses both."""
        fraction = b.remaining
        assert fraction is not None and b.voltage_v is not None
        if not self._init or not (math.isfinite(fraction) and 0.0 <= fraction <= 1.0):
            return False
        volt = self._voltage_measurement(b.voltage_v, b.current_a)
        if volt is None:
            return False
        z1, r1 = fraction, self.remaining_var
        z2, r2 = volt
        x, p = float(self._kf.x[0, 0]), float(self._kf.P[0, 0])
        y1 = z1 - x
        if y1 * y1 > self.gate2 * (p + r1):
            return False
        # the posterior after battery_remaining alone, as KalmanFilter.update computes it for 1x1 matrices
        k = p * (1.0 / (p + r1))
        x1 = x + k * y1
        i_k = 1.0 - k
        p1 = i_k * p * i_k + k * r1 * k
        if not 0.0 <= x1 <= 1.0:
            return False
        y2 = z2 - x1
        if y2 * y2 > self.gate2 * (p1 + r2):
            return False
        self._runs["remaining"] = 0
        self._runs["voltage"] = 0
        self._kf.update(np.array([[z1], [z2]]), R=np.array([[r1, 0.0], [0.0, r2]]), H=_H2)
        self._clamp()
        return True

    def _measure_remaining(self, fraction: float) -> None:
        if not (math.isfinite(fraction) and 0.0 <= fraction <= 1.0):
            self.rejected += 1
            return
        self._measure(fraction, self.remaining_var, "remaining")

    def _voltage_measurement(self, voltage_v: float, current_a: float | None) -> tuple[float, float] | None:
        """(SOC, variance) from the loaded pack voltage, or None if the voltage is not usable."""
        if not math.isfinite(voltage_v) or voltage_v <= 0:
            return None
        if current_a is not None and math.isfinite(current_a):
            v_cell = (voltage_v + current_a * self.r_int) / self.cells
            sigma = self.v_sigma
        else:
            v_cell = voltage_v / self.cells
            sigma = self.v_sigma_nc
        if not 2.5 <= v_cell <= 4.5:
            return None  # not this pack's cell count / chemistry: do not trust it
        z = soc_from_ocv(v_cell)
        return z, max(self.v_min_var, (sigma / ocv_slope(z)) ** 2)

    def _measure_voltage(self, voltage_v: float, current_a: float | None) -> None:
        zr = self._voltage_measurement(voltage_v, current_a)
        if zr is None:
            self.rejected += 1
            return
        self._measure(zr[0], zr[1], "voltage")

    def _clamp(self) -> None:
        x = float(self._kf.x[0, 0])
        if x < 0.0 or x > 1.0:
            self._kf.x = np.array([[min(1.0, max(0.0, x))]])
