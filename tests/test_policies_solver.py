"""The generic factored solver against explicit value iteration on random factored MDPs.

The random models exercise every planning path: identity/constant/general deterministic maps (fused
gathers), dense CPTs with and without shared parents (matmuls in place, right-multiplied, batched after a
transpose), sparse CPTs over a large variable (weighted gathers), next-state parents, a variable nothing
depends on (broadcast reduction) and the exact low-rank split with prefix sharing."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from policies.factored import Factor, FactoredMDP, expand, explicit_matrices, explicit_q, explicit_value_iteration
from policies.solver import FactoredSolver, greedy_from_q


def _cpt(rng: np.random.Generator, shape: tuple[int, ...], size: int, nnz: int | None = None) -> np.ndarray:
    t = rng.random((*shape, size)) + 0.05
    if nnz is not None:  # keep nnz random entries per row
        flat = t.reshape(-1, size)
        for row in flat:
            row[rng.permutation(size)[nnz:]] = 0.0
    return t / t.sum(axis=-1, keepdims=True)


def random_mdp(seed: int) -> FactoredMDP:
    """Variables: x0 (3), x1 (2), x2 (4), big (60, sparse), echo (3, nothing depends on it)."""
    rng = np.random.default_rng(seed)
    sizes = (3, 2, 4, 60, 3)
    x0, x1, x2, big, echo = range(5)
    m = len(sizes)
    factors = []
    costs = []
    n_actions = 4
    for a in range(n_actions):
        if a == 1:  # x0 given (x0, big) with rank 2 in big: the low-rank split applies
            lo, hi, w = _cpt(rng, (3,), 3), _cpt(rng, (3,), 3), rng.random(60)
            x0_fac = Factor(x0, (1 - w)[None, :, None] * lo[:, None, :] + w[None, :, None] * hi[:, None, :], (x0, big))
        else:  # x0: CPT with current parents x0, x1 (shared after the first elimination)
            x0_fac = Factor(x0, _cpt(rng, (3, 2), 3), (x0, x1))
        facs = [
            x0_fac,
            # x1: deterministic: identity for even actions, general map of (x1, x2) for odd ones
            Factor(x1, np.arange(2), (x1,)) if a % 2 == 0 else Factor(x1, rng.integers(0, 2, size=(2, 4)), (x1, x2)),
            # x2: CPT given x2 and the NEXT x0 (an intra-slice parent)
            Factor(x2, _cpt(rng, (4, 3), 4), (x2,), (x0,)),
            # big: sparse CPT (2 nonzeros of 60) given big and x1
            Factor(big, _cpt(rng, (60, 2), 60, nnz=2), (big, x1)),
            # echo: a constant per action, nothing depends on it
            Factor(echo, np.array(a % 3)),
        ]
        factors.append(tuple(facs))
        c = np.zeros((1,) * m)
        shape = [1] * m
        shape[x0] = 3
        c = c + rng.random(3).reshape(shape) * 10
        shape = [1] * m
        shape[big] = 60
        c = c + rng.random(60).reshape(shape) * 5 * (a + 1)
        costs.append(c)
    common = rng.random(4).reshape([1, 1, 4, 1, 1]) * 3
    return FactoredMDP(
        names=("x0", "x1", "x2", "big", "echo"),
        sizes=sizes,
        actions=tuple(f"a{a}" for a in range(n_actions)),
        factors=tuple(factors),
        cost=tuple(costs),
        cost_common=common,
        gamma=0.9,
        threshold=1e-9,
    )


def explicit_vi(mdp: FactoredMDP, mats: list[sp.csr_matrix]) -> tuple[np.ndarray, int]:
    """Plain sparse value iteration with the same stopping rule (eq. 11) and V0 = 0."""
    v, it, _ = explicit_value_iteration(mdp.gamma, mdp.cost_matrix(), mats, mdp.threshold)
    return v, it


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("split", [False, True, None])
def test_factored_equals_explicit(seed: int, split: bool | None) -> None:
    mdp = random_mdp(seed)
    mats = explicit_matrices(mdp)
    for mat in mats:
        assert np.allclose(mat.sum(axis=1), 1.0, atol=1e-12)
    v_exp, it_exp = explicit_vi(mdp, mats)
    solver = FactoredSolver(mdp, split=split)
    res = solver.solve()
    assert res.converged
    assert res.iterations == it_exp
    v = expand(res.values, mdp.sizes)
    assert np.max(np.abs(v - v_exp)) < 1e-8
    # the variable nothing depends on is reduced away, exactly
    assert solver.rshape[4] == 1
    # Q table and greedy policy agree with the explicit computation
    q_exp = explicit_q(mdp.gamma, mdp.cost_matrix(), mats, v)
    assert np.max(np.abs(solver.q_table(res.values) - q_exp)) < 1e-8
    pol = expand(solver.greedy(res.values), mdp.sizes)
    assert np.array_equal(pol, greedy_from_q(q_exp))


def test_every_op_kind_is_planned() -> None:
    solver = FactoredSolver(random_mdp(0), split=False)
    kinds = {op.kind for plan in solver.plans for term in plan.terms for op in term.ops}
    assert {"gather", "matmul", "branch"} <= kinds
    split = FactoredSolver(random_mdp(0), split=True)
    assert any(len(plan.terms) > 1 for plan in split.plans)


def test_extrapolation_option_stops_earlier_within_tolerance() -> None:
    mdp = random_mdp(3)
    plain = FactoredSolver(mdp).solve()
    fast = FactoredSolver(mdp).solve(extrapolate=True)
    assert fast.converged and fast.iterations < plain.iterations
    # MacQueen/Porteus midpoint is within the bound width of V*, plain VI within gamma/(1-gamma)*thr
    tol = mdp.threshold * (1 + mdp.gamma / (1 - mdp.gamma))
    assert np.max(np.abs(fast.values - plain.values)) < tol


def test_invalid_descriptions_are_refused() -> None:
    mdp = random_mdp(0)
    facs = list(mdp.factors[0])
    bad = facs.copy()
    bad[0] = Factor(0, np.full((3, 2, 3), 0.5), (0, 1))  # rows sum to 1.5
    with pytest.raises(ValueError, match="sum"):
        FactoredMDP(mdp.names, mdp.sizes, mdp.actions[:1], (tuple(bad),), mdp.cost[:1], 0.9, 1e-9)
    missing = facs[:-1]
    with pytest.raises(ValueError, match="exactly one factor"):
        FactoredMDP(mdp.names, mdp.sizes, mdp.actions[:1], (tuple(missing),), mdp.cost[:1], 0.9, 1e-9)
    cyc = facs.copy()
    cyc[0] = Factor(0, _cpt(np.random.default_rng(0), (3, 4), 3), (0,), (2,))  # x0' <- x2' <- x0'
    with pytest.raises(ValueError, match="cycle"):
        FactoredMDP(mdp.names, mdp.sizes, mdp.actions[:1], (tuple(cyc),), mdp.cost[:1], 0.9, 1e-9)
    twice = facs.copy()
    twice[0] = Factor(0, _cpt(np.random.default_rng(0), (3, 3), 3), (0, 0))
    with pytest.raises(ValueError, match="listed twice"):
        FactoredMDP(mdp.names, mdp.sizes, mdp.actions[:1], (tuple(twice),), mdp.cost[:1], 0.9, 1e-9)
    nan = facs.copy()
    table = _cpt(np.random.default_rng(0), (3, 2), 3)
    table[1, 0] = np.nan
    nan[0] = Factor(0, table, (0, 1))
    with pytest.raises(ValueError, match="finite"):
        FactoredMDP(mdp.names, mdp.sizes, mdp.actions[:1], (tuple(nan),), mdp.cost[:1], 0.9, 1e-9)
    inf_cost = mdp.cost[0].copy()
    inf_cost.flat[0] = np.inf
    with pytest.raises(ValueError, match="finite"):
        FactoredMDP(mdp.names, mdp.sizes, mdp.actions[:1], mdp.factors[:1], (inf_cost,), 0.9, 1e-9)


def test_split_terms_that_end_in_different_layouts() -> None:
    """A CPT of rank 2 over a current parent whose basis rows are a permutation (a map: gather, the parent axis
    appended) and a dense CPT (matmul, the axis kept in place): each term is transposed by its own layout."""
    rng = np.random.default_rng(0)
    sizes = (4, 3, 2)
    shift = np.eye(3)[[1, 2, 0]]  # x1' = x1 + 1 mod 3 as a one-hot CPT
    dense = _cpt(rng, (3,), 3)
    by_x0 = np.stack([shift, shift, dense, 0.5 * shift + 0.5 * dense])  # (x0, x1, x1'), rank 2 over x0
    facs = (
        Factor(0, _cpt(rng, (4,), 4), (0,)),
        Factor(1, np.ascontiguousarray(by_x0.transpose(1, 0, 2)), (1, 0)),
        Factor(2, np.array([1, 0]), (2,)),
    )
    mdp = FactoredMDP(("x0", "x1", "x2"), sizes, ("a",), (facs,), (rng.random(sizes) * 10,), 0.9, 1e-9)
    v_exp, it_exp = explicit_vi(mdp, explicit_matrices(mdp))
    for split in (True, False):
        solver = FactoredSolver(mdp, split=split)
        res = solver.solve()
        assert res.iterations == it_exp
        assert np.max(np.abs(expand(res.values, sizes) - v_exp)) < 1e-9
    split_plan = FactoredSolver(mdp, split=True).plans[0]
    assert len(split_plan.terms) == 2
    assert split_plan.terms[0].perm != split_plan.terms[1].perm  # the case under test: two final layouts
