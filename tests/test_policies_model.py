"""Model configuration, state encodings and the two levels' factors and costs (paper and tiny presets)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from policies import model_fault_class
from policies.artifacts import solve_uav
from policies.central import build_central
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


@pytest.fixture(scope="module")
def bids() -> dict[str, np.ndarray]:
    """Solved level-1 bids of both presets (the central model is built from them)."""
    return {"paper": solve_uav(PAPER).bids, "tiny": solve_uav(TINY).bids}

# ------------------------------------------------------------------------------------------- config


def test_paper_sizes_match_table_2(bids: dict[str, np.ndarray]) -> None:
    assert PAPER.n_uav_states == 124_416
    assert PAPER.n_central_states == 559_872  # 27 x 16 x 18^2 x 4 (docs/model.md section 4)
    um, cm = build_uav(PAPER), build_central(PAPER, bids["paper"])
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
        PAPER, [d["g1"], d["g2"], d["g3"]], [d["a1"], d["a2"]], [d["f1"], d["f2"]], [bool(d["d1"]), bool(d["d2"])]
    )
    assert s == index


def test_vectorised_decode_and_grouping() -> None:
    space = central_space(PAPER)
    idx = np.arange(0, space.size, 997)
    d = space.decode(idx)
    assert np.array_equal(space.encode(d), idx)
    assert space.grouped_sizes([["g1"], ["g2"], ["g3"], ["a1", "a2"], ["d1", "f1"], ["d2", "f2"]]) == (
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
        central_state_index(PAPER, [1, 1, 1], [2, 2], [1, 1], [True, True])
    with pytest.raises(StateError, match=r"faults\[1\]"):
        central_state_index(PAPER, [1, 1, 1], [2, 1], [1, 19], [True, True])


def test_assignment_count() -> None:
    assert len(assignments(3, 2)) == 13  # x = 12 proper ones + idle
    # the paper's enumeration: UAV 1's goal varies fastest (the section 4.2 tie order)
    assert assignments(3, 2)[:5] == ((1, 0), (2, 0), (3, 0), (0, 1), (2, 1)) and assignments(3, 2)[-1] == (0, 0)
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


@pytest.mark.parametrize("name", ["paper", "tiny"])
def test_every_factor_cpt_row_sums_to_one(name: str, bids: dict[str, np.ndarray]) -> None:
    model = preset(name)
    for mdp in (build_uav(model).mdp, build_central(model, bids[name]).mdp):
        for facs in mdp.factors:
            assert sorted(f.var for f in facs) == list(range(len(mdp.sizes)))
            for f in facs:
                if f.deterministic:
                    assert f.table.min() >= 0 and f.table.max() < mdp.sizes[f.var]
                else:
                    assert f.table.min() >= 0
                    assert np.max(np.abs(f.table.sum(axis=-1) - 1)) < 1e-12


def test_uav_transition_rules(bids: dict[str, np.ndarray]) -> None:
    """Per-UAV CPT of the tied model: faults follow the 18 x 18 matrix while available; an unassigned UAV
    whose level-1 preference is serv leaves with its fault frozen; an away UAV is back healthy with
    return_prob; an assigned faulty UAV stays."""
    cm = build_central(PAPER, bids["paper"])
    FM = fault_matrix(PAPER)
    g, a = (2, 2, 1), 0
    free, busy = cm.uav_next  # [u, a, g..., u']
    u_h, u_f = cm.pack_u(1, 1), cm.pack_u(1, 12)
    assert np.allclose(busy[(u_h, a, *g)][18:], FM[0]) and busy[(u_h, a, *g)][:18].sum() == 0
    assert int(cm.pref[(*g, a, u_f)]) == PAPER.k  # a faulty UAV prefers serv (level 1)
    assert free[(u_f, a, *g)][cm.pack_u(0, 12)] == 1.0  # unassigned: leaves, fault frozen
    assert np.allclose(busy[(u_f, a, *g)][18:], FM[11])  # assigned: stays, its fault evolves
    away = free[(cm.pack_u(0, 12), a, *g)]
    assert away[cm.pack_u(1, 1)] == PAPER.central.return_prob and away[cm.pack_u(0, 12)] == 0.5


# ------------------------------------------------------------------------------------------- costs


def _uav_cost(model, fault, r, g, l, c, d) -> float:
    um = build_uav(model)
    s = uav_state_index(model, fault, r, g, l, c)
    return float(um.mdp.full_cost(d)[s])


def test_uav_costs_by_hand() -> None:
    paper = preset("paper", "paper")  # Table 2 as printed
    # eq. 15 with Table 2. f=12 (camera dead): f(f,r) = 500 * 2; goal1 committed (c=1) so its eta term is 0;
    # goal 2 out of range: delta_2 * g_2 = 70; decision goal3 at l=6: hbar = 0.
    assert _uav_cost(paper, 12, [1, 0, 1], [2, 1, 0], 6, 1, 2) == 1000 + 70 + 0
    # f=1, full range, g=[2,2,1], no commitment, at the base (l=1), decision goal2: eta 100+140+100, hbar 2, f 150
    assert _uav_cost(paper, 1, [1, 1, 1], [2, 2, 1], 1, 0, 1) == 340 + 2 + 150
    # f=7 (low ability): 200 * 1; goal 3 out of range at high priority: delta_3 * 2 = 200; serv at l=4: 1
    assert _uav_cost(paper, 7, [1, 0, 0], [0, 0, 2], 4, 0, 3) == 200 + 200 + 1
    # continue with c=2 at l=5 costs hbar(d_2, 5) = 0; goal 1 in range at low priority: eta_1 = 50
    assert _uav_cost(paper, 3, [1, 1, 1], [1, 2, 0], 5, 2, 5) == 50 + 0 + 150
    # continue with no commitment (idle) at l=8; f=18: 500 * 3; all goals achieved
    assert _uav_cost(paper, 18, [1, 1, 1], [0, 0, 0], 8, 0, 5) == 1500
    # operation profile: a healthy UAV is not charged for having range (f(f, r) = 0 for f in 1..4)
    assert _uav_cost(PAPER, 1, [1, 1, 1], [2, 2, 1], 1, 0, 1) == 340 + 2
    assert _uav_cost(PAPER, 12, [1, 0, 1], [2, 1, 0], 6, 1, 2) == 1000 + 70 + 0


def _central_cost(cm, goals, prev, faults, avail, act) -> float:
    s = central_state_index(cm.model, goals, prev, faults, avail)
    return float(cm.mdp.full_cost(cm.actions.index(tuple(act)))[s])


def test_central_costs_by_hand(bids: dict[str, np.ndarray]) -> None:
    """eq. 21 with h2 read from the level-1 bids at the implied state (paper profile: no ours terms)."""
    paper = preset("paper", "paper")
    cm = build_central(paper, solve_uav(paper).bids)
    e = math.e
    zeta = 100 * (2 * e**2 + 1 * e)  # g = [2, 1, 0]
    # UAV 1 healthy at the base prefers (level 1) goal 1 here; UAV 2 faulty and away, idle: h2 = 0 (no task
    # is its argmax: serv)
    pref1 = int(cm.pref[(2, 1, 0, 0, cm.pack_u(1, 1))])
    assert pref1 == 0
    assert math.isclose(_central_cost(cm, [2, 1, 0], [0, 0], [1, 3], [True, False], [1, 0]), zeta)
    # UAV 2 (partial, away) given goal 3: h1 = 50, h3 = 20, h2 = 2 (goal 3 is neither its argmax nor argmax2
    # when it is not the second-best option of its bids)
    rank = int(cm.rank[(2, 1, 0, 0, cm.pack_u(0, 3), 3)])
    c = _central_cost(cm, [2, 1, 0], [0, 0], [1, 3], [True, False], [1, 3])
    assert math.isclose(c, zeta + 50 + 20 + paper.central.h2[rank])
    # a severe UAV assigned costs h1 = 100 on top of its h2
    rank = int(cm.rank[(0, 0, 2, 0, cm.pack_u(1, 5), 3)])
    rank0 = int(cm.rank[(0, 0, 2, 0, cm.pack_u(1, 1), 0)])
    c = _central_cost(cm, [0, 0, 2], [0, 0], [5, 1], [True, True], [3, 0])
    assert math.isclose(c, 100 * 2 * e**2 + 100 + paper.central.h2[rank] + paper.central.h2[rank0])


def test_operation_costs_switching_and_achieved_goals(bids: dict[str, np.ndarray]) -> None:
    """Ours (operation profile): switch_cost for taking a healthy available UAV off its open goal,
    achieved_cost for assigning an achieved goal; the paper profile has neither."""
    op = build_central(PAPER, bids["paper"])
    pa_model = preset("paper", "paper")
    pa = build_central(pa_model, solve_uav(pa_model).bids)
    c = PAPER.central
    for cm, sw, ach in ((op, c.switch_cost, c.achieved_cost), (pa, 0.0, 0.0)):
        stay = _central_cost(cm, [2, 2, 0], [2, 0], [1, 1], [True, True], [2, 1])
        move = _central_cost(cm, [2, 2, 0], [2, 0], [1, 1], [True, True], [1, 2])
        h2 = cm.model.central.h2
        r_stay = [int(cm.rank[(2, 2, 0, 2, cm.pack_u(1, 1), 2)]), int(cm.rank[(2, 2, 0, 0, cm.pack_u(1, 1), 1)])]
        r_move = [int(cm.rank[(2, 2, 0, 2, cm.pack_u(1, 1), 1)]), int(cm.rank[(2, 2, 0, 0, cm.pack_u(1, 1), 2)])]
        assert math.isclose(move - stay, sw + sum(h2[r] for r in r_move) - sum(h2[r] for r in r_stay))
        done = _central_cost(cm, [2, 2, 0], [0, 0], [1, 1], [True, True], [3, 0])
        idle = _central_cost(cm, [2, 2, 0], [0, 0], [1, 1], [True, True], [0, 0])
        r3 = int(cm.rank[(2, 2, 0, 0, cm.pack_u(1, 1), 3)])
        r0 = int(cm.rank[(2, 2, 0, 0, cm.pack_u(1, 1), 0)])
        assert math.isclose(done - idle, ach + h2[r3] - h2[r0])
