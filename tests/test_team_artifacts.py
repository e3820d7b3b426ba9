"""Team artifacts (issue 14): `solve --mission` beyond the exact level 2 writes level 1 exactly and records that
the central level is decided online by multiagent rollout; the station, simulate and the policy tools read it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gcs_assign.cli import main
from gcs_assign.decide import UavInput, decide
from gcs_assign.layout_model import load_mission_model
from policies.artifacts import (
    METHOD_EXACT,
    METHOD_ROLLOUT,
    ArtifactError,
    Policies,
    TeamPolicies,
    block_states,
    central_method,
    load_policies,
    n_assignments,
    solve_to_dir,
    solve_uav,
)
from policies.central import build_central
from policies.config import Model, preset
from policies.factored import expand
from policies.layout import grid_layout, layout_model
from policies.rollout import central_h, preference_table
from policies.simulate import MdpPolicy, make_world
from policies.solver import FactoredSolver
from policies.spaces import assignments, central_space


@pytest.fixture(scope="module")
def team(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A generated 4-UAV, 2-goal mission on a 2 x 3 grid and its artifact, made with the CLI as a user would."""
    d = tmp_path_factory.mktemp("team")
    m = d / "m.toml"
    new = ["mission", "new", "--vehicles", "4", "--goals", "2", "--rows", "2", "--cols", "3", "--out", str(m)]
    assert main(new) == 0
    assert main(["solve", "--mission", str(m), "--out", str(d / "art"), "--quiet"]) == 0
    return m, d / "art"


def test_method_is_exact_where_level_2_fits_and_rollout_beyond() -> None:
    assert central_method(preset("paper")) == METHOD_EXACT
    assert central_method(grid_model(3, 3)) == METHOD_EXACT  # 80,621,568 states, 884,736 on fault blocks
    assert block_states(grid_model(3, 3)) == 884_736
    assert central_method(grid_model(4, 2)) == METHOD_ROLLOUT  # 2,985,984 on fault blocks
    assert central_method(grid_model(3, 4)) == METHOD_ROLLOUT
    for k, z in ((3, 2), (2, 4), (1, 3)):
        assert n_assignments(k, z) == len(assignments(k, z))


def grid_model(z: int, k: int, rows: int = 2, cols: int = 4) -> Model:
    """The model of a generated grid layout (policies.layout)."""
    return layout_model(grid_layout(z, k, rows, cols))


