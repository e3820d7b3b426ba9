"""Multiagent rollout and its vectorised model (issue 14, item 3)."""

from __future__ import annotations

import numpy as np
import pytest

from policies.artifacts import load_policies, solve_to_dir
from policies.baselines import Greedy
from policies.config import preset
from policies.layout import grid_layout, layout_model
from policies.rollout import FastModel, RolloutPlanner, _State, preference_table, solve_level1
from policies.simulate import Dynamics, World, central_prefs, decide_batch, make_world


def _random_world(model, n: int, seed: int) -> World:
    rng = np.random.default_rng(seed)
    k, z = model.k, model.z
    return World(
        rng.integers(0, 3, (n, k)),
        np.zeros((n, z), dtype=np.int64),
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
    table = np.random.default_rng(5).integers(0, model.k + 3, model.n_uav_states).astype(np.int8)
    fast, dyn, greedy = FastModel(model, table), Dynamics.of(model), Greedy(model)
    w = _random_world(model, 400, z)
    s = _State.of(w)
    values, prefs = central_prefs(greedy, w)
    keys = fast.greedy_keys(s)
    assert np.array_equal(np.where(s.available, fast.greedy_prefs(s, keys), s.away), prefs)
    mu = greedy.assign(w, prefs, values)
    assert np.array_equal(fast.greedy_assign(s, keys), mu)
    assert np.allclose(fast.cost(s, mu, prefs), dyn.cost(w, prefs, mu))
    u = np.random.default_rng(z + 1).random((w.n, dyn.n_uniforms))
    w2, s2 = dyn.step(w, prefs, mu, u), fast.step(s, prefs, mu, u)
    for a, b in (("goals", "goals"), ("fault", "fault"), ("ranges", "ranges"), ("location", "location"),
                 ("commitment", "commitment"), ("available", "available"), ("away_pref", "away")):
        assert np.array_equal(getattr(w2, a), getattr(s2, b)), a


def test_greedy_completion_is_consistent() -> None:
    """Pinning UAV i at its greedy goal and completing greedily gives the greedy joint assignment (the
    property rollout's cost-improvement argument needs)."""
    model = layout_model(grid_layout(6, 4, 3, 3))
    fast = FastModel(model, np.zeros(model.n_uav_states, dtype=np.int8))
    s = _State.of(_random_world(model, 300, 9))
    keys = fast.greedy_keys(s)
    joint = fast.greedy_assign(s, keys)
    fixed = np.full_like(joint, -1)
    for i in range(model.z):
        fixed[:, i] = joint[:, i]
        assert np.array_equal(fast.greedy_assign(s, keys, fixed), joint)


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
    mu = decide_batch(RolloutPlanner(model, lv.prefs, horizon=8, samples=16), w)[1][0]
    assert mu[0] > 0 and mu[1] > 0 and mu[0] != mu[1]


def test_rollout_keeps_the_base_choice_when_nothing_is_open() -> None:
    model = layout_model(grid_layout(4, 3, 2, 4))
    table = np.full(model.n_uav_states, model.k + 2, dtype=np.int8)
    w = make_world(model, [0, 0, 0], [1, 1, 2, 1], [[1, 1, 1]] * 4, n=3)
    mu = decide_batch(RolloutPlanner(model, table, horizon=4, samples=4), w)[1]
    assert not mu.any()


def test_rollout_rejects_bad_settings() -> None:
    model = preset("tiny")
    with pytest.raises(ValueError, match="horizon"):
        RolloutPlanner(model, np.zeros(model.n_uav_states, dtype=np.int8), horizon=0)
    with pytest.raises(ValueError, match="preference table"):
        RolloutPlanner(model, np.zeros(5, dtype=np.int8))


def test_layout_model_for_ten_uavs() -> None:
    model = layout_model(grid_layout(10, 5, 5, 5))
    assert (model.z, model.k, model.q) == (10, 5, 25)
    assert len(model.central.zeta) == 5
