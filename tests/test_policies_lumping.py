"""Exact lumping of variable values (policies.lumping) and the solver on the lumped MDP.

A random factored MDP is built with planted blocks: a variable whose values within a block share costs,
parent roles and block-to-block probabilities (any split of the probability inside a block). The lumping
must find those blocks (no coarser, no finer), and value iteration on the lumped MDP must give the
explicit solver's values, iterations and policy on the original states."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from policies.config import preset
from policies.factored import Factor, FactoredMDP, expand, explicit_matrices, explicit_q
from policies.lumping import lump
from policies.solver import FactoredSolver, greedy_from_q
from policies.uav import build_uav
from tests.test_policies_solver import explicit_vi

BLOCKS = np.array([0, 1, 1, 2, 2, 2])  # planted partition of the 6 values of x (the default)


def _cpt(rng: np.random.Generator, shape: tuple[int, ...], size: int) -> np.ndarray:
    t = rng.random((*shape, size)) + 0.05
    return t / t.sum(axis=-1, keepdims=True)


def planted_mdp(seed: int, break_value: int | None = None, blocks: np.ndarray = BLOCKS) -> FactoredMDP:
    """x (values in `blocks`), y (3), z (4, a next-state child of x). With `break_value`, that value of x
    gets its own cost, which must split it from its block."""
    rng = np.random.default_rng(seed)
    nb = int(blocks.max()) + 1
    nx = len(blocks)
    sizes = (nx, 3, 4)
    x, y, z = range(3)
    factors, costs = [], []
    for a in range(3):
        # x' given (x, y): block-to-block probabilities depend on block(x) and y only; inside the target block
        # the probability is split by weights that depend on the exact x (allowed: the block total is the same)
        blk = _cpt(rng, (nb, 3), nb)
        inner = rng.random((nx, 3, nx)) + 0.1
        t = np.zeros((nx, 3, nx))
        for i in range(nx):
            for b in range(nb):
                members = np.equal(blocks, b)
                w = inner[i, :, members].T  # (3, members)
                t[i][:, members] = blk[blocks[i]][:, b][:, None] * w / w.sum(axis=1, keepdims=True)
        # y' given (y, x): depends on x through its block only
        ty = _cpt(rng, (3, nb), 3)[:, blocks, :]
        # z' given (z) and the next x': through block(x') only
        tz = _cpt(rng, (4, nb), 4)[:, blocks, :]
        facs = (Factor(x, t, (x, y)), Factor(y, ty, (y, x)), Factor(z, tz, (z,), (x,)))
        factors.append(facs)
        cx = rng.random(nb)[blocks] * 10
        if break_value is not None:
            cx = cx.copy()
            cx[break_value] += 1.0
        costs.append(cx.reshape(nx, 1, 1) + rng.random((1, 3, 4)) * (a + 1))
    return FactoredMDP(
        names=("x", "y", "z"),
        sizes=sizes,
        actions=("a0", "a1", "a2"),
        factors=tuple(factors),
        cost=tuple(costs),
        gamma=0.9,
        threshold=1e-9,
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_planted_blocks_are_found_and_solved_exactly(seed: int) -> None:
    mdp = planted_mdp(seed)
    lumping = lump(mdp)
    assert np.array_equal(lumping.blocks[0], BLOCKS)
    assert [len(r) for r in lumping.reps] == [3, 3, 4]
    v_exp, it_exp = explicit_vi(mdp, explicit_matrices(mdp))
    solver = FactoredSolver(mdp)
    assert solver.lumping is not None
    res = solver.solve()
    assert res.iterations == it_exp
    values = expand(res.values, mdp.sizes)
    assert np.max(np.abs(values - v_exp)) < 1e-9
    q_exp = explicit_q(mdp.gamma, mdp.cost_matrix(), explicit_matrices(mdp), v_exp)
    assert np.array_equal(expand(solver.greedy(res.values), mdp.sizes), greedy_from_q(q_exp))
    assert np.max(np.abs(solver.q_table(res.values) - q_exp)) < 1e-8


def test_a_distinct_cost_splits_its_value_off() -> None:
    mdp = planted_mdp(0, break_value=4)
    blocks = lump(mdp).blocks[0]
    assert np.count_nonzero(blocks == blocks[4]) == 1  # value 4 is alone (its old block mates may split too:
    # the probability into {3, 5} versus {4} differs between rows, so the refinement goes on exactly)
    v_exp, it_exp = explicit_vi(mdp, explicit_matrices(mdp))
    res = FactoredSolver(mdp).solve()
    assert res.iterations == it_exp
    assert np.max(np.abs(expand(res.values, mdp.sizes) - v_exp)) < 1e-9


def test_values_that_differ_inside_a_block_take_the_unlumped_path() -> None:
    mdp = planted_mdp(1)
    solver = FactoredSolver(mdp)
    plain = FactoredSolver(mdp, lump_values=False)
    rng = np.random.default_rng(5)
    v = rng.random(solver.rshape)  # not constant on blocks
    assert np.allclose(solver.bellman(v), plain.bellman(v), rtol=0, atol=1e-12)
    assert np.allclose(solver.q_action(1, v), plain.q_action(1, v), rtol=0, atol=1e-12)
    assert np.array_equal(solver.greedy(v), plain.greedy(v))


def test_paper_faults_lump_into_four_blocks_and_give_the_unlumped_solution() -> None:
    model = preset("paper")
    mdp = build_uav(model).mdp
    lumping = lump(mdp)
    f = lumping.blocks[0]  # fault digits 0..17 = indices 1..18
    groups = [sorted((np.flatnonzero(f == b) + 1).tolist()) for b in range(int(f.max()) + 1)]
    assert groups == [[1], [2, 3, 4], list(range(5, 10)), list(range(10, 19))]
    lumped = FactoredSolver(mdp)
    plain = FactoredSolver(mdp, lump_values=False)
    a, b = lumped.solve(), plain.solve()
    assert a.iterations == b.iterations
    assert np.max(np.abs(a.values - b.values)) < 1e-9
    assert np.array_equal(lumped.greedy(a.values), plain.greedy(b.values))


@settings(max_examples=25, deadline=None)
@given(st.lists(st.integers(0, 3), min_size=2, max_size=7), st.integers(0, 2**16))
def test_any_planted_partition_is_found_and_exact(labels: list[int], seed: int) -> None:
    # relabel in order of first appearance: block ids as lump() numbers them
    first: dict[int, int] = {}
    blocks = np.array([first.setdefault(x, len(first)) for x in labels])
    mdp = planted_mdp(seed, blocks=blocks)
    found = lump(mdp).blocks[0]
    # random block-level tables separate distinct planted blocks (almost surely), so exactly those are found
    assert np.array_equal(found, blocks)
    v_exp, it_exp = explicit_vi(mdp, explicit_matrices(mdp))
    res = FactoredSolver(mdp).solve()
    assert res.iterations == it_exp
    assert np.max(np.abs(expand(res.values, mdp.sizes) - v_exp)) < 1e-9


def test_small_cost_differences_next_to_a_huge_cost_are_not_lumped() -> None:
    """The tolerance is per entry: costs 0, 1e-4 and 2e-4 stay apart although another state costs 1e9."""
    rng = np.random.default_rng(3)
    sizes = (3, 2)
    x, y = 0, 1
    cost = np.array([0.0, 1e-4, 2e-4])[:, None] + np.array([0.0, 1e9])[None, :]
    facs = (Factor(x, _cpt(rng, (3,), 3), (x,)), Factor(y, _cpt(rng, (2,), 2), (y,)))
    mdp = FactoredMDP(("x", "y"), sizes, ("a",), (facs,), (cost,), 0.9, 1e-3)
    assert len(set(lump(mdp).blocks[0].tolist())) == 3
    v_exp, it_exp = explicit_vi(mdp, explicit_matrices(mdp))
    res = FactoredSolver(mdp).solve()
    assert res.iterations == it_exp
    assert np.max(np.abs(expand(res.values, sizes) - v_exp)) < 1e-3  # values about 1e10, threshold 1e-3
    assert np.all(np.diff(expand(res.values, sizes).reshape(sizes)[:, 0]) < 0)  # three distinct values kept
