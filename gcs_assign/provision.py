"""Get the solved policies for a mission: load an artifact directory, or solve and cache by model hash."""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gcs_assign.mission import Mission


class ProvisionError(Exception):
    """The mission's model cannot be built or its policies cannot be loaded (one-line reason)."""


def cache_dir() -> Path:
    """Where solved policies are cached, keyed by model hash (GCS_ASSIGN_CACHE overrides)."""
    env = os.environ.get("GCS_ASSIGN_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "gcs-assign" / "policies"


def mission_model(mission: Mission) -> Any:
    """Build the policies Model the mission names (preset or model file) and check it fits the mission."""
    from policies.config import ModelError, load_model, preset

    try:
        if mission.model.model_file is not None:
            model = load_model(mission.model.model_file)
        else:
            model = preset(mission.model.preset or "paper")
    except (ModelError, OSError, KeyError, ValueError) as exc:
        raise ProvisionError(f"{mission.source}: model: {exc}") from exc
    for name, have, want in (("k (goals)", model.k, mission.k), ("q (regions)", model.q, mission.q),
                             ("z (UAVs)", model.z, mission.z)):  # fmt: skip
        if have != want:
            raise ProvisionError(f"{mission.source}: model: {name} is {have} in the model but {want} in the mission")
    regions = getattr(model, "goal_regions", None)
    if regions is not None:
        mine = tuple(g.region for g in mission.goals)
        if tuple(regions) != mine:
            raise ProvisionError(
                f"{mission.source}: goals: regions {list(mine)} differ from the model's goal regions {list(regions)}"
            )
    base = getattr(model, "base_region", None)
    if base is not None and base != mission.base.region:
        raise ProvisionError(f"{mission.source}: base.region is {mission.base.region} but the model's base is {base}")
    return model


def _stderr_progress(level: str, iteration: int, residual: float) -> None:
    if iteration % 50 == 0:
        print(f"  solving {level}: iteration {iteration}, residual {residual:.3g}", file=sys.stderr, flush=True)


def obtain_policies(
    mission: Mission,
    policies_dir: str | Path | None = None,
    progress: Callable[[str, int, float], None] | None = _stderr_progress,
    say: Callable[[str], None] = lambda s: print(s, file=sys.stderr, flush=True),
    cache: Path | None = None,
) -> Any:
    """Load `policies_dir` (checked against the mission's model hash), else the cache (`cache`, default the
    station's cache_dir()), else solve and cache."""
    from policies.artifacts import ArtifactError, load_policies, solve_to_dir

    model = mission_model(mission)
    if policies_dir is not None:
        try:
            return load_policies(policies_dir, expect_hash=model.hash)
        except ArtifactError as exc:
            raise ProvisionError(str(exc)) from exc
    target = (cache_dir() if cache is None else cache) / model.hash
    if (target / "manifest.json").exists():
        try:
            pol = load_policies(target, expect_hash=model.hash)
            say(f"policies: loaded from cache {target}")
            return pol
        except ArtifactError as exc:
            say(f"policies: cache entry unusable ({exc}); solving again")
    from policies.artifacts import METHOD_EXACT, central_method

    exact = central_method(model) == METHOD_EXACT
    levels = "both levels" if exact else "level 1; the central level by multiagent rollout"
    say(f"policies: solving model {model.hash[:12]} ({levels}) into {target}")
    tmp = target.with_name(target.name + f".tmp{os.getpid()}")
    solve_to_dir(model, tmp, progress=progress)
    tmp.parent.mkdir(parents=True, exist_ok=True)
    with contextlib.suppress(OSError):  # another process cached it first: use theirs
        os.replace(tmp, target)
    try:
        return load_policies(target if target.exists() else tmp, expect_hash=model.hash)
    except ArtifactError as exc:
        raise ProvisionError(str(exc)) from exc


def policies_or_cache(policies_dir: str | Path | None = None) -> Any:
    """`policies_dir` loaded as it is, else the cached policies of the built-in paper mission (solved and cached on
    first use): what `--policies` means on every command that reads policies."""
    from policies.artifacts import ArtifactError, load_policies

    if policies_dir is not None:
        try:
            return load_policies(policies_dir)
        except ArtifactError as exc:
            raise ProvisionError(str(exc)) from exc
    from gcs_assign.mission import default_mission

    return obtain_policies(default_mission())
