"""Demo case 1 over a bad link (20 % loss, 5 % duplication, reordering, 1 % corruption, both directions)."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from gcs_assign.commands.demo import execute, thrash
from gcs_assign.runlog import summarise

SCENARIO = Path(__file__).parent / "data" / "lossy_case1.toml"
pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]


def _lossy(tmp_path, seed: int):
    args = argparse.Namespace(case=1, speed=20.0, rrd=str(tmp_path / f"lossy{seed}.rrd"), json=True, policies=None,
                              max_sim_s=9000.0, max_wall_s=480.0, seed=seed, scenario=str(SCENARIO), mission=None,
                              mock_arg=[], mock_out=[], journal=None)  # fmt: skip
    return execute(args)


def _check(res, st) -> None:
    assert res["all_goals_achieved"], (res, st.events[-15:])
    assert thrash(res["epochs"]) == []  # no achieved goal re-flown, no open sweep abandoned (issue 13)
    rejected = st.link.stats()["rejected"]
    assert rejected["malformed"] > 0  # the corruption really reached the station, and was dropped
    # every mission the station started was either acknowledged or reported failed: nothing half-done
    s = summarise(res["rrd"])
    assert len(s["uploads"]) == st.uploads["ok"] + st.uploads["failed"] + st.uploads["launch_failed"]
    assert sum(u["result"] != "ok" for u in s["uploads"]) == st.uploads["failed"] + st.uploads["launch_failed"]
    for slot in st.vehicles.values():
        assert slot.task is None or slot.task.seq.state in ("done", "failed") or slot.task.kind == "rtl"


@pytest.fixture(scope="module", autouse=True)
def _cache(tmp_path_factory: pytest.TempPathFactory):
    mp = pytest.MonkeyPatch()
    mp.setenv("GCS_ASSIGN_CACHE", str(tmp_path_factory.mktemp("cache")))
    yield
    mp.undo()


def test_case1_completes_over_a_lossy_link(tmp_path) -> None:
    _check(*_lossy(tmp_path, 0))


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_case1_lossy_more_seeds(tmp_path, seed: int) -> None:
    _check(*_lossy(tmp_path, seed))
