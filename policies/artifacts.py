"""Policy artifacts: solve both levels, write .npy files + manifest.json, load them memory-mapped and
answer look-ups (bids eq. 18, preferences, the central policy eq. 12, `policy query`)."""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from policies._blas import blas_threads
from policies.central import build_central, fault_blocks
from policies.config import N_FAULTS, Model, ModelError, model_fault_class, model_from_dict
from policies.factored import expand
from policies.solver import TIE_RTOL, FactoredSolver, greedy_from_q
from policies.spaces import (
    StateError,
    assignments,
    central_space,
    central_state_index,
    check_assignment,
    preference_names,
    uav_decisions,
    uav_state_index,
)
from policies.uav import build_uav

FORMAT = "gcs-assign-policies/2"  # 2: the tied central model (eq. 19 with derived bids, docs/model.md)
MANIFEST = "manifest.json"
MODEL_FILE = "model.json"
MAX_SOLVE_ELEMENTS = 50_000_000  # reduced value tensor x actions: beyond this a model is refused
MAX_ARTIFACT_STATES = 20_000_000  # per level: values (8 bytes) and policy are saved for every state
MAX_BLOCK_STATES = 1_000_000  # level 2 on fault blocks solved exactly up to this (z = 3, k = 3: 884,736, ~90 s CPU)
PAPER_FAULT_BLOCKS = 4  # the paper's faults lump to {1}, {2,3,4}, {5..9}, {10..18} (policies.central.fault_blocks)
MAX_TEAM_UAV_STATES = 64_000_000  # team artifacts keep one int8 preference per level-1 state (k = 5, q = 25: 21M)
METHOD_EXACT = "exact value iteration"  # manifest["levels"]["central"]["method"]: the solved eq. 12 policy
METHOD_ROLLOUT = "multiagent rollout"  # ... or decided online (policies.rollout, docs/teams.md)
ROLLOUT_SETTINGS = {"base": "greedy-partial", "horizon": 10, "samples": 8, "confidence": 2.0, "seed": 0}  # the
# RolloutPlanner defaults (tested), recorded in a team artifact's manifest and used when it is loaded

Progress = Callable[[str, int, float], None]


class ArtifactError(Exception):
    """A policy artifact directory that is missing, corrupt, truncated or for another model."""


@dataclass
class LevelSolution:
    """One solved level: figures plus the full-length arrays to save."""

    states: int
    actions: int
    iterations: int
    residual: float
    seconds: float
    converged: bool
    values: np.ndarray
    policy: np.ndarray
    bids: np.ndarray | None = None
    fault_digit: np.ndarray | None = None  # level 2 on fault blocks: the block of each fault index 1..18


def _check_states(name: str, states: int) -> None:
    if states > MAX_ARTIFACT_STATES:
        raise ModelError(
            f"{name} level", states, f"too many states to solve and store (limit {MAX_ARTIFACT_STATES:,} per level)"
        )


def _check_size(name: str, solver: FactoredSolver) -> None:
    reduced = int(np.prod(solver.rshape)) * len(solver.plans)
    if reduced > MAX_SOLVE_ELEMENTS:
        raise ModelError(
            f"{name} level", reduced, f"value tensor x actions too large to solve (limit {MAX_SOLVE_ELEMENTS:,})"
        )


def uav_tie_order(k: int) -> list[int]:
    """Tie order of level-1 decisions: continue first (do not change without reason), then eq. 14 order."""
    return [k + 2, *range(k + 2)]


def _solve_level(level: str, mdp: Any, progress: Callable[[int, float], None] | None) -> tuple[FactoredSolver, Any]:
    """Check one level's sizes, then run value iteration on it (eq. 10-11)."""
    _check_states(level, mdp.n_states)
    solver = FactoredSolver(mdp)
    _check_size(level, solver)
    return solver, solver.solve(progress)


