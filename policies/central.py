"""Level 2: the central fault-tolerant task-assignment MDP (eq. 19-24) as a factored MDP, tied to level 1.

State (eq. 19, docs/model.md section 4): goal priorities G, the current assignment A, per UAV its
availability d_i and fault index f_i (1..18). The bids V are not enumerated: they are *derived*, each
UAV's level-1 bids (eq. 18) at the level-1 state the central state implies (its fault, the goals, its
location from its assignment or the base, its commitment from its assignment, full range), so the
central model's preference of a UAV is level 1's preference by construction (tests check 100 %).

Solver variables group adjacent fields of `policies.spaces.central_space` (indices unchanged):
g_1..g_k (index 0..k-1, size 3), A = (a_1..a_z) (index k, size (k+1)^z) and per UAV i the pair
u_i = (d_i, f_i) (index k+1+i, size 2 * 18), u digit = d * 18 + (f - 1).
Decisions: the x proper assignments of eq. 20 then the idle assignment (policies.spaces.assignments).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from policies.config import N_FAULTS, Model
from policies.factored import Factor, FactoredMDP
from policies.spaces import MixedRadix, assignments, central_groups, central_space, uav_space
from policies.uav import fault_classes, fault_matrix, priority_chain, pursued_goal_cpt


@dataclass
class CentralModel:
    """Level-2 MDP with its pieces as documented attributes.

    space: the state space (fields g.., a.., d_i, f_i).  actions: assignment tuples, idle last.
    fault_digit[f - 1]: the per-UAV fault digit of index f (identity, or its block).
    pref[g..., a, u]: the UAV's level-1 preference 0..k+2 at the implied level-1 state (implied_level1).
    rank[g..., a, u, o]: Table 2's h2 level (0 argmax, 1 argmax2, 2 otherwise) of option o (0 = no task,
    j = goal j).  h_cost[mu][g..., a, u]: H_i of one UAV for its next assignment mu (eq. 21 with ours).
    uav_next[assigned][u, a, g..., u']: per-UAV CPT.  achieve_prob[u]: Pr(assigned open goal achieved).
    mdp: the FactoredMDP.
    """

    model: Model
    space: MixedRadix
    actions: tuple[tuple[int, ...], ...]
    fault_digit: np.ndarray
    pref: np.ndarray
    rank: np.ndarray
    h_cost: tuple[np.ndarray, ...]
    uav_next: tuple[np.ndarray, ...]
    achieve_prob: np.ndarray
    mdp: FactoredMDP

    @property
    def x(self) -> int:
        """Number of proper assignment choices (eq. 20), without the idle one."""
        return len(self.actions) - 1

    @property
    def n_fault_values(self) -> int:
        """Fault values per UAV: 18 indices, or the number of fault blocks."""
        return int(self.fault_digit.max()) + 1

    def pack_u(self, d: int, f: int) -> int:
        """Per-UAV digit of (d, fault index f 1..18)."""
        return d * self.n_fault_values + int(self.fault_digit[f - 1])


def implied_level1(model: Model, goals: tuple[int, ...], a: int, d: int) -> tuple[list[int], int, int]:
    """The level-1 (range, location, commitment) the central state implies for one UAV: full range; at
    its assigned goal's region (the base when unassigned or away); committed to its goal while it is open."""
    k = model.k
    if d == 0 or a == 0:
        return [1] * k, model.uav.base_region, 0
    return [1] * k, model.uav.goal_region[a - 1], a if goals[a - 1] > 0 else 0


def option_values(bids: np.ndarray, commitment: np.ndarray, k: int) -> np.ndarray:
    """Per level-1 state the value of each assignment option o = 0 (no task: the best of serv, charge and,
    uncommitted, continue) and o = j (goal j, or continue when committed to j): shape (N, k+1)."""
    v = np.asarray(bids, dtype=np.float64)
    c = np.asarray(commitment, dtype=np.int64)
    out = np.empty((len(v), k + 1))
    out[:, 0] = np.maximum(v[:, k], v[:, k + 1])
    out[:, 0] = np.where(c == 0, np.maximum(out[:, 0], v[:, k + 2]), out[:, 0])
    for j in range(k):
        out[:, j + 1] = np.where(c == j + 1, np.maximum(v[:, j], v[:, k + 2]), v[:, j])
    return out


def option_ranks(options: np.ndarray, pref_option: np.ndarray) -> np.ndarray:
    """Rank of each option (0 = argmax, 1 = argmax2, 2 = otherwise; Table 2's h2 levels): the argmax is
    the level-1 preference; argmax2 the best remaining option, ties to the lowest index."""
    n, m = options.shape
    rank = np.full((n, m), 2, dtype=np.int64)
    rows = np.arange(n)
    rank[rows, pref_option] = 0
    rest = options.copy()
    rest[rows, pref_option] = -np.inf
    best = rest.max(axis=1)
    from policies.solver import TIE_RTOL

    tol = TIE_RTOL * (1.0 + np.abs(best))
    second = np.argmax(rest >= (best - tol)[:, None], axis=1)
    rank[rows, second] = 1
    return rank


def implied_states(model: Model) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every (G, own assignment a, d, f) of one UAV and the level-1 state it implies (implied_level1):
    returns (grid (n, k+3) with columns g..., a, d, f; level-1 index; location; commitment)."""
    k = model.k
    grid = np.array(list(np.ndindex(*(3,) * k, k + 1, 2, N_FAULTS)), dtype=np.int64)
    grid[:, -1] += 1
    g_all, a_all, d_all, f_all = grid[:, :k], grid[:, k], grid[:, k + 1], grid[:, k + 2]
    here = (d_all == 1) & (a_all > 0)
    region = np.array(model.uav.goal_region, dtype=np.int64)
    loc = np.where(here, region[np.maximum(a_all - 1, 0)], model.uav.base_region)
    open_a = np.take_along_axis(g_all, np.maximum(a_all - 1, 0)[:, None], axis=1)[:, 0] > 0
    com = np.where(here & open_a, a_all, 0)
    vals: dict[str, np.ndarray] = {"f": f_all, "l": loc, "c": com}
    for j in range(k):
        vals[f"r{j + 1}"] = np.ones_like(f_all)
        vals[f"g{j + 1}"] = g_all[:, j]
    s = np.asarray(uav_space(model).encode(vals), dtype=np.int64)
    return grid, s, loc, com


def fault_blocks(model: Model, bids: np.ndarray) -> np.ndarray:
    """Block 0..B-1 of each fault index 1..18 such that the central model on blocks is the exact lumping
    of the one on indices: same class, same bids at every implied level-1 state, and fault-matrix rows
    that send the same mass to every block (refined until stable). For z >= 3, where 18 values per UAV
    make the cost tensors too large to build (docs/model.md section 4)."""
    _, s, _, _ = implied_states(model)
    b = np.asarray(bids, dtype=np.float64)
    v = b[s].reshape(-1, N_FAULTS, b.shape[1])  # f varies fastest in implied_states
    key0 = [(int(fault_classes()[f]), *np.round(v[:, f, :].ravel(), 6)) for f in range(N_FAULTS)]
    block = np.unique(np.array([hash(x) for x in key0]), return_inverse=True)[1].reshape(-1)
    FM = fault_matrix(model)
    while True:
        agg = np.stack([FM[:, block == b].sum(axis=1) for b in range(block.max() + 1)], axis=1)
        keys = [(int(block[f]), *np.round(agg[f], 9)) for f in range(N_FAULTS)]
        new = np.unique(np.array([hash(x) for x in keys]), return_inverse=True)[1].reshape(-1)
        if new.max() == block.max():
            break
        block = new
    # renumber in order of first appearance (block of fault 1 is 0)
    _, first = np.unique(block, return_index=True)
    order = np.argsort(first)
    remap = np.empty_like(order)
    remap[order] = np.arange(len(order))
    return remap[block].astype(np.int64)


def build_central(model: Model, bids: np.ndarray, blocks: np.ndarray | None = None) -> CentralModel:
    """Build the level-2 factored MDP (eq. 19-24) of a model from its solved level-1 bids (n x (k+3)).

    `blocks` (fault_blocks): build on fault blocks instead of the 18 indices (exactly lumped; needed for
    z >= 3); the per-UAV digit is then d * B + block, and `CentralModel.fault_digit` maps an index."""
    from policies.simulate import prefs_from_bids

    k, z = model.k, model.z
    c = model.central
    bids = np.asarray(bids, dtype=np.float64)
    if bids.shape != (model.n_uav_states, k + 3):
        raise ValueError(f"bids: shape {bids.shape}, expected {(model.n_uav_states, k + 3)}")
    fmap = np.arange(N_FAULTS) if blocks is None else np.asarray(blocks, dtype=np.int64)
    nf = int(fmap.max()) + 1
    rep = np.array([int(np.flatnonzero(fmap == b)[0]) + 1 for b in range(nf)])  # representative index
    space = central_space(model, nf)
    sizes = space.grouped_sizes(central_groups(model))
    m = len(sizes)
    A, U0 = k, k + 1
    nu = 2 * nf
    na = k + 1
    acts = assignments(k, z)
    fcls = fault_classes()[rep - 1]
    FM0 = fault_matrix(model)
    FM = np.stack([FM0[rep - 1][:, fmap == b].sum(axis=1) for b in range(nf)], axis=1)  # (nf, nf)

    # the level-1 state implied by (G, own assignment a, u = (d, f)), then its preference and option ranks
    gshape = (3,) * k
    grid0, s0, _, com0 = implied_states(model)
    keep = np.isin(grid0[:, k + 2], rep)  # one representative fault index per block
    grid, s, com = grid0[keep], s0[keep], com0[keep]
    g_all, a_all, d_all = grid[:, :k], grid[:, k], grid[:, k + 1]
    f_all = np.searchsorted(rep, grid[:, k + 2]) + 1  # block digit + 1
    open_a = np.take_along_axis(g_all, np.maximum(a_all - 1, 0)[:, None], axis=1)[:, 0] > 0
    pref = prefs_from_bids(bids[s], com, g_all, k)  # level 1's preference, exactly as the closed loop reads it
    pref_option = np.where(pref < k, pref + 1, 0)
    rank = option_ranks(option_values(bids[s], com, k), pref_option)  # (n, k+1)
    pshape = (*gshape, na, nu)
    pref_t = pref.reshape(pshape)
    rank_t = rank.reshape((*pshape, na))

    # eq. 21, H of one UAV per own next assignment mu: h1 + h2 + h3, plus our switching and achieved costs
    h1 = np.array(c.h1)[fcls]  # by fault digit
    healthy = fcls[f_all - 1] == 0
    h_cost = []
    for mu in range(na):
        t = np.array(c.h2)[rank_t[..., mu]]  # h2 with the bids' real argmax / argmax2 (Table 2)
        if mu:
            t = t + h1[f_all.reshape(pshape) - 1]
            t = t + c.h3 * (1 - d_all.reshape(pshape))
            t = t + c.achieved_cost * (g_all[:, mu - 1] == 0).reshape(pshape)
        sw = (d_all == 1) & healthy & (a_all > 0) & open_a & (a_all != mu)
        t = t + c.switch_cost * sw.reshape(pshape)
        h_cost.append(t)

    # eq. 24 per-UAV factor: fault evolves while available; an unassigned UAV preferring serv/charge leaves;
    # an away UAV is back with return_prob, repaired and charged (f = 1), else frozen
    leave_pref = (pref_t == k) | (pref_t == k + 1)  # (g..., a, u)
    uav_next = []
    for assigned in (False, True):
        t = np.zeros((*gshape, na, nu, nu))
        for f in range(1, nf + 1):
            t[..., nf + f - 1, nf : 2 * nf] = FM[f - 1]
            t[..., f - 1, nf] = c.return_prob  # back healthy (block of fault 1 is 0)
            t[..., f - 1, f - 1] += 1.0 - c.return_prob
            if not assigned:
                lv = leave_pref[..., nf + f - 1]
                t[..., nf + f - 1, :][lv] = 0.0
                t[..., nf + f - 1, f - 1][lv] = 1.0
        # to CPT layout [u, a, g..., u']
        uav_next.append(np.ascontiguousarray(np.moveaxis(t, (k, k + 1), (1, 0))))
    ach = np.array(model.goals.achieve)[fcls]
    ach_u = np.concatenate([np.zeros(nf), ach])  # d = 0: no effect (eq. 24 with d)
    pursued = pursued_goal_cpt(priority_chain(model), ach_u)  # (g, u, g')
    E = priority_chain(model)

    # per-UAV cost in full layout (g..., A, u_i): own assignment digit a_i of the joint A
    a_digits = np.array(list(np.ndindex(*(na,) * z)), dtype=np.int64)  # (na^z, z), a_1 slowest
    uav_cost = []
    for i in range(z):
        per_mu = []
        for mu in range(na):
            arr = h_cost[mu][..., a_digits[:, i], :]  # (g..., A, u)
            shape = [1] * m
            for j in range(k):
                shape[j] = 3
            shape[A] = na**z
            shape[U0 + i] = nu
            per_mu.append(arr.reshape(shape))
        uav_cost.append(per_mu)
    # the preference CPT's A parent: the UAV's own digit of A, expanded to the joint A axis
    uav_next_joint = []
    for i in range(z):
        per = []
        for t in uav_next:  # [u, a, g..., u'] -> [u, A, g..., u']
            per.append(np.ascontiguousarray(t[:, a_digits[:, i]]))
        uav_next_joint.append(per)

    factors: list[tuple[Factor, ...]] = []
    costs: list[np.ndarray] = []
    for act in acts:
        facs: list[Factor] = []
        for j in range(k):
            who = [i for i in range(z) if act[i] == j + 1]
            if who:
                facs.append(Factor(j, pursued, (j, U0 + who[0]), name=f"g{j + 1}: by UAV {who[0] + 1}"))
            else:
                facs.append(Factor(j, E, (j,), name=f"g{j + 1}: chain"))
        a_index = 0
        for i in range(z):
            a_index = a_index * na + act[i]
        facs.append(Factor(A, np.array(a_index), name="a: decision"))
        for i in range(z):
            cpt = uav_next_joint[i][1 if act[i] else 0]
            facs.append(Factor(U0 + i, cpt, (U0 + i, A, *range(k)), name=f"u{i + 1}"))
        factors.append(tuple(facs))
        cost = np.zeros((1,) * m)
        for i in range(z):
            cost = cost + uav_cost[i][act[i]]
        costs.append(cost)
    # eq. 21, goal part: sum_j zeta_j g_j e^{g_j}
    common = np.zeros((1,) * m)
    for j in range(k):
        shape = [1] * m
        shape[j] = 3
        common = common + c.zeta[j] * np.array([g * math.exp(g) for g in range(3)]).reshape(shape)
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
    return CentralModel(model, space, acts, fmap, pref_t, rank_t, tuple(h_cost), tuple(uav_next), ach_u, mdp)
