"""The evaluation's accounting (tools/evaluate.py): eq. 21 discounted cost on a hand-computed episode, the
metric definitions, the confidence intervals and the station-run metrics."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from gcs_assign.decide import UavInput, decide
from policies.artifacts import Policies, load_policies, solve_to_dir
from policies.config import preset
from policies.simulate import make_world, run_batch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
import evaluate as ev

TINY = preset("tiny")
K = TINY.k
G1, G2, SERV, CHARGE, NONE = 0, 1, K, K + 1, K + 2
E = math.e


@pytest.fixture(scope="module")
def pol(tmp_path_factory: pytest.TempPathFactory) -> Policies:
    d: Path = tmp_path_factory.mktemp("evid-eval") / "tiny"
    solve_to_dir(TINY, d)
    return load_policies(d)


class Scripted:
    """A BatchPolicy that prefers nothing and plays a fixed assignment sequence."""

    name = "scripted"

    def __init__(self, plan: list[tuple[int, int]]) -> None:
        self.plan = plan
        self.t = 0

    def uav_preferences(self, fault, ranges, goals, location, commitment):  # type: ignore[no-untyped-def]
        n = len(fault)
        return np.zeros((n, K + 3)), np.full(n, NONE)

    def assign(self, world, prefs, values):  # type: ignore[no-untyped-def]
        mu = self.plan[min(self.t, len(self.plan) - 1)]
        self.t += 1
        return np.array([mu] * world.n)


def test_discounted_cost_is_eq_21_on_a_hand_computed_episode(pol: Policies) -> None:
    """Goals [2, 1]; UAV 1 healthy, UAV 2 severe (camera dead, index 12), both at the base with full range.
    Most likely outcomes: UAV 1 achieves goal 1 at epoch 0 and goal 2 at epoch 1; UAV 2 never achieves."""
    w = make_world(TINY, [2, 1], [1, 12], [[1, 1], [1, 1]])
    tr = run_batch(pol, Scripted([(1, 2), (2, 0), (0, 0)]), w, [0], 3, mode=True)
    assert tr.goals[0].tolist() == [[2, 1], [0, 1], [0, 0], [0, 0]]
    assert tr.assignment[0].tolist() == [[1, 2], [2, 0], [0, 0]]
    # the reference preferences charged in h2: the solved bids on the true level-1 states
    assert tr.ref_prefs[0].tolist() == [[G1, SERV], [G2, SERV], [NONE, SERV]]
    # eq. 21 by hand (Table 2: zeta = 100, h1 = 0 / 50 / 100 by class, h2 = 0 / 1 / 2, h3 = 20):
    j0 = 100 * 2 * E**2 + 100 * 1 * E**1  # goal 1 high, goal 2 low
    j0 += 0 + 0  # UAV 1 healthy (h1 0), gets its preferred goal 1 (h2 0)
    j0 += 100 + 2  # UAV 2 severe (h1 100), given a goal while it prefers serv (h2 2)
    j1 = 100 * 1 * E  # goal 2 low; UAV 1 gets its preferred goal 2; UAV 2 idle, prefers serv: 0
    j2 = 0.0  # nothing open, nobody busy
    assert tr.cost[0].tolist() == pytest.approx([j0, j1, j2])
    want = j0 + 0.95 * j1 + 0.95**2 * j2
    m = ev.episode_metrics(tr)
    assert m["cost"][0] == pytest.approx(want)
    assert tr.discounted_cost()[0] == pytest.approx(want)
    # the other metrics of the same episode
    assert m["t_high"][0] == 1 and m["t_all"][0] == 2 and m["t_high_censored"][0] == 0
    assert m["faulty"][0] == 1 and m["severe"][0] == 1  # UAV 2 given goal 2 at epoch 0
    assert m["depletions"][0] == 0 and m["achieved"][0] == 2


def test_h3_and_depletions(pol: Policies) -> None:
    """A task to an unavailable UAV costs h3 = 20 and nothing else happens; a UAV sent beyond its range is a
    depletion and does not achieve."""
    w = make_world(TINY, [0, 2], [1, 1], [[1, 0], [1, 1]], available=[True, False], away_pref=[NONE, CHARGE])
    tr = run_batch(pol, Scripted([(2, 1)]), w, [0], 1, mode=True)
    assert tr.ref_prefs[0, 0].tolist()[1] == CHARGE
    from policies.central import build_central

    cm = build_central(TINY, np.asarray(pol.bids))
    h2 = TINY.central.h2
    d1 = int(tr.ref_prefs[0, 0, 0] != CHARGE)  # a UAV preferring charge is away charging in the central state
    r1 = int(cm.rank[(0, 2, 0, cm.pack_u(d1, 1), 2)])  # UAV 1 at the base given goal 2
    r2 = int(cm.rank[(0, 2, 0, cm.pack_u(0, 1), 1)])  # UAV 2 away given goal 1
    # goal 2 high; UAV 1 healthy sent to goal 2 (h3 if it is read as away); UAV 2 away (charging) given the
    # achieved goal 1: h1 0 + h2 + h3 20 + our achieved_cost (operation profile)
    want = 100 * 2 * E**2 + h2[r1] + 20 * (1 - d1) + h2[r2] + 20 + TINY.central.achieved_cost
    assert tr.cost[0, 0] == pytest.approx(want)
    m = ev.episode_metrics(tr)
    assert m["depletions"][0] == 1  # UAV 1 has r_2 = 0
    assert tr.goals[0, 1].tolist() == [0, 2]  # not achieved


def test_censoring_and_ci() -> None:
    tr = SimpleNamespace(
        epochs=3,
        goals=np.array([[[2, 0], [2, 0], [2, 0], [2, 0]], [[2, 1], [1, 1], [0, 0], [0, 0]]], dtype=np.int8),
        fault=np.ones((2, 3, 2), dtype=np.int8),
        available=np.ones((2, 3, 2), dtype=bool),
        assignment=np.zeros((2, 3, 2), dtype=np.int8),
        ranges=np.ones((2, 3, 2, 2), dtype=np.int8),
        discounted_cost=lambda: np.zeros(2),
    )
    m = ev.episode_metrics(tr)  # type: ignore[arg-type]
    assert m["t_high"].tolist() == [3, 1] and m["t_high_censored"].tolist() == [1, 0]
    assert m["t_all"].tolist() == [3, 2]
    x = np.array([1.0, 2.0, 3.0, 4.0])
    mean, half = ev.ci(x)
    assert mean == 2.5 and half == pytest.approx(3.182446305284263 * np.std(x, ddof=1) / 2)  # t(0.975, 3)


def test_station_metrics_discount_in_time(pol: Policies) -> None:
    uavs = [UavInput(1, 1, (1, 1), 1, True), UavInput(2, 12, (1, 1), 1, True)]
    d0 = decide(pol, 1, "start", [2, 1], [0, 0], uavs)
    d1 = decide(pol, 2, "goal1:achieved", [0, 1], list(d0.assignment), uavs)
    st = SimpleNamespace(
        decisions=[d0, d1], decision_sim=[10.0, 60.0], sim_time=85.0, goals=SimpleNamespace(priorities=[0, 1]),
        events=[{"text": "uav2: Battery 1 is low 14.02V used 4000 mAh"}, {"text": "uav1: Failsafe: mode RTL"}],
        all_goals_achieved=lambda: False,
    )  # fmt: skip

    def j(goals: list[int], assignment: tuple[int, ...], prev: tuple[int, ...]) -> float:
        total = sum(100 * g * math.exp(g) for g in goals)
        for i, u in enumerate(uavs):
            c = prev[i] if prev[i] and goals[prev[i] - 1] else 0
            p = pol.preference(pol.uav_values(u.fault, u.range_flags, goals, u.location, c), c, goals)
            mu = assignment[i]
            cls = 0 if u.fault == 1 else (1 if u.fault <= 4 else 2)
            h1 = (0, 50, 100)[cls] if mu else 0
            h2 = (0 if mu == p + 1 else 1 if mu else 2) if p < K else (0 if mu == 0 else 2)
            total += h1 + h2
        return total

    lg = -math.log(0.95)
    j0, j1 = j([2, 1], d0.assignment, (0, 0)), j([0, 1], d1.assignment, d0.assignment)
    # decisions at 0 s and 50 s after the first, run ends at 75 s; one epoch = 25 s
    want = j0 * (1 - 0.95**2) / lg + j1 * (0.95**2 - 0.95**3) / lg
    got = ev.station_metrics(st, pol)
    assert got["cost"] == pytest.approx(want)
    assert got["t_high_s"] == pytest.approx(50.0)
    assert got["depletions"] == 1 and got["lost"] == 0 and got["decisions"] == 2
    assert got["faulty"] == sum(int(d.assignment[1] > 0) for d in (d0, d1))
