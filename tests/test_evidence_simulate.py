"""The model-level closed loop (policies.simulate, `gcs-assign simulate`): reproducible by seed, batch and
single runs agree, the sampled dynamics follow the model's probabilities, the --json schema is exact."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gcs_assign.cli import main
from policies.artifacts import Policies, load_policies, solve_to_dir
from policies.config import preset
from policies.simulate import (
    CASES,
    Dynamics,
    MdpPolicy,
    case_world,
    decide_batch,
    make_world,
    paper_sequence,
    prefs_from_bids,
    run_batch,
    simulate_case,
)
from policies.spaces import preference_names, uav_space

TINY = preset("tiny")


@pytest.fixture(scope="module")
def art(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("evid-sim") / "tiny"
    solve_to_dir(TINY, d)
    return d


@pytest.fixture(scope="module")
def pol(art: Path) -> Policies:
    return load_policies(art)


@pytest.mark.parametrize("case", sorted(CASES))
def test_reproducible_by_seed(pol: Policies, case: int) -> None:
    a = simulate_case(pol, case, seed=11, epochs=40)
    b = simulate_case(pol, case, seed=11, epochs=40)
    assert a == b
    # a longer run starts with the shorter one (the uniforms of an epoch do not depend on the horizon)
    assert simulate_case(pol, case, seed=11, epochs=15)["epochs"] == a["epochs"][:15]


def test_different_seeds_differ(pol: Policies) -> None:
    runs = [json.dumps(simulate_case(pol, 1, seed=s, epochs=40)["epochs"]) for s in range(8)]
    assert len(set(runs)) > 1


def test_batch_rows_equal_single_runs(pol: Policies) -> None:
    seeds = [3, 7, 12]
    tr = run_batch(pol, MdpPolicy(pol), case_world(TINY, 2), seeds, 25)
    names = preference_names(TINY)
    for row, s in enumerate(seeds):
        one = simulate_case(pol, 2, seed=s, epochs=25)["epochs"]
        assert [e["assignment"] for e in one] == tr.assignment[row].tolist()
        assert [e["goals"] for e in one] == tr.goals[row, :25].tolist()
        assert [[names.index(p) for p in e["preferences"]] for e in one] == tr.prefs[row].tolist()


def test_first_epoch_is_table_3_and_the_station_decision(pol: Policies) -> None:
    """Epoch 0 of each case is Table 3's state, and bids/preferences/assignment are the station's look-ups."""
    k = TINY.k
    for case in CASES:
        e0 = simulate_case(pol, case, seed=0, epochs=1)["epochs"][0]
        assert e0["goals"] == [2, 1] and e0["available"] == [True, True]
        assert e0["faults"] == ([1, 12] if case == 2 else [1, 1])
        ranges = [[0] * k, [1] * k] if case == 3 else [[1] * k, [1] * k]
        prefs = []
        for i in range(2):
            v = pol.uav_values(e0["faults"][i], ranges[i], [2, 1], TINY.base_region, 0)
            prefs.append(pol.preference(v, 0, [2, 1]))
        assert e0["preferences"] == [preference_names(TINY)[p] for p in prefs]
        assert tuple(e0["assignment"]) == pol.central_assignment([2, 1], [0, 0], e0["faults"], prefs, [True, True])


def test_vectorised_preference_equals_policies_preference(pol: Policies) -> None:
    rng = np.random.default_rng(0)
    space = uav_space(TINY)
    states = rng.integers(0, space.size, 400)
    d = space.decode(states)
    g = np.stack([d["g1"], d["g2"]], axis=1)
    bids = np.asarray(pol.bids)[states]
    vec = prefs_from_bids(bids, np.asarray(d["c"]), g, TINY.k)
    for n, s in enumerate(states):
        assert vec[n] == pol.preference(bids[n], int(d["c"][n]), list(g[n])), s
    # ties: equal values go to continue (goal c when committed), then to the lowest index
    tie = np.zeros((2, TINY.k + 3))
    assert prefs_from_bids(tie, np.array([0, 2]), None, TINY.k).tolist() == [TINY.k + 2, 1]


def _step(dyn: Dynamics, world, prefs, mu, n: int, seed: int = 1):
    u = np.random.default_rng(seed).random((n, dyn.n_uniforms))
    return dyn.step(world, np.repeat(np.array([prefs]), n, 0), np.repeat(np.array([mu]), n, 0), u)


def test_achievement_needs_range_and_health(pol: Policies) -> None:
    dyn = Dynamics.of(TINY, bids=pol.bids)
    n = 20_000
    # UAV 1 healthy in range on goal 1; UAV 2 severe (camera dead) on goal 2
    w = make_world(TINY, [2, 2], [1, 12], [[1, 1], [1, 1]], n=n)
    nxt = _step(dyn, w, [0, 1], [1, 2], n)
    assert abs((nxt.goals[:, 0] == 0).mean() - 0.9) < 0.01  # Table 2: 0.9 for a healthy UAV
    assert not (nxt.goals[:, 1] == 0).any()  # severe: 0 (docs/model.md)
    assert (nxt.location[:, 0] == TINY.goal_regions[0]).all() and (nxt.location[:, 1] == TINY.goal_regions[1]).all()
    assert ((nxt.commitment[:, 0] == 1) == (nxt.goals[:, 0] > 0)).all()  # committed while the goal is open
    # partially faulty in range: 0.2; healthy out of range: never
    w = make_world(TINY, [2, 2], [3, 1], [[1, 1], [0, 0]], n=n)
    nxt = _step(dyn, w, [0, 1], [1, 2], n)
    assert abs((nxt.goals[:, 0] == 0).mean() - 0.2) < 0.01
    assert not (nxt.goals[:, 1] == 0).any()


def test_faults_leave_return_and_repair(pol: Policies) -> None:
    dyn = Dynamics.of(TINY, bids=pol.bids)
    n = 20_000
    k = TINY.k
    # UAV 1 healthy and idle: fault chain (0.1 to a partial fault); UAV 2 faulty, unassigned, prefers serv: leaves
    w = make_world(TINY, [0, 0], [1, 12], [[1, 1], [1, 1]], locations=[2, 3], n=n)
    nxt = _step(dyn, w, [k + 2, k], [0, 0], n)
    assert abs((nxt.fault[:, 0] > 1).mean() - 0.1) < 0.01
    assert np.isin(nxt.fault[:, 0], [1, 2, 3, 4]).all()
    assert not nxt.available[:, 1].any() and (nxt.away_pref[:, 1] == k).all()
    assert (nxt.fault[:, 1] == 12).all() and (nxt.location[:, 1] == TINY.base_region).all()  # frozen, at base
    # away: back with return_prob = 0.5, repaired after service
    back = _step(dyn, nxt, [k + 2, k], [0, 0], n, seed=2)
    assert abs(back.available[:, 1].mean() - TINY.central.return_prob) < 0.015
    assert (back.fault[back.available[:, 1], 1] == 1).all() and (back.fault[~back.available[:, 1], 1] == 12).all()
    # charging: all range flags 1 when back
    w = make_world(TINY, [2, 0], [1, 1], [[0, 0], [1, 1]], available=[False, True], away_pref=[k + 1, k + 2], n=n)
    back = _step(dyn, w, [k + 1, k + 2], [0, 0], n)
    assert (back.ranges[back.available[:, 0], 0] == 1).all() and (back.ranges[~back.available[:, 0], 0] == 0).all()


def test_unavailable_uav_task_has_no_effect(pol: Policies) -> None:
    dyn = Dynamics.of(TINY, bids=pol.bids)
    w = make_world(TINY, [2, 2], [1, 1], [[1, 1], [1, 1]], available=[False, True], away_pref=[TINY.k + 1, 0], n=500)
    nxt = _step(dyn, w, [TINY.k + 1, 1], [1, 2], 500)
    assert not (nxt.goals[:, 0] == 0).any()  # goal 1 was "assigned" to the UAV that is away
    assert (nxt.location[:, 0] == TINY.base_region).all() and (nxt.commitment[:, 0] == 0).all()


def test_most_likely_run_settles(pol: Policies) -> None:
    for case in CASES:
        tr = run_batch(pol, MdpPolicy(pol), case_world(TINY, case), [0], 12, mode=True)
        seq = paper_sequence(tr)
        assert seq[-1] == [0, 0] and not tr.goals[0, -1].any()


def test_decide_batch_is_the_central_policy(pol: Policies) -> None:
    w = make_world(TINY, [2, 1], [1, 3], [[1, 1], [0, 1]], locations=[2, 1], commitments=[1, 0], n=1)
    prefs, mu = decide_batch(MdpPolicy(pol), w)
    p = [pol.preference(pol.uav_values(1, [1, 1], [2, 1], 2, 1), 1, [2, 1]),
         pol.preference(pol.uav_values(3, [0, 1], [2, 1], 1, 0), 0, [2, 1])]  # fmt: skip
    assert prefs[0].tolist() == p
    assert tuple(mu[0]) == pol.central_assignment([2, 1], [0, 0], [1, 3], p, [True, True])


def test_cli_json_schema_exact(art: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "--case", "2", "--seed", "4", "--epochs", "6", "--json", "--policies", str(art)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"case", "seed", "epochs"}
    assert out["case"] == 2 and out["seed"] == 4 and len(out["epochs"]) == 6
    names = set(preference_names(TINY))
    for n, e in enumerate(out["epochs"]):
        assert set(e) == {"epoch", "goals", "assignment", "faults", "available", "preferences"}
        assert e["epoch"] == n
        assert len(e["goals"]) == TINY.k and all(isinstance(g, int) and 0 <= g <= 2 for g in e["goals"])
        assert len(e["assignment"]) == TINY.z and all(isinstance(a, int) and 0 <= a <= TINY.k for a in e["assignment"])
        assert all(isinstance(f, int) and 1 <= f <= 18 for f in e["faults"])
        assert all(isinstance(a, bool) for a in e["available"])
        assert all(p in names for p in e["preferences"])
    # the same episode again: identical output
    assert main(["simulate", "--case", "2", "--seed", "4", "--epochs", "6", "--json", "--policies", str(art)]) == 0
    assert json.loads(capsys.readouterr().out) == out


def test_cli_text_plot_and_errors(art: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("matplotlib")
    png = tmp_path / "c3.png"
    assert main(["simulate", "--case", "3", "--epochs", "5", "--policies", str(art), "--plot", str(png)]) == 0
    assert png.stat().st_size > 1000
    assert "epoch   0" in capsys.readouterr().out
    assert main(["simulate", "--case", "1", "--epochs", "0", "--policies", str(art)]) == 2
    assert "--epochs" in capsys.readouterr().err
    assert main(["simulate", "--case", "1", "--policies", str(tmp_path / "missing")]) == 2
    assert "error" in capsys.readouterr().err
    for name in ("greedy", "hungarian", "fault-blind", "battery-blind"):
        assert main(["simulate", "--policy", name, "--epochs", "3", "--json", "--policies", str(art)]) == 0
        assert len(json.loads(capsys.readouterr().out)["epochs"]) == 3