def test_three_uavs_are_solved_exactly_on_fault_blocks(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """Level 2 of 3 UAVs on fault blocks (the artifact) decides as level 2 on the 18 indices solved here."""
    model = grid_model(3, 1, 2, 2)  # 1,119,744 states on indices: small enough to solve both ways
    manifest = solve_to_dir(model, tmp_path / "art")
    c = manifest["levels"]["central"]
    assert c["method"] == METHOD_EXACT and c["fault_blocks"] == 4 and c["solved_states"] == block_states(model)
    assert c["states"] == model.n_central_states
    pol = load_policies(tmp_path / "art")
    assert isinstance(pol, Policies) and pol.blocked and pol.central_policy.shape == (block_states(model),)
    cm = build_central(model, np.asarray(pol.bids))  # on the 18 fault indices
    solver = FactoredSolver(cm.mdp)
    full = expand(solver.greedy(solver.solve().values), solver.sizes).reshape(-1)
    space = central_space(model)
    rng = np.random.default_rng(3)
    picked = []
    for s in rng.integers(0, space.size, 4000):
        d = space.decode(int(s))
        a = [d[f"a{i + 1}"] for i in range(3)]
        if len([x for x in a if x]) != len({x for x in a if x}):
            continue
        f = [d[f"f{i + 1}"] for i in range(3)]
        avail = [bool(d[f"d{i + 1}"]) for i in range(3)]
        assert pol.central_assignment([d["g1"]], a, f, [0] * 3, avail) == cm.actions[full[s]], d
        picked.append((int(s), d, a, f, avail))
    assert len(picked) > 1000
    # the simulator's MDP policy (vectorised indices) reads the same blocks
    w = make_world(model, [0], [1] * 3, [[1]] * 3, n=len(picked))
    for r, (_, d, a, f, avail) in enumerate(picked):
        w.goals[r], w.assignment[r], w.fault[r], w.available[r] = [d["g1"]], a, f, avail
    mdp = MdpPolicy(pol, feasibility=False)
    prefs = np.zeros((len(picked), 3), dtype=np.int64)
    mu = mdp.assign(w, prefs, np.zeros((len(picked), 3, 4)))
    expect = np.array([cm.actions[full[s]] for s, *_ in picked])
    assert np.array_equal(mu, expect)
    assert main(["policy", "trends", "--policies", str(tmp_path / "art")]) == 2
    assert "fault blocks" in capsys.readouterr().err


def test_exact_artifact_records_its_method(tmp_path: Path) -> None:
    manifest = solve_to_dir(preset("tiny"), tmp_path)
    assert manifest["levels"]["central"]["method"] == METHOD_EXACT
    assert json.loads((tmp_path / "manifest.json").read_text())["levels"]["central"]["method"] == METHOD_EXACT
    assert load_policies(tmp_path).central_policy.shape == (preset("tiny").n_central_states,)


def test_team_artifact_holds_level_1_exactly(team: tuple[Path, Path], capsys: pytest.CaptureFixture) -> None:
    m, art = team
    model = load_mission_model(m)
    manifest = json.loads((art / "manifest.json").read_text())
    c = manifest["levels"]["central"]
    assert c["method"] == METHOD_ROLLOUT and c["base"] == "greedy-partial" and c["horizon"] >= 1 and c["samples"] >= 1
    assert c["states"] == model.n_central_states and c["actions"] == len(assignments(model.k, model.z))
    assert sorted(manifest["files"]) == ["central_h.npy", "model.json", "uav_prefs.npy"]
    pol = load_policies(art, expect_hash=model.hash)
    assert isinstance(pol, TeamPolicies)
    # the stored preferences and H table are the dense level 1's (bids of every state, eq. 18)
    bids = np.asarray(solve_uav(model).bids)
    assert np.array_equal(np.asarray(pol.prefs), preference_table(model, bids))
    assert np.allclose(np.asarray(pol.h_table), central_h(model, lambda idx: bids[idx]), rtol=1e-9, atol=1e-9)
    capsys.readouterr()
    assert main(["solve", "--mission", str(m), "--out", str(art), "--quiet", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["levels"]["central"]["method"] == METHOD_ROLLOUT and "iterations" not in summary["levels"]["central"]


def test_recorded_settings_are_the_planners_defaults_and_are_used(team: tuple[Path, Path]) -> None:
    import inspect

    from policies.artifacts import ROLLOUT_SETTINGS
    from policies.rollout import RolloutPlanner

    params = inspect.signature(RolloutPlanner).parameters
    assert {k: params[k].default for k in ROLLOUT_SETTINGS} == ROLLOUT_SETTINGS
    _, art = team
    pol = load_policies(art)
    planner = pol.planner()
    assert (planner.horizon, planner.samples, planner.base) == (10, 8, "greedy-partial")


def test_station_decides_with_a_team_artifact(team: tuple[Path, Path]) -> None:
    _, art = team
    pol = load_policies(art)
    uavs = [UavInput(i + 1, f, (1, 1), 1, True) for i, f in enumerate([1, 1, 12, 1])]
    d = decide(pol, 1, "start", [2, 1], [0, 0, 0, 0], uavs)
    busy = [a for a in d.assignment if a]
    assert sorted(busy) == [1, 2]  # both open goals, each to one UAV
    assert d.assignment[2] == 0 and d.preferences[2] == "serv"  # the severe fault (camera dead) is not sent
    with pytest.raises(ValueError, match="assigns a goal to two UAVs"):
        pol.central_assignment([2, 1], [1, 1, 0, 0], [1] * 4, [0] * 4, [True] * 4)


def test_simulate_reads_a_team_artifact(team: tuple[Path, Path], capsys: pytest.CaptureFixture) -> None:
    _, art = team
    reports = {}
    for planner in ("rollout", "greedy"):
        capsys.readouterr()
        args = ["simulate", "--policies", str(art), "--planner", planner, "--start", "random", "--seed", "5",
                "--epochs", "15", "--episodes", "4", "--json"]  # fmt: skip
        assert main(args) == 0
        reports[planner] = json.loads(capsys.readouterr().out)
    for name, r in reports.items():
        assert r["planner"] == name and r["episodes"] == 4 and len(r["epochs"]) == 15
        assert r["cost_ci95"] is not None and r["decision_ms"]["p99"] >= r["decision_ms"]["p50"] > 0
    # the same random start for every planner
    assert reports["rollout"]["epochs"][0]["goals"] == reports["greedy"]["epochs"][0]["goals"]
    assert reports["rollout"]["epochs"][0]["faults"] == reports["greedy"]["epochs"][0]["faults"]
    for planner in ("exact", "hungarian"):
        capsys.readouterr()
        assert main(["simulate", "--policies", str(art), "--planner", planner, "--start", "random"]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "team artifact" in err and "--planner rollout" in err
    assert main(["simulate", "--policies", str(art), "--range-loss", "0.1", "--episodes", "2"]) == 2
    capsys.readouterr()
    assert main(["policy", "query", "--policies", str(art)]) == 2
    assert "stores preferences only" in capsys.readouterr().err


def test_a_damaged_team_artifact_is_refused(team: tuple[Path, Path], tmp_path: Path) -> None:
    import shutil

    _, art = team
    bad = tmp_path / "bad"
    shutil.copytree(art, bad)
    raw = bytearray((bad / "uav_prefs.npy").read_bytes())
    raw[-1] ^= 1
    (bad / "uav_prefs.npy").write_bytes(bytes(raw))
    with pytest.raises(ArtifactError, match=r"uav_prefs\.npy: sha256"):
        load_policies(bad)
    shutil.copy(art / "uav_prefs.npy", bad / "uav_prefs.npy")
    manifest = json.loads((art / "manifest.json").read_text())
    for change, message in (("method", "is not"), ("horizon", "levels.central.horizon")):
        m2 = json.loads(json.dumps(manifest))
        if change == "method":
            m2["levels"]["central"]["method"] = "magic"
        else:
            del m2["levels"]["central"]["horizon"]
        (bad / "manifest.json").write_text(json.dumps(m2))
        with pytest.raises(ArtifactError, match=message):
            load_policies(bad)
