"""Level 1: the per-UAV fault-aware goal-bidding MDP (eq. 13-18) as a factored MDP.

Solver variables are the fields of `policies.spaces.uav_space` one for one:
f (index 0), r_1..r_k (1..k), g_1..g_k (k+1..2k), l (2k+1), c (2k+2); all tables use 0-based digits
(f digit = fault index - 1, l digit = region - 1). Decisions: goal1..goalk, serv, charge, continue (eq. 14).

The pieces a model-level simulator needs are attributes of `UavModel` (see its docstring); the factors
themselves are in `UavModel.mdp.factors[decision]`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from policies.config import HEALTHY, N_FAULTS, PARTIAL, SEVERE, Model, model_fault_class
from policies.factored import Factor, FactoredMDP
from policies.spaces import MixedRadix, uav_decisions, uav_space


def fault_classes() -> np.ndarray:
    """Class (0 healthy, 1 partial, 2 severe) of each fault digit 0..17."""
    return np.array([model_fault_class(f) for f in range(1, N_FAULTS + 1)], dtype=np.int64)


def fault_matrix(model: Model) -> np.ndarray:
    """Pr(f' | f) for every decision except serv (eq. 17, Table 2 made row-stochastic, docs/model.md)."""
    p = model.faults
    F = np.zeros((N_FAULTS, N_FAULTS))
    # f = 1 (digit 0): to {2,3,4} with healthy_to_partial, uniformly; otherwise stays healthy
    F[0, 0] = 1.0 - p.healthy_to_partial
    F[0, 1:4] = p.healthy_to_partial / 3
    # f in {2,3,4}: degrade with partial_degrade; of that, degrade_camera to 10..18, the rest to 5..9
    for i in range(1, 4):
        F[i, i] = 1.0 - p.partial_degrade
        F[i, 4:9] += p.partial_degrade * (1.0 - p.degrade_camera) / 5
        F[i, 9:18] += p.partial_degrade * p.degrade_camera / 9
    # f in 5..9: the camera fails (f -> f + 9) with low_to_camera, else absorbing
    for i in range(4, 9):
        F[i, i] = 1.0 - p.low_to_camera
        F[i, i + 9] += p.low_to_camera
    # f in 10..18: absorbing (Table 2: Pr(f' > 9 | f > 9) = 1)
    for i in range(9, 18):
        F[i, i] = 1.0
    return F


def class_matrix(model: Model) -> np.ndarray:
    """Pr(class' | class): the fault matrix aggregated to the three classes (exactly lumpable, see tests)."""
    F = fault_matrix(model)
    cls = fault_classes()
    C = np.zeros((3, 3))
    for a in (HEALTHY, PARTIAL, SEVERE):
        rows = F[cls == a]
        for b in (HEALTHY, PARTIAL, SEVERE):
            C[a, b] = rows[:, cls == b].sum(axis=1).mean()
    return C


def priority_chain(model: Model) -> np.ndarray:
    """Exogenous Pr(g' | g) of a goal that is not achieved this epoch (recurrence and priority change)."""
    return np.array(model.goals.priority_chain, dtype=np.float64)


def pursued_goal_cpt(chain: np.ndarray, achieve: np.ndarray) -> np.ndarray:
    """Pr(g' | g, x) for a pursued goal, x indexing the achievement probability `achieve[x]` (eq. 17):
    an open goal is achieved (g' = 0) with that probability, else follows the exogenous chain."""
    n = len(achieve)
    t = np.broadcast_to(chain[:, None, :], (3, n, 3)).copy()
    for g in (1, 2):
        t[g] = (1.0 - achieve)[:, None] * chain[g][None, :]
        t[g, :, 0] += achieve
    return t


@dataclass
class UavModel:
    """Level-1 MDP with its pieces as documented attributes.

    space: the state space (fields f, r1.., g1.., l, c).  decisions: eq. 14 names.
    fault_matrix[f, f']: Pr(f'|f) (digits), every decision but serv; serv gives f' ~ fault_matrix[0] (repaired).
    achieve[f]: Pr(goal achieved | pursued open goal in range, fault digit f).
    chain[g, g']: exogenous priority chain.  goal_region[j], base: 0-based region digits.
    common_cost: J terms that do not depend on the decision, broadcast over (f, r, g, l, c).
    hbar[d]: hbar(d, l) (and for continue hbar(d_c, l)) broadcast over the same axes.  mdp: the FactoredMDP.
    """

    model: Model
    space: MixedRadix
    decisions: tuple[str, ...]
    fault_matrix: np.ndarray
    fault_class: np.ndarray
    achieve: np.ndarray
    chain: np.ndarray
    goal_region: np.ndarray
    base: int
    common_cost: np.ndarray
    hbar: tuple[np.ndarray, ...]
    mdp: FactoredMDP

    # solver variable positions
    @property
    def var_f(self) -> int:
        """Variable index of f."""
        return 0

    def var_r(self, j: int) -> int:
        """Variable index of r_{j+1}."""
        return 1 + j

    def var_g(self, j: int) -> int:
        """Variable index of g_{j+1}."""
        return 1 + self.model.k + j

    @property
    def var_l(self) -> int:
        """Variable index of l."""
        return 1 + 2 * self.model.k

    @property
    def var_c(self) -> int:
        """Variable index of c."""
        return 2 + 2 * self.model.k


def _axis(m: int, v: int, values: np.ndarray) -> np.ndarray:
    shape = [1] * m
    shape[v] = len(values)
    return np.asarray(values, dtype=np.float64).reshape(shape)


def build_uav(model: Model) -> UavModel:
    """Build the level-1 factored MDP (eq. 13-17) of a model."""
    k, q = model.k, model.q
    space = uav_space(model)
    decisions = uav_decisions(model)
    m = len(space.sizes)
    F, L, C = 0, 1 + 2 * k, 2 + 2 * k
    R = [1 + j for j in range(k)]
    G = [1 + k + j for j in range(k)]
    FM = fault_matrix(model)
    fclass = fault_classes()
    achieve = np.array(model.goals.achieve)[fclass]  # by fault digit
    chain = priority_chain(model)
    region = np.array(model.uav.goal_region, dtype=np.int64) - 1
    base = model.uav.base_region - 1
    SERV, CHARGE, CONT = k, k + 1, k + 2

    # eq. 17, goal factor of a pursued goal: parents (g_j, f, r_j); achievement needs r_j = 1
    pursued = np.zeros((3, N_FAULTS, 2, 3))
    pursued[:, :, 0, :] = chain[:, None, :]
    pursued[:, :, 1, :] = pursued_goal_cpt(chain, achieve)

    factors: list[tuple[Factor, ...]] = []
    for d in range(len(decisions)):
        facs: list[Factor] = []
        # fault factor (eq. 17): serv repairs (f = 1) and the epoch then runs as for a healthy UAV
        if d == SERV:
            facs.append(Factor(F, np.ascontiguousarray(FM[0]), name="f: repaired"))
        else:
            facs.append(Factor(F, FM, (F,), name="f: fault chain"))
        # range flags: persistent, charge sets them all (docs/model.md)
        for j in range(k):
            if d == CHARGE:
                facs.append(Factor(R[j], np.array(1), name=f"r{j + 1}: charged"))
            else:
                facs.append(Factor(R[j], np.arange(2), (R[j],), name=f"r{j + 1}: persistent"))
        # goal factors (eq. 17): the pursued goal can be achieved, all follow the exogenous chain
        for j in range(k):
            if d == j:
                facs.append(Factor(G[j], pursued, (G[j], F, R[j]), name=f"g{j + 1}: pursued"))
            elif d == CONT:
                t = np.zeros((3, N_FAULTS, 2, k + 1, 3))
                t[...] = chain[:, None, None, None, :]
                t[:, :, :, j + 1, :] = pursued
                facs.append(Factor(G[j], t, (G[j], F, R[j], C), name=f"g{j + 1}: continue"))
            else:
                facs.append(Factor(G[j], chain, (G[j],), name=f"g{j + 1}: chain"))
        # location (deterministic)
        if d < k:
            facs.append(Factor(L, np.array(region[d]), name=f"l: to goal {d + 1}"))
        elif d in (SERV, CHARGE):
            facs.append(Factor(L, np.array(base), name="l: to base"))
        else:
            t = np.empty((q, k + 1), dtype=np.int64)
            t[:, 0] = np.arange(q)
            t[:, 1:] = region[None, :]
            facs.append(Factor(L, t, (L, C), name="l: continue"))
        # commitment (deterministic): made to an open goal, ends when it is achieved
        if d < k:
            t = np.zeros((3, 3), dtype=np.int64)
            t[1:, 1:] = d + 1
            facs.append(Factor(C, t, (G[d],), (G[d],), name=f"c: commit to goal {d + 1}"))
        elif d in (SERV, CHARGE):
            facs.append(Factor(C, np.array(0), name="c: released"))
        else:
            t = np.zeros((k + 1,) + (3,) * k, dtype=np.int64)
            for c in range(1, k + 1):
                idx: list[slice | int] = [c] + [slice(None)] * k
                idx[c] = slice(1, 3)
                t[tuple(idx)] = c
            facs.append(Factor(C, t, (C,), tuple(G), name="c: continue"))
        factors.append(tuple(sorted(facs, key=lambda f: f.var)))

    # eq. 15: J(s, d) = sum_j eta_j g_j r_j (1 - I_j(c)) + hbar(d, l) + f(f, r) + sum_j delta_j g_j (1 - r_j)
    eta, delta = model.uav.eta, model.uav.delta
    gv = np.arange(3.0)
    rv = np.arange(2.0)
    common = np.zeros((1,) * m)
    band = np.array([model.uav.fault_cost[0]] * 4 + [model.uav.fault_cost[1]] * 5 + [model.uav.fault_cost[2]] * 9)
    rsum = np.zeros((1,) * m)
    for j in range(k):
        rsum = rsum + _axis(m, R[j], rv)
        uncommitted = _axis(m, C, (np.arange(k + 1) != j + 1).astype(float))
        common = common + eta[j] * _axis(m, G[j], gv) * _axis(m, R[j], rv) * uncommitted
        common = common + delta[j] * _axis(m, G[j], gv) * (1.0 - _axis(m, R[j], rv))
    common = common + _axis(m, F, band) * rsum  # f(f, r), Table 2
    hbar: list[np.ndarray] = []
    search = np.array(model.uav.search_cost, dtype=np.float64)  # (k, q)
    for d in range(len(decisions)):
        if d < k:
            hbar.append(_axis(m, L, search[d]))
        elif d in (SERV, CHARGE):
            hbar.append(_axis(m, L, np.array(model.uav.base_cost)))
        else:
            t = np.empty((q, k + 1))
            t[:, 0] = model.uav.idle_cost
            t[:, 1:] = search.T
            shape = [1] * m
            shape[L], shape[C] = q, k + 1
            hbar.append(t.reshape(shape))
    mdp = FactoredMDP(
        names=space.names,
        sizes=space.sizes,
        actions=decisions,
        factors=tuple(factors),
        cost=tuple(hbar),
        cost_common=common,
        gamma=model.gamma,
        threshold=model.threshold,
    )
    return UavModel(model, space, decisions, FM, fclass, achieve, chain, region, base, common, tuple(hbar), mdp)


def uav_cost(
    model: Model, fault: int, range_flags: list[int], goals: list[int], location: int, commitment: int, decision: int
) -> float:
    """eq. 15 evaluated directly for one state and decision (a reference for tests and tools)."""
    k = model.k
    u = model.uav
    j_cost = 0.0
    for j in range(k):
        j_cost += u.eta[j] * goals[j] * range_flags[j] * (0 if commitment == j + 1 else 1)
        j_cost += u.delta[j] * goals[j] * (1 - range_flags[j])
    if decision < k:
        h = u.search_cost[decision][location - 1]
    elif decision in (k, k + 1):
        h = u.base_cost[location - 1]
    else:
        h = u.search_cost[commitment - 1][location - 1] if commitment else u.idle_cost
    band = u.fault_cost[0] if fault <= 4 else (u.fault_cost[1] if fault <= 9 else u.fault_cost[2])
    return j_cost + h + band * sum(range_flags)
