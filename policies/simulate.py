"""Model-level closed loop (section 3.3, Figure 4) without MAVLink: bids, preferences, the central
assignment, then one sampled transition of the model, epoch after epoch.

The simulated world holds, per episode, the goal priorities and per UAV the level-1 variables (fault
index 1..18, range flags, region, commitment) plus the central ones (availability, the reason an
unavailable UAV is away). Each epoch:

1. every UAV's level-1 state is (f_i, r_i, G, l_i, c_i) with the global goals G (eq. 13); its bids are
   the solved eq. 18 values and its preference the best of them (docs/model.md section 3, "Bids");
2. the central state (eq. 19 as encoded in docs/model.md section 4) is G, the previous assignment, the
   fault classes of f_i, the preferences and the availability; an unavailable UAV's preference is the
   one it left with (serv or charge), which the central model freezes while it is away;
3. the policy's assignment mu is applied and the next state is sampled from the model's probabilities:

   * an available UAV with mu_i = j > 0 pursues goal j (level-1 decision `goal j`): it moves to goal j's
     region, an open goal j is achieved with `achieve[class(f_i)]` if r_{j,i} = 1 (eq. 17, level 1:
     achievement needs range), and it stays committed to j while j is open (c' = j iff g_j, g_j' != 0);
   * an available unassigned UAV whose preference is serv or charge leaves for the base (d' = 0, the
     central rule); while away its fault and range are frozen; it is back with `return_prob` per epoch,
     repaired (f = 1) after service, with all range flags 1 after charging;
   * any other available UAV stays where it is, uncommitted;
   * the fault of every available UAV that does not leave follows the 18x18 fault matrix (eq. 17,
     lumpable to the central class chain, so both levels see the same fault process);
   * every goal not achieved follows the exogenous priority chain (eq. 24);
   * a task given to an unavailable UAV has no effect (it only costs h3, eq. 21);
   * optional, not part of the MDP (`range_loss`, default 0): a UAV that flies a goal loses all its range
     flags with that probability (its battery reaches the reserve), a stress test of battery handling.

Randomness comes from one generator per episode seed, `numpy.random.default_rng(seed)`, drawing a fixed
block of uniforms per epoch (per UAV: fault, return, range loss; per goal: achievement, priority chain),
so an episode is reproducible from its seed alone and different policies face the same random numbers
(common random numbers: paired comparisons). The cost of each epoch is eq. 21 on the true central
state, with the preferences the solved level-1 bids give for the true level-1 states (so every policy is
charged against the same reference, whatever preferences it uses itself).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from policies.artifacts import Policies, uav_tie_order
from policies.config import N_FAULTS, Model
from policies.solver import TIE_RTOL
from policies.spaces import central_space, preference_names, uav_space
from policies.uav import fault_classes, fault_matrix, priority_chain

# Table 3 initial situations (goals g = [2, 2, 1], both UAVs at the base, uncommitted, available).
CASES: dict[int, str] = {1: "normal", 2: "UAV 2 severe fault", 3: "UAV 1 low battery"}
CASE2_FAULT = 12  # how the station reads the mock fleet's case 2 (motor degraded: stabilizable, camera dead: +9)
MODE_U = 0.5 - 1e-9  # the uniform of the "most likely" run: every event takes its outcome of probability >= 0.5


# ------------------------------------------------------------------------------------------- state


@dataclass
class World:
    """A batch of N simulated situations (arrays with a leading episode axis).

    goals (N, k) 0..2; assignment (N, z) the previous assignment 0..k; fault (N, z) 1..18; ranges (N, z, k)
    0/1; location (N, z) 1..q; commitment (N, z) 0..k; available (N, z) bool; away_pref (N, z) the
    central-state preference 0..k+2 of an unavailable UAV (ignored where available).
    """

    goals: np.ndarray
    assignment: np.ndarray
    fault: np.ndarray
    ranges: np.ndarray
    location: np.ndarray
    commitment: np.ndarray
    available: np.ndarray
    away_pref: np.ndarray

    @property
    def n(self) -> int:
        """Number of episodes in the batch."""
        return int(self.goals.shape[0])

    def copy(self) -> World:
        """A deep copy."""
        return World(*(np.array(getattr(self, f)) for f in _WORLD_FIELDS))

    def take(self, rows: np.ndarray | Sequence[int]) -> World:
        """The sub-batch of the given episode rows."""
        idx = np.asarray(rows, dtype=np.int64)
        return World(*(np.asarray(getattr(self, f))[idx] for f in _WORLD_FIELDS))


_WORLD_FIELDS = ("goals", "assignment", "fault", "ranges", "location", "commitment", "available", "away_pref")


def make_world(
    model: Model,
    goals: Sequence[int],
    faults: Sequence[int],
    ranges: Sequence[Sequence[int]],
    *,
    locations: Sequence[int] | None = None,
    commitments: Sequence[int] | None = None,
    available: Sequence[bool] | None = None,
    away_pref: Sequence[int] | None = None,
    assignment: Sequence[int] | None = None,
    n: int = 1,
) -> World:
    """A batch of n identical situations (defaults: at the base, uncommitted, available, no assignment)."""
    k, z = model.k, model.z

    def rep(x: Any, dtype: Any) -> np.ndarray:
        a = np.asarray(x, dtype=dtype)
        return np.repeat(a[None], n, axis=0)

    return World(
        goals=rep(goals, np.int64),
        assignment=rep(assignment if assignment is not None else [0] * z, np.int64),
        fault=rep(faults, np.int64),
        ranges=rep(ranges, np.int64),
        location=rep(locations if locations is not None else [model.base_region] * z, np.int64),
        commitment=rep(commitments if commitments is not None else [0] * z, np.int64),
        available=rep(available if available is not None else [True] * z, bool),
        away_pref=rep(away_pref if away_pref is not None else [k + 2] * z, np.int64),
    )


def case_world(model: Model, case: int, n: int = 1) -> World:
    """The Table 3 initial state of a case (1 normal, 2 UAV 2 severe fault, 3 UAV 1 low battery)."""
    if case not in CASES:
        raise ValueError(f"case {case!r} is not one of {sorted(CASES)}")
    if model.z < 2:
        raise ValueError("the Table 3 cases need at least two UAVs")
    k, z = model.k, model.z
    goals = [2, 2, 1] if k == 3 else [2] * (k - 1) + [1] if k > 1 else [2]
    faults = [1] * z
    ranges = [[1] * k for _ in range(z)]
    if case == 2:
        faults[1] = CASE2_FAULT
    if case == 3:
        ranges[0] = [0] * k
    return make_world(model, goals, faults, ranges, n=n)


# ------------------------------------------------------------------------------------------- policies


class BatchPolicy(Protocol):
    """The planner interface: every decision rule implements it (the solved MDP, greedy, Hungarian, and the
    rollout planner that `policies.rollout.RolloutPlanner(pol: Policies)` must provide for issue 14):
    per-UAV values and preferences, then the joint assignment of a batch of worlds."""

    name: str

    def uav_preferences(
        self, fault: np.ndarray, ranges: np.ndarray, goals: np.ndarray, location: np.ndarray, commitment: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Values (N, k+3) and preferences (N,) 0..k+2 of N UAV states (f (N,), r (N,k), G (N,k), l, c)."""
        ...

    def assign(self, world: World, prefs: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Assignment (N, z) for the world's central states, given every UAV's preference and values."""
        ...


Planner = BatchPolicy  # the name `gcs-assign simulate --planner` uses for the same interface


def prefs_from_bids(bids: np.ndarray, commitment: np.ndarray, goals: np.ndarray | None, k: int) -> np.ndarray:
    """Vectorised `Policies.preference`: best decision with ties to `continue` then the lowest index;
    `continue` is goal c when committed, else none; a preferred goal of priority 0 reads as none."""
    v = np.asarray(bids, dtype=np.float64)
    best = v.max(axis=1)
    tol = TIE_RTOL * (1.0 + np.abs(best))
    order = np.array(uav_tie_order(k))
    ok = v[:, order] >= (best - tol)[:, None]
    choice = order[np.argmax(ok, axis=1)]
    c = np.asarray(commitment, dtype=np.int64)
    choice = np.where(choice == k + 2, np.where(c > 0, c - 1, k + 2), choice)
    if goals is not None:
        g = np.asarray(goals)
        is_goal = choice < k
        gi = np.take_along_axis(g, np.minimum(choice, k - 1)[:, None], axis=1)[:, 0]
        choice = np.where(is_goal & (gi == 0), k + 2, choice)
    return choice.astype(np.int64)


class MdpPolicy:
    """The solved two-level MDP (eq. 18 bids, eq. 12 central policy), optionally with blinded inputs.

    `blind_faults`: every UAV is treated as healthy (fault 1) in both levels; `blind_ranges`: every range
    flag is 1 in the level-1 inputs. The simulator still applies the true faults and ranges.
    """

    def __init__(self, pol: Policies, name: str = "MDP", blind_faults: bool = False, blind_ranges: bool = False,
                 feasibility: bool = True):  # fmt: skip
        self.feasibility = feasibility and not blind_ranges
        self.pol = pol
        self.model = pol.model
        self.name = name
        self.blind_faults = blind_faults
        self.blind_ranges = blind_ranges
        self._bids = np.asarray(pol.bids, dtype=np.float64)
        self._policy = np.asarray(pol.central_policy, dtype=np.int64)
        self._actions = np.array(pol.actions, dtype=np.int64)
        self._uspace = uav_space(self.model)
        self._cspace = central_space(self.model, getattr(pol, "n_fault_values", N_FAULTS))
        self._fdigit = np.asarray(getattr(pol, "fault_digit", np.arange(N_FAULTS)), dtype=np.int64)
        self._fclass = fault_classes()

    def uav_index(
        self, fault: np.ndarray, ranges: np.ndarray, goals: np.ndarray, location: np.ndarray, commitment: np.ndarray
    ) -> np.ndarray:
        """Level-1 state indices of N UAV states (eq. 13 encoding of policies.spaces)."""
        k = self.model.k
        vals: dict[str, np.ndarray] = {"f": np.asarray(fault)}
        for j in range(k):
            vals[f"r{j + 1}"] = np.asarray(ranges)[:, j]
            vals[f"g{j + 1}"] = np.asarray(goals)[:, j]
        vals["l"] = np.asarray(location)
        vals["c"] = np.asarray(commitment)
        return np.asarray(self._uspace.encode(vals), dtype=np.int64).reshape(-1)

    def uav_preferences(
        self, fault: np.ndarray, ranges: np.ndarray, goals: np.ndarray, location: np.ndarray, commitment: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Bids (eq. 18) and top preferences of N UAV states (with the blinded inputs, if any)."""
        f = np.ones_like(fault) if self.blind_faults else fault
        r = np.ones_like(ranges) if self.blind_ranges else ranges
        s = self.uav_index(f, r, goals, location, commitment)
        bids = self._bids[s]
        return bids, prefs_from_bids(bids, commitment, goals, self.model.k)

    def central_index(self, world: World, prefs: np.ndarray) -> np.ndarray:
        """Central state indices (eq. 19 encoding): G, the previous assignment, per UAV availability and
        fault index; a UAV whose own preference is charge enters as away charging (`central_available`)."""
        k, z = self.model.k, self.model.z
        vals: dict[str, np.ndarray] = {}
        for j in range(k):
            vals[f"g{j + 1}"] = world.goals[:, j]
        for i in range(z):
            vals[f"a{i + 1}"] = world.assignment[:, i]
        fault = np.ones_like(world.fault) if self.blind_faults else world.fault
        avail = central_available(world, prefs, k)
        for i in range(z):
            vals[f"d{i + 1}"] = avail[:, i].astype(np.int64)
            vals[f"f{i + 1}"] = self._fdigit[fault[:, i] - 1] + 1  # the index, or its fault block (z >= 3)
        return np.asarray(self._cspace.encode(vals), dtype=np.int64).reshape(-1)

    def assign(self, world: World, prefs: np.ndarray, values: np.ndarray) -> np.ndarray:
        """The central policy's assignment (eq. 12) for each central state; where it would send a UAV to a
        goal out of its range (the central state has no range flags), the best feasible assignment by the
        saved values instead (eq. 8's feasibility flags, `feasible_choice`)."""
        s = self.central_index(world, prefs)
        mu = self._actions[self._policy[s]]
        ok = feasible(mu[:, None, :], world.ranges, world.available)[:, 0]
        if self.feasibility and not ok.all():
            bad = np.flatnonzero(~ok)
            mu = mu.copy()
            mu[bad] = feasible_choice(self.pol, s[bad], world.ranges[bad], world.available[bad])
        return mu


def feasible(mu: np.ndarray, ranges: np.ndarray, available: np.ndarray) -> np.ndarray:
    """eq. 8 for assignments: (N, A) True where every available UAV given goal j has r_j = 1; mu is (N or 1,
    A, z), ranges (N, z, k), available (N, z)."""
    j = np.maximum(mu - 1, 0)  # (N, A, z)
    z = ranges.shape[1]
    r = ranges[np.arange(len(ranges))[:, None, None], np.arange(z)[None, None, :], j]  # (N, A, z)
    return np.all((mu == 0) | (r > 0) | ~available[:, None, :], axis=2)


_Q_CACHE: dict[str, Any] = {}


def central_q(pol: Policies, states: np.ndarray) -> np.ndarray:
    """Q(s, mu) (solver sign, larger is better) of every central action at the given states from the saved
    values: -J(s, mu) + gamma * E[V(s')] (eq. 10 one step)."""
    key = pol.model.hash + str(pol.path)
    if _Q_CACHE.get("key") != key:
        from policies.central import build_central

        cm = build_central(pol.model, np.asarray(pol.bids), pol.fault_digit if getattr(pol, "blocked", False) else None)
        _Q_CACHE.clear()
        _Q_CACHE.update(key=key, cm=cm, cost=[cm.mdp.full_cost(a) for a in range(len(cm.actions))])
    cm, cost = _Q_CACHE["cm"], _Q_CACHE["cost"]
    v = np.asarray(pol.central_value, dtype=np.float64)
    states = np.asarray(states, dtype=np.int64)
    q = np.empty((len(states), len(cm.actions)))
    for a in range(len(cm.actions)):
        rows, nxt, p = cm.mdp.distribution(a, states)
        q[:, a] = -cost[a][states] + pol.model.gamma * np.bincount(rows, p * v[nxt], minlength=len(states))
    return q


def feasible_choice(pol: Policies, states: np.ndarray, ranges: np.ndarray, available: np.ndarray) -> np.ndarray:
    """The best assignment by Q among those eq. 8 allows (ties to the first action), per state."""
    acts = np.array(pol.actions, dtype=np.int64)
    q = central_q(pol, states)
    ok = feasible(acts[None], ranges, available)
    q = np.where(ok, q, -np.inf)
    best = q.max(axis=1, keepdims=True)
    pick = np.argmax(q >= best - TIE_RTOL * (1.0 + np.abs(best)), axis=1)
    return acts[pick]


def central_available(world: World, prefs: np.ndarray, k: int) -> np.ndarray:
    """Availability as the central state has it: available and not preferring charge (the central model
    derives the bids at full range, so a UAV low on battery is read as away charging, docs/model.md)."""
    return world.available & (np.asarray(prefs) != k + 1)


def central_prefs(policy: BatchPolicy, world: World) -> tuple[np.ndarray, np.ndarray]:
    """Every UAV's values (N, z, k+3) and central-state preference (N, z): its own for an available UAV,
    the frozen away preference for an unavailable one."""
    z = world.fault.shape[1]
    vals, prefs = [], []
    for i in range(z):
        v, p = policy.uav_preferences(
            world.fault[:, i], world.ranges[:, i], world.goals, world.location[:, i], world.commitment[:, i]
        )
        vals.append(v)
        prefs.append(np.where(world.available[:, i], p, world.away_pref[:, i]))
    return np.stack(vals, axis=1), np.stack(prefs, axis=1)


def decide_batch(policy: BatchPolicy, world: World) -> tuple[np.ndarray, np.ndarray]:
    """One decision epoch of Figure 4 for every episode: (preferences (N, z), assignment (N, z))."""
    values, prefs = central_prefs(policy, world)
    return prefs, np.asarray(policy.assign(world, prefs, values), dtype=np.int64)


# ------------------------------------------------------------------------------------------- dynamics


_H_CACHE: dict[tuple[str, int], np.ndarray] = {}  # one entry: the last model's table


def central_h_table(model: Model, bids: np.ndarray) -> np.ndarray:
    """H_i of eq. 21 as a table [mu, G (flat), own assignment a, (d, f) digit] from the central model."""
    b = np.asarray(bids)
    key = (model.hash, hash((b.shape, float(b[:: max(1, len(b) // 4096)].sum()))))
    if key not in _H_CACHE:
        from policies.central import build_central

        k = model.k
        _H_CACHE.clear()
        if model.z > 2:  # the central model of z >= 3 on 18 fault indices is too large to build: the same table
            from policies.rollout import central_h  # without it (equal, tests/test_teams_rollout.py)

            _H_CACHE[key] = central_h(model, lambda idx: b[idx])
        else:
            cm = build_central(model, bids)
            _H_CACHE[key] = np.stack([t.reshape(3**k, k + 1, -1) for t in cm.h_cost])
    return _H_CACHE[key]


def _cumulative(p: np.ndarray) -> np.ndarray:
    """Row-wise cumulative probabilities for inverse-CDF sampling (`index = sum(u >= cum)`): entries that
    reach the row total are infinite, so rounding can never select a value of probability 0."""
    cum = np.cumsum(p, axis=1)
    cum[cum >= 1.0 - 1e-12] = np.inf
    return cum


@dataclass
class Dynamics:
    """The model's transition probabilities and eq. 21 cost tables, as the simulator uses them."""

    model: Model
    fault_cum: np.ndarray  # (18, 18) cumulative rows of the fault matrix
    chain_cum: np.ndarray  # (3, 3) cumulative rows of the exogenous priority chain
    achieve: np.ndarray  # (18,) Pr(achieved | pursued open goal in range) by fault digit
    fclass: np.ndarray  # (18,) fault class by fault digit
    goal_region: np.ndarray  # (k,) regions 1..q
    h_table: np.ndarray  # (k+1, 3^k, k+1, 36): H_i of eq. 21 by own next assignment, G, own assignment, (d, f)
    goal_cost: np.ndarray  # (k, 3): zeta_j g e^g
    range_loss: float = 0.0

    @classmethod
    def of(cls, model: Model, range_loss: float = 0.0, bids: np.ndarray | None = None) -> Dynamics:
        """Tables of a model (range_loss: the optional simulator-only battery drain, see module doc); the
        eq. 21 H terms come from the central model, built from the level-1 `bids` (required)."""
        if bids is None:
            raise ValueError("Dynamics.of needs the level-1 bids (the central cost derives the preferences)")
        k = model.k
        fc = _cumulative(fault_matrix(model))
        cc = _cumulative(priority_chain(model))
        fcls = fault_classes()
        h = central_h_table(model, bids)
        gc = np.array([[model.central.zeta[j] * g * math.exp(g) for g in range(3)] for j in range(k)])
        return cls(
            model=model,
            fault_cum=fc,
            chain_cum=cc,
            achieve=np.array(model.goals.achieve)[fcls],
            fclass=fcls,
            goal_region=np.array(model.uav.goal_region, dtype=np.int64),
            h_table=h,
            goal_cost=gc,
            range_loss=float(range_loss),
        )

    @property
    def n_uniforms(self) -> int:
        """Uniforms drawn per epoch and episode: 3 per UAV (fault, return, range loss), 2 per goal."""
        return 3 * self.model.z + 2 * self.model.k

    def cost(self, world: World, prefs: np.ndarray, mu: np.ndarray) -> np.ndarray:
        """eq. 21 J(s, mu) = sum_j zeta_j g_j e^{g_j} + sum_i H_i(mu_i) for each episode, on the central
        state of the world (`prefs`: the reference preferences, which say who is away charging)."""
        k = self.model.k
        j_goal = self.goal_cost[np.arange(k)[None, :], world.goals].sum(axis=1)
        gidx = world.goals @ (3 ** np.arange(k - 1, -1, -1))
        d = central_available(world, prefs, k).astype(np.int64)
        u = d * 18 + world.fault - 1
        h = self.h_table[mu, gidx[:, None], world.assignment, u].sum(axis=1)
        return j_goal + h

    def step(self, world: World, prefs: np.ndarray, mu: np.ndarray, u: np.ndarray) -> World:
        """Sample the next world given the policy's preferences and assignment, with uniforms u (N, m)."""
        m = self.model
        k, z = m.k, m.z
        n = world.n
        rows = np.arange(n)
        g = world.goals
        avail = world.available
        flying = avail & (mu > 0)
        leaving = avail & (mu == 0) & ((prefs == k) | (prefs == k + 1))
        # goals: achievement by the UAV pursuing it (eq. 17 level 1: needs range), else the exogenous chain
        ach_p = np.zeros((n, k))
        for i in range(z):
            j = np.maximum(mu[:, i] - 1, 0)
            r_ij = world.ranges[rows, i, j]
            p = self.achieve[world.fault[:, i] - 1] * r_ij * (g[rows, j] > 0)
            sel = flying[:, i]
            ach_p[rows[sel], j[sel]] = p[sel]
        ug = u[:, 3 * z : 3 * z + k]
        uc = u[:, 3 * z + k : 3 * z + 2 * k]
        achieved = ug < ach_p
        chained = (uc[:, :, None] >= self.chain_cum[g]).sum(axis=2)
        new_g = np.where(achieved, 0, np.minimum(chained, 2))
        # per UAV
        fault = world.fault.copy()
        ranges = world.ranges.copy()
        location = world.location.copy()
        commitment = np.zeros_like(world.commitment)
        available = avail.copy()
        away = world.away_pref.copy()
        for i in range(z):
            uf, ur, ul = u[:, 3 * i], u[:, 3 * i + 1], u[:, 3 * i + 2]
            evolve = avail[:, i] & ~leaving[:, i]
            nf = (uf[:, None] >= self.fault_cum[world.fault[:, i] - 1]).sum(axis=1)
            fault[:, i] = np.where(evolve, np.minimum(nf, 17) + 1, world.fault[:, i])
            fl = flying[:, i]
            j = np.maximum(mu[:, i] - 1, 0)
            location[:, i] = np.where(fl, self.goal_region[j], location[:, i])
            location[:, i] = np.where(leaving[:, i], m.base_region, location[:, i])
            keep = fl & (g[rows, j] > 0) & (new_g[rows, j] > 0)
            commitment[:, i] = np.where(keep, mu[:, i], 0)
            if self.range_loss > 0:
                drained = fl & (ul < self.range_loss)
                ranges[drained, i, :] = 0
            # availability: leave for service/charging, or come back
            back = ~avail[:, i] & (ur < m.central.return_prob)
            available[:, i] = (avail[:, i] & ~leaving[:, i]) | back
            was = world.away_pref[:, i]
            fault[:, i] = np.where(back & (was == k), 1, fault[:, i])
            ranges[back & (was == k + 1), i, :] = 1
            away[:, i] = np.where(leaving[:, i], prefs[:, i], np.where(back, k + 2, was))
        return World(new_g, mu.copy(), fault, ranges, location, commitment, available, away)


# ------------------------------------------------------------------------------------------- runs


@dataclass
class Trace:
    """Everything a batch run records, per episode and epoch t = 0..T-1 (goals also at T)."""

    seeds: np.ndarray
    goals: np.ndarray  # (N, T+1, k)
    assignment: np.ndarray  # (N, T, z) the chosen assignment
    fault: np.ndarray  # (N, T, z)
    ranges: np.ndarray  # (N, T, z, k)
    location: np.ndarray  # (N, T, z)
    available: np.ndarray  # (N, T, z)
    prefs: np.ndarray  # (N, T, z) the policy's central-state preferences
    ref_prefs: np.ndarray  # (N, T, z) the reference (true-state MDP) preferences used in the cost
    cost: np.ndarray  # (N, T) eq. 21
    gamma: float
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def epochs(self) -> int:
        """T."""
        return int(self.cost.shape[1])

    def discounted_cost(self) -> np.ndarray:
        """sum_t gamma^t J(s_t, mu_t) per episode (eq. 21 discounted as the MDP's objective)."""
        return self.cost @ (self.gamma ** np.arange(self.epochs))


def episode_uniforms(seeds: Sequence[int] | np.ndarray, epochs: int, m: int, mode: bool = False) -> np.ndarray:
    """(N, T, m) uniforms: default_rng(seed).random((T, m)) per episode (prefix-stable in T), or the
    constant `MODE_U` for the most likely run."""
    seeds = np.asarray(seeds, dtype=np.int64).reshape(-1)
    if mode:
        return np.full((len(seeds), epochs, m), MODE_U)
    return np.stack([np.random.default_rng(int(s)).random((epochs, m)) for s in seeds])


def run_batch(
    ref: Policies,
    policy: BatchPolicy,
    world0: World,
    seeds: Sequence[int] | np.ndarray,
    epochs: int,
    *,
    range_loss: float = 0.0,
    mode: bool = False,
    dynamics: Dynamics | None = None,
) -> Trace:
    """Run len(seeds) episodes from world0 (one row per seed, or one row broadcast) for `epochs` epochs.

    `ref` gives the model (dynamics and cost) and the reference preferences charged in eq. 21; `policy`
    decides. `mode`: the most likely run (every event takes its outcome of probability >= 0.5).
    """
    model = ref.model
    dyn = dynamics or Dynamics.of(model, range_loss, ref.bids)
    seeds = np.asarray(seeds, dtype=np.int64).reshape(-1)
    n = len(seeds)
    w = world0.copy() if world0.n == n else world0.take(np.zeros(n, dtype=np.int64))
    u_all = episode_uniforms(seeds, epochs, dyn.n_uniforms, mode)
    reference = policy if isinstance(policy, MdpPolicy) and policy.pol is ref and not _blind(policy) else None
    ref_policy = reference or MdpPolicy(ref, "reference")
    k, z = model.k, model.z
    tr = {
        "goals": np.zeros((n, epochs + 1, k), dtype=np.int8),
        "assignment": np.zeros((n, epochs, z), dtype=np.int8),
        "fault": np.zeros((n, epochs, z), dtype=np.int8),
        "ranges": np.zeros((n, epochs, z, k), dtype=np.int8),
        "location": np.zeros((n, epochs, z), dtype=np.int8),
        "available": np.zeros((n, epochs, z), dtype=bool),
        "prefs": np.zeros((n, epochs, z), dtype=np.int8),
        "ref_prefs": np.zeros((n, epochs, z), dtype=np.int8),
    }
    cost = np.zeros((n, epochs))
    for t in range(epochs):
        prefs, mu = decide_batch(policy, w)
        if reference is None:
            _, rprefs = central_prefs(ref_policy, w)
        else:
            rprefs = prefs
        cost[:, t] = dyn.cost(w, rprefs, mu)
        tr["goals"][:, t] = w.goals
        tr["assignment"][:, t] = mu
        tr["fault"][:, t] = w.fault
        tr["ranges"][:, t] = w.ranges
        tr["location"][:, t] = w.location
        tr["available"][:, t] = w.available
        tr["prefs"][:, t] = prefs
        tr["ref_prefs"][:, t] = rprefs
        w = dyn.step(w, prefs, mu, u_all[:, t])
    tr["goals"][:, epochs] = w.goals
    return Trace(seeds=seeds, cost=cost, gamma=model.gamma, extra={"final": w}, **tr)


def _blind(p: MdpPolicy) -> bool:
    return p.blind_faults or p.blind_ranges


def trace_epochs(model: Model, tr: Trace, row: int = 0) -> list[dict[str, Any]]:
    """The `simulate --json` epoch records of one episode of a trace."""
    names = preference_names(model)
    out = []
    for t in range(tr.epochs):
        out.append(
            {
                "epoch": t,
                "goals": [int(x) for x in tr.goals[row, t]],
                "assignment": [int(x) for x in tr.assignment[row, t]],
                "faults": [int(x) for x in tr.fault[row, t]],
                "available": [bool(x) for x in tr.available[row, t]],
                "preferences": [names[int(p)] for p in tr.prefs[row, t]],
            }
        )
    return out


def simulate_case(
    pol: Policies,
    case: int,
    seed: int = 0,
    epochs: int = 10,
    *,
    policy: BatchPolicy | None = None,
    range_loss: float = 0.0,
    mode: bool = False,
) -> dict[str, Any]:
    """One episode from a Table 3 case: {"case", "seed", "epochs": [{"epoch", "goals", "assignment",
    "faults", "available", "preferences"}, ...]} (the `gcs-assign simulate --json` output)."""
    if epochs < 1:
        raise ValueError("epochs must be >= 1")
    tr = run_batch(
        pol, policy or MdpPolicy(pol), case_world(pol.model, case), [seed], epochs, range_loss=range_loss, mode=mode
    )
    return {"case": case, "seed": seed, "epochs": trace_epochs(pol.model, tr)}


def collapse(seq: Sequence[Sequence[int]]) -> list[list[int]]:
    """Consecutive repeats removed: the paper's way of writing an assignment sequence."""
    out: list[list[int]] = []
    for a in seq:
        a = [int(x) for x in a]
        if not out or out[-1] != a:
            out.append(a)
    return out


def paper_sequence(tr: Trace, row: int = 0) -> list[list[int]]:
    """The assignment sequence as the paper reports it: collapsed, up to the first decision after all
    goals are achieved (which the paper shows as the settling [0, 0]); the whole run if they never are."""
    done = np.flatnonzero(~tr.goals[row].any(axis=1))
    end = int(done[0]) if len(done) and done[0] < tr.epochs else tr.epochs - 1
    return collapse(tr.assignment[row, : end + 1])


def with_model(world: World, **changes: np.ndarray) -> World:
    """A copy of a world with some fields replaced (for hand-built states in tests and tools)."""
    return replace(world.copy(), **changes)


# ------------------------------------------------------------------------------------------- section 4.2

# The readings of section 4.2 (docs/paper-reproduction.md): Table 3's "None" preferences at t = 0, UAV 1
# away charging at the start of case 3, goal 2's first try failing ("ensures that goal 2 is achieved with
# more certainty"); every other event takes its most likely outcome.
PAPER_FAIL_FIRST = (2,)


def q_values(pol: Policies, cm: Any, state: int, none_preferences: bool = False) -> np.ndarray:
    """Q(s, mu) of every central action at one state from the saved values (eq. 10 one step), in the
    solver's sign (values are -cost-to-go, larger is better); with `none_preferences` the h2 term is the
    same for every action (Table 3's "None": no bids yet)."""
    mdp = cm.mdp
    v = np.asarray(pol.central_value, dtype=np.float64)
    q = np.empty(len(mdp.actions))
    k, z = pol.model.k, pol.model.z
    dec = cm.space.decode(int(state))
    g = tuple(int(dec[f"g{j + 1}"]) for j in range(k))
    for a in range(len(mdp.actions)):
        _, nxt, p = mdp.distribution(a, np.array([state]))
        j = float(mdp.full_cost(a)[state])
        if none_preferences:
            for i in range(z):
                a_i = int(dec[f"a{i + 1}"])
                u_i = cm.pack_u(int(dec[f"d{i + 1}"]), int(dec[f"f{i + 1}"]))
                rank = int(cm.rank[(*g, a_i, u_i, cm.actions[a][i])])
                j -= pol.model.central.h2[rank]
        q[a] = -j + pol.model.gamma * float(p @ v[nxt])
    return q


def paper_case(
    pol: Policies,
    case: int,
    *,
    none_initial: bool = True,
    away_start: bool = True,
    fail_first: Sequence[int] = PAPER_FAIL_FIRST,
    max_epochs: int = 12,
) -> dict[str, Any]:
    """One section 4.2 trajectory under the stated readings: {"case", "sequence", "outcomes"}; `sequence`
    lists the distinct successive assignments until all goals are done, the final [0, 0] included."""
    from policies.central import build_central

    model = pol.model
    k, z = model.k, model.z
    cm = build_central(model, pol.bids)
    w = case_world(model, case)
    if case == 3 and away_start:  # "UAV 1 is initially unavailable due to low battery"
        w.available[0, 0] = False
        w.away_pref[0, 0] = k + 1
    policy = MdpPolicy(pol)
    dyn = Dynamics.of(model, 0.0, pol.bids)
    tried: set[int] = set()
    seq: list[list[int]] = []
    outcomes: list[dict[str, Any]] = []
    for t in range(max_epochs):
        prefs, mu = decide_batch(policy, w)
        if t == 0 and none_initial:
            s = int(policy.central_index(w, prefs)[0])
            q = q_values(pol, cm, s, none_preferences=True)
            best = q.max()
            a = int(np.flatnonzero(q >= best - TIE_RTOL * (1 + abs(best)))[0])
            mu = np.array([pol.actions[a]], dtype=np.int64)
        mu_l = [int(x) for x in mu[0]]
        done_before = not w.goals[0].any()
        if not seq or seq[-1] != mu_l:
            seq.append(mu_l)
        if done_before:
            break
        u = np.full((1, dyn.n_uniforms), MODE_U)
        failed = []
        for i in range(z):
            j = mu_l[i]
            if j and w.goals[0, j - 1] > 0 and w.available[0, i]:
                if j in fail_first and j not in tried:
                    u[0, 3 * z + j - 1] = 1.0 - 1e-12  # this try fails
                    failed.append(j)
                tried.add(j)
        nw = dyn.step(w, prefs, mu, u)
        outcomes.append(
            {
                "epoch": t,
                "goals": [int(x) for x in w.goals[0]],
                "available": [bool(x) for x in w.available[0]],
                "faults": [int(x) for x in w.fault[0]],
                "assignment": mu_l,
                "achieved": [j + 1 for j in range(k) if w.goals[0, j] > 0 and nw.goals[0, j] == 0],
                "failed": failed,
            }
        )
        w = nw
    return {"case": case, "sequence": seq, "outcomes": outcomes}


# ------------------------------------------------------------------------------------------- planners


def random_world(model: Model, seeds: Sequence[int] | np.ndarray) -> World:
    """Random initial situations, one per seed, from `default_rng([seed, 1])` (a stream apart from the
    dynamics' `default_rng(seed)`, so every planner starts from the same states): goals 0..2 with at
    least one open, each UAV healthy with 0.6 else a uniform fault 2..18, each range flag 1 with 0.75,
    a uniform region, uncommitted, available with 0.9 (away for service if faulty, else charging)."""
    k, z, q = model.k, model.z, model.q
    rows = []
    for s in np.asarray(seeds, dtype=np.int64).reshape(-1):
        rng = np.random.default_rng([int(s), 1])
        goals = rng.integers(0, 3, size=k)
        if not goals.any():
            goals[rng.integers(0, k)] = 2
        fault = np.where(rng.random(z) < 0.6, 1, rng.integers(2, 19, size=z))
        ranges = (rng.random((z, k)) < 0.75).astype(np.int64)
        loc = rng.integers(1, q + 1, size=z)
        avail = rng.random(z) < 0.9
        away = np.where(fault > 1, k, k + 1)
        rows.append(make_world(model, goals, fault, ranges, locations=loc, available=avail, away_pref=away))
    return World(*(np.concatenate([getattr(w, f) for w in rows]) for f in _WORLD_FIELDS))


class TimedPlanner:
    """A planner wrapper that records the wall time of each decision (preferences + assignment)."""

    def __init__(self, inner: BatchPolicy) -> None:
        import time

        self.inner = inner
        self.name = inner.name
        self._clock = time.perf_counter
        self._t0: float | None = None
        self.decision_s: list[float] = []

    def uav_preferences(
        self, fault: np.ndarray, ranges: np.ndarray, goals: np.ndarray, location: np.ndarray, commitment: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The inner planner's values and preferences (starts the decision clock)."""
        if self._t0 is None:
            self._t0 = self._clock()
        return self.inner.uav_preferences(fault, ranges, goals, location, commitment)

    def assign(self, world: World, prefs: np.ndarray, values: np.ndarray) -> np.ndarray:
        """The inner planner's assignment (stops the decision clock)."""
        out = self.inner.assign(world, prefs, values)
        if self._t0 is not None:
            self.decision_s.append(self._clock() - self._t0)
        self._t0 = None
        return out


def run_planner(
    pol: Policies,
    planner: BatchPolicy,
    *,
    seed: int,
    epochs: int,
    episodes: int,
    case: int | None = 1,
    range_loss: float = 0.0,
) -> dict[str, Any]:
    """`gcs-assign simulate --planner` (issue 14): M episodes (seeds seed..seed+M-1, the same random numbers
    for every planner), one decision at a time so each is timed; eq. 21 discounted cost per episode with
    its mean and t-quantile 95 % half-width; decision p50/p99 in ms; the first episode's epochs."""
    seeds = np.arange(seed, seed + episodes)
    timed = TimedPlanner(planner)
    dyn = Dynamics.of(pol.model, range_loss, pol.bids)
    costs, first = [], None
    for e, s in enumerate(seeds):
        w0 = case_world(pol.model, case) if case is not None else random_world(pol.model, [s])
        tr = run_batch(pol, timed, w0, [s], epochs, range_loss=range_loss, dynamics=dyn)
        costs.append(float(tr.discounted_cost()[0]))
        if e == 0:
            first = trace_epochs(pol.model, tr)
    return planner_report(planner.name, costs, np.array(timed.decision_s) * 1000.0, first)


def planner_report(name: str, costs: Sequence[float], ms: np.ndarray, first: Any) -> dict[str, Any]:
    """The `simulate --planner --json` report: episodes, mean eq. 21 cost with its t-quantile 95 % half-width
    (None for one episode), decision p50/p99 in ms, the first episode's epochs."""
    from scipy import stats

    c = np.asarray(costs, dtype=np.float64)
    half = float(stats.t.ppf(0.975, len(c) - 1) * c.std(ddof=1) / math.sqrt(len(c))) if len(c) > 1 else None
    return {
        "planner": name,
        "episodes": len(c),
        "cost_mean": float(c.mean()),
        "cost_ci95": half,
        "decision_ms": {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99))},
        "epochs": first,
    }


PAPER_CASE_FAILS: dict[int, tuple[int, ...]] = {1: PAPER_FAIL_FIRST, 2: PAPER_FAIL_FIRST, 3: ()}
# goal 2's first try fails where the paper assigns goal 2 twice (cases 1 and 2); in case 3 goal 2 is first
# tried in [3, 2] and the next assignment is [0, 0], so that try succeeds


def reproduce_paper(pol: Policies, *, none_initial: bool = True, fail: bool = True) -> dict[str, Any]:
    """`gcs-assign reproduce --json`: {"sizes": {"n", "N", "x"}, "cases": [{"case", "sequence", "outcomes"}]}
    for the three Table 3 cases under the section 4.2 readings (paper_case)."""
    m = pol.model
    lv = pol.manifest.get("levels", {})
    sizes = {
        "n": int(lv.get("uav", {}).get("states", m.n_uav_states)),
        "N": int(lv.get("central", {}).get("states", m.n_central_states)),
        "x": int(len(pol.actions) - 1),
    }
    cases = []
    for case in CASES:
        fails = PAPER_CASE_FAILS[case] if fail else ()
        cases.append(paper_case(pol, case, none_initial=none_initial, fail_first=fails))
    return {"sizes": sizes, "cases": cases}
