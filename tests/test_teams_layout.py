"""Generated missions and models from a layout (issue 14, item 1)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from gcs_assign.cli import main
from gcs_assign.layout_model import GridSpec, LayoutError, load_mission_model, mission_layout, write_mission
from gcs_assign.mission import default_mission, load_mission
from policies.config import load_model
from policies.layout import default_priorities, goal_weights, grid_centroids, spread_goals, step_costs


def test_mission_new_writes_a_mission_that_loads(tmp_path: Path) -> None:
    out = tmp_path / "team.toml"
    assert main(["mission", "new", "--vehicles", "3", "--goals", "4", "--rows", "3", "--cols", "4",
                 "--cell-m", "100", "--origin", "47.0,8.5", "--out", str(out)]) == 0
    m = load_mission(out)
    assert (m.z, m.k, m.q) == (3, 4, 12)
    assert m.sysids == (1, 2, 3)
    assert m.base.region == 1 and m.base.en == (0.0, 0.0)  # the south-west corner
    assert math.isclose(m.area.origin_lat, 47.0) and math.isclose(m.area.origin_lon, 8.5)
    regions = [g.region for g in m.goals]
    assert len(set(regions)) == 4 and 1 not in regions
    assert m.initial_priorities == (2, 2, 1, 1)  # high then low
    # the model file the mission names is the model derived from its geometry
    assert m.model.model_file is not None
    assert load_model(m.model.model_file).hash == load_mission_model(out).hash


def test_goals_are_spread_over_the_grid() -> None:
    cents = grid_centroids(5, 5, 100.0)
    goals = spread_goals(cents, 1, 4)
    # farthest-point sampling from the south-west base: the other three corners and the centre
    assert set(goals) == {5, 21, 25, 13}
    pts = [cents[r - 1] for r in goals]
    gaps = [math.dist(a, b) for i, a in enumerate(pts) for b in pts[i + 1:]]
    assert min(gaps) >= 2 * 100.0 * math.sqrt(2) - 1e-9  # no two goals closer than two cell diagonals
    d = [math.dist(cents[0], p) for p in pts]
    assert d == sorted(d)  # numbered nearest the base first


def test_search_costs_come_from_the_geometry(tmp_path: Path) -> None:
    out = tmp_path / "g.toml"
    write_mission(GridSpec(2, 2, 1, 5, 100.0), out)
    model = load_mission_model(out)
    # a 1 x 5 strip: base in cell 1, goals in cells 5 (farthest) then 3 (the middle), nearest first
    assert model.uav.goal_region == (3, 5)
    assert model.uav.search_cost[0] == (1.0, 1.0, 0.0, 1.0, 1.0)  # every cell within half the span of 3
    assert model.uav.search_cost[1] == (2.0, 2.0, 1.0, 1.0, 0.0)
    assert model.uav.base_cost == (0.0, 1.0, 1.0, 2.0, 2.0)
    assert model.uav.eta == (50.0, 100.0) and model.central.zeta == (100.0, 100.0)


def test_paper_weights_and_priorities_for_three_goals() -> None:
    assert goal_weights(3) == (50.0, 70.0, 100.0)  # Table 2
    assert default_priorities(3) == (2, 2, 1)  # Table 3
    assert goal_weights(5) == (50.0, 60.0, 70.0, 85.0, 100.0)


def test_layout_of_the_paper_mission() -> None:
    lay = mission_layout(default_mission())
    assert (lay.q, lay.k, lay.z, lay.base_region, lay.goal_regions) == (8, 3, 2, 1, (2, 5, 6))
    assert step_costs(lay.centroids, 2)[1] == 0.0


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--vehicles", "2", "--goals", "9", "--rows", "3", "--cols", "3"], "--goals 9"),
        (["--vehicles", "0", "--goals", "2", "--rows", "3", "--cols", "3"], "--vehicles 0"),
        (["--vehicles", "2", "--goals", "2", "--rows", "0", "--cols", "3"], "--rows 0"),
        (["--vehicles", "2", "--goals", "2", "--rows", "2", "--cols", "3", "--origin", "x"], "--origin"),
        (["--vehicles", "2", "--goals", "2", "--rows", "2", "--cols", "3", "--cell-m", "-5"], "--cell-m"),
    ],
)
def test_bad_requests_are_one_line_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], needle: str
) -> None:
    out = tmp_path / "bad.toml"
    assert main(["mission", "new", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and "\n" not in err and "Traceback" not in err
    assert not out.exists()


def test_spec_check_names_the_option() -> None:
    with pytest.raises(LayoutError, match="--cols 101"):
        GridSpec(2, 2, 1, 101).check()


def test_demo_team_gives_a_station_policy_for_six_uavs(tmp_path: Path) -> None:
    """The demo's seam: a generated mission and a policy look-up that assigns distinct goals to 6 UAVs."""
    from gcs_assign.layout_model import demo_team

    mission_path, pol = demo_team(6, 2, tmp_path)
    m = load_mission(mission_path)
    assert m.z == 6 and m.k == 2
    goals = list(m.initial_priorities)
    faults = [1, 1, 2, 1, 12, 1]
    prefs = []
    for i in range(6):
        vals = pol.uav_values(faults[i], [1, 1], goals, m.base.region, 0)
        prefs.append(pol.preference(vals, 0, goals))
    mu = pol.central_assignment(goals, [0] * 6, faults, prefs, [True] * 6)
    busy = [a for a in mu if a]
    assert sorted(busy) == [1, 2]  # both open goals flown, each by one UAV
    assert mu[4] == 0  # the severe UAV (camera dead) is not sent
    assert pol.method == "multiagent rollout"  # a team artifact: 6 UAVs are beyond the exact level 2
    assert (tmp_path / load_mission_model(mission_path).hash / "manifest.json").is_file()  # cached for the next run


def test_solve_mission_derives_the_model_from_the_mission_file(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    import json

    m = tmp_path / "m.toml"
    new = ["mission", "new", "--vehicles", "2", "--goals", "2", "--rows", "2", "--cols", "2", "--out", str(m)]
    assert main(new) == 0
    out = tmp_path / "pol"
    capsys.readouterr()
    assert main(["solve", "--mission", str(m), "--out", str(out), "--quiet", "--json"]) == 0
    figures = json.loads(capsys.readouterr().out)
    model = load_mission_model(m)
    assert figures["model_hash"] == model.hash  # the artifacts are for the mission's own geometry
    assert figures["levels"]["central"]["states"] == model.n_central_states
    assert main(["solve", "--mission", str(tmp_path / "absent.toml"), "--out", str(out)]) == 2
    assert "absent.toml" in capsys.readouterr().err


@pytest.mark.integration
@pytest.mark.timeout(400)
def test_demo_with_six_vehicles_and_five_goals_completes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import json

    monkeypatch.setenv("GCS_ASSIGN_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "team.json"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["demo", "--vehicles", "6", "--goals", "5", "--json", "--quiet", "--max-wall-s", "150",
                   "--rrd", str(tmp_path / "team.rrd")])  # fmt: skip
    out.write_text(buf.getvalue())
    res = json.loads(buf.getvalue())
    assert rc == 0 and res["all_goals_achieved"], res
    assert all(len(e["assignment"]) == 6 and len(e["goals"]) == 5 for e in res["epochs"])
    first = [a for a in res["epochs"][0]["assignment"] if a > 0]
    assert len(first) == len(set(first)) >= 2  # several UAVs at once, never two on one goal
    assert res["assignments"][-1] == [0] * 6
