"""Each baseline obeys its definition on hand-built states (tiny model: k = 2 goals in regions 2 and 3,
q = 3 regions, base region 1, hbar(d_1, l) = (1, 0, 1), hbar(d_2, l) = (2, 1, 0)), and each drives the
station's decision core through StationPolicy."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from gcs_assign.decide import UavInput, decide
from policies.artifacts import Policies, load_policies, solve_to_dir
from policies.baselines import NEG, Greedy, Hungarian, StationPolicy, all_baselines, battery_blind, fault_blind
from policies.config import preset
from policies.simulate import MdpPolicy, decide_batch, make_world

TINY = preset("tiny")
K = TINY.k
SERV, CHARGE, NONE = K, K + 1, K + 2


@pytest.fixture(scope="module")
def pol(tmp_path_factory: pytest.TempPathFactory) -> Policies:
    d: Path = tmp_path_factory.mktemp("evid-base") / "tiny"
    solve_to_dir(TINY, d)
    return load_policies(d)


def _greedy(goals, faults, ranges, locations=(1, 1), available=(True, True)) -> tuple[list[int], list[int]]:
    w = make_world(TINY, goals, faults, ranges, locations=locations, available=available,
                   away_pref=[NONE if a else CHARGE for a in available])  # fmt: skip
    prefs, mu = decide_batch(Greedy(TINY), w)
    return prefs[0].tolist(), mu[0].tolist()


def test_greedy_highest_priority_then_nearest_then_lowest_index() -> None:
    # both at the base, goal 1 high, goal 2 low: the high goal to UAV 1 (tie on distance -> lower index)
    assert _greedy([2, 1], [1, 1], [[1, 1], [1, 1]])[1] == [1, 2]
    # both high: each to the goal in its own region (distance 0), UAV 1 is at goal 2's region
    assert _greedy([2, 2], [1, 1], [[1, 1], [1, 1]], locations=(3, 2))[1] == [2, 1]
    # equal (low) priorities, only UAV 1 free, at region 3: the nearer goal 2 (hbar 0 vs 1)
    assert _greedy([1, 1], [1, 1], [[1, 1], [1, 1]], locations=(3, 1), available=(True, False))[1] == [2, 0]
    # priority beats distance: at region 3 (goal 2 there), goal 1 high -> goal 1
    assert _greedy([2, 1], [1, 1], [[1, 1], [1, 1]], locations=(3, 1), available=(True, False))[1] == [1, 0]


def test_greedy_only_healthy_available_uavs_in_reach() -> None:
    # UAV 1 partially faulty: never sent, prefers service; UAV 2 takes the high goal
    prefs, mu = _greedy([2, 1], [3, 1], [[1, 1], [1, 1]])
    assert mu == [0, 1] and prefs[0] == SERV
    # UAV 1 cannot reach goal 1: the high goal goes to UAV 2, UAV 1 takes the goal it can reach
    assert _greedy([2, 1], [1, 1], [[0, 1], [1, 1]])[1] == [2, 1]
    # UAV 1 has no range at all: charge, no task
    prefs, mu = _greedy([2, 1], [1, 1], [[0, 0], [1, 1]])
    assert mu == [0, 1] and prefs[0] == CHARGE
    # unavailable UAVs get nothing; no goal open: nothing to do
    assert _greedy([2, 2], [1, 1], [[1, 1], [1, 1]], available=(False, False))[1] == [0, 0]
    prefs, mu = _greedy([0, 0], [1, 1], [[1, 1], [1, 1]])
    assert mu == [0, 0] and prefs == [NONE, NONE]


def _brute_best(h: Hungarian, values: np.ndarray, goals, commitment, available) -> float:
    w = h.matrix(values, np.asarray(goals), np.asarray(commitment), np.asarray(available))
    best = -np.inf
    for mu in itertools.product(range(K + 1), repeat=TINY.z):
        nz = [a for a in mu if a]
        if len(nz) != len(set(nz)):
            continue
        total = sum(w[i, a - 1] if a else w[i, K + i] for i, a in enumerate(mu))
        best = max(best, total)
    return best


def test_hungarian_maximises_the_bids(pol: Policies) -> None:
    h = Hungarian(pol)
    rng = np.random.default_rng(5)
    for _ in range(300):
        values = rng.normal(size=(TINY.z, K + 3)) * 10
        goals = rng.integers(0, 3, K)
        commitment = rng.integers(0, K + 1, TINY.z)
        available = rng.random(TINY.z) < 0.8
        mu = h.solve_one(values, goals, commitment, available)
        w = h.matrix(values, goals, commitment, available)
        total = sum(w[i, a - 1] if a else w[i, K + i] for i, a in enumerate(mu))
        assert total > NEG / 2
        assert total == pytest.approx(_brute_best(h, values, goals, commitment, available))
        for i, a in enumerate(mu):
            assert a == 0 or (goals[a - 1] > 0 and available[i])  # only open goals, only available UAVs
        nz = [a for a in mu if a]
        assert len(nz) == len(set(nz))


def test_hungarian_on_hand_values(pol: Policies) -> None:
    h = Hungarian(pol)
    # UAV 1 values goal 1 at 5 and goal 2 at 4; UAV 2 goal 1 at 5, goal 2 at 1: the best total is [2, 1]
    v = np.array([[5.0, 4.0, 0.0, 0.0, 0.0], [5.0, 1.0, 0.0, 0.0, 0.0]])
    assert h.solve_one(v, np.array([2, 2]), np.array([0, 0]), np.array([True, True])) == [2, 1]
    # no task is worth more (serv 9) for UAV 2: it stays idle
    v[1, SERV] = 9.0
    assert h.solve_one(v, np.array([2, 2]), np.array([0, 0]), np.array([True, True])) == [1, 0]
    # a committed UAV's continue counts for its goal, not as "no task"
    v = np.array([[1.0, 0.0, 0.0, 0.0, 8.0], [0.0, 0.0, 0.0, 0.0, 0.0]])
    assert h.solve_one(v, np.array([2, 2]), np.array([1, 0]), np.array([True, True]))[0] == 1
    assert h.solve_one(v, np.array([2, 2]), np.array([0, 0]), np.array([True, True]))[0] == 0


def test_blind_variants_feed_healthy_and_full_range(pol: Policies) -> None:
    fb, bb = fault_blind(pol), battery_blind(pol)
    goals, ranges = [2, 1], [[0, 1], [1, 1]]
    w = make_world(TINY, goals, [12, 3], ranges, locations=[2, 1], commitments=[1, 0])
    prefs, mu = decide_batch(fb, w)
    want = [pol.preference(pol.uav_values(1, ranges[i], goals, [2, 1][i], [1, 0][i]), [1, 0][i], goals) for i in (0, 1)]
    assert prefs[0].tolist() == want
    assert tuple(mu[0]) == pol.central_assignment(goals, [0, 0], [1, 1], want, [True, True])
    prefs, mu = decide_batch(bb, w)
    want = [pol.preference(pol.uav_values([12, 3][i], [1, 1], goals, [2, 1][i], [1, 0][i]), [1, 0][i], goals)
            for i in (0, 1)]  # fmt: skip
    assert prefs[0].tolist() == want
    assert tuple(mu[0]) == pol.central_assignment(goals, [0, 0], [12, 3], want, [True, True])
    # the true MDP on the same world: the serviceable faults show
    prefs, _ = decide_batch(MdpPolicy(pol), w)
    assert prefs[0].tolist() == [SERV, SERV]


def _inputs(rng: np.random.Generator) -> tuple[list[int], list[int], list[UavInput]]:
    goals = [int(x) for x in rng.integers(0, 3, K)]
    assignment = [0, 0]
    a = int(rng.integers(0, K + 1))
    assignment[int(rng.integers(0, 2))] = a
    uavs = [
        UavInput(
            sysid=i + 1,
            fault=int(rng.choice([1, 1, 1, 3, 12])),
            range_flags=tuple(int(x) for x in rng.integers(0, 2, K)),
            location=int(rng.integers(1, 4)),
            available=bool(rng.random() < 0.85),
        )
        for i in range(TINY.z)
    ]
    return goals, assignment, uavs


def test_station_policy_drives_the_decision_core(pol: Policies) -> None:
    rng = np.random.default_rng(2)
    for bp in all_baselines(pol):
        sp = StationPolicy(bp, TINY)
        for _ in range(60):
            goals, assignment, uavs = _inputs(rng)
            d = decide(sp, 1, "test", goals, assignment, uavs)
            # the same situation through the batch interface
            c = [assignment[i] if assignment[i] and goals[assignment[i] - 1] else 0 for i in range(TINY.z)]
            w = make_world(TINY, goals, [u.fault for u in uavs], [list(u.range_flags) for u in uavs],
                           locations=[u.location for u in uavs], commitments=c,
                           available=[u.available for u in uavs], assignment=assignment)  # fmt: skip
            vals, prefs = [], []
            for i, u in enumerate(uavs):
                v, p = bp.uav_preferences(np.array([u.fault]), np.array([list(u.range_flags)]), np.array([goals]),
                                          np.array([u.location]), np.array([c[i]]))  # fmt: skip
                vals.append(v[0])
                prefs.append(int(p[0]))
            w.away_pref[0] = prefs
            mu = bp.assign(w, np.array([prefs]), np.stack(vals)[None])
            assert list(d.assignment) == mu[0].tolist(), bp.name
            names = [f"goal{j + 1}" for j in range(K)] + ["serv", "charge", "none"]
            assert list(d.preferences) == [names[p] for p in prefs], bp.name


def test_station_policy_requires_a_round(pol: Policies) -> None:
    sp = StationPolicy(Greedy(TINY), TINY)
    with pytest.raises(ValueError, match="uav_values"):
        sp.central_assignment([2, 1], [0, 0], [1, 1], [0, 0], [True, True])