def solve_uav(model: Model, progress: Callable[[int, float], None] | None = None) -> LevelSolution:
    """Solve level 1 (eq. 10-11) and compute the bids of every state and decision (eq. 18)."""
    t0 = time.perf_counter()
    um = build_uav(model)
    solver, res = _solve_level("uav", um.mdp, progress)
    seconds = time.perf_counter() - t0
    bids = solver.q_table(res.values)  # eq. 18
    policy = greedy_from_q(bids, uav_tie_order(model.k)).astype(np.int8)  # eq. 12 with the preference tie rule
    values = expand(res.values, solver.sizes)
    return LevelSolution(
        um.mdp.n_states, len(um.decisions), res.iterations, res.residual, seconds, res.converged, values, policy, bids
    )


def solve_central(
    model: Model, bids: np.ndarray, progress: Callable[[int, float], None] | None = None, blocks: bool = False
) -> LevelSolution:
    """Solve level 2 (eq. 10-11), built from the level-1 bids, and its optimal policy (eq. 12) for every state;
    with `blocks`, on fault blocks (policies.central.fault_blocks: the exact lumping of the 18 indices)."""
    t0 = time.perf_counter()
    fmap = fault_blocks(model, bids) if blocks else None
    cm = build_central(model, bids, fmap)
    solver, res = _solve_level("central", cm.mdp, progress)
    seconds = time.perf_counter() - t0
    policy = expand(solver.greedy(res.values), solver.sizes).astype(np.int8)  # eq. 12
    values = expand(res.values, solver.sizes)
    return LevelSolution(
        cm.mdp.n_states, len(cm.actions), res.iterations, res.residual, seconds, res.converged, values, policy,
        fault_digit=None if fmap is None else np.asarray(cm.fault_digit, dtype=np.int8),
    )  # fmt: skip


def solve_model(model: Model, progress: Progress | None = None, parallel: bool = False) -> dict[str, LevelSolution]:
    """Solve level 1, then level 2 from its bids (the central preferences are level 1's, docs/model.md
    section 4, so the levels are solved in sequence; `parallel` is kept for callers and ignored)."""

    def cb(level: str) -> Callable[[int, float], None] | None:
        return None if progress is None else (lambda it, r: progress(level, it, r))

    del parallel
    _check_states("uav", model.n_uav_states)  # fail before any work
    if central_method(model) != METHOD_EXACT:  # before any work; solve_to_dir writes a team artifact instead
        raise ModelError(
            "central level", block_states(model), f"too many fault-block states for the exact level 2 (limit "
            f"{MAX_BLOCK_STATES:,}; multiagent rollout decides such teams)"
        )  # fmt: skip
    with blas_threads(1):
        uav = solve_uav(model, cb("uav"))
        return {"uav": uav, "central": solve_central(model, uav.bids, cb("central"), blocks=on_fault_blocks(model))}


def on_fault_blocks(model: Model) -> bool:
    """Whether level 2 is solved on fault blocks: from 3 UAVs on (18 indices per UAV make its cost tensors too
    large to build, docs/model.md section 4) or beyond MAX_ARTIFACT_STATES; the paper's two UAVs are not."""
    return model.z >= 3 or model.n_central_states > MAX_ARTIFACT_STATES


