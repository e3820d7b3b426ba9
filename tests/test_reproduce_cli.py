"""`gcs-assign reproduce --json` (issue 13) and the issue 14 planner report of `gcs-assign simulate`."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gcs_assign.cli import main
from policies.artifacts import solve_to_dir
from policies.config import preset


@pytest.fixture(scope="module")
def paper_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("paper-profile")
    solve_to_dir(preset("paper", "paper"), out)
    return out


@pytest.fixture(scope="module")
def tiny_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("tiny")
    solve_to_dir(preset("tiny"), out)
    return out


def test_reproduce_json_is_section_4_2(paper_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["reproduce", "--json", "--policies", str(paper_dir)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"sizes", "cases"}
    assert out["sizes"] == {"n": 124_416, "N": 559_872, "x": 12}
    seqs = {c["case"]: c["sequence"] for c in out["cases"]}
    assert seqs == {1: [[2, 1], [3, 2], [0, 0]], 2: [[1, 0], [2, 0], [3, 2], [0, 0]], 3: [[0, 1], [3, 2], [0, 0]]}
    for c in out["cases"]:
        assert set(c) == {"case", "sequence", "outcomes"} and c["outcomes"]
        assert all(set(o) >= {"epoch", "goals", "assignment", "achieved", "failed"} for o in c["outcomes"])


def test_reproduce_refuses_an_operation_artifact(tiny_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["reproduce", "--policies", str(tiny_dir)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "profile operation" in err[0]


def _report(capsys: pytest.CaptureFixture[str], *args: str) -> dict:
    assert main(["simulate", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_planner_report_format_and_common_random_numbers(tiny_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = ["--policies", str(tiny_dir), "--start", "random", "--seed", "5", "--epochs", "6", "--episodes", "4"]
    rep = {p: _report(capsys, *base, "--planner", p) for p in ("exact", "greedy", "hungarian")}
    for p, r in rep.items():
        assert set(r) == {"planner", "episodes", "cost_mean", "cost_ci95", "decision_ms", "epochs"}
        assert r["planner"] == p and r["episodes"] == 4 and len(r["epochs"]) == 6
        assert set(r["decision_ms"]) == {"p50", "p99"} and 0 < r["decision_ms"]["p50"] <= r["decision_ms"]["p99"]
        assert r["cost_ci95"] is not None and r["cost_ci95"] >= 0
    # the same random start for every planner (the dynamics' numbers are shared the same way)
    starts = {(tuple(r["epochs"][0]["goals"]), tuple(r["epochs"][0]["faults"])) for r in rep.values()}
    assert len(starts) == 1
    again = _report(capsys, *base, "--planner", "greedy")
    assert again["cost_mean"] == rep["greedy"]["cost_mean"]


def test_rollout_refused_in_one_line_while_absent(tiny_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import importlib.util

    if importlib.util.find_spec("policies.rollout") is not None:
        pytest.skip("policies.rollout is installed")
    assert main(["simulate", "--policies", str(tiny_dir), "--planner", "rollout", "--json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "policies.rollout" in err[0]


def test_solve_refuses_an_unwritable_out_before_solving(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["solve", "--preset", "paper", "--out", "/proc/nope/x", "--quiet"]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "/proc/nope/x" in err[0] and "iteration" not in captured.err
