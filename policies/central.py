"""Level 2: the central fault-tolerant task-assignment MDP (eq. 19-24) as a factored MDP.

Solver variables group adjacent fields of `policies.spaces.central_space` (indices unchanged):
g_1..g_k (index 0..k-1, size 3), a = (a_1..a_z) (index k, size (k+1)^z) and per UAV i the triple
u_i = (d_i, phi_i, p_i) (index k+1+i, size 2*3*(k+3)), u digit = (d * 3 + phi) * (k + 3) + p.
Decisions: the x proper assignments of eq. 20 then the idle assignment (policies.spaces.assignments).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from policies.config import HEALTHY, Model
from policies.factored import Factor, FactoredMDP
from policies.spaces import MixedRadix, assignments, central_groups, central_space
from policies.uav import class_matrix, priority_chain, pursued_goal_cpt


@dataclass
class CentralModel:
    """Level-2 MDP with its pieces as documented attributes.

    space: the state space (fields g.., a.., d_i, phi_i, p_i).  actions: assignment tuples, idle last.
    class_chain[phi, phi']: fault-class chain of an available UAV (aggregated level-1 fault matrix).
    chain: exogenous goal priority chain.  uav_next[mu_i][u, g'..., u']: per-UAV CPT given the UAV's own
    assignment (0 = none) and the next goal priorities.  achieve_prob[u]: Pr(assigned open goal achieved).
    h_cost[mu_i][u]: H_i = h1 + h2 + h3 of one UAV (eq. 21).  goal_cost[g]: zeta-free g e^g.  mdp: FactoredMDP.
    """

    model: Model
    space: MixedRadix
    actions: tuple[tuple[int, ...], ...]
    class_chain: np.ndarray
    chain: np.ndarray
    uav_next: tuple[np.ndarray, ...]
    achieve_prob: np.ndarray
    h_cost: tuple[np.ndarray, ...]
    mdp: FactoredMDP

    @property
    def x(self) -> int:
        """Number of proper assignment choices (eq. 20), without the idle one."""
        return len(self.actions) - 1

    def unpack_u(self, u: int) -> tuple[int, int, int]:
        """(d, phi, p) of a per-UAV digit."""
        np_ = self.model.k + 3
        return u // (3 * np_), (u // np_) % 3, u % np_

    def pack_u(self, d: int, phi: int, p: int) -> int:
        """Per-UAV digit of (d, phi, p)."""
        return (d * 3 + phi) * (self.model.k + 3) + p


def top_open_goal(goals: Sequence[int], k: int) -> int:
    """Preference of a healthy free UAV: the open goal of highest priority, lowest index first; else none."""
    best, best_g = k + 2, 0
    for j, g in enumerate(goals):
        if g > best_g:
            best, best_g = j, g
    return best


def preference_rule(p: int, phi: int, goals_next: Sequence[int], k: int) -> int:
    """Next preference of an available UAV (docs/model.md): serv if faulty, charge until charged, keep an
    open preferred goal, otherwise the top open goal (or none)."""
    if phi != HEALTHY:
        return k  # serv
    if p == k + 1:
        return k + 1  # charge
    if p < k and goals_next[p] != 0:
        return p
    return top_open_goal(goals_next, k)


def uav_transition(
    model: Model, class_chain: np.ndarray, d: int, phi: int, p: int, goals_next: Sequence[int], mu: int
) -> list[tuple[int, int, int, float]]:
    """Pr((d', phi', p') | d, phi, p, G', own assignment mu) as a list of (d', phi', p', prob) (eq. 24)."""
    k = model.k
    serv, charge, none = k, k + 1, k + 2
    out: list[tuple[int, int, int, float]] = []
    away = d == 1 and mu == 0 and p in (serv, charge)
    if d == 1 and not away:  # flying: the fault class evolves
        for phi2 in range(3):
            pr = float(class_chain[phi, phi2])
            if pr > 0:
                out.append((1, phi2, preference_rule(p, phi2, goals_next, k), pr))
    elif away:  # leaves for service or charging: frozen until it is back
        out.append((0, phi, p, 1.0))
    else:  # unavailable: back with return_prob, repaired after service, charged after charging
        ret = model.central.return_prob
        phi_back = HEALTHY if p == serv else phi
        p_base = none if p in (serv, charge) else p
        out.append((1, phi_back, preference_rule(p_base, phi_back, goals_next, k), ret))
        if ret < 1:
            out.append((0, phi, p, 1.0 - ret))
    return out


def h_uav(model: Model, d: int, phi: int, p: int, mu: int) -> float:
    """H of one UAV for its assignment mu (Table 2 h1 + h2 + h3, as resolved in docs/model.md)."""
    c = model.central
    k = model.k
    h1 = c.h1[phi] if mu else 0.0
    # a goal preferred: as preferred (0) / another goal, the argmax2 reading (1) / idle (2);
    # serv, charge or none preferred: idling is as preferred (0), any goal is "otherwise" (2)
    level = (0 if mu == p + 1 else 1 if mu else 2) if p < k else (0 if mu == 0 else 2)
    h2 = c.h2[level]
    h3 = c.h3 * (1 - d) if mu else 0.0
    return h1 + h2 + h3


def build_central(model: Model) -> CentralModel:
    """Build the level-2 factored MDP (eq. 19-24) of a model."""
    k, z = model.k, model.z
    space = central_space(model)
    sizes = space.grouped_sizes(central_groups(model))
    m = len(sizes)
    A, U0 = k, k + 1
    nu = 2 * 3 * (k + 3)
    acts = assignments(k, z)
    C = class_matrix(model)
    E = priority_chain(model)
    cm = CentralModel(model, space, acts, C, E, (), np.zeros(0), (), None)  # type: ignore[arg-type]

    # eq. 24 per-UAV factor, one table per own assignment value
    goal_shape = (3,) * k
    uav_next = []
    for mu in range(k + 1):
        t = np.zeros((nu, *goal_shape, nu))
        for u in range(nu):
            d, phi, p = cm.unpack_u(u)
            for gn in np.ndindex(*goal_shape):
                for d2, phi2, p2, pr in uav_transition(model, C, d, phi, p, gn, mu):
                    t[(u, *gn, cm.pack_u(d2, phi2, p2))] += pr
        uav_next.append(t)
    # achievement probability of an open goal assigned to the UAV (eq. 24)
    ach = np.zeros(nu)
    scale = {
        k: model.central.achieve_scale[0],
        k + 1: model.central.achieve_scale[1],
        k + 2: model.central.achieve_scale[2],
    }
    for u in range(nu):
        d, phi, p = cm.unpack_u(u)
        ach[u] = model.goals.achieve[phi] * d * scale.get(p, 1.0)
    pursued = pursued_goal_cpt(E, ach)  # (g, u, g')
    h_cost = tuple(np.array([h_uav(model, *cm.unpack_u(u), mu) for u in range(nu)]) for mu in range(k + 1))

    factors: list[tuple[Factor, ...]] = []
    costs: list[np.ndarray] = []
    for act in acts:
        facs: list[Factor] = []
        for j in range(k):
            who = [i for i in range(z) if act[i] == j + 1]
            if who:
                facs.append(Factor(j, pursued, (j, U0 + who[0]), name=f"g{j + 1}: by UAV {who[0]}"))
            else:
                facs.append(Factor(j, E, (j,), name=f"g{j + 1}: chain"))
        a_index = 0
        for i in range(z):
            a_index = a_index * (k + 1) + act[i]
        facs.append(Factor(A, np.array(a_index), name="a: decision"))
        for i in range(z):
            facs.append(Factor(U0 + i, uav_next[act[i]], (U0 + i,), tuple(range(k)), name=f"u{i + 1}"))
        factors.append(tuple(facs))
        # eq. 21, H part (depends on the chosen assignment, docs/model.md)
        cost = np.zeros((1,) * m)
        for i in range(z):
            shape = [1] * m
            shape[U0 + i] = nu
            cost = cost + h_cost[act[i]].reshape(shape)
        costs.append(cost)
    # eq. 21, goal part: sum_j zeta_j g_j e^{g_j}
    common = np.zeros((1,) * m)
    for j in range(k):
        shape = [1] * m
        shape[j] = 3
        common = common + model.central.zeta[j] * np.array([g * math.exp(g) for g in range(3)]).reshape(shape)
    mdp = FactoredMDP(
        names=tuple("".join(g) if len(g) == 1 else "(" + ",".join(g) + ")" for g in central_groups(model)),
        sizes=sizes,
        actions=tuple(str(list(a)) for a in acts),
        factors=tuple(factors),
        cost=tuple(costs),
        cost_common=common,
        gamma=model.gamma,
        threshold=model.threshold,
    )
    cm.uav_next, cm.achieve_prob, cm.h_cost, cm.mdp = tuple(uav_next), ach, h_cost, mdp
    return cm