def block_states(model: Model, blocks: int = PAPER_FAULT_BLOCKS) -> int:
    """Level-2 states on `blocks` fault blocks per UAV (eq. 19 with f a block): 3^k (k+1)^z (2B)^z."""
    return 3**model.k * (model.k + 1) ** model.z * (2 * blocks) ** model.z


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version(), "numpy": np.__version__}
    for dist in ("scipy", "gcs-assign"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "unknown"
    return out


def check_writable(out: Path) -> None:
    """Refuse an artifact directory that cannot be written, before any solving (one-line ArtifactError).
    Creates nothing: a probe file is made and removed in the directory, or in its nearest existing parent."""
    import tempfile

    if out.exists() and not out.is_dir():
        raise ArtifactError(f"{out}: exists and is not a directory")
    probe_dir = out
    while not probe_dir.exists():
        probe_dir = probe_dir.parent
    if not probe_dir.is_dir():
        raise ArtifactError(f"{out}: cannot write artifact: {probe_dir} is not a directory")
    try:
        fd, name = tempfile.mkstemp(prefix=".gcs-assign-probe-", dir=probe_dir)
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        raise ArtifactError(f"{out}: cannot write artifact: {exc.strerror or exc} ({probe_dir})") from None


def central_method(model: Model) -> str:
    """Which method decides a model's central level: the exact policy (eq. 12) when level 2 fits an artifact
    (MAX_ARTIFACT_STATES states, or MAX_BLOCK_STATES on the paper's 4 fault blocks), else multiagent rollout
    online on the exact level 1 (docs/teams.md)."""
    fits = block_states(model) <= MAX_BLOCK_STATES if on_fault_blocks(model) else True
    return METHOD_EXACT if fits else METHOD_ROLLOUT


def n_assignments(k: int, z: int) -> int:
    """Number of level-2 decisions (eq. 20: distinct non-zero goals, idle included) without enumerating them."""
    return sum(math.comb(z, m) * math.perm(k, m) for m in range(min(z, k) + 1))


def solve_to_dir(model: Model, out_dir: str | Path, progress: Progress | None = None) -> dict[str, Any]:
    """Solve and write the artifact: both levels (bids, values, policies) when level 2 fits, else the team
    artifact of solve_team_to_dir (central_method); model.json and manifest.json in both."""
    if central_method(model) == METHOD_ROLLOUT:
        return solve_team_to_dir(model, out_dir, progress)
    out = Path(out_dir)
    check_writable(out)
    t0 = time.perf_counter()
    sol = solve_model(model, progress)
    acts = np.array(assignments(model.k, model.z), dtype=np.int8)
    arrays = {
        "uav_values.npy": sol["uav"].values,
        "uav_bids.npy": sol["uav"].bids,
        "uav_policy.npy": sol["uav"].policy,
        "central_values.npy": sol["central"].values,
        "central_policy.npy": sol["central"].policy,
        "central_actions.npy": acts,
    }
    if sol["central"].fault_digit is not None:  # level 2 on fault blocks: its states are block states
        arrays["central_fault_digit.npy"] = sol["central"].fault_digit
    files = _write_arrays(out, model, arrays)
    u, c = sol["uav"], sol["central"]
    manifest = _manifest(model, t0, files)
    manifest["levels"] = {
        "uav": {
            "states": u.states,
            "actions": u.actions,
            "iterations": u.iterations,
            "residual": u.residual,
            "seconds": round(u.seconds, 4),
            "converged": u.converged,
        },
        "central": {
            "method": METHOD_EXACT,
            "states": model.n_central_states,
            "actions": c.actions,
            "x": c.actions - 1,
            "iterations": c.iterations,
            "residual": c.residual,
            "seconds": round(c.seconds, 4),
            "converged": c.converged,
        },
    }
    if c.fault_digit is not None:
        manifest["levels"]["central"]["fault_blocks"] = int(c.fault_digit.max()) + 1
        manifest["levels"]["central"]["solved_states"] = c.states
    _write_manifest(out, manifest)
    return manifest


def solve_team_to_dir(model: Model, out_dir: str | Path, progress: Progress | None = None) -> dict[str, Any]:
    """The team artifact, for teams whose level 2 does not fit: level 1 solved exactly (factored, lumped),
    stored as every state's preference (eq. 18's best decision, int8) and eq. 21's H table; the central level
    is decided online by multiagent rollout with the settings recorded in the manifest (ROLLOUT_SETTINGS)."""
    from policies.rollout import solve_level1

    out = Path(out_dir)
    check_writable(out)
    if model.n_uav_states > MAX_TEAM_UAV_STATES:
        raise ModelError(
            "uav level", model.n_uav_states, f"too many states for a team artifact (limit {MAX_TEAM_UAV_STATES:,})"
        )
    t0 = time.perf_counter()
    cb = None if progress is None else (lambda it, r: progress("uav", it, r))
    with blas_threads(1):
        lv = solve_level1(model, progress=cb)
    files = _write_arrays(out, model, {"uav_prefs.npy": lv.prefs, "central_h.npy": lv.h_table})
    n_act = n_assignments(model.k, model.z)
    manifest = _manifest(model, t0, files)
    manifest["levels"] = {
        "uav": {
            "states": lv.states,
            "lumped_states": lv.lumped_states,
            "actions": model.k + 3,
            "iterations": lv.iterations,
            "residual": lv.residual,
            "seconds": round(lv.seconds, 4),
            "converged": bool(lv.residual < model.threshold),
            "stored": "preferences (eq. 18, int8 per state) and eq. 21's H table; no bids",
        },
        "central": {
            "method": METHOD_ROLLOUT,
            "states": model.n_central_states,
            "actions": n_act,
            "x": n_act - 1,
            **ROLLOUT_SETTINGS,
            "guarantee": "cost improvement over the base policy (Bertsekas 2020), for the sampled Q-factors",
        },
    }
    _write_manifest(out, manifest)
    return manifest


def _write_arrays(out: Path, model: Model, arrays: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """Save the arrays and model.json into `out` (any old manifest removed first); their file records."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / MANIFEST).unlink(missing_ok=True)  # an interrupted write leaves no valid manifest
        files: dict[str, Any] = {}
        for name, arr in arrays.items():
            path = out / name
            np.save(path, arr, allow_pickle=False)
            files[name] = {
                "sha256": _sha256(path),
                "bytes": path.stat().st_size,
                "shape": list(arr.shape),
                "dtype": arr.dtype.str,
            }
        model_path = out / MODEL_FILE
        model_path.write_text(json.dumps(model.to_dict(), indent=2, sort_keys=True) + "\n", encoding="utf-8")
        files[MODEL_FILE] = {"sha256": _sha256(model_path), "bytes": model_path.stat().st_size}
    except OSError as exc:
        raise ArtifactError(f"{out}: cannot write artifact: {exc.strerror or exc}") from None
    return files


def _manifest(model: Model, t0: float, files: dict[str, Any]) -> dict[str, Any]:
    """The manifest fields both artifact kinds share (levels are added by the caller)."""
    return {
        "format": FORMAT,
        "model_hash": model.hash,
        "model_name": model.name,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "versions": _versions(),
        "solver": {
            "method": "factored value iteration (eq. 10), V0 = 0",
            "stopping": "sup norm of successive iterates < threshold (eq. 11)",
            "gamma": model.gamma,
            "threshold": model.threshold,
            "total_seconds": round(time.perf_counter() - t0, 3),
        },
        "files": files,
    }


def _write_manifest(out: Path, manifest: dict[str, Any]) -> None:
    """Write manifest.json last and atomically (a reader never sees a manifest before its files)."""
    tmp = out / (MANIFEST + ".tmp")
    try:
        tmp.write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
        os.replace(tmp, out / MANIFEST)
    except OSError as exc:
        raise ArtifactError(f"{out}: cannot write artifact: {exc.strerror or exc}") from None


# ------------------------------------------------------------------------------------------- loading


def load_policies(out_dir: str | Path, expect_hash: str | None = None, verify: bool = True) -> Policies | TeamPolicies:
    """Open an artifact: checks every file's size and sha256 (`verify`) and the model hash, then
    memory-maps the arrays. Raises ArtifactError naming the offending file. A team artifact (central level
    by multiagent rollout, manifest levels.central.method) loads as TeamPolicies."""
    d = Path(out_dir)
    mpath = d / MANIFEST
    if not d.is_dir():
        raise ArtifactError(f"{d}: not a directory")
    try:
        manifest = json.loads(mpath.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ArtifactError(f"{mpath}: missing (not a policy artifact, or its solve did not finish)") from None
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ArtifactError(f"{mpath}: unreadable ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise ArtifactError(f"{mpath}: not a {FORMAT} manifest")
    files = manifest.get("files")
    if not isinstance(files, dict) or MODEL_FILE not in files:
        raise ArtifactError(f"{mpath}: no file list")
    for name, meta in files.items():
        path = d / name
        if not path.is_file():
            raise ArtifactError(f"{path}: missing")
        size = path.stat().st_size
        if size != meta.get("bytes"):
            raise ArtifactError(f"{path}: {size} bytes, manifest says {meta.get('bytes')} (truncated or replaced)")
        if verify and _sha256(path) != meta.get("sha256"):
            raise ArtifactError(f"{path}: sha256 does not match the manifest (corrupt or modified)")
    try:
        model = model_from_dict(json.loads((d / MODEL_FILE).read_text(encoding="utf-8")))
    except (json.JSONDecodeError, ModelError) as exc:
        raise ArtifactError(f"{d / MODEL_FILE}: invalid model ({exc})") from None
    if model.hash != manifest.get("model_hash"):
        raise ArtifactError(
            f"{d / MODEL_FILE}: model hash {model.hash[:12]} != manifest {str(manifest.get('model_hash'))[:12]}"
        )
    if expect_hash is not None and model.hash != expect_hash:
        raise ArtifactError(
            f"{d}: artifact is for model {model.name} ({model.hash[:12]}), expected model hash {expect_hash[:12]}"
        )
    k = model.k
    n, big_n = model.n_uav_states, model.n_central_states
    central = manifest.get("levels", {}).get("central", {}) if isinstance(manifest.get("levels"), dict) else {}
    method = central.get("method", METHOD_EXACT) if isinstance(central, dict) else METHOD_EXACT
    if method == METHOD_ROLLOUT:
        for key, default in ROLLOUT_SETTINGS.items():
            if type(central.get(key)) is not type(default):
                raise ArtifactError(f"{mpath}: levels.central.{key}: missing or not a {type(default).__name__}")
        team = {"uav_prefs.npy": ((n,), "|i1"), "central_h.npy": ((k + 1, 3**k, k + 1, 2 * N_FAULTS), "<f8")}
        return TeamPolicies(model, manifest, d, _load_arrays(d, files, team))
    if method != METHOD_EXACT:
        raise ArtifactError(f"{mpath}: levels.central.method {method!r} is not {METHOD_EXACT!r} or {METHOD_ROLLOUT!r}")
    n_act = len(assignments(k, model.z))
    digit = None
    if "central_fault_digit.npy" in files:  # level 2 solved on fault blocks
        digit = _load_arrays(d, files, {"central_fault_digit.npy": ((N_FAULTS,), "|i1")})["central_fault_digit.npy"]
        nf = int(digit.max()) + 1
        if int(digit.min()) != 0 or sorted(set(digit.tolist())) != list(range(nf)):
            raise ArtifactError(f"{d / 'central_fault_digit.npy'}: not a block numbering 0..B-1")
        big_n = block_states(model, nf)
    expect = {
        "uav_values.npy": ((n,), "<f8"),
        "uav_bids.npy": ((n, k + 3), "<f8"),
        "uav_policy.npy": ((n,), "|i1"),
        "central_values.npy": ((big_n,), "<f8"),
        "central_policy.npy": ((big_n,), "|i1"),
        "central_actions.npy": ((n_act, model.z), "|i1"),
    }
    arrays = _load_arrays(d, files, expect)
    if digit is not None:
        arrays["central_fault_digit.npy"] = digit
    return Policies(model, manifest, d, arrays)


def _load_arrays(d: Path, files: Mapping[str, Any], expect: Mapping[str, tuple[tuple[int, ...], str]]) -> dict:
    """Memory-map the expected arrays, each listed in the manifest and of its shape and dtype."""
    arrays = {}
    for name, (shape, dtype) in expect.items():
        if name not in files:
            raise ArtifactError(f"{d / name}: not listed in the manifest")
        try:
            arr = np.load(d / name, mmap_mode="r", allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise ArtifactError(f"{d / name}: unreadable ({exc})") from None
        if arr.shape != shape or arr.dtype.str != dtype:
            raise ArtifactError(f"{d / name}: shape {arr.shape} {arr.dtype.str}, expected {shape} {dtype}")
        arrays[name] = arr
    return arrays


class Policies:
    """A loaded artifact: memory-mapped bids and policies plus the look-ups the station needs."""

    def __init__(self, model: Model, manifest: dict[str, Any], path: Path, arrays: Mapping[str, np.ndarray]) -> None:
        self.model = model
        self.manifest = manifest
        self.path = path
        self.uav_value: np.ndarray = arrays["uav_values.npy"]
        self.bids: np.ndarray = arrays["uav_bids.npy"]
        self.uav_policy: np.ndarray = arrays["uav_policy.npy"]
        self.central_value: np.ndarray = arrays["central_values.npy"]
        self.central_policy: np.ndarray = arrays["central_policy.npy"]
        self.actions: tuple[tuple[int, ...], ...] = tuple(
            tuple(int(x) for x in row) for row in arrays["central_actions.npy"]
        )
        digit = arrays.get("central_fault_digit.npy")
        # the per-UAV fault digit of the central states: the index itself, or its fault block (z >= 3)
        self.fault_digit = np.arange(N_FAULTS) if digit is None else np.asarray(digit, dtype=np.int64)
        self.n_fault_values = int(self.fault_digit.max()) + 1
        self.blocked = digit is not None
        self.method = METHOD_EXACT
        self.decision_names = uav_decisions(model)
        self.preference_names = preference_names(model)

    def uav_values(
        self, fault: int, range_flags: Sequence[int], goals: Sequence[int], location: int, commitment: int
    ) -> np.ndarray:
        """Task values (bids, eq. 18) of one UAV state, order goal1..goalk, serv, charge, continue."""
        s = uav_state_index(self.model, fault, range_flags, goals, location, commitment)
        return np.array(self.bids[s], dtype=np.float64)

    def preference(
        self, values: Sequence[float] | np.ndarray, commitment: int, goals: Sequence[int] | None = None
    ) -> int:
        """Top preference 0..k+2 (goal1..goalk, serv, charge, none) from bids: the best decision, ties to
        `continue`; `continue` means goal c when committed to c > 0, else none. With `goals`, a preferred
        goal whose priority is 0 (achieved, e.g. a stale commitment) reads as none (Table 4)."""
        k = self.model.k
        v = np.asarray(values, dtype=np.float64)
        if v.shape != (k + 3,) or not np.all(np.isfinite(v)):
            raise StateError(f"values: expected {k + 3} finite numbers")
        if isinstance(commitment, bool) or not isinstance(commitment, int | np.integer) or not 0 <= commitment <= k:
            raise StateError(f"commitment: {commitment!r} is not in 0..{k}")
        best = float(v.max())
        tol = TIE_RTOL * (1.0 + abs(best))
        choice = next(d for d in uav_tie_order(k) if v[d] >= best - tol)
        if choice == k + 2:
            choice = int(commitment) - 1 if commitment > 0 else k + 2
        if goals is not None and choice < k and goals[choice] == 0:
            return k + 2
        return int(choice)

    def central_assignment(
        self,
        goals: Sequence[int],
        assignment: Sequence[int],
        faults: Sequence[int],
        preferences: Sequence[int],
        available: Sequence[bool],
        range_flags: Sequence[Sequence[int]] | None = None,
    ) -> tuple[int, ...]:
        """Optimal assignment (eq. 12) for the central state (faults are indices 1..18). With `range_flags`
        (z lists of k flags) an assignment that sends a UAV to a goal out of its range is replaced by the
        best feasible one (eq. 8; policies.simulate.feasible_choice). The central state
        derives the bids from level 1 at full range, so a UAV whose own preference is `charge` (its range
        is low) enters it as away charging (docs/model.md section 4); other preferences are not needed."""
        z, k = self.model.z, self.model.k
        if isinstance(faults, str | bytes) or not isinstance(faults, Sequence | np.ndarray) or len(faults) != z:
            raise StateError(f"faults: expected a list of {z} fault indices 1..18")
        for i, f in enumerate(faults):
            try:
                model_fault_class(f)
            except ModelError:
                raise StateError(f"faults[{i}]: {f!r} is not in 1..18") from None
        if isinstance(preferences, str | bytes) or not isinstance(preferences, Sequence | np.ndarray):
            raise StateError(f"preferences: expected a list of {z} preferences 0..{k + 2}")
        if len(preferences) != z:
            raise StateError(f"preferences: has {len(preferences)} values, expected {z}")
        if isinstance(available, str | bytes) or not isinstance(available, Sequence | np.ndarray):
            raise StateError(f"available: expected a list of {z} booleans")
        avail = [a and int(p) != k + 1 if isinstance(a, bool | np.bool_) else a
                 for a, p in zip(available, preferences, strict=False)]  # fmt: skip
        s = central_state_index(self.model, goals, assignment, [int(f) for f in faults], avail)
        if self.blocked:  # the same digits with each fault index replaced by its block
            vals = central_space(self.model).decode(s)
            vals.update({f"f{i + 1}": int(self.fault_digit[int(f) - 1]) + 1 for i, f in enumerate(faults)})
            s = int(central_space(self.model, self.n_fault_values).encode(vals))
        mu = self.actions[int(self.central_policy[s])]
        if range_flags is None:
            return mu
        from policies.simulate import feasible, feasible_choice

        r = np.array([[int(x) for x in row] for row in range_flags], dtype=np.int64).reshape(1, z, k)
        av = np.array([[bool(a) for a in available]])
        if feasible(np.array([[mu]]), r, av)[0, 0]:
            return mu
        return tuple(int(x) for x in feasible_choice(self, np.array([s]), r, av)[0])

    def query(self, situation: Any) -> dict[str, Any]:
        """Answer one `policy query` situation (JSON in/out, docs/model.md); errors name the bad field."""
        m = self.model
        if not isinstance(situation, Mapping):
            raise StateError("situation: expected a JSON object with goals, assignment, uavs")
        for key in situation:
            if key not in ("goals", "assignment", "uavs"):
                raise StateError(f"{key}: unknown field (expected goals, assignment, uavs)")
        for key in ("goals", "assignment", "uavs"):
            if key not in situation:
                raise StateError(f"{key}: missing")
        goals = situation["goals"]
        if isinstance(goals, str | bytes) or not isinstance(goals, Sequence) or len(goals) != m.k:
            raise StateError(f"goals: expected a list of {m.k} priorities 0..2")
        for j, g in enumerate(goals):
            if isinstance(g, bool) or not isinstance(g, int) or not 0 <= g <= 2:
                raise StateError(f"goals[{j}]: {g!r} is not in 0..2")
        assignment = check_assignment(m, situation["assignment"])
        uavs = situation["uavs"]
        if isinstance(uavs, str | bytes) or not isinstance(uavs, Sequence) or len(uavs) != m.z:
            raise StateError(f"uavs: expected a list of {m.z} UAV objects")
        out_uavs, faults, prefs, avail = [], [], [], []
        fields = ("fault", "range", "location", "commitment", "available")
        for i, u in enumerate(uavs):
            where = f"uavs[{i}]"
            if not isinstance(u, Mapping):
                raise StateError(f"{where}: expected an object with {', '.join(fields)}")
            for key in u:
                if key not in fields:
                    raise StateError(f"{where}.{key}: unknown field (expected {', '.join(fields)})")
            for key in fields:
                if key not in u:
                    raise StateError(f"{where}.{key}: missing")
            if not isinstance(u["available"], bool):
                raise StateError(f"{where}.available: {u['available']!r} is not true/false")
            try:
                vals = self.uav_values(u["fault"], u["range"], goals, u["location"], u["commitment"])
            except StateError as exc:
                raise StateError(f"{where}.{exc}") from None
            pref = self.preference(vals, int(u["commitment"]), goals)
            names = self.decision_names
            out_uavs.append(
                {
                    "values": {names[d]: _json_float(vals[d]) for d in range(len(names))},
                    "preference": self.preference_names[pref],
                }
            )
            faults.append(int(u["fault"]))
            prefs.append(pref)
            avail.append(bool(u["available"]))
        chosen = self.central_assignment(goals, assignment, faults, prefs, avail)
        return {"uavs": out_uavs, "assignment": list(chosen)}


class TeamPolicies:
    """A loaded team artifact: level 1 as every state's preference and eq. 21's H table, the central level
    decided online by multiagent rollout (policies.rollout) with the manifest's settings. It answers the
    station's look-up (gcs_assign.decide.PolicyLookup) like Policies; it holds no bids."""

    method = METHOD_ROLLOUT

    def __init__(self, model: Model, manifest: dict[str, Any], path: Path, arrays: Mapping[str, np.ndarray]) -> None:
        self.model = model
        self.manifest = manifest
        self.path = path
        self.prefs: np.ndarray = arrays["uav_prefs.npy"]
        self.h_table: np.ndarray = arrays["central_h.npy"]
        c = manifest["levels"]["central"]
        self.settings = {key: c[key] for key in ROLLOUT_SETTINGS}
        self._lookup: Any = None

    def planner(self, name: str = "rollout") -> Any:
        """A fresh policies.rollout.RolloutPlanner with the artifact's settings (a policies.simulate.BatchPolicy)."""
        from policies.rollout import RolloutPlanner

        s = self.settings
        return RolloutPlanner(self.model, np.asarray(self.prefs), np.asarray(self.h_table), horizon=s["horizon"],
                              samples=s["samples"], seed=s["seed"], name=name, confidence=s["confidence"],
                              base=s["base"])  # fmt: skip

    def no_bids(self, what: str) -> ArtifactError:
        """The one-line error for a use that needs the level-1 bids, which a team artifact does not store."""
        return ArtifactError(
            f"{self.path}: {what} needs the level-1 bids; this team artifact (z = {self.model.z}, central level "
            f"by {METHOD_ROLLOUT}) stores preferences only"
        )

    def _station(self) -> Any:
        if self._lookup is None:
            from policies.baselines import StationPolicy

            self._lookup = StationPolicy(self.planner(), self.model)
        return self._lookup

    def uav_values(
        self, fault: int, range_flags: Sequence[int], goals: Sequence[int], location: int, commitment: int
    ) -> np.ndarray:
        """The planner's per-UAV values of one UAV state (PolicyLookup; StationPolicy remembers the round)."""
        uav_state_index(self.model, fault, range_flags, goals, location, commitment)  # StateError on bad input
        return self._station().uav_values(fault, range_flags, goals, location, commitment)

    def preference(
        self, values: Sequence[float] | np.ndarray, commitment: int, goals: Sequence[int] | None = None
    ) -> int:
        """The preference of the values uav_values just returned (PolicyLookup)."""
        return int(self._station().preference(values, commitment, goals))

    def central_assignment(
        self,
        goals: Sequence[int],
        assignment: Sequence[int],
        faults: Sequence[int],
        preferences: Sequence[int],
        available: Sequence[bool],
        range_flags: Sequence[Sequence[int]] | None = None,
    ) -> tuple[int, ...]:
        """The multiagent rollout assignment of this round (after z uav_values calls; PolicyLookup)."""
        check_assignment(self.model, list(assignment))
        return tuple(self._station().central_assignment(goals, assignment, faults, preferences, available, range_flags))


def require_bids(pol: Policies | TeamPolicies, what: str) -> Policies:
    """`pol` if it holds level-1 bids (an exact artifact), else the team artifact's one-line ArtifactError."""
    if isinstance(pol, TeamPolicies):
        raise pol.no_bids(what)
    return pol


def _json_float(x: float) -> float:
    return float(x) if math.isfinite(x) else 0.0
