"""Explicit export of one level (small models only): P_a as CSR, the cost J (S x A) and gamma in a .npz,
optionally with a solved artifact's values and policy, for cross-checks in any MDP toolbox.

The matrices are expanded forward from the same factors the solver contracts (policies.factored), so a
toolbox solution of the export checks the factored solver, not a second copy of the model."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from policies.artifacts import load_policies, require_bids
from policies.central import build_central
from policies.config import Model
from policies.factored import FactoredMDP, explicit_matrices
from policies.uav import build_uav

LEVELS = ("uav", "central")
MAX_EXPORT_NONZEROS = 30_000_000  # upper bound on sum_a nnz(P_a); about 12 bytes each in CSR


class ExportError(ValueError):
    """A model or level that cannot be exported."""


def level_mdp(model: Model, level: str) -> FactoredMDP:
    """The factored MDP of one level ('uav' or 'central')."""
    if level == "uav":
        return build_uav(model).mdp
    if level == "central":
        return _central_blocks(model)[0].mdp
    raise ExportError(f"level: {level!r} is not one of {', '.join(LEVELS)}")


def _central_blocks(model: Model) -> tuple[Any, np.ndarray]:
    """The central model on fault blocks (the exact lumping of the 18-index model; 18 indices per UAV make
    the explicit matrices too large even for tiny) and, per block state, the 18-index state it stands for
    (each block by its first fault index). Built from the level-1 bids, solved here."""
    from policies.artifacts import solve_uav
    from policies.central import fault_blocks
    from policies.spaces import central_space

    bids = solve_uav(model).bids
    blocks = fault_blocks(model, bids)
    cm = build_central(model, bids, blocks)
    rep = np.array([int(np.flatnonzero(blocks == b)[0]) + 1 for b in range(int(blocks.max()) + 1)])
    dec = cm.space.decode(np.arange(cm.space.size))
    full = dict(dec)
    for i in range(model.z):
        full[f"f{i + 1}"] = rep[np.asarray(dec[f"f{i + 1}"]) - 1]
    return cm, np.asarray(central_space(model).encode(full), dtype=np.int64)


def check_exportable(model: Model, level: str, limit: int = MAX_EXPORT_NONZEROS) -> tuple[int, int, int]:
    """(S, A, nonzero bound) of a level, refusing it when the bound exceeds `limit`."""
    mdp = level_mdp(model, level)
    n, nnz = mdp.explicit_size()
    a = len(mdp.actions)
    if nnz > limit:
        raise ExportError(
            f"level {level} of model {model.name} is too large to export: S = {n:,} states x A = {a} actions, "
            f"up to {nnz:,} transition nonzeros (limit {limit:,}); use a smaller model such as the tiny preset"
        )
    return n, a, nnz


def export_npz(model: Model, level: str, out: str | Path, policies_dir: str | Path | None = None) -> dict[str, Any]:
    """Write gamma, cost, P{a}_data/indices/indptr (and values/policy from `policies_dir`) to `out`."""
    check_exportable(model, level)
    mdp = level_mdp(model, level)
    mats = explicit_matrices(mdp)
    arrays: dict[str, np.ndarray] = {
        "gamma": np.array(model.gamma),
        "threshold": np.array(model.threshold),
        "cost": mdp.cost_matrix(),
        "actions": np.array(mdp.actions),
        "model_hash": np.array(model.hash),
        "level": np.array(level),
    }
    for a, mat in enumerate(mats):
        arrays[f"P{a}_data"] = mat.data
        arrays[f"P{a}_indices"] = mat.indices
        arrays[f"P{a}_indptr"] = mat.indptr
    if policies_dir is not None:
        pol = require_bids(load_policies(policies_dir, expect_hash=model.hash), "policy export --policies")
        if level == "uav":
            arrays["values"] = np.asarray(pol.uav_value, dtype=np.float64)
            arrays["policy"] = np.asarray(pol.uav_policy, dtype=np.int64)
        else:
            # the export is on fault blocks; an artifact solved on them (z >= 3) is already in that space
            states = slice(None) if pol.blocked else _central_blocks(model)[1]
            arrays["values"] = np.asarray(pol.central_value, dtype=np.float64)[states]
            arrays["policy"] = np.asarray(pol.central_policy, dtype=np.int64)[states]
    if level == "central":
        arrays["full_state"] = _central_blocks(model)[1]  # the 18-index central state of each row
    path = Path(out)
    with open(path, "wb") as fh:  # np.savez would append .npz to a name without it
        np.savez(fh, **arrays)
    return {
        "states": mdp.n_states,
        "actions": len(mdp.actions),
        "nonzeros": int(sum(m.nnz for m in mats)),
        "out": str(path),
    }


def load_export(path: str | Path) -> tuple[float, np.ndarray, list[Any], dict[str, np.ndarray]]:
    """Read an export back: (gamma, cost, [P_a CSR], the other arrays)."""
    import scipy.sparse as sp

    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    cost = data["cost"]
    n, n_act = cost.shape
    mats = [
        sp.csr_matrix((data[f"P{a}_data"], data[f"P{a}_indices"], data[f"P{a}_indptr"]), shape=(n, n))
        for a in range(n_act)
    ]
    return float(data["gamma"]), cost, mats, data
