"""On the tiny preset, the factored solution agrees with explicit solvers run on the exported matrices:
our own scipy.sparse value iteration and pymdptoolbox's ValueIteration."""

from __future__ import annotations

from pathlib import Path

import mdptoolbox.mdp
import numpy as np
import pytest
import scipy.sparse as sp

from gcs_assign.cli import main
from policies.artifacts import solve_to_dir, uav_tie_order
from policies.config import preset
from policies.export import ExportError, check_exportable, export_npz, load_export
from policies.factored import explicit_q, explicit_value_iteration
from policies.solver import TIE_RTOL, greedy_from_q

TINY = preset("tiny")
LEVELS = ("uav", "central")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> dict:
    root = tmp_path_factory.mktemp("tiny")
    manifest = solve_to_dir(TINY, root / "art")
    out = {"manifest": manifest, "art": root / "art"}
    for level in LEVELS:
        path = root / f"{level}.npz"
        assert main(["policy", "export", "--preset", "tiny", "--level", level, "--out", str(path),
                     "--policies", str(root / "art")]) == 0  # fmt: skip
        out[level] = load_export(path)
    return out


@pytest.mark.parametrize("level", LEVELS)
def test_export_layout_and_rows(tiny: dict, level: str) -> None:
    gamma, cost, mats, data = tiny[level]
    # central: exported on fault blocks (the exact lumping), each row standing for one 18-index state
    n = TINY.n_uav_states if level == "uav" else len(data["full_state"])
    if level == "central":
        assert n < TINY.n_central_states and len(np.unique(data["full_state"])) == n
    n_act = TINY.k + 3 if level == "uav" else 7
    assert gamma == 0.95 and cost.shape == (n, n_act)
    assert data["values"].shape == (n,) and data["policy"].shape == (n,)
    assert str(data["model_hash"]) == TINY.hash
    for mat in mats:
        assert mat.shape == (n, n) and len(mat.indptr) == n + 1
        assert mat.data.min() > 0
        assert np.max(np.abs(np.asarray(mat.sum(axis=1)).ravel() - 1.0)) < 1e-12  # every row sums to 1


@pytest.mark.parametrize("level", LEVELS)
def test_factored_equals_own_explicit_vi(tiny: dict, level: str) -> None:
    gamma, cost, mats, data = tiny[level]
    v, it, _ = explicit_value_iteration(gamma, cost, mats, TINY.threshold)
    # same iterate sequence from V0 = 0: same iteration count, values equal up to rounding
    assert it == tiny["manifest"]["levels"][level]["iterations"]
    assert np.max(np.abs(v - data["values"])) < 1e-6
    prefer = uav_tie_order(TINY.k) if level == "uav" else None
    assert np.array_equal(greedy_from_q(explicit_q(gamma, cost, mats, v), prefer), data["policy"])


class _FixedIterations(mdptoolbox.mdp.ValueIteration):
    """pymdptoolbox's ValueIteration run for exactly max_iter iterations.

    Its constructor replaces max_iter by a bound from `_boundIter`, which densifies every P column
    (O(S^2 A)); with epsilon ~ 0 its span-based stop never fires, so it performs max_iter Bellman steps
    from V0 = 0, exactly the iterates of our rule (eq. 11) when max_iter is our iteration count."""

    def _boundIter(self, epsilon: float) -> None:  # noqa: N802 (overrides pymdptoolbox)
        return None


@pytest.mark.parametrize("level", LEVELS)
def test_mdptoolbox_agrees(tiny: dict, level: str, monkeypatch: pytest.MonkeyPatch) -> None:
    gamma, cost, mats, data = tiny[level]
    # its input check compares the sparse matrices with 0 densely (S^2 memory); rows are checked above
    monkeypatch.setattr(mdptoolbox.mdp._util, "check", lambda P, R: None)
    iters = tiny["manifest"]["levels"][level]["iterations"]
    vi = _FixedIterations([sp.csr_array(m) for m in mats], -cost, gamma, epsilon=1e-300, max_iter=iters)
    vi.run()
    assert vi.iter == iters
    v = np.asarray(vi.V)
    # identical iterates up to floating-point summation order: 1e-6 is far above rounding (values ~1e3..1e4)
    assert np.max(np.abs(v - data["values"])) < 1e-6
    q = explicit_q(gamma, cost, mats, np.asarray(data["values"]))
    best = q.max(axis=1)
    chosen = q[np.arange(len(best)), np.asarray(vi.policy)]
    # mdptoolbox breaks ties by first index, ours prefer `continue` at level 1: every choice is optimal
    assert np.all(chosen >= best - TIE_RTOL * (1 + np.abs(best)))
    if level == "central":
        assert np.array_equal(np.asarray(vi.policy), data["policy"])


@pytest.mark.parametrize("level", LEVELS)
def test_bellman_residual_of_saved_values(tiny: dict, level: str) -> None:
    gamma, cost, mats, data = tiny[level]
    v = np.asarray(data["values"])
    tv = explicit_q(gamma, cost, mats, v).max(axis=1)
    assert np.max(np.abs(tv - v)) < TINY.threshold


def test_too_large_models_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    paper = preset("paper")
    with pytest.raises(ExportError, match="124,416 states"):
        check_exportable(paper, "uav")
    with pytest.raises(ExportError, match="27,648 states"):
        export_npz(paper, "central", tmp_path / "x.npz")
    assert main(["policy", "export", "--preset", "paper", "--level", "uav", "--out", str(tmp_path / "y.npz")]) == 2
    assert "124,416" in capsys.readouterr().err
    assert not (tmp_path / "y.npz").exists()


def test_export_with_foreign_policies_is_refused(tiny: dict, tmp_path: Path, capsys) -> None:
    f = tmp_path / "m.toml"
    f.write_text('base = "tiny"\n[central]\nh3 = 25\n')
    rc = main(["policy", "export", "--model", str(f), "--level", "uav", "--out", str(tmp_path / "z.npz"),
               "--policies", str(tiny["art"])])  # fmt: skip
    assert rc == 2
    assert "expected model hash" in capsys.readouterr().err
