"""Power, flight time, range and per-goal feasibility flags (paper eq. 4-8).

eq. 4  p_UAV = p_m + p_p + p_e                      (the vehicle's cruise power, watts)
eq. 5  t     = (SOC - reserve) * bc * v / p_UAV     (seconds; bc = capacity in A*s, v = nominal volts)
eq. 6  fd_max = bc * v / p_UAV                      (seconds, full battery, no reserve)
eq. 7  r     = t * delta                            (metres; delta = cruise speed)
eq. 8  fsb_j = 1 if r >= d_j(l) else 0

Only SOC above the reserve is usable: the reserve fraction is what the UAV still holds when it
lands at base after the assignment. d_j(l) is the shortest waypoint order for goal j from the
current position: to an entry corner of the goal region's sweep, the sweep, and from the sweep's
exit back to base (see docs/estimation.md for why the return leg is in), plus the vertical legs
(a climb if on the ground, the descent at base) converted to the distance the UAV would have flown
in the same time at cruise power.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

from gcs_assign.geo import distance, path_length
from gcs_assign.sweep import sweep_variants

if TYPE_CHECKING:
    from gcs_assign.mission import Mission, Vehicle

Point = tuple[float, float]


def p_uav_w(vehicle: Vehicle) -> float:
    """Eq. 4: total power p_m + p_p + p_e in watts."""
    return vehicle.p_m_w + vehicle.p_p_w + vehicle.p_e_w


def usable_soc(soc: float, vehicle: Vehicle) -> float:
    """SOC above the reserve, clamped to [0, 1 - reserve]."""
    if not math.isfinite(soc):
        return 0.0
    return max(0.0, min(1.0, soc) - vehicle.reserve)


def flight_time_s(soc: float, vehicle: Vehicle) -> float:
    """Eq. 5: t = (SOC - reserve) * bc * v / p_UAV in seconds (0 at or below the reserve)."""
    return usable_soc(soc, vehicle) * vehicle.capacity_mah * 3.6 * vehicle.voltage_nominal / p_uav_w(vehicle)


def max_flight_duration_s(vehicle: Vehicle) -> float:
    """Eq. 6: fd_max = bc * v / p_UAV in seconds (full battery, reserve not deducted)."""
    return vehicle.capacity_mah * 3.6 * vehicle.voltage_nominal / p_uav_w(vehicle)


def range_m(soc: float, vehicle: Vehicle) -> float:
    """Eq. 7: r = t * delta in metres, delta = the vehicle's cruise speed."""
    return flight_time_s(soc, vehicle) * vehicle.cruise_speed_mps


def feasible(r: float, d: float) -> int:
    """Eq. 8: 1 if the range covers the assignment distance, else 0."""
    return 1 if r >= d else 0


def vertical_equivalent_m(vehicle: Vehicle, airborne: bool) -> float:
    """Distance-equivalent of the vertical legs: climb (if on the ground) and descent at base."""
    t = vehicle.altitude_m / vehicle.descent_rate_mps
    if not airborne:
        t += vehicle.altitude_m / vehicle.climb_rate_mps
    return t * vehicle.cruise_speed_mps


def route_distance_m(
    position: Sequence[float], variants: Sequence[Sequence[Point]], base: Sequence[float]
) -> tuple[float, int]:
    """min over sweep orders of |position -> entry| + sweep + |exit -> base|; returns (metres, order)."""
    best, best_i = math.inf, -1
    for i, v in enumerate(variants):
        d = distance(position, v[0]) + path_length(v) + distance(v[-1], base)
        if d < best:
            best, best_i = d, i
    return best, best_i


class RangeModel:
    """Precomputed sweeps of every goal region for one vehicle (spacing) in one mission.

    Everything of d_j(l) that does not depend on the position is computed once here: per sweep order its entry
    point, its length and its exit -> base leg, and the vertical-leg equivalents; `goal_distance_m` then adds
    the same terms in the same order as `route_distance_m` (bit-identical results)."""

    def __init__(self, mission: Mission, vehicle: Vehicle) -> None:
        self.mission = mission
        self.vehicle = vehicle
        self.base: Point = mission.base.en
        self._variants: list[list[list[Point]]] = [
            sweep_variants(mission.region(g.region), vehicle.spacing_m) for g in mission.goals
        ]
        self._sweep_len = [min(path_length(v) for v in vs) if vs else 0.0 for vs in self._variants]
        # per goal: (entry east, entry north, sweep length, exit -> base) of each order, as route_distance_m adds them
        self._legs: list[tuple[tuple[float, float, float, float], ...]] = [
            tuple((float(v[0][0]), float(v[0][1]), path_length(v), distance(v[-1], self.base)) for v in vs)
            for vs in self._variants
        ]
        self._vertical = {a: vertical_equivalent_m(vehicle, a) for a in (False, True)}

    def sweep_length_m(self, goal_id: int) -> float:
        """Length of goal j's region sweep (metres)."""
        return self._sweep_len[goal_id - 1]

    def goal_distance_m(self, goal_id: int, position_en: Sequence[float], airborne: bool = False) -> float:
        """d_j(l): position -> sweep -> base (shortest order) plus the vertical-leg equivalent, metres."""
        legs = self._legs[goal_id - 1]
        if not legs:
            return math.inf
        x, y = position_en[0], position_en[1]
        hypot = math.hypot
        best = math.inf
        for ex, ey, length, back in legs:
            d = hypot(x - ex, y - ey) + length + back
            if d < best:
                best = d
        return best + self._vertical[bool(airborne)]

    def distances_m(self, position_en: Sequence[float], airborne: bool = False) -> tuple[float, ...]:
        """d_j(l) for every goal 1..k."""
        return tuple(self.goal_distance_m(j, position_en, airborne) for j in range(1, self.mission.k + 1))

    def flags(self, soc: float | None, position_en: Sequence[float] | None, airborne: bool = False) -> tuple[int, ...]:
        """Eq. 8 flags for goals 1..k; all 0 if SOC or position is unknown."""
        k = self.mission.k
        if soc is None or position_en is None or not math.isfinite(soc):
            return (0,) * k
        r = range_m(soc, self.vehicle)
        return tuple(feasible(r, d) for d in self.distances_m(position_en, airborne))


_CACHE: dict[tuple[int, int], tuple[Mission, RangeModel]] = {}


def range_model(mission: Mission, vehicle: Vehicle) -> RangeModel:
    """A cached RangeModel for (mission, vehicle)."""
    key = (id(mission), vehicle.sysid)
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is mission and hit[1].vehicle == vehicle:
        return hit[1]
    if len(_CACHE) > 256:
        _CACHE.clear()
    model = RangeModel(mission, vehicle)
    _CACHE[key] = (mission, model)
    return model


def range_flags(
    soc: float | None,
    position_en: Sequence[float] | None,
    mission: Mission,
    vehicle: Vehicle,
    airborne: bool = False,
) -> tuple[int, ...]:
    """Eq. 8 feasibility flags (length k) from the SOC and the (east, north) position in metres."""
    return range_model(mission, vehicle).flags(soc, position_en, airborne)


def goal_distance_m(
    goal_id: int, position_en: Sequence[float], mission: Mission, vehicle: Vehicle, airborne: bool = False
) -> float:
    """d_j(l) in metres for one goal (see RangeModel.goal_distance_m)."""
    return range_model(mission, vehicle).goal_distance_m(goal_id, position_en, airborne)
