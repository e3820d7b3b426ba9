"""Closed loop on loopback: the mock fleet (own process) and the station for the three Table 3 cases."""

from __future__ import annotations

import argparse

import pytest

from gcs_assign.commands.demo import execute, thrash
from gcs_assign.runlog import summarise

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]


@pytest.fixture(scope="module")
def policies_cache(tmp_path_factory: pytest.TempPathFactory) -> str:
    """One solve of the paper model shared by the module's runs (through the station's own cache)."""
    import os

    cache = tmp_path_factory.mktemp("policy-cache")
    old = os.environ.get("GCS_ASSIGN_CACHE")
    os.environ["GCS_ASSIGN_CACHE"] = str(cache)
    yield str(cache)
    if old is None:
        os.environ.pop("GCS_ASSIGN_CACHE", None)
    else:
        os.environ["GCS_ASSIGN_CACHE"] = old


def _args(case: int, rrd: str, **kw: object) -> argparse.Namespace:
    base = dict(case=case, speed=25.0, rrd=rrd, json=True, policies=None, max_sim_s=2400.0, max_wall_s=150.0,
                seed=0, scenario=None, mission=None, mock_arg=[], mock_out=[], journal=None)  # fmt: skip
    base.update(kw)
    return argparse.Namespace(**base)


def _run(case: int, tmp_path, **kw):
    res, st = execute(_args(case, str(tmp_path / f"case{case}.rrd"), **kw))
    assert set(res) == {"case", "all_goals_achieved", "assignments", "decisions", "epochs", "uploads", "rrd",
                        "sim_seconds", "wall_seconds"}  # fmt: skip
    return res, st


def test_thrash_names_achieved_goal_assignments_and_abandoned_sweeps() -> None:
    rows = [
        {"epoch": 1, "goals": [2, 2, 1], "assignment": [2, 1]},
        {"epoch": 2, "goals": [0, 2, 1], "assignment": [2, 3]},  # UAV 2 done with goal 1: fine
        {"epoch": 3, "goals": [0, 2, 1], "assignment": [3, 1]},  # UAV 1 leaves open goal 2; UAV 2 to achieved 1
        {"epoch": 4, "goals": [0, 2, 1], "assignment": [0, 0]},
        {"epoch": 5, "goals": [0, 2, 1], "assignment": [2, 0]},  # back from home: abandons nothing
    ]
    assert thrash(rows) == [
        "epoch 3: UAV 1 left open goal 2 for goal 3",
        "epoch 3: UAV 2 assigned achieved goal 1",
        "epoch 3: UAV 2 left open goal 3 for goal 1",
    ]


def _goal_tasks(st, index: int) -> list[int]:
    """Epochs (positions in st.decisions) at which UAV `index` is given a goal."""
    return [n for n, d in enumerate(st.decisions) if d.assignment[index] > 0 and d.uavs[index].available]


def test_case1_normal_all_goals_and_rrd(tmp_path, policies_cache, capsys) -> None:
    res, st = _run(1, tmp_path, quiet=False)  # as `gcs-assign demo` without --quiet
    assert res["all_goals_achieved"], res
    assert thrash(res["epochs"]) == []  # the operation profile (issue 13)
    # one epoch per decision: the goals before it (as the policy saw them) and the assignment the station made
    assert [e["epoch"] for e in res["epochs"]] == [d.epoch for d in st.decisions]
    assert [e["goals"] for e in res["epochs"]] == [list(d.goals) for d in st.decisions]
    assert [e["assignment"] for e in res["epochs"]] == [
        [a if u.available else 0 for a, u in zip(d.assignment, d.uavs, strict=True)] for d in st.decisions
    ]
    assert [e["sim_s"] for e in res["epochs"]] == sorted(e["sim_s"] for e in res["epochs"])
    # live progress on stderr: every decision and every goal achieved, as it happened
    err = capsys.readouterr().err
    assert sum(" decision " in line for line in err.splitlines()) == res["decisions"]
    assert all(f"goal {j} achieved" in err for j in (1, 2, 3))
    assert res["assignments"][-1] == [0, 0]
    first = res["assignments"][0]
    assert sorted(first) in ([1, 2], [2, 3], [1, 3]) and 0 not in first  # both healthy UAVs get distinct goals
    assert sorted(a["goal"] for a in st.achievements if a["goal"]) == [1, 2, 3]
    assert res["uploads"] >= 3
    # the recording read back holds every decision, upload and achievement the station made
    s = summarise(res["rrd"])
    assert len(s["decisions"]) == res["decisions"]
    # each decision is recorded at the vehicles' time it was made (the first one too, not at 0)
    assert [d["sim_time"] for d in s["decisions"]] == pytest.approx([e["sim_s"] for e in res["epochs"]], abs=0.01)
    assert [tuple(d["assignment"]) for d in s["decisions"]] == [
        tuple(a if u.available else 0 for a, u in zip(d.assignment, d.uavs, strict=True)) for d in st.decisions
    ]
    assert sum(1 for u in s["uploads"] if u["result"] == "ok") == res["uploads"]
    assert sorted(g["goal"] for g in s["goals_achieved"]) == [1, 2, 3]
    assert {v["sysid"] if isinstance(v, dict) else v for v in s["vehicles"]} >= {1, 2}
    assert s["sim_seconds"] > 100
    # link counters are in the recording too (last sample within a second of the end)
    assert 0 < s["link"]["received"] <= st.link.stats()["received"]
    assert set(s["link"]["rejected"]) >= {"unsigned", "bad_signature", "unknown_sysid", "malformed"}


def test_case2_faulty_uav_serviced_before_any_goal(tmp_path, policies_cache) -> None:
    res, st = _run(2, tmp_path)
    assert res["all_goals_achieved"], res
    assert thrash(res["epochs"]) == []
    d0 = st.decisions[0]
    assert d0.uavs[1].fault > 4  # severe fault seen from telemetry
    assert d0.assignment[1] == 0 and d0.assignment[0] > 0
    for d in st.decisions:
        if d.assignment[1] > 0 and d.uavs[1].available:
            assert d.uavs[1].fault == 1, "UAV 2 sent to a goal while faulty"
    # it was serviced: a later decision sees it healthy
    assert any(d.uavs[1].fault == 1 for d in st.decisions)


def test_case3_low_battery_uav_charges_first(tmp_path, policies_cache) -> None:
    res, st = _run(3, tmp_path)
    assert res["all_goals_achieved"], res
    assert thrash(res["epochs"]) == []
    d0 = st.decisions[0]
    assert d0.uavs[0].range_flags == (0, 0, 0) and d0.assignment[0] == 0 and d0.assignment[1] > 0
    assert d0.preferences[0] == "charge"
    for d in st.decisions:
        if d.assignment[0] > 0 and d.uavs[0].available:
            assert any(d.uavs[0].range_flags), "UAV 1 sent to a goal it cannot reach"
    assert any("charging" in e["text"] or "available: True -> False" in e["text"] for e in st.events)
