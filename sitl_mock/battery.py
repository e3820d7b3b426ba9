"""Battery model: LiPo open-circuit voltage curve, sag under load, coulomb-counted state of charge."""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

#: Per-cell LiPo open-circuit voltage against state of charge (rest voltage, 3.30 V empty, 4.20 V full).
DEFAULT_OCV_CURVE: tuple[tuple[float, float], ...] = (
    (0.00, 3.30),
    (0.05, 3.55),
    (0.10, 3.68),
    (0.20, 3.73),
    (0.30, 3.77),
    (0.40, 3.80),
    (0.50, 3.84),
    (0.60, 3.87),
    (0.70, 3.92),
    (0.80, 3.98),
    (0.90, 4.07),
    (1.00, 4.20),
)


@dataclass(frozen=True)
class BatteryParams:
    """Pack parameters; voltages are per cell, the resistance is the whole pack's."""

    cells: int = 4
    capacity_mah: float = 5000.0
    nominal_cell_v: float = 3.7
    r_internal_ohm: float = 0.06
    ocv_curve: tuple[tuple[float, float], ...] = DEFAULT_OCV_CURVE
    low_soc: float = 0.20
    critical_soc: float = 0.10

    def __post_init__(self) -> None:
        if not 1 <= self.cells <= 14:
            raise ValueError("battery cells must be 1..14")
        if self.capacity_mah <= 0 or self.r_internal_ohm < 0 or self.nominal_cell_v <= 0:
            raise ValueError("battery capacity_mah and nominal_cell_v must be > 0, r_internal_ohm >= 0")
        socs = [p[0] for p in self.ocv_curve]
        if len(socs) < 2 or socs != sorted(socs) or socs[0] != 0.0 or socs[-1] != 1.0:
            raise ValueError("ocv_curve must be ascending in SOC from 0.0 to 1.0")
        if not 0.0 <= self.critical_soc <= self.low_soc <= 1.0:
            raise ValueError("need 0 <= critical_soc <= low_soc <= 1")

    @property
    def nominal_v(self) -> float:
        """Pack nominal voltage (v in the paper's eq. 5)."""
        return self.cells * self.nominal_cell_v

    @property
    def capacity_as(self) -> float:
        """Capacity in ampere-seconds (bc in the paper's eq. 5)."""
        return self.capacity_mah * 3.6


def cell_ocv(curve: tuple[tuple[float, float], ...], soc: float) -> float:
    """Per-cell open-circuit voltage at a state of charge, linear between curve points."""
    soc = min(1.0, max(0.0, soc))
    socs = [p[0] for p in curve]
    i = bisect.bisect_right(socs, soc)
    if i >= len(curve):
        return curve[-1][1]
    (s0, v0), (s1, v1) = curve[i - 1], curve[i]
    return v0 + (v1 - v0) * (soc - s0) / (s1 - s0)


def load_current(ocv: float, r: float, power_w: float) -> float:
    """Current (A) that delivers power_w at the terminals: P = (OCV - I R) I, the smaller root."""
    if power_w <= 0.0:
        return 0.0
    if r <= 0.0:
        return power_w / ocv
    disc = ocv * ocv - 4.0 * r * power_w
    if disc <= 0.0:  # beyond the maximum transferable power: the pack browns out at OCV/2
        return ocv / (2.0 * r)
    return 2.0 * power_w / (ocv + math.sqrt(disc))  # the smaller root, without cancellation


class Battery:
    """One pack's state: SOC falls with the charge drawn (coulomb counting of the load current)."""

    def __init__(self, params: BatteryParams, soc: float = 1.0) -> None:
        self.params = params
        self.soc = min(1.0, max(0.0, soc))
        self.consumed_mah = 0.0
        self.energy_j = 0.0
        self.current_a = 0.0
        self.power_w = 0.0
        self.charging = False

    def ocv(self) -> float:
        """Pack open-circuit voltage now."""
        return self.params.cells * cell_ocv(self.params.ocv_curve, self.soc)

    @property
    def voltage_v(self) -> float:
        """Terminal voltage under the present load (OCV minus I*R sag)."""
        return self.ocv() - self.current_a * self.params.r_internal_ohm

    def draw(self, power_w: float, dt: float) -> None:
        """Deliver power_w for dt seconds: updates current, SOC, consumed mAh and energy."""
        if dt <= 0.0:
            return
        current = load_current(self.ocv(), self.params.r_internal_ohm, power_w)
        self.current_a = current
        self.power_w = power_w
        charge_as = current * dt
        self.soc = max(0.0, self.soc - charge_as / self.params.capacity_as)
        self.consumed_mah += charge_as / 3.6
        self.energy_j += power_w * dt

    def set_idle(self) -> None:
        """No load (on the charger or powered off)."""
        self.current_a = 0.0
        self.power_w = 0.0

    def cell_voltages_mv(self) -> list[int]:
        """Per-cell terminal voltages in mV (cells share the pack voltage equally)."""
        per_cell = max(0.0, self.voltage_v) / self.params.cells
        return [round(per_cell * 1000.0)] * self.params.cells

    def time_remaining_s(self) -> int:
        """Seconds to empty at the present current (0 = unknown, as the spec says, when no load)."""
        if self.current_a <= 0.05:
            return 0
        return int(self.soc * self.params.capacity_as / self.current_a)

    def level(self) -> int:
        """0 = ok, 1 = at or below low_soc, 2 = at or below critical_soc."""
        if self.soc <= self.params.critical_soc:
            return 2
        if self.soc <= self.params.low_soc:
            return 1
        return 0

    def replace(self, soc: float = 1.0) -> None:
        """A fresh (charged) pack: SOC restored and the consumed counters reset to 0."""
        self.soc = min(1.0, max(0.0, soc))
        self.consumed_mah = 0.0
        self.energy_j = 0.0
        self.set_idle()
