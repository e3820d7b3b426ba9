"""Level 2 tied to level 1 (issue 13): the central model's preferences are level 1's, section 4.2 is
reproduced exactly under the paper profile, and the operation profile does not thrash."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from policies.artifacts import Policies, load_policies, solve_to_dir
from policies.central import build_central, fault_blocks
from policies.config import model_from_dict, preset, with_profile
from policies.factored import expand
from policies.simulate import MdpPolicy, case_world, decide_batch, paper_case, run_batch
from policies.solver import FactoredSolver
from policies.spaces import central_state_index


@pytest.fixture(scope="module")
def paper(tmp_path_factory: pytest.TempPathFactory) -> Policies:
    out = tmp_path_factory.mktemp("paper-profile")
    solve_to_dir(preset("paper", "paper"), out)
    return load_policies(out)


@pytest.fixture(scope="module")
def operation(tmp_path_factory: pytest.TempPathFactory) -> Policies:
    out = tmp_path_factory.mktemp("operation-profile")
    solve_to_dir(preset("paper"), out)
    return load_policies(out)


def test_central_preference_is_level_one_preference_at_every_implied_state(paper: Policies) -> None:
    """For every G, own assignment and fault index of an available UAV, the central model's preference is
    the one `Policies.preference` gives for the level-1 state the central state implies (100 %)."""
    m = paper.model
    k = m.k
    cm = build_central(m, paper.bids)
    agree = total = 0
    for g in itertools.product(range(3), repeat=k):
        for a in range(k + 1):
            loc = m.uav.goal_region[a - 1] if a else m.uav.base_region
            c = a if a and g[a - 1] > 0 else 0
            for f in range(1, 19):
                vals = paper.uav_values(f, [1] * k, list(g), loc, c)
                want = paper.preference(vals, c, list(g))
                got = int(cm.pref[(*g, a, cm.pack_u(1, f))])
                agree += got == want
                total += 1
    assert total == 27 * 4 * 18
    assert agree == total


def test_central_cost_uses_the_bids_argmax_and_argmax2(paper: Policies) -> None:
    """h2 in the solved MDP's cost: 0 for the UAV's real argmax, 1 for its second-best option, 2 otherwise."""
    m = paper.model
    cm = build_central(m, paper.bids)
    g, prev = (2, 2, 1), (0, 0)
    s = central_state_index(m, g, prev, [1, 1], [True, True])
    vals = paper.uav_values(1, [1, 1, 1], list(g), m.uav.base_region, 0)
    top = int(np.argmax(vals[:3])) + 1
    order = np.argsort(-vals[:3], kind="stable") + 1
    second = int(order[1])
    goal = sum(100 * x * np.exp(x) for x in g)
    acts = [tuple(a) for a in paper.actions]
    h2 = m.central.h2
    for mu, want in (((top, second), h2[0] + h2[1]), ((second, top), h2[1] + h2[0]), ((0, 0), 2 * h2[2])):
        assert cm.mdp.full_cost(acts.index(mu))[s] == pytest.approx(goal + want)


@pytest.mark.parametrize(
    "case,want",
    [
        (1, [[2, 1], [3, 2], [0, 0]]),
        (2, [[1, 0], [2, 0], [3, 2], [0, 0]]),
        (3, [[0, 1], [3, 2], [0, 0]]),
    ],
)
def test_section_4_2_sequences_exactly(paper: Policies, case: int, want: list[list[int]]) -> None:
    fail = (2,) if case in (1, 2) else ()
    got = paper_case(paper, case, fail_first=fail)
    assert got["sequence"] == want
    assert not any(got["outcomes"][-1]["goals"][j] and j + 1 not in got["outcomes"][-1]["achieved"] for j in range(3))


def test_paper_sizes(paper: Policies) -> None:
    lv = paper.manifest["levels"]
    assert (lv["uav"]["states"], lv["central"]["states"], lv["central"]["x"]) == (124_416, 559_872, 12)


def test_profile_changes_the_model_hash() -> None:
    a, b = preset("paper"), preset("paper", "paper")
    assert a.profile == "operation" and b.profile == "paper" and a.hash != b.hash
    assert with_profile(b, "operation").hash == a.hash


def _sweeps(pol: Policies, case: int, seeds: range, epochs: int = 20) -> tuple[int, int, int]:
    """(achieved-goal assignments, open sweeps abandoned by a healthy available UAV, episodes unfinished)."""
    tr = run_batch(pol, MdpPolicy(pol), case_world(pol.model, case), list(seeds), epochs)
    achieved = abandoned = 0
    for r in range(len(seeds)):
        for t in range(epochs):
            g, mu = tr.goals[r, t], tr.assignment[r, t]
            achieved += int(sum(1 for j in mu if j and g[j - 1] == 0))
            if t:
                prev = tr.assignment[r, t - 1]
                for i, j in enumerate(prev):
                    healthy = tr.fault[r, t, i] == 1 and tr.available[r, t, i]
                    if j and g[j - 1] > 0 and healthy and mu[i] != j and mu[i] != 0:
                        abandoned += 1
    unfinished = int(tr.goals[:, -1].any(axis=1).sum())
    return achieved, abandoned, unfinished


@pytest.mark.parametrize("case", [1, 2, 3])
def test_operation_profile_never_sends_to_achieved_goals_nor_abandons_sweeps(operation: Policies, case: int) -> None:
    achieved, abandoned, _ = _sweeps(operation, case, range(40))
    assert achieved == 0
    assert abandoned == 0


def test_paper_profile_does_both_which_the_operation_profile_removes(paper: Policies) -> None:
    """The checks above can fail: the paper profile's case 1 re-flies an achieved goal ([3, 2] after goal
    2 is achieved) and leaves open sweeps in some episodes."""
    achieved, abandoned, _ = _sweeps(paper, 1, range(40))
    assert achieved + abandoned > 0


def test_operation_first_decision_case_1(operation: Policies) -> None:
    _, mu = decide_batch(MdpPolicy(operation), case_world(operation.model, 1))
    assert sorted(int(x) for x in mu[0]) == [1, 2]


def test_three_uavs_three_goals_build_and_solve_exactly_on_fault_blocks(paper: Policies) -> None:
    """Issue 14's z = 3, k = 3: the central model on the level-1 fault blocks builds and iterates; for z = 2
    its solved values equal the 18-index model's (the block model is the exact lumping)."""
    m2 = paper.model
    blocks = fault_blocks(m2, paper.bids)
    assert blocks[0] == 0 and blocks.max() + 1 < 18
    cm_b = build_central(m2, paper.bids, blocks)
    solver = FactoredSolver(cm_b.mdp)
    vb = expand(solver.solve().values, solver.sizes)
    for f2 in (1, 3, 7, 12):
        s18 = central_state_index(m2, [2, 2, 1], [0, 0], [1, f2], [True, True])
        sb = cm_b.space.encode({"g1": 2, "g2": 2, "g3": 1, "a1": 0, "a2": 0, "d1": 1, "d2": 1,
                                "f1": int(blocks[0]) + 1, "f2": int(blocks[f2 - 1]) + 1})  # fmt: skip
        assert float(vb[sb]) == pytest.approx(float(paper.central_value[s18]), rel=1e-6)
    m3 = model_from_dict({**m2.to_dict(), "z": 3, "name": "three"})
    cm3 = build_central(m3, paper.bids, blocks)
    assert cm3.mdp.n_states == 27 * 64 * (2 * (int(blocks.max()) + 1)) ** 3
    r3 = FactoredSolver(cm3.mdp, lump_values=False).solve(max_iter=3)  # the full solve is a bench (issue 14)
    assert r3.iterations == 3 and np.all(np.isfinite(r3.values)) and float(r3.values.max()) < 0


def test_export_path_unwritable_refused_before_solving(tmp_path: Path) -> None:
    from policies.artifacts import ArtifactError, check_writable

    with pytest.raises(ArtifactError, match="cannot write"):
        check_writable(Path("/proc/nope/x"))
    check_writable(tmp_path / "ok")
    assert (tmp_path / "ok").is_dir()
