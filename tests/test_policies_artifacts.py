"""Artifacts round-trip and refuse corrupt, truncated or foreign files; `policy query` and `solve` CLIs."""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from gcs_assign.cli import main
from policies.artifacts import ArtifactError, load_policies, solve_central, solve_to_dir, solve_uav
from policies.config import preset
from policies.spaces import StateError

TINY = preset("tiny")
K = TINY.k


@pytest.fixture(scope="module")
def art(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("art") / "tiny"
    solve_to_dir(TINY, d)
    return d


@pytest.fixture
def copy(art: Path, tmp_path: Path) -> Path:
    d = tmp_path / "copy"
    shutil.copytree(art, d)
    return d


def _situation(**over) -> dict:
    s = {
        "goals": [2, 1],
        "assignment": [0, 0],
        "uavs": [
            {"fault": 1, "range": [1, 1], "location": 1, "commitment": 0, "available": True},
            {"fault": 12, "range": [1, 1], "location": 2, "commitment": 1, "available": True},
        ],
    }
    s.update(over)
    return s


def test_round_trip(art: Path) -> None:
    pol = load_policies(art, expect_hash=TINY.hash)
    assert pol.model == TINY and pol.model.hash == TINY.hash
    assert isinstance(pol.bids, np.memmap) and isinstance(pol.central_policy, np.memmap)
    u = solve_uav(TINY)
    c = solve_central(TINY, u.bids)
    assert np.array_equal(pol.bids, u.bids) and np.array_equal(pol.uav_value, u.values)
    assert np.array_equal(pol.uav_policy, u.policy)
    assert np.array_equal(pol.central_value, c.values) and np.array_equal(pol.central_policy, c.policy)
    lv = pol.manifest["levels"]
    assert lv["uav"]["states"] == TINY.n_uav_states and lv["central"]["states"] == TINY.n_central_states
    assert lv["central"]["x"] == 6 and lv["central"]["actions"] == 7
    assert lv["uav"]["residual"] < TINY.threshold and lv["uav"]["iterations"] == u.iterations
    assert {"numpy", "scipy", "python"} <= set(pol.manifest["versions"])
    assert pol.actions[-1] == (0, 0)


def test_values_are_the_bids_maximum(art: Path) -> None:
    pol = load_policies(art)
    # eq. 18 bids at V* and V* itself: max_d bid = T V* differs from V* by less than the threshold
    assert np.max(np.abs(np.max(pol.bids, axis=1) - pol.uav_value)) < TINY.threshold


def test_mismatched_hash_is_refused(art: Path) -> None:
    with pytest.raises(ArtifactError, match="expected model hash"):
        load_policies(art, expect_hash=preset("paper").hash)


def test_corrupt_file_is_refused(copy: Path) -> None:
    path = copy / "uav_bids.npy"
    raw = bytearray(path.read_bytes())
    raw[-5] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises(ArtifactError, match=r"uav_bids\.npy: sha256"):
        load_policies(copy)


def test_truncated_file_is_refused(copy: Path) -> None:
    path = copy / "central_policy.npy"
    path.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(ArtifactError, match=r"central_policy\.npy: .*truncated"):
        load_policies(copy)


def test_edited_model_is_refused(copy: Path) -> None:
    path = copy / "model.json"
    data = json.loads(path.read_text())
    data["gamma"] = 0.9
    path.write_text(json.dumps(data))
    with pytest.raises(ArtifactError, match=r"model\.json"):
        load_policies(copy)


def test_missing_pieces_are_refused(copy: Path, tmp_path: Path) -> None:
    (copy / "central_values.npy").unlink()
    with pytest.raises(ArtifactError, match=r"central_values\.npy: missing"):
        load_policies(copy)
    with pytest.raises(ArtifactError, match=r"manifest\.json: missing"):
        load_policies(tmp_path)
    (tmp_path / "manifest.json").write_text("{")
    with pytest.raises(ArtifactError, match="unreadable"):
        load_policies(tmp_path)


def test_query(art: Path) -> None:
    pol = load_policies(art)
    ans = pol.query(_situation())
    assert set(ans) == {"uavs", "assignment"}
    assert len(ans["uavs"]) == 2
    for i, u in enumerate(ans["uavs"]):
        assert set(u) == {"values", "preference"}
        assert list(u["values"]) == ["goal1", "goal2", "serv", "charge", "continue"]
        s = _situation()["uavs"][i]
        bids = pol.uav_values(s["fault"], s["range"], [2, 1], s["location"], s["commitment"])
        assert list(u["values"].values()) == pytest.approx(bids.tolist(), abs=0)
    assert ans["uavs"][0]["preference"].startswith("goal")
    assert ans["uavs"][1]["preference"] == "serv"  # camera dead: Table 4, service whenever faulty
    prefs = [pol.preference_names.index(u["preference"]) for u in ans["uavs"]]
    assert tuple(ans["assignment"]) == pol.central_assignment([2, 1], [0, 0], [1, 12], prefs, [True, True])
    assert ans["assignment"][1] == 0  # the faulty UAV is not sent
    json.dumps(ans)  # plain JSON types


@pytest.mark.parametrize(
    ("patch", "field"),
    [
        ({"goals": [2]}, "goals"),
        ({"goals": [2, 3]}, r"goals\[1\]"),
        ({"assignment": [1, 1]}, "assignment"),
        ({"assignment": [0, 5]}, r"assignment\[1\]"),
        ({"uavs": []}, "uavs"),
        ({"extra": 1}, "extra"),
        ({"uavs": [{"fault": 0, "range": [1, 1], "location": 1, "commitment": 0, "available": True}] * 2},
         r"uavs\[0\]\.fault"),
        ({"uavs": [{"fault": 1, "range": [1], "location": 1, "commitment": 0, "available": True}] * 2},
         r"uavs\[0\]\.range"),
        ({"uavs": [{"fault": 1, "range": [1, 1], "location": 1, "commitment": 0, "available": "yes"}] * 2},
         r"uavs\[0\]\.available"),
        ({"uavs": [{"fault": 1, "range": [1, 1], "location": 4, "commitment": 0, "available": True}] * 2},
         r"uavs\[0\]\.location"),
        ({"uavs": [{"fault": 1, "range": [1, 1], "location": 1, "available": True}] * 2}, r"uavs\[0\]\.commitment"),
    ],
)  # fmt: skip
def test_query_errors_name_the_field(art: Path, patch: dict, field: str) -> None:
    pol = load_policies(art)
    with pytest.raises(StateError, match=field):
        pol.query(_situation(**patch))


def test_preference_rules(art: Path) -> None:
    pol = load_policies(art)
    k = K
    serv, charge, none = k, k + 1, k + 2
    assert pol.preference([1.0, 0.0, 0.0, 0.0, 0.0], 0) == 0
    assert pol.preference([0.0, 0.0, 0.0, 5.0, 0.0], 0) == charge
    assert pol.preference([0.0, 0.0, 1.0, 0.0, 1.0], 0) == none  # tie goes to continue, uncommitted = none
    assert pol.preference([0.0, 0.0, 0.0, 0.0, 1.0], 2) == 1  # continue committed to goal 2
    assert pol.preference([0.0, 0.0, 2.0, 0.0, 1.0], 2) == serv
    assert pol.preference([3.0, 0.0, 0.0, 0.0, 1.0], 0, goals=[0, 2]) == none  # achieved goal reads as none
    with pytest.raises(StateError):
        pol.preference([1.0, 2.0], 0)


def test_cli_solve_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["solve", "--preset", "tiny", "--out", str(tmp_path / "a"), "--json"]) == 0
    out, err = capsys.readouterr()
    doc = json.loads(out)
    assert set(doc) == {"model_hash", "levels"} and doc["model_hash"] == TINY.hash
    assert set(doc["levels"]) == {"uav", "central"}
    assert set(doc["levels"]["uav"]) == {"states", "actions", "iterations", "residual", "seconds"}
    assert set(doc["levels"]["central"]) == {"states", "actions", "x", "iterations", "residual", "seconds"}
    assert doc["levels"]["central"]["x"] == 6
    assert "solve uav: iteration" in err and "solve central: iteration" in err
    load_policies(tmp_path / "a", expect_hash=TINY.hash)


