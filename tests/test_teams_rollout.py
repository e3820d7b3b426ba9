"""Multiagent rollout and its vectorised model (issue 14, item 3)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from policies.artifacts import load_policies, solve_to_dir
from policies.baselines import Greedy
from policies.config import preset
from policies.layout import grid_layout, layout_model
from policies.rollout import FastModel, RolloutPlanner, _State, central_h, preference_table, solve_level1
from policies.simulate import Dynamics, MdpPolicy, World, central_h_table, central_prefs, decide_batch, make_world


def _tables(model, seed: int = 5) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    k = model.k
    return (rng.integers(0, k + 3, model.n_uav_states).astype(np.int8), rng.random((k + 1, 3**k, k + 1, 36)))


def _random_world(model, n: int, seed: int) -> World:
    rng = np.random.default_rng(seed)
    k, z = model.k, model.z
    return World(
        rng.integers(0, 3, (n, k)),
        np.zeros((n, z), dtype=np.int64),  # previous assignment: none
        rng.choice([1, 1, 1, 2, 3, 6, 12, 17], (n, z)),
        rng.integers(0, 2, (n, z, k)),
        rng.integers(1, model.q + 1, (n, z)),
        rng.integers(0, k + 1, (n, z)),
        rng.random((n, z)) < 0.75,
        rng.choice([k, k + 1], (n, z)),
    )


@pytest.fixture(scope="module")
def tiny_pol(tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("tiny")
    solve_to_dir(preset("tiny"), out)
    return load_policies(out)


@pytest.mark.parametrize("z", [2, 3, 7])
def test_fast_model_is_the_simulators_dynamics_and_greedy(z: int) -> None:
    model = layout_model(grid_layout(z, 3, 2, 4))
    fast, greedy = FastModel(model, *_tables(model)), Greedy(model)
    # step reads neither the bids nor the H table: build those for one UAV (the central model of z UAVs is big)
    one = dataclasses.replace(model, z=1)
    dyn = dataclasses.replace(Dynamics.of(one, 0.0, np.zeros((model.n_uav_states, model.k + 3))), model=model)
    w = _random_world(model, 400, z)
    s = _State.of(w)
    values, prefs = central_prefs(greedy, w)
    keys = fast.greedy_keys(s)
    assert np.array_equal(np.where(s.available, fast.greedy_prefs(s, keys), s.away), prefs)
    mu = greedy.assign(w, prefs, values)
    assert np.array_equal(fast.greedy_assign(s, keys), mu)
    u = np.random.default_rng(z + 1).random((w.n, dyn.n_uniforms))
    w2, s2 = dyn.step(w, prefs, mu, u), fast.step(s, prefs, mu, u)
    for a, b in (
        ("goals", "goals"),
        ("fault", "fault"),
        ("ranges", "ranges"),
        ("location", "location"),
        ("commitment", "commitment"),
        ("available", "available"),
        ("away_pref", "away"),
    ):
        assert np.array_equal(getattr(w2, a), getattr(s2, b)), a
    assert np.array_equal(s2.assignment, mu)


def test_h_table_and_cost_are_the_tied_central_models(tiny_pol) -> None:
    model, bids = tiny_pol.model, np.asarray(tiny_pol.bids)
    h = central_h(model, lambda idx: bids[idx])
    assert np.array_equal(h, central_h_table(model, bids))
    lv = solve_level1(model)
    assert np.allclose(lv.h_table, h, rtol=0, atol=1e-9)
    fast, dyn = FastModel(model, lv.prefs, lv.h_table), Dynamics.of(model, 0.0, bids)
    w = _random_world(model, 300, 4)
    w.assignment[:] = np.random.default_rng(2).integers(0, model.k + 1, w.assignment.shape)
    w.assignment[w.assignment[:, 0] == w.assignment[:, 1], 1] = 0
    _, ref = central_prefs(MdpPolicy(tiny_pol), w)
    mu = Greedy(model).assign(w, ref, None)
    assert np.allclose(fast.cost(_State.of(w), mu, ref), dyn.cost(w, ref, mu))


def test_greedy_completion_is_consistent() -> None:
    """Pinning UAV i at its greedy goal and completing greedily gives the greedy joint assignment (the
    property rollout's cost-improvement argument needs)."""
    model = layout_model(grid_layout(6, 4, 3, 3))
    fast = FastModel(model, *_tables(model))
    s = _State.of(_random_world(model, 300, 9))
    keys = fast.greedy_keys(s)
    joint = fast.greedy_assign(s, keys)
    fixed = np.full_like(joint, -1)
    for i in range(model.z):
        fixed[:, i] = joint[:, i]
        assert np.array_equal(fast.greedy_assign(s, keys, fixed), joint)


def test_greedy_partial_base_is_consistent_and_extends_greedy() -> None:
    """The greedy-partial base keeps greedy's pairs, sends only free partially faulty UAVs with range to
    goals left open, and its completion is consistent (pinning its own choices changes nothing)."""
    model = layout_model(grid_layout(6, 4, 3, 3))
    fast = FastModel(model, *_tables(model))
    s = _State.of(_random_world(model, 400, 12))
    keys = fast.greedy_keys(s)
    greedy, joint = fast.greedy_assign(s, keys), fast.base_assign(s, keys, None, "greedy-partial")
    extra = (joint != greedy) & (greedy == 0)
    assert extra.any() and np.array_equal(np.where(extra, 0, joint), greedy)
    assert (fast.fclass[s.fault[extra] - 1] == 1).all() and s.available[extra].all()
    r, i = np.nonzero(extra)
    assert (s.ranges[r, i, joint[r, i] - 1] > 0).all()
    for row in joint:
        nz = row[row > 0]
        assert len(nz) == len(set(nz.tolist()))
    for order in (np.arange(model.z), np.arange(model.z)[::-1]):
        fixed = np.full_like(joint, -1)
        for i in order:
            fixed[:, i] = joint[:, i]
            assert np.array_equal(fast.base_assign(s, keys, fixed, "greedy-partial"), joint)


def _two_phase(fast: FastModel, s: _State, keys: np.ndarray, fixed: np.ndarray | None) -> np.ndarray:
    """Reference greedy-partial: greedy, then a greedy matching of the free partial UAVs on the goals left."""
    mu = fast.greedy_assign(s, keys, fixed)
    n, k = mu.shape[0], fast.k
    free = s.available & (fast.fclass[s.fault - 1] == 1) & (mu == 0)
    if fixed is not None:
        free &= fixed < 0
    taken = np.zeros((n, k + 1), dtype=bool)
    np.put_along_axis(taken, mu, True, axis=1)
    cand = np.where(free[:, :, None] & ((s.goals > 0) & ~taken[:, 1:])[:, None, :] & (s.ranges > 0), keys, -1)
    for r in range(n):
        c = cand[r].copy()
        while c.max() >= 0:
            i, j = np.unravel_index(np.argmax(c), c.shape)
            mu[r, i] = j + 1
            c[i, :] = -1
            c[:, j] = -1
    return mu


@pytest.mark.parametrize("z", [4, 8])
def test_greedy_partial_in_one_loop_is_the_two_phase_rule(z: int) -> None:
    model = layout_model(grid_layout(z, 4, 3, 3))
    fast = FastModel(model, *_tables(model))
    s = _State.of(_random_world(model, 300, 70 + z))
    keys = fast.greedy_keys(s)
    fixed = np.where(np.random.default_rng(z).random((300, z)) < 0.3, fast.greedy_assign(s, keys), -1)
    for f in (None, fixed):
        assert np.array_equal(fast.base_assign(s, keys, f, "greedy-partial"), _two_phase(fast, s, keys, f))


def test_preferences_from_the_lumped_level_1_equal_the_bids(tiny_pol) -> None:
    lv = solve_level1(tiny_pol.model)
    assert lv.lumped_states < lv.states
    assert np.array_equal(lv.prefs, preference_table(tiny_pol.model, np.asarray(tiny_pol.bids)))


def test_rollout_flies_a_partially_faulty_uav_greedy_leaves_idle() -> None:
    """Two high-priority goals, one healthy UAV and one partially faulty one: greedy flies only the
    healthy one; rollout also sends the faulty one (0.2 achievement against h1 = 50, eq. 21)."""
    model = layout_model(grid_layout(2, 2, 2, 3))
    lv = solve_level1(model)
    w = make_world(model, [2, 2], [1, 2], [[1, 1], [1, 1]])
    greedy_mu = decide_batch(Greedy(model), w)[1][0]
    assert sorted(greedy_mu.tolist()) == [0, greedy_mu.max()] and greedy_mu[1] == 0
    greedy_base = RolloutPlanner(model, lv.prefs, lv.h_table, horizon=8, samples=16, base="greedy", confidence=1)
    mu = decide_batch(greedy_base, w)[1][0]
    assert mu[0] > 0 and mu[1] > 0 and mu[0] != mu[1]  # the lookahead finds it
    default = RolloutPlanner(model, lv.prefs, lv.h_table)
    assert default.base == "greedy-partial" and "greedy-partial" in default.method
    assert np.array_equal(decide_batch(default, w)[1][0], mu)  # the default base sends it itself


def test_rollout_keeps_the_base_choice_when_nothing_is_open() -> None:
    model = layout_model(grid_layout(4, 3, 2, 4))
    table = np.full(model.n_uav_states, model.k + 2, dtype=np.int8)
    w = make_world(model, [0, 0, 0], [1, 1, 2, 1], [[1, 1, 1]] * 4, n=3)
    h = np.random.default_rng(1).random((model.k + 1, 3**model.k, model.k + 1, 36))
    mu = decide_batch(RolloutPlanner(model, table, h, horizon=4, samples=4), w)[1]
    assert not mu.any()


def test_rollout_rejects_bad_settings() -> None:
    model = preset("tiny")
    table, h = _tables(model)
    with pytest.raises(ValueError, match="horizon"):
        RolloutPlanner(model, table, h, horizon=0)
    with pytest.raises(ValueError, match="refine"):
        RolloutPlanner(model, table, h, refine_samples=-1)
    with pytest.raises(ValueError, match="base"):
        RolloutPlanner(model, table, h, base="hungarian")
    with pytest.raises(ValueError, match="preference table"):
        RolloutPlanner(model, np.zeros(5, dtype=np.int8), h)
    with pytest.raises(ValueError, match="pref_table and h_table"):
        RolloutPlanner(model)


def test_rollout_from_an_artifact_is_the_planner_interface(tiny_pol) -> None:
    """policy13's interface: RolloutPlanner(pol) decides valid assignments for a batch of worlds."""
    from policies.baselines import make_planner
    from policies.simulate import case_world

    planner = make_planner("rollout", tiny_pol)
    w = case_world(tiny_pol.model, 2, n=4)
    mu = decide_batch(planner, w)[1]
    assert mu.shape == (4, 2)
    for row in mu:
        nz = [a for a in row if a]
        assert len(nz) == len(set(nz)) and all(0 <= a <= tiny_pol.model.k for a in row)
    assert not mu[:, 1].any()  # UAV 2 severe (case 2): never flies


def test_layout_model_for_ten_uavs() -> None:
    model = layout_model(grid_layout(10, 5, 5, 5))
    assert (model.z, model.k, model.q) == (10, 5, 25)
    assert len(model.central.zeta) == 5


@pytest.mark.parametrize("z", [3, 7])
def test_fast_paths_are_the_plain_model(z: int) -> None:
    """The simulated epoch's fast paths (keys, cost, step, leave-only preferences) give the same values."""
    model = layout_model(grid_layout(z, 3, 2, 4))
    fast = FastModel(model, *_tables(model))
    w = _random_world(model, 500, 20 + z)
    w.assignment[:] = Greedy(model).assign(_random_world(model, 500, 30 + z), None, None)
    s = _State.of(w)
    keys = fast.greedy_keys(s)
    assert np.array_equal(fast.fast_keys(s), keys)
    mu = fast.greedy_assign(s, keys)
    assert np.array_equal(fast.fast_cost(s, mu), fast.cost(s, mu, fast.ref_prefs(s)))
    k = model.k
    full, leave = fast.greedy_prefs(s, keys), fast.leave_prefs(s)
    assert np.array_equal(np.where(full >= k, full, k + 2), leave)
    rng = np.random.default_rng(z)
    u = rng.random((w.n, fast.n_uniforms))
    u[:7, 0 : 3 * z : 3] = fast.fault_cum[np.isfinite(fast.fault_cum)][: 7 * z].reshape(7, z)  # on breakpoints
    # the simulator's own step (full preferences, cumulative-row fault draws) is the reference
    one = dataclasses.replace(model, z=1)
    dyn = dataclasses.replace(Dynamics.of(one, 0.0, np.zeros((model.n_uav_states, model.k + 3))), model=model)
    a, b = dyn.step(w, np.where(s.available, full, s.away), mu, u), fast.fast_step(s, leave, mu, u)
    for fa, fb in (("goals", "goals"), ("fault", "fault"), ("ranges", "ranges"), ("location", "location"),
                   ("commitment", "commitment"), ("available", "available"), ("away_pref", "away"),
                   ("assignment", "assignment")):  # fmt: skip
        assert np.array_equal(getattr(a, fa), getattr(b, fb)), fa


@pytest.mark.parametrize(
    ("z", "confidence", "refine", "base"),
    [(4, 1.0, 0, "greedy"), (6, 0.0, 0, "greedy"), (7, 0.5, 0, "greedy-partial"), (5, 2.0, 16, "greedy")],
)
def test_speculative_rollout_decides_as_the_one_uav_at_a_time_loop(
    z: int, confidence: float, refine: int, base: str
) -> None:
    """The speculative rounds give exactly the plain loop's assignments (random tables: many deviations),
    with or without the refinement of close decisions."""
    model = layout_model(grid_layout(z, 3, 2, 4))
    table, h = _tables(model, seed=z)
    w = _random_world(model, 120, 40 + z)
    kw = {
        "horizon": 4,
        "samples": 4,
        "seed": z,
        "confidence": confidence,
        "refine_samples": refine,
        "refine_horizon": 6,
    }
    plain = RolloutPlanner(model, table, h, speculate=False, **kw)
    spec = RolloutPlanner(model, table, h, **kw)
    a, b = decide_batch(plain, w)[1], decide_batch(spec, w)[1]
    assert np.array_equal(a, b)
    base_mu = spec.fast.base_assign(_State.of(w), spec.fast.greedy_keys(_State.of(w)), None, base)
    assert (a != base_mu).any()  # the test exercises deviations from the base
    assert spec.rounds > 1
    assert (plain.refined > 0) == (refine > 0)
    chunked = RolloutPlanner(model, table, h, **kw)
    chunked.max_rows = 1  # one situation per chunk: the same decisions
    assert np.array_equal(decide_batch(chunked, w)[1], a)


def test_budget_backstop_keeps_the_base_choices() -> None:
    """budget = 0: one round only; each situation keeps the full rollout's decisions up to its first
    deviation from the base and the greedy completion after it (the base choices)."""
    model = layout_model(grid_layout(6, 3, 2, 4))
    table, h = _tables(model, seed=3)
    w = _random_world(model, 150, 61)
    full = RolloutPlanner(model, table, h, horizon=4, samples=4, seed=1, confidence=0.0)
    cut = RolloutPlanner(model, table, h, horizon=4, samples=4, seed=1, confidence=0.0, budget=0.0)
    mu_full, mu_cut = decide_batch(full, w)[1], decide_batch(cut, w)[1]
    assert full.rounds > 1 and cut.rounds == 1 and cut.budget_hits == 1 and full.budget_hits == 0
    f, s = full.fast, _State.of(w)
    keys, stages = f.greedy_keys(s), np.arange(model.z)
    first = np.full(w.n, model.z)
    for i in reversed(range(model.z)):
        base = f.base_assign(s, keys, np.where(stages < i, mu_full, -1), full.base)[:, i]
        first = np.where(mu_full[:, i] != base, i, first)
    expected = f.base_assign(s, keys, np.where(stages[None, :] <= first[:, None], mu_full, -1), full.base)
    assert np.array_equal(mu_cut, expected)
    assert (mu_cut != mu_full).any()
