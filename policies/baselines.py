"""Baseline assignment rules to measure the MDP policy against, for the model simulator and the station.

Each baseline is a `policies.simulate.BatchPolicy` (vectorised over episodes) and, wrapped in
`StationPolicy`, exposes the station's policy look-up interface (`gcs_assign.decide.PolicyLookup`):
`uav_values(fault, range_flags, goals, location, commitment)`, `preference(values, commitment)`,
`central_assignment(goals, assignment, faults, preferences, available)`, so it can drive the MAVLink
station in place of the solved policies.

* `Greedy`: each free (available) healthy UAV goes to the nearest highest-priority open goal it can reach
  (range flag 1), resolved jointly: repeatedly the (UAV, goal) pair with the highest priority, then the
  shortest distance hbar(d_j, l) (Table 2's search cost from the UAV's region), then the lowest UAV and
  goal index is fixed. Maintenance by rule: a faulty UAV prefers serv; a healthy UAV with open goals but
  none in reach prefers charge (an unassigned UAV that prefers serv/charge leaves for the base).
* `Hungarian`: the level-1 bids (eq. 18) as the only information: `scipy.optimize.linear_sum_assignment`
  maximises the sum of the assigned UAVs' bids over the open goals, each UAV having a private "no task"
  column worth its best non-goal bid (serv, charge, or continue when uncommitted); unavailable UAVs get
  no task. Preferences are the MDP's (the best bid).
* `fault_blind(pol)`: the solved MDP with every UAV treated as healthy (fault 1) in both levels.
* `battery_blind(pol)`: the solved MDP with all range flags 1 in the level-1 inputs.

The blind variants use the same solved artifact (only their inputs are blinded); the simulator applies
the true faults and ranges.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from policies.artifacts import Policies
from policies.config import Model
from policies.simulate import BatchPolicy, MdpPolicy, World, make_world, prefs_from_bids

NEG = -1e18  # "forbidden" value in the Hungarian matrix


class Greedy:
    """Nearest highest-priority reachable goal for each free healthy UAV (see module doc)."""

    def __init__(self, model: Model, name: str = "greedy") -> None:
        self.model = model
        self.name = name
        self.dist = np.array(model.uav.search_cost, dtype=np.float64)  # (k, q): hbar(d_j, l)
        # distance ranks (ties stay ties) so that one integer key orders (priority, distance, uav, goal)
        _, inv = np.unique(self.dist, return_inverse=True)
        self.dist_rank = inv.reshape(self.dist.shape).astype(np.int64)

    def _key(self, goals: np.ndarray, location: np.ndarray, j: int, i: int) -> np.ndarray:
        """Larger is better: priority first, then nearer, then lower UAV index, then lower goal index."""
        k, z = self.model.k, self.model.z
        nr = int(self.dist_rank.max()) + 1
        rank = self.dist_rank[j, location - 1]
        return ((goals[:, j] * nr + (nr - 1 - rank)) * z + (z - 1 - i)) * k + (k - 1 - j)

    def uav_preferences(
        self, fault: np.ndarray, ranges: np.ndarray, goals: np.ndarray, location: np.ndarray, commitment: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """serv if faulty; charge if goals are open but none is in reach; else the nearest highest-priority
        reachable open goal (or none). Values: a score per decision, the preferred one highest."""
        k = self.model.k
        n = len(fault)
        open_ = goals > 0
        reach = open_ & (ranges > 0)
        keys = np.stack([self._key(goals, location, j, 0) for j in range(k)], axis=1).astype(np.float64)
        keys = np.where(reach, keys, -1.0)
        best_goal = np.argmax(keys, axis=1)
        pref = np.where(reach.any(axis=1), best_goal, k + 2)
        pref = np.where(open_.any(axis=1) & ~reach.any(axis=1), k + 1, pref)
        pref = np.where(fault > 1, k, pref)
        values = np.zeros((n, k + 3))
        values[:, :k] = keys
        values[np.arange(n), pref] = keys.max(axis=1, initial=0.0) + 1.0
        return values, pref.astype(np.int64)

    def assign(self, world: World, prefs: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Joint greedy: fix the best remaining (UAV, goal) pair until none is left."""
        k, z = self.model.k, self.model.z
        n = world.n
        free = world.available & (world.fault == 1)  # (N, z)
        cand = np.full((n, z, k), -1, dtype=np.int64)
        for i in range(z):
            for j in range(k):
                ok = free[:, i] & (world.goals[:, j] > 0) & (world.ranges[:, i, j] > 0)
                cand[:, i, j] = np.where(ok, self._key(world.goals, world.location[:, i], j, i), -1)
        mu = np.zeros((n, z), dtype=np.int64)
        rows = np.arange(n)
        flat = cand.reshape(n, z * k)
        for _ in range(min(z, k)):
            best = np.argmax(flat, axis=1)
            ok = flat[rows, best] >= 0
            i, j = best // k, best % k
            mu[rows[ok], i[ok]] = j[ok] + 1
            c3 = flat.reshape(n, z, k)
            c3[rows[ok], i[ok], :] = -1  # this UAV is taken
            c3[rows[ok], :, j[ok]] = -1  # this goal is taken
        return mu


