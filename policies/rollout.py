"""Multiagent rollout (Bertsekas 2020, "Multiagent rollout algorithms and reinforcement learning"): the
online central decision for teams too large for an exact level 2.

At a central state x the assignment is chosen one UAV at a time, i = 1..z: UAV i tries every choice
u_i (no task, or a goal the UAVs before it did not take) with the earlier UAVs fixed at their chosen
u_1..u_{i-1} and the later ones completed by the base policy; each candidate is scored by its Q-factor

    Q(x, u) = J(x, u) + sum_{t=1}^{H-1} gamma^t J(x_t, mu_base(x_t))      (eq. 21 cost, eq. 18 discount)

estimated on M sampled paths of the model (the same random numbers for every candidate: common random
numbers), and the best one is kept. The base policy (`base`) is "greedy-partial" (default): the greedy
rule of policies.baselines.Greedy (nearest highest-priority reachable goal, joint, maintenance by rule),
then the available partially faulty UAVs left without a task are sent to the open goals nobody took (same key
order); or "greedy" alone. The cost is eq. 21 charged with the level-1 preferences (the solved bids,
eq. 18), exactly as policies.simulate charges every planner.

Guarantee: the base policy's own choice is always a candidate and the base's completion of a prefix is
consistent (fixing UAV i at its base choice and completing the rest by the base gives the base's joint
assignment; both phases are greedy matchings), so the chosen Q is <= the base policy's Q at every
state; with exact Q-factors this is rollout's cost improvement, J_rollout <= J_base (Bertsekas, Prop. 2
of the paper above). With the sampled, truncated Q used here the inequality holds for the estimates
(same samples for every candidate), not as a theorem on the true costs; tools/bench_scale.py measures it.

Cost per decision: at most z (k + 1) Q-factors, each M paths of H epochs of an O(z k) simulation step:
O(z^2 k^2 M H) arithmetic, linear in z in the number of Q-factors (against (k+1)^z joint assignments).
All episodes of a batch are simulated together (numpy), and speculatively all UAVs' candidates too: a
round simulates every remaining UAV's candidates assuming the UAVs before it keep their base choices, and
only a deviation from the base starts a new round for the UAVs after it (the same decisions as the
one-UAV-at-a-time loop, `_assign_plain`, tested). Options: refinement of close decisions (more samples
and a longer horizon only where the best candidate is better on average but not clear of the noise) and
a CPU budget (a backstop: after it the undecided UAVs keep their base choices).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from policies.artifacts import Policies
from policies.central import implied_states, option_ranks, option_values
from policies.config import N_FAULTS, Model
from policies.simulate import World, prefs_from_bids
from policies.solver import FactoredSolver
from policies.spaces import uav_space
from policies.uav import build_uav, fault_classes, fault_matrix, priority_chain

BASES = ("greedy", "greedy-partial")


def preference_table(model: Model, bids: np.ndarray, chunk: int = 1 << 20) -> np.ndarray:
    """Level-1 preference (0..k+2, the tie rule of Policies.preference, achieved goals read as none) of
    every level-1 state, from its bids (n, k+3): the reference preferences eq. 21 is charged with."""
    space = uav_space(model)
    k = model.k
    n = space.size
    if bids.shape != (n, k + 3):
        raise ValueError(f"bids: shape {bids.shape}, expected {(n, k + 3)}")
    out = np.empty(n, dtype=np.int8)
    for lo in range(0, n, chunk):
        idx = np.arange(lo, min(n, lo + chunk))
        d = space.digits(idx)
        goals = d[:, 1 + k : 1 + 2 * k]
        out[lo : lo + len(idx)] = prefs_from_bids(np.asarray(bids[lo : lo + len(idx)]), d[:, -1], goals, k)
    return out


@dataclass
class Level1:
    """A solved level 1 reduced to what the online planners need: the preference of every state."""

    prefs: np.ndarray  # (n,) int8, 0..k+2 (goal1..goalk, serv, charge, none)
    h_table: np.ndarray  # (k+1, 3^k, k+1, 36): eq. 21's H_i of the tied central model (central_h)
    states: int
    lumped_states: int
    iterations: int
    residual: float
    seconds: float


def solve_level1(model: Model, chunk: int = 1 << 20, progress: Callable[[int, float], None] | None = None) -> Level1:
    """Solve level 1 (eq. 10-11, factored and lumped) and derive every state's preference from the bids
    (eq. 18) on the lumped MDP, without the dense (n, k+3) bid table (1.3 GB for k = 5, q = 25);
    `progress(iteration, residual)` after each sweep."""
    t0 = time.perf_counter()
    um = build_uav(model)
    solver = FactoredSolver(um.mdp)
    res = solver.engine.solve(progress)  # lumped iterates = the original's (policies.lumping)
    eng = solver.engine
    lsizes = tuple(int(x) for x in eng.mdp.sizes)
    acts = range(len(um.decisions))
    q = np.stack([np.broadcast_to(eng.q_action(a, res.values), lsizes).reshape(-1) for a in acts], axis=1)
    space = uav_space(model)
    k, n = model.k, space.size
    blocks = solver.lumping.blocks if solver.lumping else tuple(np.arange(sz) for sz in space.sizes)
    lstrides = np.ones(len(lsizes), dtype=np.int64)
    for v in range(len(lsizes) - 2, -1, -1):
        lstrides[v] = lstrides[v + 1] * lsizes[v + 1]

    def bids_at(idx: np.ndarray) -> np.ndarray:
        d = space.digits(idx)
        return q[sum(np.asarray(blocks[v])[d[:, v]] * lstrides[v] for v in range(len(lsizes)))]

    gc_vars = [*range(1 + k, 1 + 2 * k), len(lsizes) - 1]  # goals and commitment
    if all(lsizes[v] == space.sizes[v] for v in gc_vars) and solver.lumping is not None:
        # goals and commitment are not lumped: the preference rule reads the same digits on the lumped
        # states, so compute it there and spread it back (Lumping.expand)
        ld = np.stack(np.unravel_index(np.arange(len(q)), lsizes), axis=1)
        small = prefs_from_bids(q, ld[:, -1], ld[:, 1 + k : 1 + 2 * k], k).astype(np.int8).reshape(lsizes)
        out = np.ascontiguousarray(solver.lumping.expand(small)).reshape(-1)
    else:
        out = np.empty(n, dtype=np.int8)
        for lo in range(0, n, chunk):
            idx = np.arange(lo, min(n, lo + chunk))
            d = space.digits(idx)
            out[lo : lo + len(idx)] = prefs_from_bids(bids_at(idx), d[:, -1], d[:, 1 + k : 1 + 2 * k], k)
    h = central_h(model, bids_at)
    return Level1(out, h, n, int(np.prod(lsizes)), res.iterations, res.residual, time.perf_counter() - t0)


def central_h(model: Model, bids_at: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """eq. 21's H_i = h1 + h2 + h3 (+ our switching and achieved-goal costs) of one UAV, as the tied central
    model defines it (policies.central.build_central's h_cost): table [mu, G (flat), own previous
    assignment a, (d, f) digit d * 18 + f - 1], h2 from the level-1 bids at the implied level-1 state.
    `bids_at(indices)` gives the bids (eq. 18) of level-1 states; no central model is built, so any z."""
    k, c = model.k, model.central
    grid, s, _, com = implied_states(model)  # (g..., a, d, f) with f fastest
    g_all, a_all, d_all, f_all = grid[:, :k], grid[:, k], grid[:, k + 1], grid[:, k + 2]
    b = np.asarray(bids_at(s), dtype=np.float64)
    pref = prefs_from_bids(b, com, g_all, k)
    rank = option_ranks(option_values(b, com, k), np.where(pref < k, pref + 1, 0))  # h2 levels (Table 2)
    open_a = np.take_along_axis(g_all, np.maximum(a_all - 1, 0)[:, None], axis=1)[:, 0] > 0
    fcls = fault_classes()[f_all - 1]
    sw = (d_all == 1) & (fcls == 0) & (a_all > 0) & open_a
    out = []
    for mu in range(k + 1):
        t = np.array(c.h2)[rank[:, mu]]
        if mu:
            t = t + np.array(c.h1)[fcls] + c.h3 * (1 - d_all) + c.achieved_cost * (g_all[:, mu - 1] == 0)
        t = t + c.switch_cost * (sw & (a_all != mu))
        out.append(t.reshape(3**k, k + 1, 2 * N_FAULTS))
    return np.stack(out)


def _cumulative(p: np.ndarray) -> np.ndarray:
    """Cumulative rows for inverse-CDF sampling, as policies.simulate (mass reaching 1 is infinite)."""
    cum = np.cumsum(p, axis=1)
    cum[cum >= 1.0 - 1e-12] = np.inf
    return cum


def _fault_lut(cum: np.ndarray, bins: int = 1024) -> tuple[np.ndarray, int]:
    """Inverse-CDF lookup of `(u >= cum[f]).sum()` by u's bin of width 1/bins (a power of 2, so the bin
    of u is exact): the count where it is constant on the bin, -1 where a breakpoint falls inside."""
    edges = np.arange(bins + 1) / bins
    lo = (cum[:, None, :] <= edges[None, :-1, None]).sum(axis=2)  # the count at the bin's left edge
    hi = (cum[:, None, :] < edges[None, 1:, None]).sum(axis=2)  # the count just below its right edge
    return np.where(lo == hi, lo, -1).reshape(-1), bins


@dataclass
class _State:
    """A batch of situations as arrays (rows, ...): the fields of policies.simulate.World."""

    goals: np.ndarray  # (N, k)
    fault: np.ndarray  # (N, z)
    ranges: np.ndarray  # (N, z, k)
    location: np.ndarray  # (N, z)
    commitment: np.ndarray  # (N, z)
    available: np.ndarray  # (N, z) bool
    away: np.ndarray  # (N, z)
    assignment: np.ndarray  # (N, z) the previous assignment (eq. 19's A; the switching cost reads it)

    @classmethod
    def of(cls, w: World) -> _State:
        """The arrays of a policies.simulate.World."""
        return cls(
            np.asarray(w.goals, dtype=np.int64),
            np.asarray(w.fault, dtype=np.int64),
            np.asarray(w.ranges, dtype=np.int64),
            np.asarray(w.location, dtype=np.int64),
            np.asarray(w.commitment, dtype=np.int64),
            np.asarray(w.available, dtype=bool),
            np.asarray(w.away_pref, dtype=np.int64),
            np.asarray(w.assignment, dtype=np.int64),
        )

    def world(self) -> World:
        """Back to a policies.simulate.World."""
        return World(self.goals, self.assignment, self.fault, self.ranges, self.location, self.commitment,
                     self.available, self.away)  # fmt: skip

    def take(self, rows: np.ndarray) -> _State:
        """The given rows."""
        return _State(*(getattr(self, f)[rows] for f in _FIELDS))

    def repeat(self, r: int) -> _State:
        """Every row repeated r times (row i becomes rows i*r .. i*r + r - 1)."""
        return _State(*(np.repeat(getattr(self, f), r, axis=0) for f in _FIELDS))


_FIELDS = ("goals", "fault", "ranges", "location", "commitment", "available", "away", "assignment")


class FastModel:
    """The model-level dynamics and eq. 21 cost of policies.simulate.Dynamics, vectorised over UAVs, with
    the greedy base policy and the level-1 reference preferences (a table over level-1 states)."""

    def __init__(self, model: Model, pref_table: np.ndarray, h_table: np.ndarray) -> None:
        k, z = model.k, model.z
        self.model, self.k, self.z = model, k, z
        space = uav_space(model)
        if pref_table.shape != (space.size,):
            raise ValueError(f"preference table: shape {pref_table.shape}, expected ({space.size},)")
        if h_table.shape != (k + 1, 3**k, k + 1, 2 * N_FAULTS):
            raise ValueError(f"H table: shape {h_table.shape}, expected {(k + 1, 3**k, k + 1, 2 * N_FAULTS)}")
        self.pref_table = np.asarray(pref_table, dtype=np.int64)
        self.h = np.asarray(h_table, dtype=np.float64)
        self.g_strides = 3 ** np.arange(k - 1, -1, -1)
        st = space.strides
        self.s_f, self.s_r, self.s_g = int(st[0]), st[1 : 1 + k].copy(), st[1 + k : 1 + 2 * k].copy()
        self.s_l, self.s_c = int(st[1 + 2 * k]), int(st[2 + 2 * k])
        self.fault_cum = _cumulative(fault_matrix(model))
        self.chain_cum = _cumulative(priority_chain(model))
        self.fclass = fault_classes()
        self.achieve = np.array(model.goals.achieve)[self.fclass]
        self.goal_region = np.array(model.uav.goal_region, dtype=np.int64)
        self.goal_cost = np.array([[model.central.zeta[j] * g * math.exp(g) for g in range(3)] for j in range(k)])
        dist = np.array(model.uav.search_cost, dtype=np.float64)  # (k, q): hbar(d_j, l)
        _, inv = np.unique(dist, return_inverse=True)
        rank = inv.reshape(dist.shape).astype(np.int64)
        self.nr = int(rank.max()) + 1
        self.rank_by_loc = np.ascontiguousarray(rank.T)  # (q, k)
        self.j_tie = (k - 1 - np.arange(k))[None, None, :]
        self.n_uniforms = 3 * z + 2 * k
        # the key ((g nr + nr - 1 - rank) z + z - 1 - i) k + k - 1 - j split as g * key_g + key_loc[i, l, j]
        self.key_g = self.nr * z * k
        i_tie = (z - 1 - np.arange(z))[:, None, None]
        self.key_loc = ((self.nr - 1 - self.rank_by_loc)[None, :, :] * z + i_tie) * k + self.j_tie  # (z, q, k)
        cc = self.chain_cum
        self.chain_c0, self.chain_c1 = np.ascontiguousarray(cc[:, 0]), np.ascontiguousarray(cc[:, 1])
        self.return_prob = float(model.central.return_prob)
        self._uavs = np.arange(z)[None, :]
        self._offset_cache: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        # fast paths of the simulation (the same values, fewer and smaller numpy operations)
        q = model.q
        self.key_loc_flat = np.ascontiguousarray(self.key_loc.reshape(z * q, k))  # [i q + l - 1, j]
        self._uav_q = (np.arange(z) * q - 1)[None, :]
        self.charge_table = self.pref_table == k + 1  # the reference preference is charge (eq. 21's away)
        self.h_flat = np.ascontiguousarray(self.h).reshape(-1)
        self.h_strides = (3**k * (k + 1) * 2 * N_FAULTS, (k + 1) * 2 * N_FAULTS, 2 * N_FAULTS)
        self.goal_cost_flat = self.goal_cost.reshape(-1)
        self._goal_off = (np.arange(k) * 3)[None, :]
        self.fault_lut, self.lut_bins = _fault_lut(self.fault_cum)
        self.achieve_f = self.achieve.astype(np.float64)

    # ------------------------------------------------------------------ policies

    def uav_index(self, s: _State) -> np.ndarray:
        """Level-1 state index (N, z) of every UAV (eq. 13: fault, ranges, goals, location, commitment)."""
        return (
            (s.fault - 1) * self.s_f
            + s.ranges @ self.s_r
            + (s.goals @ self.s_g)[:, None]
            + (s.location - 1) * self.s_l
            + s.commitment * self.s_c
        )

    def ref_prefs(self, s: _State) -> np.ndarray:
        """Level-1 preferences (N, z) of every UAV (the solved bids' best decision, eq. 18)."""
        return self.pref_table[self.uav_index(s)]

    def greedy_keys(self, s: _State) -> np.ndarray:
        """policies.baselines.Greedy's pair key (N, z, k): priority, then nearer, then lower UAV, goal."""
        return (s.goals * self.key_g)[:, None, :] + self.key_loc[self._uavs, s.location - 1]

    def greedy_prefs(self, s: _State, keys: np.ndarray) -> np.ndarray:
        """Greedy's preferences (N, z): serv if faulty, charge if goals are open but none in reach, else the
        best reachable goal, else none."""
        k = self.k
        open_ = (s.goals > 0)[:, None, :]
        reach = open_ & (s.ranges > 0)
        best = np.argmax(np.where(reach, keys, -1), axis=2)
        any_reach = reach.any(axis=2)
        pref = np.where(any_reach, best, k + 2)
        pref = np.where(open_.any(axis=2) & ~any_reach, k + 1, pref)
        return np.where(s.fault > 1, k, pref)

    def greedy_assign(self, s: _State, keys: np.ndarray, fixed: np.ndarray | None = None) -> np.ndarray:
        """Greedy's joint assignment (N, z); `fixed` (N, z) >= 0 pins a UAV's choice (0 = none) and the
        rest are completed greedily around it (fixed goals are taken)."""
        return self._match(s, keys, fixed, partial=False)

    def base_assign(
        self, s: _State, keys: np.ndarray, fixed: np.ndarray | None = None, base: str = "greedy"
    ) -> np.ndarray:
        """The base policy's joint assignment (N, z), `fixed` pinned as in greedy_assign. "greedy": greedy's;
        "greedy-partial": then the available partially faulty UAVs (fault class 1) left without a task,
        with range, take the open goals still free by the same key order (pinned UAVs stay as pinned)."""
        return self._match(s, keys, fixed, partial=base != "greedy")

    def _match(self, s: _State, keys: np.ndarray, fixed: np.ndarray | None, partial: bool) -> np.ndarray:
        """Greedy matching by key; with `partial`, the partially faulty UAVs' pairs ranked below every
        healthy pair (one loop: the same as matching the healthy UAVs first, then the partial ones on the
        goals left)."""
        n, z, k = s.goals.shape[0], self.z, self.k
        reach = (s.goals > 0)[:, None, :] & (s.ranges > 0)
        if partial:
            cls = self.fclass[s.fault - 1]
            healthy, part = s.available & (cls == 0), s.available & (cls == 1)
            cand = np.where(healthy[:, :, None] & reach, keys + 3 * self.key_g, -1)  # above any key (g <= 2)
            cand = np.where(part[:, :, None] & reach, keys, cand)
        else:
            cand = np.where((s.available & (s.fault == 1))[:, :, None] & reach, keys, -1)
        mu = np.zeros((n, z), dtype=np.int64)
        if fixed is not None:
            pinned = fixed >= 0
            mu = np.where(pinned, fixed, 0)
            cand = np.where(pinned[:, :, None], -1, cand)
            taken = np.zeros((n, k + 1), dtype=bool)
            np.put_along_axis(taken, np.where(pinned, fixed, 0), True, axis=1)
            cand = np.where(taken[:, None, 1:], -1, cand)
        rows = np.arange(n)
        flat = cand.reshape(n, z * k)
        for _ in range(min(z, k)):
            best = np.argmax(flat, axis=1)
            good = flat[rows, best] >= 0
            if not good.any():
                break
            r, b = rows[good], best[good]
            i, j = b // k, b % k
            mu[r, i] = j + 1
            c3 = flat.reshape(n, z, k)
            c3[r, i, :] = -1
            c3[r, :, j] = -1
        return mu

    # ------------------------------------------------------------------ fast paths (the same values)

    def fast_keys(self, s: _State) -> np.ndarray:
        """greedy_keys (equal values) by one row gather."""
        return np.take(self.key_loc_flat, self._uav_q + s.location, axis=0) + (s.goals * self.key_g)[:, None, :]

    def leave_prefs(self, s: _State) -> np.ndarray:
        """What of greedy_prefs `step` reads: serv (k) if faulty, charge (k + 1) if goals are open but none
        in reach, else k + 2 (stays: a goal or none, which step does not distinguish)."""
        k = self.k
        open_ = s.goals > 0
        reach = (open_[:, None, :] & (s.ranges > 0)).any(axis=2)
        pref = np.where(open_.any(axis=1)[:, None] & ~reach, k + 1, k + 2)
        return np.where(s.fault > 1, k, pref)

    def fast_cost(self, s: _State, mu: np.ndarray) -> np.ndarray:
        """cost(s, mu, ref_prefs(s)) (equal values) with the charge table and flat indices."""
        away = self.charge_table[self.uav_index(s)]
        jg = self.goal_cost_flat[self._goal_off + s.goals].sum(axis=1)
        a, b, c = self.h_strides
        hidx = mu * a + ((s.goals @ self.g_strides) * b)[:, None] + s.assignment * c + s.fault - 1
        hidx += (s.available & ~away) * N_FAULTS
        return jg + self.h_flat[hidx].sum(axis=1)

    def fast_step(self, s: _State, prefs: np.ndarray, mu: np.ndarray, u: np.ndarray) -> _State:
        """step (equal outcomes) with flat indices and the fault transition by lookup (fast_lut)."""
        k, z = self.k, self.z
        g, avail = s.goals, s.available
        n = g.shape[0]
        off_k, off_zk, off_k1 = self._offsets(n)
        flying = avail & (mu > 0)
        leaving = avail & (mu == 0) & ((prefs == k) | (prefs == k + 1))
        j = mu - 1
        j[j < 0] = 0  # (N, z)
        jk = off_k + j
        g_j = g.reshape(-1)[jk]
        r_j = s.ranges.reshape(-1)[off_zk + j]
        flies = flying & (g_j > 0)
        p = np.where(flies & (r_j > 0), self.achieve_f[s.fault - 1] * r_j, 0.0)
        ach_p = np.zeros((n, k + 1))
        ach_p.reshape(-1)[off_k1 + mu] = p  # distinct goals: no two flying UAVs write the same goal
        achieved = u[:, 3 * z : 3 * z + k] < ach_p[:, 1:]
        uc = u[:, 3 * z + k : 3 * z + 2 * k]
        chained = (uc >= self.chain_c0[g]).astype(np.int64) + (uc >= self.chain_c1[g])
        new_g = np.where(achieved, 0, chained)
        evolve = avail & ~leaving
        uf = u[:, 0 : 3 * z : 3]
        nf = self.fault_lut[(s.fault - 1) * self.lut_bins + (uf * self.lut_bins).astype(np.int64)]
        amb = nf < 0
        if amb.any():
            r, i = np.nonzero(amb)
            nf[r, i] = (uf[r, i, None] >= self.fault_cum[s.fault[r, i] - 1]).sum(axis=1)
        fault = np.where(evolve, nf + 1, s.fault)
        location = np.where(flying, self.goal_region[j], np.where(leaving, self.model.base_region, s.location))
        commitment = np.where(flies & (new_g.reshape(-1)[jk] > 0), mu, 0)
        back = ~avail & (u[:, 1 : 3 * z : 3] < self.return_prob)
        fault = np.where(back & (s.away == k), 1, fault)
        ranges = s.ranges
        recharged = back & (s.away == k + 1)
        if recharged.any():
            ranges = np.where(recharged[:, :, None], 1, ranges)
        away = np.where(leaving, prefs, np.where(back, k + 2, s.away))
        return _State(new_g, fault, ranges, location, commitment, evolve | back, away, mu)

    def _offsets(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Flat-index row offsets (N, 1) for (N, k) and (N, k + 1) arrays and (N, z) of (N, z, k) ones."""
        o = self._offset_cache.get(n)
        if o is None:
            r = np.arange(n)[:, None]
            o = self._offset_cache[n] = (r * self.k, r * (self.z * self.k) + self._uavs * self.k, r * (self.k + 1))
        return o

    # ------------------------------------------------------------------ model

    def cost(self, s: _State, mu: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """eq. 21: sum_j zeta_j g_j e^{g_j} + sum_i H_i(mu_i) on the central state (G, previous assignment,
        per UAV (d, f)), a UAV whose reference preference is charge counting as away (policies.simulate)."""
        jg = self.goal_cost[np.arange(self.k)[None, :], s.goals].sum(axis=1)
        gidx = (s.goals @ self.g_strides)[:, None]
        u = (s.available & (ref != self.k + 1)) * N_FAULTS + s.fault - 1
        return jg + self.h[mu, gidx, s.assignment, u].sum(axis=1)

    def step(self, s: _State, prefs: np.ndarray, mu: np.ndarray, u: np.ndarray) -> _State:
        """policies.simulate.Dynamics.step with all UAVs at once (same uniforms, same outcomes; tested against
        it): fast_step, which reads of the preferences only who leaves for service or charging."""
        return self.fast_step(s, prefs, mu, u)


class RolloutPlanner:
    """The multiagent rollout planner as a policies.simulate.BatchPolicy (see the module docstring).

    Preferences are greedy's rule (both bases share it), so the planner differs from its base only in the
    assignment and the cost-improvement argument applies to the base itself. `base`: "greedy-partial"
    (default: greedy, then free partially faulty UAVs with range to the goals left open; measured better
    than greedy, docs/teams.md section 5) or "greedy" (policies.baselines.Greedy). `horizon` H and
    `samples` M set the Q-factor estimate; `seed` the planner's own random numbers (independent of the
    world's). `confidence` c: a UAV leaves its base choice only for a candidate whose paired mean Q
    difference plus c standard errors is below 0 (c = 0: the plain sampled argmin; default 2, section 5).
    `speculate` (default) simulates all remaining UAVs' candidates per round (the same decisions as the
    one-UAV-at-a-time loop, fewer numpy calls); `budget` (CPU seconds per situation, so budget x N for a
    batch of N; default None: off) is a backstop: once spent, no new round starts and the undecided UAVs
    keep their base choices (a round under way is finished); `budget_hits` counts the assign calls it cut.
    `refine_samples`, `refine_horizon` (default 0: off): re-estimate close decisions (`_decide`)."""

    method = "multiagent rollout (Bertsekas), base policy greedy-partial"  # per instance: its base

    def __init__(
        self,
        pol: Policies | Model,
        pref_table: np.ndarray | None = None,
        h_table: np.ndarray | None = None,
        horizon: int = 10,
        samples: int = 8,
        seed: int = 0,
        name: str = "rollout",
        confidence: float = 2.0,
        speculate: bool = True,
        budget: float | None = None,
        refine_samples: int = 0,
        refine_horizon: int | None = None,
        base: str = "greedy-partial",
    ) -> None:
        """`RolloutPlanner(pol)` for a loaded artifact (policy13's planner interface), or
        `RolloutPlanner(model, pref_table, h_table)` from solve_level1 (no dense bids needed)."""
        if isinstance(pol, Model):
            model = pol
            if pref_table is None or h_table is None:
                raise ValueError("rollout: a Model needs pref_table and h_table (policies.rollout.solve_level1)")
        else:
            model = pol.model
            bids = pol.bids
            if pref_table is None:
                pref_table = preference_table(model, np.asarray(bids))
            if h_table is None:
                h_table = central_h(model, lambda idx: np.asarray(bids[idx]))
        if horizon < 1 or samples < 1:
            raise ValueError("rollout: horizon and samples must be >= 1")
        self.model = model
        self.name = name
        self.fast = FastModel(model, pref_table, h_table)
        self.horizon, self.samples = int(horizon), int(samples)
        self.rng = np.random.default_rng(seed)
        self.confidence = float(confidence)
        self.gamma = model.gamma
        self.speculate = bool(speculate)
        self.budget = None if budget is None else float(budget)  # CPU seconds per situation (backstop)
        self.rounds = 0  # simulation rounds of the last assign (the most of its chunks)
        self.budget_hits = 0  # assign calls (all batches so far) cut short by the budget
        if refine_samples < 0 or (refine_horizon is not None and refine_horizon < 1):
            raise ValueError("rollout: refine_samples must be >= 0 and refine_horizon >= 1")
        self.refine_samples = int(refine_samples)
        self.refine_horizon = self.horizon if refine_horizon is None else int(refine_horizon)
        self.refined = 0  # close decisions re-estimated (all calls so far)
        if base not in BASES:
            raise ValueError(f"rollout: base {base!r} is not one of {BASES}")
        self.base = base
        self.method = f"multiagent rollout (Bertsekas), base policy {base}"
        self.max_rows = 1 << 15  # simulated paths per speculative round (memory bound for large batches)

    def uav_preferences(
        self, fault: np.ndarray, ranges: np.ndarray, goals: np.ndarray, location: np.ndarray, commitment: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The base policy's per-UAV preferences (greedy's rule) and a score per decision."""
        s = _State(
            np.asarray(goals, dtype=np.int64),
            np.asarray(fault, dtype=np.int64)[:, None],
            np.asarray(ranges, dtype=np.int64)[:, None, :],
            np.asarray(location, dtype=np.int64)[:, None],
            np.asarray(commitment, dtype=np.int64)[:, None],
            np.ones((len(fault), 1), dtype=bool),
            np.zeros((len(fault), 1), dtype=np.int64),
            np.zeros((len(fault), 1), dtype=np.int64),
        )
        f, k = self.fast, self.model.k
        rank = f.rank_by_loc[s.location[:, 0] - 1]  # (N, k)
        keys = (s.goals * f.nr + (f.nr - 1 - rank)) * k + (k - 1 - np.arange(k))[None, :]
        pref = f.greedy_prefs(s, keys[:, None, :])[:, 0]
        values = np.zeros((len(pref), self.model.k + 3))
        values[:, : self.model.k] = keys
        values[np.arange(len(pref)), pref] = keys.max(axis=1, initial=0) + 1.0
        return values, pref

    def _q(
        self, s0: _State, prefs0: np.ndarray, fixed: np.ndarray, u: np.ndarray, horizon: int | None = None
    ) -> np.ndarray:
        """Sampled Q-factors (rows,) of the first-epoch assignments pinned by `fixed` (rest greedy), then
        the base policy for H - 1 epochs; u (rows, H, m) are the rows' uniforms."""
        f = self.fast
        horizon = self.horizon if horizon is None else horizon
        s = s0
        mu = f.base_assign(s, f.fast_keys(s), fixed, self.base)
        total = f.fast_cost(s, mu)
        s = f.fast_step(s, prefs0, mu, u[:, 0])
        disc = 1.0
        for t in range(1, horizon):
            disc *= self.gamma
            mu = f.base_assign(s, f.fast_keys(s), None, self.base)
            total = total + disc * f.fast_cost(s, mu)
            if t + 1 < horizon:
                # step reads only who leaves for service or charging from the preferences (leave_prefs)
                s = f.fast_step(s, f.leave_prefs(s), mu, u[:, t])
        return total

    def assign(self, world: World, prefs: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Multiagent rollout assignment (N, z) for every situation of the batch (module docstring)."""
        s = _State.of(world)
        prefs = np.asarray(prefs, dtype=np.int64)
        n = s.goals.shape[0]
        u = self.rng.random((n, self.samples, self.horizon, self.fast.n_uniforms))
        # per situation, the seed of its refinement paths (the same whichever UAV and round asks)
        seeds = self.rng.integers(0, 2**63, size=n) if self.refine_samples else np.zeros(n, dtype=np.int64)
        if not self.speculate:
            return self._assign_plain(s, prefs, u, seeds)
        # situations are independent: chunks bound the round's rows (z (k + 1) M per situation at most)
        chunk = max(1, self.max_rows // (self.model.z * (self.model.k + 1) * self.samples))
        if n <= chunk:
            return self._assign_speculative(s, prefs, u, seeds)
        parts, rounds = [], 0
        for lo in range(0, n, chunk):
            r = np.arange(lo, min(n, lo + chunk))
            parts.append(self._assign_speculative(s.take(r), prefs[r], u[r], seeds[r]))
            rounds = max(rounds, self.rounds)
        self.rounds = rounds
        return np.concatenate(parts)

    def _score(self, q: np.ndarray, qb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Mean paired difference and confidence score (rows, c) of candidates' sampled Q (rows, c, m)
        against the base's qb (rows, m), and the tolerance (rows,): deviate only where score < -tolerance."""
        d = q - qb[:, None, :]  # paired differences (common random numbers)
        mean = d.mean(axis=2)
        score = mean
        m = q.shape[2]
        if m > 1 and self.confidence > 0:
            score = mean + self.confidence * d.std(axis=2, ddof=1) / math.sqrt(m)
        return mean, score, 1e-9 * (1.0 + np.abs(qb.mean(axis=1)))

    def _decide(
        self,
        s: _State,
        prefs: np.ndarray,
        seeds: np.ndarray,
        rows: np.ndarray,
        fixed_b: np.ndarray,
        fixed_c: np.ndarray,
        q: np.ndarray,
        qb: np.ndarray,
        valid: np.ndarray,
        base: np.ndarray,
    ) -> np.ndarray:
        """The choice (pairs,) of each (situation, UAV) pair from its candidates' sampled Q (pairs, k+1, m)
        and the base's qb (pairs, m): a candidate clear of the noise (score < -tolerance), else, with
        refinement on, the best-mean candidate if it is better on average and its re-estimate on
        refine_samples fresh paths of refine_horizon epochs is clear; else the base choice. `fixed_c(v)`
        gives the pairs' pinned first assignments with candidate v (pairs, z); fixed_b the base's."""
        mean, score, tol = self._score(q, qb)
        score = np.where(valid, score, np.inf)
        best = np.argmin(score, axis=1)
        ra = np.arange(len(best))
        better = score[ra, best] < -tol
        out = np.where(better, best, base)
        if self.refine_samples:
            mean = np.where(valid, mean, np.inf)
            top = np.argmin(mean, axis=1)
            close = np.flatnonzero(~better & (mean[ra, top] < -tol))
            if len(close):
                self.refined += len(close)
                ok = self._refine(s, prefs, seeds, rows[close], fixed_b[close], fixed_c(top)[close])
                out[close] = np.where(ok, top[close], base[close])
        return out

    def _refine(
        self, s: _State, prefs: np.ndarray, seeds: np.ndarray, rows: np.ndarray, fixed_b: np.ndarray,
        fixed_c: np.ndarray,
    ) -> np.ndarray:  # fmt: skip
        """Whether each candidate (pairs, z pinned) beats its base (pairs, z) clearly on the re-estimate."""
        m2, h2, nu = self.refine_samples, self.refine_horizon, self.fast.n_uniforms
        ur = np.stack([np.random.default_rng(int(seeds[r])).random((m2, h2, nu)) for r in rows])
        both = np.concatenate([rows, rows])
        sub = s.take(both).repeat(m2)
        fixed = np.repeat(np.concatenate([fixed_b, fixed_c]), m2, axis=0)
        uu = np.concatenate([ur, ur]).reshape(2 * len(rows) * m2, h2, nu)
        q = self._q(sub, np.repeat(prefs[both], m2, axis=0), fixed, uu, h2).reshape(2, len(rows), 1, m2)
        _, score, tol = self._score(q[1], q[0][:, 0])
        return score[:, 0] < -tol

    def _assign_plain(self, s: _State, prefs: np.ndarray, u: np.ndarray, seeds: np.ndarray) -> np.ndarray:
        """The reference implementation: one UAV at a time, one batched simulation per UAV."""
        f, k, z = self.fast, self.model.k, self.model.z
        n = s.goals.shape[0]
        m = self.samples
        chosen = np.full((n, z), -1, dtype=np.int64)
        goal_open = np.concatenate([np.ones((n, 1), dtype=bool), s.goals > 0], axis=1)  # (n, k+1), 0 = no task
        all_rows = np.arange(n)
        keys0 = f.greedy_keys(s)
        t0 = time.process_time()
        self.rounds = 0
        for i in range(z):
            if self.budget is not None and self.rounds and time.process_time() - t0 > self.budget * n:
                chosen = f.base_assign(s, keys0, chosen, self.base)  # the rest keep their base choices
                self.budget_hits += 1
                break
            # the greedy completion of the prefix gives UAV i's base choice (consistent completion)
            base_i = f.base_assign(s, keys0, chosen, self.base)[:, i]
            taken = np.zeros((n, k + 1), dtype=bool)
            np.put_along_axis(taken, np.maximum(chosen, 0), True, axis=1)
            taken[:, 0] = False
            # candidates: the base choice, no task, and the open goals no earlier UAV took (an unavailable
            # UAV's only candidate is the base's no task: a task would only add h3, eq. 21)
            valid = goal_open & ~taken & s.available[:, i : i + 1]
            valid[all_rows, base_i] = True
            valid[:, 0] = True
            chosen[:, i] = base_i
            active = np.flatnonzero(valid.sum(axis=1) > 1)
            if len(active) == 0:
                continue
            cols = np.flatnonzero(valid[active].any(axis=0))
            self.rounds += 1
            na, c = len(active), len(cols)
            sub = s.take(active).repeat(c * m)
            fixed = np.repeat(chosen[active][:, None, :], c, axis=1)  # (na, c, z)
            fixed[:, :, i] = cols[None, :]
            fixed = np.repeat(fixed, m, axis=1).reshape(na * c * m, z)
            ua = np.broadcast_to(u[active][:, None], (na, c, m, *u.shape[2:])).reshape(na * c * m, *u.shape[2:])
            q = self._q(sub, np.repeat(prefs[active], c * m, axis=0), fixed, ua).reshape(na, c, m)
            ra = np.arange(na)
            qb = q[ra, np.searchsorted(cols, base_i[active])]  # (na, m): the base choice, same samples
            qfull = np.broadcast_to(qb[:, None, :], (na, k + 1, m)).copy()
            qfull[:, cols] = q
            fixed_b = chosen[active].copy()  # the base's pinned first assignment: prefix and base_i

            def fixed_c(v: np.ndarray, fixed_b: np.ndarray = fixed_b, i: int = i) -> np.ndarray:
                out = fixed_b.copy()
                out[:, i] = v
                return out

            # keep the base choice unless a candidate is better (the cost-improvement argument)
            chosen[active, i] = self._decide(s, prefs, seeds, active, fixed_b, fixed_c, qfull, qb,
                                             valid[active], base_i[active])  # fmt: skip
        return chosen

    def _assign_speculative(self, s: _State, prefs: np.ndarray, u: np.ndarray, seeds: np.ndarray) -> np.ndarray:
        """The same decisions as `_assign_plain`, with fewer, larger simulations: every remaining UAV's
        candidates are simulated in one batch on the assumption that the UAVs before it keep their base
        choices (the greedy completion g of the decided prefix, consistent). Where UAV j deviates, the
        stages after j are discarded and re-simulated with the new prefix; all base candidates of a round
        share one joint first assignment (g), so it is simulated once. With a `budget`, no new round starts
        after that much CPU time: the undecided UAVs keep their base choices (the cost improvement holds)."""
        f, k, z = self.fast, self.model.k, self.model.z
        n = s.goals.shape[0]
        m = self.samples
        chosen = np.full((n, z), -1, dtype=np.int64)
        start = np.zeros(n, dtype=np.int64)  # each row's first undecided UAV
        goal_open = np.concatenate([np.ones((n, 1), dtype=bool), s.goals > 0], axis=1)  # (n, k+1)
        keys0 = f.greedy_keys(s)
        stage = np.arange(z)
        pending = np.arange(n)
        self.rounds = 0
        t0 = time.process_time()
        while len(pending):
            npd = len(pending)
            sp = s.take(pending)
            g = f.base_assign(sp, keys0[pending], chosen[pending], self.base)  # (npd, z): base choices
            if self.budget is not None and self.rounds and time.process_time() - t0 > self.budget * n:
                chosen[pending] = g  # backstop: the undecided UAVs keep their base choices
                self.budget_hits += 1
                break
            onehot = np.zeros((npd, z, k + 1), dtype=bool)
            np.put_along_axis(onehot, g[:, :, None], True, axis=2)
            onehot[:, :, 0] = False
            taken = (np.cumsum(onehot, axis=1) - onehot) > 0  # goals taken by the UAVs before each one
            valid = goal_open[pending][:, None, :] & ~taken & sp.available[:, :, None]
            valid[:, :, 0] = True
            np.put_along_axis(valid, g[:, :, None], True, axis=2)
            live = stage[None, :] >= start[pending][:, None]
            multi = live & (valid.sum(axis=2) > 1)  # (npd, z): stages with a choice to make
            cand = valid & multi[:, :, None]
            np.put_along_axis(cand, g[:, :, None], False, axis=2)  # the base: one shared path per row
            tr, tj, tv = np.nonzero(cand)  # candidate triples (row, stage, choice), stage and choice ascending
            has = multi.any(axis=1)
            br = np.flatnonzero(has)  # rows with a base path
            if len(br) == 0:
                chosen[pending] = g
                break
            self.rounds += 1
            fixed_c = g[tr].copy()
            fixed_c[stage[None, :] > tj[:, None]] = -1
            fixed_c[np.arange(len(tr)), tj] = tv
            rows = np.concatenate([br, tr])  # base paths first
            fixed = np.repeat(np.concatenate([g[br], fixed_c]), m, axis=0)
            nt = len(rows)
            sub = sp.take(rows).repeat(m)
            ua = u[pending[rows]].reshape(nt * m, *u.shape[2:])
            q = self._q(sub, np.repeat(prefs[pending[rows]], m, axis=0), fixed, ua).reshape(nt, m)
            qb_row = np.zeros((npd, m))
            qb_row[br] = q[: len(br)]
            qc = q[len(br) :]
            # per (row, stage) pair: the candidates' scores padded to k+1 choices, the base at 0 difference
            pr, pj = np.nonzero(multi)
            pair = np.full((npd, z), -1, dtype=np.int64)
            pair[pr, pj] = np.arange(len(pr))
            qmat = np.broadcast_to(qb_row[pr][:, None, :], (len(pr), k + 1, m)).copy()
            qmat[pair[tr, tj], tv] = qc
            fixed_b = g[pr]

            def fixed_c(v: np.ndarray, fixed_b: np.ndarray = fixed_b, pj: np.ndarray = pj) -> np.ndarray:
                out = np.where(stage[None, :] > pj[:, None], -1, fixed_b)
                out[np.arange(len(pj)), pj] = v
                return out

            decided = self._decide(s, prefs, seeds, pending[pr], fixed_b, fixed_c, qmat, qb_row[pr],
                                   valid[pr, pj], g[pr, pj])  # fmt: skip
            dev = np.zeros((npd, z), dtype=bool)
            dev[pr, pj] = decided != g[pr, pj]
            any_dev = dev.any(axis=1)
            first = np.where(any_dev, np.argmax(dev, axis=1), z)
            keep = stage[None, :] < first[:, None]
            cp = np.where(keep, g, chosen[pending])
            hit = np.flatnonzero(any_dev)
            cp[hit, first[hit]] = decided[pair[hit, first[hit]]]
            chosen[pending] = cp
            start[pending] = first + 1
            pending = pending[any_dev & (first + 1 < z)]
        return chosen