def test_cli_query(art: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr("sys.stdin", io.StringIO(json.dumps(_situation())))
    assert main(["policy", "query", "--policies", str(art)]) == 0
    ans = json.loads(capsys.readouterr().out)
    assert ans == load_policies(art).query(_situation())
    monkeypatch.setattr("sys.stdin", io.StringIO("{not json"))
    assert main(["policy", "query", "--policies", str(art)]) == 2
    assert "stdin: not valid JSON" in capsys.readouterr().err
    monkeypatch.setattr("sys.stdin", io.StringIO(json.dumps(_situation(goals=[2, 9]))))
    assert main(["policy", "query", "--policies", str(art)]) == 2
    err = capsys.readouterr().err
    assert "goals[1]" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_too_large_models_are_refused_before_solving(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import policies.artifacts as art

    f = tmp_path / "big.toml"
    f.write_text('base = "paper"\nz = 4\n')  # 28,311,552 central states on fault blocks: beyond the exact level 2
    assert main(["solve", "--model", str(f), "--out", str(tmp_path / "t"), "--quiet"]) == 0
    assert json.loads((tmp_path / "t" / "manifest.json").read_text())["levels"]["central"]["method"] == (
        "multiagent rollout"
    )  # a team artifact (tests/test_team_artifacts.py)
    capsys.readouterr()
    monkeypatch.setattr(art, "MAX_TEAM_UAV_STATES", 100_000)  # the paper's level 1 has 124,416 states
    assert main(["solve", "--model", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "124416" in err and "team artifact" in err
    assert not (tmp_path / "o").exists()


def test_cli_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["policy", "query", "--policies", str(tmp_path)]) == 2
    assert "manifest.json" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text('base = "tiny"\nk = 9\n')
    assert main(["solve", "--model", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "'k'" in capsys.readouterr().err
    assert main(["policy", "trends", "--policies", str(tmp_path)]) == 2
    assert "manifest.json" in capsys.readouterr().err
    assert main(["policy"]) == 2
