"""The paper preset solved end to end: figures, the Bellman residual of the saved values, the policy
trends of Table 4 and the qualitative sample trajectories of Section 4.2 (docs/model.md compares them)."""

from __future__ import annotations

import numpy as np
import pytest

from policies.artifacts import Policies, load_policies, solve_to_dir
from policies.central import build_central
from policies.config import preset
from policies.factored import expand
from policies.solver import FactoredSolver
from policies.spaces import uav_space
from policies.uav import build_uav

PAPER = preset("paper", "paper")  # the paper profile: Table 2 as printed


@pytest.fixture(scope="module")
def pol(tmp_path_factory: pytest.TempPathFactory) -> Policies:
    d = tmp_path_factory.mktemp("paper") / "art"
    solve_to_dir(PAPER, d)
    return load_policies(d, expect_hash=PAPER.hash)


def test_manifest_figures(pol: Policies) -> None:
    lv = pol.manifest["levels"]
    assert (lv["uav"]["states"], lv["uav"]["actions"]) == (124_416, 6)
    assert (lv["central"]["states"], lv["central"]["actions"], lv["central"]["x"]) == (559_872, 13, 12)
    for name in ("uav", "central"):
        assert lv[name]["converged"] and lv[name]["residual"] < 1e-6 and lv[name]["iterations"] > 100


@pytest.mark.parametrize("level", ["uav", "central"])
def test_bellman_residual_of_saved_values(pol: Policies, level: str) -> None:
    mdp = build_uav(PAPER).mdp if level == "uav" else build_central(PAPER, np.asarray(pol.bids)).mdp
    solver = FactoredSolver(mdp)
    full = np.asarray(pol.uav_value if level == "uav" else pol.central_value)
    # the saved values are constant along the variables the solver reduced away (the previous assignment)
    v = full.reshape(solver.sizes)
    for ax, r in enumerate(solver.rshape):
        if r == 1:
            assert np.ptp(v, axis=ax).max() == 0.0
            v = v.take([0], axis=ax)
    tv = expand(solver.bellman(v), solver.sizes)
    assert np.max(np.abs(tv - full)) < PAPER.threshold


def _prefs(pol: Policies, fault: int, r: list[int], g: list[int], l: int, c: int) -> str:
    v = pol.uav_values(fault, r, g, l, c)
    return pol.preference_names[pol.preference(v, c, g)]


def test_table_4_trends(pol: Policies) -> None:
    space = uav_space(PAPER)
    d = space.decode(np.arange(space.size))
    goals = np.stack([d["g1"], d["g2"], d["g3"]], axis=1)
    ranges = np.stack([d["r1"], d["r2"], d["r3"]], axis=1)
    bids = np.asarray(pol.bids)
    open_ = goals.any(axis=1)
    # "Get service: whenever there is any fault" (with goals open)
    faulty = np.flatnonzero((d["f"] > 1) & open_)
    prefs = np.array([pol.preference(bids[s], int(d["c"][s]), goals[s]) for s in faulty[::5]])
    assert np.all(prefs == PAPER.k)
    # "Pursue goal j when it is within reach and there is no fault": full range, uncommitted
    ok = np.flatnonzero((d["f"] == 1) & open_ & ranges.all(axis=1) & (d["c"] == 0))
    for s in ok:
        p = pol.preference(bids[s], 0, goals[s])
        assert p < PAPER.k and goals[s, p] > 0
    # "Do nothing when all goals are achieved" (uncommitted healthy UAV)
    for s in np.flatnonzero((d["f"] == 1) & ~open_ & (d["c"] == 0)):
        assert pol.preference(bids[s], 0, goals[s]) == PAPER.k + 2
    # "Recharge": no goal in reach while goals worth more than the range cost f(f, r) are open ...
    assert _prefs(pol, 1, [0, 0, 0], [2, 2, 1], 1, 0) == "charge"
    assert _prefs(pol, 1, [0, 0, 0], [0, 2, 2], 4, 0) == "charge"
    # ... but not for one goal whose delta cost (100/epoch) is below the 150/epoch that f(f, r) as printed
    # charges for three range flags (docs/model.md)
    assert _prefs(pol, 1, [0, 0, 0], [2, 0, 0], 4, 0) == "none"


