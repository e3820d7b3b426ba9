"""Model configuration: one frozen dataclass tree loaded from TOML, validated, with a stable content hash.

Every number of Table 2 is a parameter here; docs/model.md explains each one and the choices the paper
leaves open. Presets live in policies/presets/*.toml (`paper` is Table 2, `tiny` the cross-check model).
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

# Fault classes of the central model (Table 2: healthy, partially faulty, severe).
HEALTHY, PARTIAL, SEVERE = 0, 1, 2
CLASS_NAMES = ("healthy", "partial", "severe")
N_FAULTS = 18  # eq. 13: Table 1's nine rows, each with the camera working (1..9) or failed (10..18)
PRESETS = ("paper", "tiny")
PROFILES = ("paper", "operation")
# What a profile sets on top of a preset (docs/model.md section 4, "Profiles"): `paper` is Table 2 as the
# paper's section 4.2 needs it; `operation` (the default of solve/run/demo/simulate) adds our switching
# cost, never sends a UAV to an achieved goal and does not charge a healthy UAV for having range.
PROFILE_FIELDS: dict[str, dict[str, Any]] = {
    "paper": {"profile": "paper", "uav": {"fault_cost": [50, 200, 500]},
              "central": {"switch_cost": 0.0, "achieved_cost": 0.0}},
    "operation": {"profile": "operation", "uav": {"fault_cost": [0, 200, 500]},
                  "central": {"switch_cost": 30.0, "achieved_cost": 1000.0}},
}  # fmt: skip


class ModelError(ValueError):
    """A model field with a bad value: carries the field path, the value and why it is refused."""

    def __init__(self, field: str, value: Any, why: str) -> None:
        self.field, self.value, self.why = field, value, why
        super().__init__(f"model field '{field}' = {value!r}: {why}")


def model_fault_class(fault: int) -> int:
    """Fault class of a fault index 1..18: 0 healthy {1}, 1 partial {2,3,4}, 2 severe {5..18} (docs/model.md)."""
    if isinstance(fault, bool) or not isinstance(fault, int | float) or int(fault) != fault:
        raise ModelError("fault", fault, "must be an integer 1..18")
    f = int(fault)
    if not 1 <= f <= N_FAULTS:
        raise ModelError("fault", fault, "must be in 1..18")
    if f == 1:
        return HEALTHY
    if f <= 4:
        return PARTIAL
    return SEVERE


@dataclass(frozen=True)
class FaultParams:
    """Table 2 fault probabilities (eq. 17); see docs/model.md for how they become an 18x18 matrix."""

    healthy_to_partial: float  # Pr(f' in {2,3,4} | f = 1)
    partial_degrade: float  # Pr(f' > 4 | f in {2,3,4})
    degrade_camera: float  # Pr(f' > 9 | f in {2,3,4}, degraded): the share of degradation that loses the camera
    low_to_camera: float  # Pr(f' = f + 9 | f in 5..9): not in the paper, 0 = absorbing


@dataclass(frozen=True)
class UavParams:
    """Level-1 cost parameters (eq. 15) and the region layout."""

    eta: tuple[float, ...]  # eta_j: uncommitted in-range goal
    delta: tuple[float, ...]  # delta_j: goal out of range
    goal_region: tuple[int, ...]  # region 1..q where goal j is searched (where hbar(d_j, l) is least)
    base_region: int  # region 1..q of the base (service and charging)
    search_cost: tuple[tuple[float, ...], ...]  # hbar(d_j, l): k rows of q values
    base_cost: tuple[float, ...]  # hbar(serv, l) = hbar(charge, l): q values (not in the paper)
    idle_cost: float  # hbar(continue, l) with no commitment (not in the paper)
    fault_cost: tuple[float, float, float]  # f(f, r) per range flag for f in 1..4, 5..9, 10..18


@dataclass(frozen=True)
class GoalParams:
    """Goal achievement and the exogenous priority chain (eq. 17, eq. 24)."""

    achieve: tuple[float, float, float]  # Pr(goal achieved | pursued, in range) by class healthy/partial/severe
    priority_chain: tuple[
        tuple[float, ...], ...
    ]  # 3x3 Pr(g' | g) when the goal is not achieved (0 none, 1 low, 2 high)


@dataclass(frozen=True)
class CentralParams:
    """Level-2 cost (eq. 21, H = h1 + h2 + h3) and availability parameters."""

    zeta: tuple[float, ...]  # zeta_j
    h1: tuple[float, float, float]  # cost of assigning a task to a UAV of class healthy/partial/severe
    h2: tuple[float, float, float]  # preference mismatch: as preferred / second choice / otherwise
    h3: float  # assigning a task to an unavailable UAV
    return_prob: float  # Pr(an unavailable UAV is back next epoch)
    switch_cost: float  # ours: taking a healthy available UAV off the open goal it is assigned to (0 = paper)
    achieved_cost: float  # ours: assigning a goal that is already achieved (0 = paper)


@dataclass(frozen=True)
class Model:
    """A complete two-level model (Table 2 parameters plus the choices documented in docs/model.md)."""

    name: str
    profile: str
    k: int
    q: int
    z: int
    gamma: float
    threshold: float
    uav: UavParams
    faults: FaultParams
    goals: GoalParams
    central: CentralParams

    def canonical(self) -> dict[str, Any]:
        """The content that defines the model (everything except its name), as plain JSON-able data."""
        u, f, g, c = self.uav, self.faults, self.goals, self.central
        return {
            "profile": self.profile,
            "k": self.k,
            "q": self.q,
            "z": self.z,
            "gamma": float(self.gamma),
            "threshold": float(self.threshold),
            "uav": {
                "eta": [float(x) for x in u.eta],
                "delta": [float(x) for x in u.delta],
                "goal_region": list(u.goal_region),
                "base_region": u.base_region,
                "search_cost": [[float(x) for x in row] for row in u.search_cost],
                "base_cost": [float(x) for x in u.base_cost],
                "idle_cost": float(u.idle_cost),
                "fault_cost": [float(x) for x in u.fault_cost],
            },
            "faults": {
                "healthy_to_partial": float(f.healthy_to_partial),
                "partial_degrade": float(f.partial_degrade),
                "degrade_camera": float(f.degrade_camera),
                "low_to_camera": float(f.low_to_camera),
            },
            "goals": {
                "achieve": [float(x) for x in g.achieve],
                "priority_chain": [[float(x) for x in row] for row in g.priority_chain],
            },
            "central": {
                "zeta": [float(x) for x in c.zeta],
                "h1": [float(x) for x in c.h1],
                "h2": [float(x) for x in c.h2],
                "h3": float(c.h3),
                "return_prob": float(c.return_prob),
                "switch_cost": float(c.switch_cost),
                "achieved_cost": float(c.achieved_cost),
            },
        }

    def to_dict(self) -> dict[str, Any]:
        """The canonical content plus the name: what `load_model` reads back (TOML/JSON layout)."""
        return {"name": self.name, **self.canonical()}

    @cached_property
    def hash(self) -> str:
        """Stable sha256 (hex) of the canonical content; the name is a label and is not hashed."""
        text = json.dumps(self.canonical(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    def fault_class(self, fault: int) -> int:
        """Central fault class of a fault index (0 healthy, 1 partial, 2 severe)."""
        return model_fault_class(fault)

    @property
    def n_uav_states(self) -> int:
        """Level-1 state count n (eq. 13)."""
        return N_FAULTS * 2**self.k * 3**self.k * self.q * (self.k + 1)

    @property
    def n_central_states(self) -> int:
        """Level-2 state count N (eq. 19 under the encoding of docs/model.md)."""
        return 3**self.k * (self.k + 1) ** self.z * (2 * N_FAULTS) ** self.z

    @property
    def goal_regions(self) -> tuple[int, ...]:
        """Region 1..q of each goal (uav.goal_region)."""
        return self.uav.goal_region

    @property
    def base_region(self) -> int:
        """Region 1..q of the base (uav.base_region)."""
        return self.uav.base_region

    def goal_names(self) -> list[str]:
        """`goal1..goalk`."""
        return [f"goal{j + 1}" for j in range(self.k)]


# ---------------------------------------------------------------------------------------------- parsing


def _num(path: str, v: Any, *, lo: float | None = None, hi: float | None = None, lo_open: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ModelError(path, v, "must be a number")
    x = float(v)
    if not math.isfinite(x):
        raise ModelError(path, v, "must be finite")
    if lo is not None and (x < lo or (lo_open and x == lo)):
        raise ModelError(path, v, f"must be {'>' if lo_open else '>='} {lo:g}")
    if hi is not None and x > hi:
        raise ModelError(path, v, f"must be <= {hi:g}")
    return x


def _int(path: str, v: Any, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ModelError(path, v, "must be an integer")
    if not lo <= v <= hi:
        raise ModelError(path, v, f"must be in {lo}..{hi}")
    return int(v)


def _list(path: str, v: Any, n: int) -> list[Any]:
    if not isinstance(v, list | tuple):
        raise ModelError(path, v, f"must be a list of {n} values")
    if len(v) != n:
        raise ModelError(path, v, f"must have {n} values (has {len(v)})")
    return list(v)


def _prob(path: str, v: Any) -> float:
    return _num(path, v, lo=0.0, hi=1.0)


def _table(d: Mapping[str, Any], path: str, keys: tuple[str, ...]) -> Mapping[str, Any]:
    if not isinstance(d, Mapping):
        raise ModelError(path, d, "must be a table")
    for key in d:
        if key not in keys:
            raise ModelError(f"{path}.{key}" if path else key, d[key], f"unknown field (expected one of {keys})")
    for key in keys:
        if key not in d:
            raise ModelError(f"{path}.{key}" if path else key, None, "missing")
    return d


def _merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, val in over.items():
        if isinstance(val, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = _merge(out[key], val)
        else:
            out[key] = val
    return out


_TOP = ("name", "profile", "k", "q", "z", "gamma", "threshold", "uav", "faults", "goals", "central")
_UAV = ("eta", "delta", "goal_region", "base_region", "search_cost", "base_cost", "idle_cost", "fault_cost")
_FAULTS = ("healthy_to_partial", "partial_degrade", "degrade_camera", "low_to_camera")
_GOALS = ("achieve", "priority_chain")
_CENTRAL = ("zeta", "h1", "h2", "h3", "return_prob", "switch_cost", "achieved_cost")


def model_from_dict(data: Mapping[str, Any]) -> Model:
    """Validate a parsed TOML/JSON mapping and build the Model; `base = "<preset>"` fills missing fields."""
    data = dict(data)
    if "base" in data:
        base_name = data.pop("base")
        if base_name not in PRESETS:
            raise ModelError("base", base_name, f"unknown preset (choose from {', '.join(PRESETS)})")
        data = _merge(_preset_dict(base_name), data)
    top = _table(data, "", _TOP)
    name = top["name"]
    if not isinstance(name, str) or not name:
        raise ModelError("name", name, "must be a non-empty string")
    profile = top["profile"]
    if profile not in PROFILES:
        raise ModelError("profile", profile, f"unknown profile (choose from {', '.join(PROFILES)})")
    k = _int("k", top["k"], 1, 6)
    q = _int("q", top["q"], 1, 64)
    z = _int("z", top["z"], 1, 10)  # teams up to 10 UAVs (docs/teams.md); the solver refuses what does not fit
    gamma = _num("gamma", top["gamma"], lo=0.0, hi=1.0, lo_open=True)
    if gamma >= 1.0:
        raise ModelError("gamma", top["gamma"], "must be < 1 (infinite-horizon discounted model)")
    threshold = _num("threshold", top["threshold"], lo=0.0, lo_open=True)

    u = _table(top["uav"], "uav", _UAV)
    eta = tuple(_num(f"uav.eta[{j}]", x, lo=0) for j, x in enumerate(_list("uav.eta", u["eta"], k)))
    delta = tuple(_num(f"uav.delta[{j}]", x, lo=0) for j, x in enumerate(_list("uav.delta", u["delta"], k)))
    goal_region = tuple(
        _int(f"uav.goal_region[{j}]", x, 1, q) for j, x in enumerate(_list("uav.goal_region", u["goal_region"], k))
    )
    base_region = _int("uav.base_region", u["base_region"], 1, q)
    rows = _list("uav.search_cost", u["search_cost"], k)
    search_cost = tuple(
        tuple(_num(f"uav.search_cost[{j}][{i}]", x, lo=0) for i, x in enumerate(_list(f"uav.search_cost[{j}]", r, q)))
        for j, r in enumerate(rows)
    )
    base_cost = tuple(
        _num(f"uav.base_cost[{i}]", x, lo=0) for i, x in enumerate(_list("uav.base_cost", u["base_cost"], q))
    )
    idle_cost = _num("uav.idle_cost", u["idle_cost"], lo=0)
    fault_cost = tuple(
        _num(f"uav.fault_cost[{i}]", x, lo=0) for i, x in enumerate(_list("uav.fault_cost", u["fault_cost"], 3))
    )

    fa = _table(top["faults"], "faults", _FAULTS)
    faults = FaultParams(*(_prob(f"faults.{key}", fa[key]) for key in _FAULTS))

    g = _table(top["goals"], "goals", _GOALS)
    achieve = tuple(_prob(f"goals.achieve[{i}]", x) for i, x in enumerate(_list("goals.achieve", g["achieve"], 3)))
    chain_rows = _list("goals.priority_chain", g["priority_chain"], 3)
    chain = []
    for i, row in enumerate(chain_rows):
        vals = tuple(
            _prob(f"goals.priority_chain[{i}][{j}]", x)
            for j, x in enumerate(_list(f"goals.priority_chain[{i}]", row, 3))
        )
        if abs(sum(vals) - 1.0) > 1e-9:
            raise ModelError(f"goals.priority_chain[{i}]", list(row), "row must sum to 1")
        chain.append(vals)
    for i in (1, 2):
        if chain[i][0] != 0.0:
            raise ModelError(
                f"goals.priority_chain[{i}][0]", chain[i][0], "an open goal is closed only by achievement: must be 0"
            )

    c = _table(top["central"], "central", _CENTRAL)
    zeta = tuple(_num(f"central.zeta[{j}]", x, lo=0) for j, x in enumerate(_list("central.zeta", c["zeta"], k)))
    h1 = tuple(_num(f"central.h1[{i}]", x, lo=0) for i, x in enumerate(_list("central.h1", c["h1"], 3)))
    h2 = tuple(_num(f"central.h2[{i}]", x, lo=0) for i, x in enumerate(_list("central.h2", c["h2"], 3)))
    h3 = _num("central.h3", c["h3"], lo=0)
    return_prob = _prob("central.return_prob", c["return_prob"])
    if return_prob == 0.0:
        raise ModelError("central.return_prob", c["return_prob"], "must be > 0 (an unavailable UAV must come back)")
    switch_cost = _num("central.switch_cost", c["switch_cost"], lo=0)
    achieved_cost = _num("central.achieved_cost", c["achieved_cost"], lo=0)
    return Model(
        name=name,
        profile=profile,
        k=k,
        q=q,
        z=z,
        gamma=gamma,
        threshold=threshold,
        uav=UavParams(eta, delta, goal_region, base_region, search_cost, base_cost, idle_cost, fault_cost),  # type: ignore[arg-type]
        faults=faults,
        goals=GoalParams(achieve, tuple(chain)),  # type: ignore[arg-type]
        central=CentralParams(zeta, h1, h2, h3, return_prob, switch_cost, achieved_cost),  # type: ignore[arg-type]
    )


def _preset_dict(name: str) -> dict[str, Any]:
    text = resources.files("policies").joinpath("presets", f"{name}.toml").read_text(encoding="utf-8")
    return tomllib.loads(text)


def preset(name: str, profile: str | None = None) -> Model:
    """A built-in model: `paper` (Table 2) or `tiny` (k=2, q=3, z=2, for explicit cross-checks), in its
    file's profile (operation) or the one named."""
    if name not in PRESETS:
        raise ModelError("preset", name, f"unknown preset (choose from {', '.join(PRESETS)})")
    model = model_from_dict(_preset_dict(name))
    return model if profile is None else with_profile(model, profile)


def with_profile(model: Model, profile: str) -> Model:
    """The model with a profile's fields (PROFILE_FIELDS) set; everything else unchanged."""
    if profile not in PROFILES:
        raise ModelError("profile", profile, f"unknown profile (choose from {', '.join(PROFILES)})")
    return model_from_dict(_merge(model.to_dict(), PROFILE_FIELDS[profile]))


def load_model(path: str | Path) -> Model:
    """Load and validate a model TOML file (a `.json` file with the same layout is accepted too)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ModelError("file", str(p), f"cannot read: {exc.strerror or exc}") from None
    try:
        data = json.loads(text) if p.suffix == ".json" else tomllib.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise ModelError("file", str(p), f"not valid {'JSON' if p.suffix == '.json' else 'TOML'}: {exc}") from None
    if "name" not in data:
        data["name"] = p.stem
    return model_from_dict(data)
