"""A model from an operator's layout: region centroids, the base region, goal regions and priorities.

The paper's Table 2 gives hbar(d_j, l) for its own 2 x 4 layout only; for any other layout the search
and base costs come from the geometry here (docs/teams.md, "Models from a layout"):

* hbar(d_j, l) (eq. 15, the search cost) is 0 in goal j's region, 1 where the centroid of l is within
  half the layout's largest centroid distance of goal j's centroid, 2 farther: Table 2's three cost
  steps, measured instead of printed;
* hbar(serv, l) = hbar(charge, l) is the same rule towards the base region (0 at the base);
* eta_j, delta_j (eq. 15) run from 50 to 100 over the goals through 70 at the middle (Table 2's
  50, 70, 100 for k = 3); zeta_j = 100 (eq. 21); everything else is the paper preset's.

Nothing here reads a mission file: `gcs_assign.layout_model` turns a Mission into a `Layout`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from policies.config import Model, ModelError, _preset_dict, model_from_dict

MAX_CONFIG_Z = 4  # the z that policies.config validates today; larger teams are validated at this z, then set


@dataclass(frozen=True)
class Layout:
    """Geometry of a mission as the model needs it (regions 1..q, goals 1..k, z UAVs)."""

    centroids: tuple[tuple[float, float], ...]  # (east, north) metres of regions 1..q
    base_region: int  # 1..q
    goal_regions: tuple[int, ...]  # region 1..q of each goal
    z: int  # number of UAVs

    @property
    def q(self) -> int:
        """Number of regions."""
        return len(self.centroids)

    @property
    def k(self) -> int:
        """Number of goals."""
        return len(self.goal_regions)


def grid_centroids(rows: int, cols: int, cell_m: float) -> tuple[tuple[float, float], ...]:
    """Centroids of a rows x cols grid of square cells, row-major from the south-west corner (as missions)."""
    return tuple(((c + 0.5) * cell_m, (r + 0.5) * cell_m) for r in range(rows) for c in range(cols))


def spread_goals(centroids: Sequence[tuple[float, float]], base_region: int, k: int) -> tuple[int, ...]:
    """k goal regions spread over the area: farthest-point sampling from the base (ties to the lowest
    region), so goals are as far from each other and from the base as the layout allows; the goals are
    then numbered by distance from the base, nearest first."""
    q = len(centroids)
    if not 1 <= base_region <= q:
        raise ValueError(f"base region {base_region} is not in 1..{q}")
    if not 1 <= k <= q - 1:
        raise ValueError(f"{k} goals do not fit in {q - 1} regions besides the base")
    pts = np.asarray(centroids, dtype=np.float64)
    chosen = [base_region - 1]
    dmin = np.hypot(*(pts - pts[base_region - 1]).T)
    goals: list[int] = []
    for _ in range(k):
        cand = np.where(np.isin(np.arange(q), chosen), -1.0, dmin)
        nxt = int(np.argmax(cand))  # first maximum: lowest region on ties
        chosen.append(nxt)
        goals.append(nxt)
        dmin = np.minimum(dmin, np.hypot(*(pts - pts[nxt]).T))
    base_d = np.hypot(*(pts[goals] - pts[base_region - 1]).T)
    order = sorted(range(k), key=lambda i: (round(float(base_d[i]), 6), goals[i]))
    return tuple(goals[i] + 1 for i in order)


def default_priorities(k: int) -> tuple[int, ...]:
    """Initial priorities high then low: the first ceil(k/2) goals high (2), the rest low (1) (Table 3's
    2, 2, 1 for k = 3)."""
    n_high = math.ceil(k / 2)
    return tuple(2 if j < n_high else 1 for j in range(k))


def step_costs(centroids: Sequence[tuple[float, float]], target: int) -> tuple[float, ...]:
    """Table 2's three cost steps towards region `target` (1-based) from every region: 0 there, 1 within
    half the largest centroid distance of the layout, 2 beyond."""
    pts = np.asarray(centroids, dtype=np.float64)
    diff = pts[:, None, :] - pts[None, :, :]
    span = float(np.sqrt((diff**2).sum(axis=2)).max())
    d = np.hypot(*(pts - pts[target - 1]).T)
    out = np.where(d <= 0.5 * span + 1e-9 * max(span, 1.0), 1.0, 2.0)
    out[target - 1] = 0.0
    return tuple(float(x) for x in out)


def goal_weights(k: int) -> tuple[float, ...]:
    """eta_j = delta_j over the goals: 50 at the first, 70 at the middle, 100 at the last (piecewise linear
    in j; Table 2's values for k = 3)."""
    if k == 1:
        return (100.0,)
    x = np.arange(k) / (k - 1)
    return tuple(float(round(v, 6)) for v in np.interp(x, [0.0, 0.5, 1.0], [50.0, 70.0, 100.0]))


def layout_dict(layout: Layout, name: str = "layout") -> dict[str, Any]:
    """The model TOML content (as a mapping) for a layout: the paper preset with the geometry's k, q, z,
    goal and base regions, search and base costs, and per-goal weights."""
    k, q = layout.k, layout.q
    if len(set(layout.goal_regions)) != k:
        raise ModelError("uav.goal_region", list(layout.goal_regions), "two goals share a region")
    for j, r in enumerate(layout.goal_regions):
        if not 1 <= r <= q:
            raise ModelError(f"uav.goal_region[{j}]", r, f"must be in 1..{q}")
    if not 1 <= layout.base_region <= q:
        raise ModelError("uav.base_region", layout.base_region, f"must be in 1..{q}")
    data = _preset_dict("paper")
    w = list(goal_weights(k))
    data.update(name=name, k=k, q=q, z=layout.z)
    data["uav"].update(
        eta=w,
        delta=list(w),
        goal_region=list(layout.goal_regions),
        base_region=layout.base_region,
        search_cost=[list(step_costs(layout.centroids, r)) for r in layout.goal_regions],
        base_cost=list(step_costs(layout.centroids, layout.base_region)),
    )
    data["central"].update(zeta=[100.0] * k)
    return data


def layout_model(layout: Layout, name: str = "layout") -> Model:
    """The validated model of a layout (eq. 15 search costs from the geometry, docs/teams.md).

    policies.config accepts z <= 4 today; a larger team is validated with z = 4 (no other field depends
    on z) and then given its z, so level 1 and the online planners can use it."""
    if layout.z < 1:
        raise ModelError("z", layout.z, "must be >= 1")
    data = layout_dict(layout, name)
    if layout.z <= MAX_CONFIG_Z:
        return model_from_dict(data)
    data["z"] = MAX_CONFIG_Z
    return replace(model_from_dict(data), z=layout.z)


def grid_layout(z: int, k: int, rows: int, cols: int, cell_m: float = 250.0) -> Layout:
    """The generated layout of `mission new`: a rows x cols grid, base in region 1 (the south-west
    corner), k goals spread over the grid."""
    cents = grid_centroids(rows, cols, cell_m)
    return Layout(cents, 1, spread_goals(cents, 1, k), z)