def _loop(pol: Policies, faults: list[int], ranges: list[list[int]], epochs: int = 6) -> list[tuple[int, ...]]:
    """Model-level closed loop (Figure 4) with the most likely outcome of each epoch: a pursued goal is
    achieved when its achievement probability is >= 0.5, a UAV away for service/charge is back next epoch
    (the paper's trajectories), no new fault and no priority change."""
    m, k = pol.model, pol.model.k
    goals = [2, 2, 1]  # Table 3
    uavs = [
        {"fault": f, "range": list(r), "loc": m.uav.base_region, "c": 0, "avail": True, "away": None}
        for f, r in zip(faults, ranges, strict=True)
    ]
    assignment: tuple[int, ...] = (0, 0)
    seq = []
    for _ in range(epochs):
        prefs = []
        for u in uavs:
            if u["avail"]:
                v = pol.uav_values(u["fault"], u["range"], goals, u["loc"], u["c"])
                prefs.append(pol.preference(v, u["c"], goals))
            else:
                prefs.append(k if u["away"] == "serv" else k + 1)
        assignment = pol.central_assignment(goals, assignment, [u["fault"] for u in uavs], prefs,
                                            [u["avail"] for u in uavs])  # fmt: skip
        seq.append(assignment)
        new_goals = list(goals)
        for u, mu, p in zip(uavs, assignment, prefs, strict=True):
            if not u["avail"]:
                u["avail"], u["away"] = True, None
                u["fault"] = 1 if p == k else u["fault"]
                u["range"] = [1] * k if p == k + 1 else u["range"]
            elif mu:
                j = mu - 1
                u["loc"], u["c"] = m.uav.goal_region[j], (mu if goals[j] else 0)
                if goals[j] and u["range"][j] and m.goals.achieve[m.fault_class(u["fault"])] >= 0.5:
                    new_goals[j], u["c"] = 0, 0
            elif p in (k, k + 1):
                u["avail"], u["away"], u["loc"], u["c"] = False, "serv" if p == k else "charge", m.uav.base_region, 0
        goals = new_goals
    assert goals == [0, 0, 0], f"goals left open: {goals} after {seq}"
    return seq


def test_case_1_normal(pol: Policies) -> None:
    seq = _loop(pol, [1, 1], [[1, 1, 1], [1, 1, 1]])
    assert set(seq[0]) == {1, 2}  # paper: [2, 1]
    assert 3 in seq[1]  # paper: [3, 2]
    assert all(a == (0, 0) for a in seq[2:])  # settles at [0, 0]


@pytest.mark.parametrize("fault", [5, 10, 14])
def test_case_2_severe_fault(pol: Policies, fault: int) -> None:
    seq = _loop(pol, [1, fault], [[1, 1, 1], [1, 1, 1]])
    assert seq[0][1] == 0 and seq[1][1] == 0  # the faulty UAV is not sent; it is serviced meanwhile
    assert seq[0][0] in (1, 2) and seq[1][0] in (1, 2, 3)  # UAV 1 works alone first (paper: [1, 0], [2, 0])
    assert seq[-1] == (0, 0)  # all goals done (checked in _loop), settles at [0, 0]
    # the exact section 4.2 sequences need the paper's readings: tests/test_central_tied.py


def test_case_3_low_battery(pol: Policies) -> None:
    seq = _loop(pol, [1, 1], [[0, 0, 0], [1, 1, 1]])
    assert seq[0][0] == 0 and seq[0][1] in (1, 2)  # paper: [0, 1]: UAV 1 charges first
    assert any(3 in a for a in seq[1:3])  # paper: then [3, 2]
    assert seq[-1] == (0, 0)