class Hungarian:
    """Optimal one-shot matching of UAVs to open goals on the level-1 bids (see module doc)."""

    def __init__(self, pol: Policies, name: str = "Hungarian") -> None:
        self.model = pol.model
        self.name = name
        self.mdp = MdpPolicy(pol)

    def uav_preferences(
        self, fault: np.ndarray, ranges: np.ndarray, goals: np.ndarray, location: np.ndarray, commitment: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The MDP's bids (eq. 18) and preferences; the commitment is kept with the values for `assign`."""
        bids, prefs = self.mdp.uav_preferences(fault, ranges, goals, location, commitment)
        return bids, prefs

    def matrix(
        self, values: np.ndarray, goals: np.ndarray, commitment: np.ndarray, available: np.ndarray
    ) -> np.ndarray:
        """The z x (k + z) value matrix of one situation: goals, then one private no-task column per UAV."""
        k = self.model.k
        z = values.shape[0]
        w = np.full((z, k + z), NEG)
        for i in range(z):
            v = values[i]
            c = int(commitment[i])
            idle = [v[k], v[k + 1]] + ([v[k + 2]] if c == 0 else [])
            w[i, k + i] = max(idle)
            if not available[i]:
                continue
            for j in range(k):
                if goals[j] > 0:
                    w[i, j] = max(v[j], v[k + 2]) if c == j + 1 else v[j]
        return w

    def solve_one(
        self, values: np.ndarray, goals: np.ndarray, commitment: np.ndarray, available: np.ndarray
    ) -> list[int]:
        """linear_sum_assignment (maximise) on one situation; returns the assignment 0..k per UAV."""
        k = self.model.k
        w = self.matrix(values, goals, commitment, available)
        r, c = linear_sum_assignment(w, maximize=True)
        mu = [0] * w.shape[0]
        for i, j in zip(r, c, strict=True):
            mu[int(i)] = int(j) + 1 if j < k else 0
        return mu

    def assign(self, world: World, prefs: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Solve every distinct situation of the batch once (identical rows share the answer)."""
        n, z = world.n, world.fault.shape[1]
        key = np.concatenate(
            [values.reshape(n, -1), world.goals, world.commitment, world.available.astype(np.float64)], axis=1
        )
        uniq, inv = np.unique(key, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        out = np.zeros((len(uniq), z), dtype=np.int64)
        kk = self.model.k
        nv = z * (kk + 3)
        for r, row in enumerate(uniq):
            vals = row[:nv].reshape(z, kk + 3)
            g = row[nv : nv + kk]
            c = row[nv + kk : nv + kk + z].astype(np.int64)
            a = row[nv + kk + z :] > 0.5
            out[r] = self.solve_one(vals, g, c, a)
        return out[inv]


def fault_blind(pol: Policies, name: str = "MDP fault-blind") -> MdpPolicy:
    """The solved MDP with every UAV treated as healthy in the decision inputs (both levels)."""
    return MdpPolicy(pol, name, blind_faults=True)


def battery_blind(pol: Policies, name: str = "MDP battery-blind") -> MdpPolicy:
    """The solved MDP with every range flag 1 in the level-1 decision inputs."""
    return MdpPolicy(pol, name, blind_ranges=True)


# ------------------------------------------------------------------------------------------- station


class StationPolicy:
    """The station's policy look-up (gcs_assign.decide.PolicyLookup) on top of a BatchPolicy.

    The station's decision core calls `uav_values` once per UAV in index order, `preference` on each
    returned value vector, then `central_assignment` once (gcs_assign.decide.decide). `central_assignment`
    receives no ranges, regions or commitments, which greedy and Hungarian need, so the UAV situations of
    the current round are remembered from the `uav_values` calls (the last z of them).
    """

    def __init__(self, policy: BatchPolicy, model: Model) -> None:
        self.policy = policy
        self.model = model
        self.name = getattr(policy, "name", type(policy).__name__)
        self._round: list[dict[str, Any]] = []

    def uav_values(
        self, fault: int, range_flags: Sequence[int], goals: Sequence[int], location: int, commitment: int
    ) -> np.ndarray:
        """The baseline's values of one UAV state (order goal1..goalk, serv, charge, continue)."""
        k = self.model.k
        vals, prefs = self.policy.uav_preferences(
            np.array([int(fault)]),
            np.array([list(range_flags)], dtype=np.int64).reshape(1, k),
            np.array([list(goals)], dtype=np.int64).reshape(1, k),
            np.array([int(location)]),
            np.array([int(commitment)]),
        )
        out = np.array(vals[0], dtype=np.float64)
        self._round.append(
            {
                "fault": int(fault),
                "ranges": [int(r) for r in range_flags],
                "goals": [int(g) for g in goals],
                "location": int(location),
                "commitment": int(commitment),
                "values": out,
                "pref": int(prefs[0]),
            }
        )
        self._round = self._round[-self.model.z :]
        return out

    def preference(
        self, values: Sequence[float] | np.ndarray, commitment: int, goals: Sequence[int] | None = None
    ) -> int:
        """The baseline's preference for the values `uav_values` just returned (else the best value)."""
        for rec in reversed(self._round):
            if rec["values"] is values:
                return int(rec["pref"])
        v = np.asarray(values, dtype=np.float64).reshape(1, -1)
        g = None if goals is None else np.asarray([list(goals)])
        return int(prefs_from_bids(v, np.array([int(commitment)]), g, self.model.k)[0])

    def central_assignment(
        self,
        goals: Sequence[int],
        assignment: Sequence[int],
        faults: Sequence[int],
        preferences: Sequence[int],
        available: Sequence[bool],
        range_flags: Sequence[Sequence[int]] | None = None,
    ) -> tuple[int, ...]:
        """The baseline's assignment for this round (needs the round's z `uav_values` calls; the ranges
        come from those calls, `range_flags` is accepted for the station's look-up interface)."""
        m = self.model
        z = m.z
        recs = self._round[-z:]
        if len(recs) != z or any(list(r["goals"]) != [int(g) for g in goals] for r in recs):
            raise ValueError(f"{self.name}: call uav_values for each of the {z} UAVs (same goals) first")
        avail = [bool(a) for a in available]
        w = make_world(
            m,
            [int(g) for g in goals],
            [int(f) for f in faults],
            [r["ranges"] for r in recs],
            locations=[r["location"] for r in recs],
            commitments=[r["commitment"] for r in recs],
            available=avail,
            away_pref=[int(p) for p in preferences],
            assignment=[int(a) for a in assignment],
        )
        prefs = np.array([[int(p) for p in preferences]], dtype=np.int64)
        values = np.stack([r["values"] for r in recs])[None]
        mu = self.policy.assign(w, prefs, values)
        self._round = []
        return tuple(int(a) for a in mu[0])


def all_baselines(pol: Policies) -> list[BatchPolicy]:
    """The MDP and the four baselines of issue 7, in report order."""
    return [MdpPolicy(pol), Greedy(pol.model), Hungarian(pol), fault_blind(pol), battery_blind(pol)]


PLANNERS = ("exact", "rollout", "greedy", "hungarian")


class PlannerError(RuntimeError):
    """A planner named on the command line whose module is not installed (one-line message)."""


def make_planner(name: str, pol: Policies) -> BatchPolicy:
    """The planner of `gcs-assign simulate --planner NAME`: exact (the solved MDP), greedy, Hungarian, or
    rollout (`policies.rollout.RolloutPlanner(pol)`, which implements `policies.simulate.BatchPolicy`). On a
    team artifact (central level by multiagent rollout) rollout takes its stored settings and greedy is as
    always; exact and hungarian need what it does not store and are refused in one line."""
    from policies.artifacts import TeamPolicies

    if isinstance(pol, TeamPolicies):
        if name == "rollout":
            return pol.planner()  # type: ignore[no-any-return]
        if name == "greedy":
            return Greedy(pol.model)
        if name in ("exact", "hungarian"):
            what = "the exact central policy" if name == "exact" else "the level-1 bids"
            raise PlannerError(
                f"planner {name!r} needs {what}; {pol.path} is a team artifact (z = {pol.model.z}, central level "
                "by multiagent rollout): use --planner rollout or greedy"
            )
    if name == "exact":
        return MdpPolicy(pol, "exact")  # the name is only a label: run_batch still shares its reference
    if name == "greedy":
        return Greedy(pol.model)
    if name == "hungarian":
        return Hungarian(pol)
    if name == "rollout":
        try:
            from policies.rollout import RolloutPlanner  # type: ignore[import-not-found]
        except ImportError:
            raise PlannerError("planner 'rollout' needs policies.rollout, which is not installed yet") from None
        return RolloutPlanner(pol)  # type: ignore[no-any-return]
    raise PlannerError(f"unknown planner {name!r} (choose from {', '.join(PLANNERS)})")


def myopic(pol: Policies, name: str = "MDP myopic (gamma = 0)") -> MdpPolicy:
    """The central level with gamma = 0: per central state the assignment of least immediate eq. 21 cost
    (ties to the lowest action index), on the same level-1 bids; isolates what planning ahead adds."""
    import copy

    from policies.central import build_central

    cm = build_central(pol.model, np.asarray(pol.bids))
    costs = np.stack([cm.mdp.full_cost(a) for a in range(len(cm.actions))], axis=1)
    best = costs.min(axis=1, keepdims=True)
    choice = np.argmax(costs <= best + 1e-10 * (1.0 + np.abs(best)), axis=1).astype(np.int8)
    p2 = copy.copy(pol)
    p2.central_policy = choice
    return MdpPolicy(p2, name)
