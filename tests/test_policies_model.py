"""Model configuration, state encodings and the two levels' factors and costs (paper and tiny presets)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from policies import model_fault_class
from policies.central import build_central, top_open_goal, uav_transition
from policies.config import ModelError, load_model, model_from_dict, preset
from policies.spaces import (
    StateError,
    assignments,
    central_space,
    central_state_index,
    uav_space,
    uav_state_index,
)
from policies.uav import build_uav, class_matrix, fault_classes, fault_matrix

PAPER = preset("paper")
TINY = preset("tiny")

# ------------------------------------------------------------------------------------------- config


def test_paper_sizes_match_table_2() -> None:
    assert PAPER.n_uav_states == 124_416
    assert PAPER.n_central_states == 559_872
    um, cm = build_uav(PAPER), build_central(PAPER)
    assert um.mdp.n_states == 124_416 and uav_space(PAPER).size == 124_416
    assert len(um.decisions) == 6
    assert cm.mdp.n_states == 559_872 and central_space(PAPER).size == 559_872
    assert cm.x == 12 and len(cm.actions) == 13 and cm.actions[-1] == (0, 0)
    assert (PAPER.k, PAPER.q, PAPER.z, PAPER.gamma, PAPER.threshold) == (3, 8, 2, 0.95, 1e-6)
    assert PAPER.uav.eta == (50, 70, 100) and PAPER.uav.delta == (50, 70, 100)
    assert PAPER.central.zeta == (100, 100, 100)


def test_hash_is_stable_and_ignores_the_name(tmp_path: Path) -> None:
    data = PAPER.to_dict()
    data["name"] = "renamed"
    assert model_from_dict(data).hash == PAPER.hash
    data["uav"]["eta"] = [50, 70, 101]
    assert model_from_dict(data).hash != PAPER.hash
    assert preset("paper").hash == PAPER.hash
    f = tmp_path / "m.toml"
    f.write_text('base = "paper"\nname = "mine"\n[central]\nreturn_prob = 0.25\n')
    m = load_model(f)
    assert m.name == "mine" and m.central.return_prob == 0.25 and m.hash != PAPER.hash


@pytest.mark.parametrize(
    ("patch", "field"),
    [
        ({"k": 0}, "k"),
        ({"gamma": 1.0}, "gamma"),
        ({"uav": {"eta": [1, 2]}}, "uav.eta"),
        ({"uav": {"goal_region": [2, 5, 9]}}, "uav.goal_region[2]"),
        ({"faults": {"partial_degrade": 1.5}}, "faults.partial_degrade"),
        ({"goals": {"priority_chain": [[0.5, 0.5, 0], [0, 0.9, 0.05], [0, 0.05, 0.95]]}}, "goals.priority_chain[1]"),
        ({"central": {"colour": 3}}, "central.colour"),
        ({"central": {"h3": "x"}}, "central.h3"),
    ],
)
def test_bad_fields_are_named(patch: dict, field: str) -> None:
    with pytest.raises(ModelError) as exc:
        model_from_dict({"base": "paper", **patch})
    assert exc.value.field == field
    assert field in str(exc.value)


def test_bad_files(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="cannot read"):
        load_model(tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("k = [")
    with pytest.raises(ModelError, match="TOML"):
        load_model(bad)
    with pytest.raises(ModelError, match="preset"):
        preset("huge")


def test_fault_classes() -> None:
    assert [model_fault_class(f) for f in (1, 2, 4, 5, 9, 10, 18)] == [0, 1, 1, 2, 2, 2, 2]
    assert PAPER.fault_class(3) == 1
    for bad in (0, 19, 2.5, True):
        with pytest.raises(ModelError):
            model_fault_class(bad)


# ------------------------------------------------------------------------------------------- spaces


@settings(max_examples=200, deadline=None)
@given(
    f=st.integers(1, 18),
    r=st.lists(st.integers(0, 1), min_size=3, max_size=3),
    g=st.lists(st.integers(0, 2), min_size=3, max_size=3),
    l=st.integers(1, 8),
    c=st.integers(0, 3),
)
def test_uav_encode_decode_round_trip(f: int, r: list[int], g: list[int], l: int, c: int) -> None:
    space = uav_space(PAPER)
    s = uav_state_index(PAPER, f, r, g, l, c)
    assert 0 <= s < space.size
    d = space.decode(s)
    assert (d["f"], [d["r1"], d["r2"], d["r3"]], [d["g1"], d["g2"], d["g3"]], d["l"], d["c"]) == (f, r, g, l, c)
    assert space.encode(d) == s
    assert int(space.encode_digits(space.digits(s))) == s


@settings(max_examples=200, deadline=None)
@given(index=st.integers(0, 559_871))
def test_central_decode_encode_round_trip(index: int) -> None:
    space = central_space(PAPER)
    d = space.decode(index)
    assert space.encode(d) == index
    if d["a1"] and d["a1"] == d["a2"]:
        return  # an unreachable assignment value of the state variable (same goal twice)
    s = central_state_index(
        PAPER,
        [d["g1"], d["g2"], d["g3"]],
        [d["a1"], d["a2"]],
        [d["phi1"], d["phi2"]],
        [d["p1"], d["p2"]],
        [bool(d["d1"]), bool(d["d2"])],
    )
    assert s == index


def test_vectorised_decode_and_grouping() -> None:
    space = central_space(PAPER)
    idx = np.arange(0, space.size, 997)
    d = space.decode(idx)
    assert np.array_equal(space.encode(d), idx)
    assert space.grouped_sizes([["g1"], ["g2"], ["g3"], ["a1", "a2"], ["d1", "phi1", "p1"], ["d2", "phi2", "p2"]]) == (
        3,
        3,
        3,
        16,
        36,
        36,
    )


def test_state_errors_name_the_field() -> None:
    with pytest.raises(StateError, match="fault"):
        uav_state_index(PAPER, 19, [1, 1, 1], [0, 0, 0], 1, 0)
    with pytest.raises(StateError, match=r"range\[1\]"):
        uav_state_index(PAPER, 1, [1, 2, 1], [0, 0, 0], 1, 0)
    with pytest.raises(StateError, match="location"):
        uav_state_index(PAPER, 1, [1, 1, 1], [0, 0, 0], 9, 0)
    with pytest.raises(StateError, match="two UAVs"):
        central_state_index(PAPER, [1, 1, 1], [2, 2], [0, 0], [0, 0], [True, True])


def test_assignment_count() -> None:
    assert len(assignments(3, 2)) == 13  # x = 12 proper ones + idle
    assert len(assignments(2, 2)) == 7
    # m busy UAVs of z = 3: C(3, m) choices of UAVs times 3!/(3-m)! ordered goals, m = 0..3
    assert len(assignments(3, 3)) == 1 + 3 * 3 + 3 * 6 + 1 * 6
    for a in assignments(4, 3):
        nz = [g for g in a if g]
        assert len(nz) == len(set(nz))


# ------------------------------------------------------------------------------------------- transitions


def test_fault_matrix_is_row_stochastic_and_follows_table_2() -> None:
    F = fault_matrix(PAPER)
    assert F.shape == (18, 18)
    assert np.allclose(F.sum(axis=1), 1.0, atol=1e-15) and F.min() >= 0
    assert math.isclose(F[0, 1:4].sum(), 0.1)  # Pr(f' in {2,3,4} | f = 1)
    for f in (1, 2, 3):  # digits of faults 2..4
        assert math.isclose(F[f, 4:].sum(), 0.4)  # Pr(f' > 4 | f in {2,3,4})
        assert math.isclose(F[f, 9:].sum(), 0.4 * 0.6)  # camera loss share of the degradation
    assert np.allclose(np.diag(F)[9:], 1.0)  # Pr(f' > 9 | f > 9) = 1, absorbing


def test_class_chain_is_exactly_lumpable() -> None:
    F, cls = fault_matrix(PAPER), fault_classes()
    C = class_matrix(PAPER)
    for f in range(18):
        agg = [F[f, cls == b].sum() for b in range(3)]
        assert np.allclose(agg, C[cls[f]], atol=1e-15)
    assert np.allclose(C, [[0.9, 0.1, 0], [0, 0.6, 0.4], [0, 0, 1]])


@pytest.mark.parametrize("model", [PAPER, TINY], ids=["paper", "tiny"])
def test_every_factor_cpt_row_sums_to_one(model) -> None:
    for mdp in (build_uav(model).mdp, build_central(model).mdp):
        for facs in mdp.factors:
            assert sorted(f.var for f in facs) == list(range(len(mdp.sizes)))
            for f in facs:
                if f.deterministic:
                    assert f.table.min() >= 0 and f.table.max() < mdp.sizes[f.var]
                else:
                    assert f.table.min() >= 0
                    assert np.max(np.abs(f.table.sum(axis=-1) - 1)) < 1e-12


def test_uav_transition_rules() -> None:
    k, C = PAPER.k, class_matrix(PAPER)
    serv, charge, none = k, k + 1, k + 2
    # a free healthy UAV keeps its open preferred goal, moves on when it is achieved
    out = uav_transition(PAPER, C, 1, 0, 1, (2, 1, 1), mu=2)
    assert {(d, phi, p) for d, phi, p, _ in out} == {(1, 0, 1), (1, 1, serv)}
    assert uav_transition(PAPER, C, 1, 0, 1, (2, 0, 1), mu=2)[0][2] == 0
    # an unassigned UAV that asks for service leaves, and comes back repaired with return_prob
    assert uav_transition(PAPER, C, 1, 2, serv, (2, 2, 1), mu=0) == [(0, 2, serv, 1.0)]
    back = uav_transition(PAPER, C, 0, 2, serv, (2, 2, 1), mu=0)
    assert back == [(1, 0, 0, 0.5), (0, 2, serv, 0.5)]
    # charging does not repair; assigned charge-preferring UAV stays and still wants to charge
    assert uav_transition(PAPER, C, 0, 1, charge, (0, 0, 0), mu=0)[0] == (1, 1, serv, 0.5)
    assert all(p == charge for _, phi, p, _ in uav_transition(PAPER, C, 1, 0, charge, (1, 1, 1), 1) if phi == 0)
    assert top_open_goal((0, 0, 0), k) == none and top_open_goal((1, 2, 2), k) == 1


# ------------------------------------------------------------------------------------------- costs


def _uav_cost(model, fault, r, g, l, c, d) -> float:
    um = build_uav(model)
    s = uav_state_index(model, fault, r, g, l, c)
    return float(um.mdp.full_cost(d)[s])


def test_uav_costs_by_hand() -> None:
    # eq. 15 with Table 2. f=12 (camera dead): f(f,r) = 500 * 2; goal1 committed (c=1) so its eta term is 0;
    # goal 2 out of range: delta_2 * g_2 = 70; decision goal3 at l=6: hbar = 0.
    assert _uav_cost(PAPER, 12, [1, 0, 1], [2, 1, 0], 6, 1, 2) == 1000 + 70 + 0
    # f=1, full range, g=[2,2,1], no commitment, at the base (l=1), decision goal2: eta 100+140+100, hbar 2, f 150
    assert _uav_cost(PAPER, 1, [1, 1, 1], [2, 2, 1], 1, 0, 1) == 340 + 2 + 150
    # f=7 (low ability): 200 * 1; goal 3 out of range at high priority: delta_3 * 2 = 200; serv at l=4: 1
    assert _uav_cost(PAPER, 7, [1, 0, 0], [0, 0, 2], 4, 0, 3) == 200 + 200 + 1
    # continue with c=2 at l=5 costs hbar(d_2, 5) = 0; goal 1 in range at low priority: eta_1 = 50
    assert _uav_cost(PAPER, 3, [1, 1, 1], [1, 2, 0], 5, 2, 5) == 50 + 0 + 150
    # continue with no commitment (idle) at l=8; f=18: 500 * 3; all goals achieved
    assert _uav_cost(PAPER, 18, [1, 1, 1], [0, 0, 0], 8, 0, 5) == 1500


def _central_cost(model, goals, prev, classes, prefs, avail, act) -> float:
    cm = build_central(model)
    s = central_state_index(model, goals, prev, classes, prefs, avail)
    return float(cm.mdp.full_cost(cm.actions.index(tuple(act)))[s])


def test_central_costs_by_hand() -> None:
    e = math.e
    zeta = 100 * (2 * e**2 + 1 * e)  # g = [2, 1, 0]
    # UAV1 healthy prefers goal1 and gets it (h = 0); UAV2 partial, prefers serv, unavailable, idle (h = 0)
    assert math.isclose(_central_cost(PAPER, [2, 1, 0], [0, 0], [0, 1], [0, 3], [True, False], [1, 0]), zeta)
    # UAV1 gets goal 2 while preferring goal 1: h2 = 1; UAV2 (partial, unavailable, prefers serv) gets goal 3:
    # h1 = 50, h2 = 2, h3 = 20; the previous assignment does not enter the cost
    c = _central_cost(PAPER, [2, 1, 0], [3, 1], [0, 1], [0, 3], [True, False], [2, 3])
    assert math.isclose(c, zeta + 1 + 50 + 2 + 20)
    # a severe UAV assigned costs h1 = 100; idle with a goal preferred costs h2 = 2
    c = _central_cost(PAPER, [0, 0, 2], [0, 0], [2, 0], [4, 2], [True, True], [3, 0])
    assert math.isclose(c, 100 * 2 * e**2 + 100 + 2 + 2)
