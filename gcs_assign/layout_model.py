"""Missions of any size: write a generated grid mission, and turn a loaded Mission into the model's layout.

`mission_text` is what `gcs-assign mission new` writes; `mission_layout` / `mission_model` are the adapter
`gcs-assign solve --mission F.toml` needs (the model derived from the mission's geometry, policies.layout).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from gcs_assign.mission import Mission, load_mission
from policies.config import Model
from policies.layout import Layout, default_priorities, grid_layout, layout_dict, layout_model

PAPER_ORIGIN = (-35.363261, 149.165230)  # ArduPilot SITL's default home, as the built-in paper mission
PRIORITY_NAMES = {1: "low", 2: "high"}
MAX_GRID = 100  # rows and cols per side (gcs_assign.mission's limit)


class LayoutError(ValueError):
    """A generated-mission request that cannot make a valid mission (one line naming the option)."""


@dataclass(frozen=True)
class GridSpec:
    """What `mission new` was asked for."""

    vehicles: int
    goals: int
    rows: int
    cols: int
    cell_m: float = 250.0
    origin: tuple[float, float] = PAPER_ORIGIN

    def check(self) -> None:
        """Raise LayoutError naming the first option out of range."""
        if not 1 <= self.vehicles <= 255:
            raise LayoutError(f"--vehicles {self.vehicles}: must be in 1..255 (MAVLink sysids)")
        for name, v in (("--rows", self.rows), ("--cols", self.cols)):
            if not 1 <= v <= MAX_GRID:
                raise LayoutError(f"{name} {v}: must be in 1..{MAX_GRID}")
        q = self.rows * self.cols
        if not 1 <= self.goals <= q - 1:
            raise LayoutError(f"--goals {self.goals}: must be in 1..{q - 1} (one region per goal, the base apart)")
        if not 0 < self.cell_m <= 100000:
            raise LayoutError(f"--cell-m {self.cell_m:g}: must be in (0, 100000] metres")
        lat, lon = self.origin
        if not (-89 <= lat <= 89 and -180 <= lon <= 180):
            raise LayoutError(f"--origin {lat:g},{lon:g}: latitude must be in -89..89, longitude in -180..180")


def parse_origin(text: str) -> tuple[float, float]:
    """'LAT,LON' in degrees -> (lat, lon); LayoutError on anything else."""
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        return float(parts[0]), float(parts[1])
    except ValueError:
        raise LayoutError(f"--origin {text!r}: expected LAT,LON in degrees, e.g. -35.363261,149.165230") from None


def _toml_list(values: list[float]) -> str:
    return "[" + ", ".join(repr(v) for v in values) + "]"


def model_text(model_data: dict, comment: str) -> str:
    """A model TOML file from the mapping policies.layout.layout_dict returns (every field written)."""
    lines = [f"# {comment}", f'name = "{model_data["name"]}"', f'profile = "{model_data["profile"]}"']
    for key in ("k", "q", "z"):
        lines.append(f"{key} = {int(model_data[key])}")
    lines += [f"gamma = {model_data['gamma']!r}", f"threshold = {model_data['threshold']!r}"]
    for section in ("uav", "faults", "goals", "central"):
        lines += ["", f"[{section}]"]
        for key, val in model_data[section].items():
            if isinstance(val, list) and val and isinstance(val[0], list):
                rows = ",\n".join("  " + _toml_list(r) for r in val)
                lines.append(f"{key} = [\n{rows},\n]")
            elif isinstance(val, list):
                lines.append(f"{key} = {_toml_list(val)}")
            else:
                lines.append(f"{key} = {val!r}")
    return "\n".join(lines) + "\n"


def mission_text(spec: GridSpec, name: str, model_file: str) -> str:
    """The mission TOML of a generated grid layout (base in region 1, the south-west corner; goals spread,
    priorities high then low; vehicles with the paper mission's defaults)."""
    spec.check()
    layout = grid_layout(spec.vehicles, spec.goals, spec.rows, spec.cols, spec.cell_m)
    prios = default_priorities(spec.goals)
    out = [
        f"# gcs-assign generated mission: {spec.vehicles} UAVs, {spec.goals} goals, "
        f"{spec.rows} x {spec.cols} cells of {spec.cell_m:g} m",
        "# (gcs-assign mission new; regions row-major from the south-west corner, base in region 1).",
        f'name = "{name}"',
        "",
        "[area]",
        f"origin_lat = {spec.origin[0]!r}",
        f"origin_lon = {spec.origin[1]!r}",
        "",
        "[area.grid]",
        f"rows = {spec.rows}",
        f"cols = {spec.cols}",
        f"cell_m = {float(spec.cell_m)!r}",
        "",
        "[base]",
        "east_m = 0.0",
        "north_m = 0.0",
        "region = 1",
    ]
    for j, (region, prio) in enumerate(zip(layout.goal_regions, prios, strict=True)):
        out += ["", "[[goals]]", f"id = {j + 1}", f"region = {region}", f'priority = "{PRIORITY_NAMES[prio]}"']
    out += [
        "",
        "[model]",
        f'model_file = "{model_file}"',
        "",
        "[link]",
        "heartbeat_timeout_s = 3.5",
        "camera_timeout_s = 5.0",
        "",
        "[vehicle_defaults]",
        "capacity_mah = 5000.0",
        "voltage_nominal = 14.8",
        "cells = 4",
        "internal_resistance_ohm = 0.02",
        "p_m_w = 280.0",
        "p_p_w = 8.0",
        "p_e_w = 7.0",
        "cruise_speed_mps = 10.0",
        "reserve = 0.2",
        "altitude_m = 30.0",
        "spacing_m = 50.0",
    ]
    for i in range(spec.vehicles):
        out += ["", "[[vehicles]]", f"sysid = {i + 1}", f'name = "uav{i + 1}"']
    return "\n".join(out) + "\n"


def write_mission(spec: GridSpec, out: Path) -> tuple[Path, Path]:
    """Write the mission F.toml and its derived model F.model.toml beside it; returns both paths.

    The mission is re-read with gcs_assign.mission.load_mission before returning (a generated file that
    does not load is a bug, never written silently)."""
    name = out.stem
    model_path = out.with_name(f"{out.stem}.model.toml")
    text = mission_text(spec, name, model_path.name)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    mission = load_mission(out)
    data = layout_dict(mission_layout(mission), name)
    model_path.write_text(
        model_text(data, f"model derived from {out.name} by policies.layout (docs/teams.md)"), encoding="utf-8"
    )
    return out, model_path


def mission_layout(mission: Mission) -> Layout:
    """The model's view of a mission: region centroids, base region, goal regions, number of vehicles."""
    cents = tuple((float(r.centroid[0]), float(r.centroid[1])) for r in mission.area.regions)
    return Layout(cents, mission.base.region, tuple(g.region for g in mission.goals), mission.z)


def mission_model(mission: Mission) -> Model:
    """The model of a mission's geometry (policies.layout: search costs from the region centroids)."""
    return layout_model(mission_layout(mission), mission.name)


def load_mission_model(path: str | Path) -> Model:
    """`solve --mission F.toml`: load the mission and derive its model (MissionError / ModelError on bad input)."""
    return mission_model(load_mission(path))


def demo_grid(k: int) -> tuple[int, int]:
    """A small grid for a generated demo with k goals: 2 x 4 (the paper's) up to k = 5, then 3 x 3 cells
    per extra row pair; the level-1 model has 18 * 2^k * 3^k * q * (k + 1) states."""
    return (2, 4) if k <= 5 else (3, 3)


def team_policy(mission: Mission, cache: Path | None = None) -> object:
    """The station's policy look-up (gcs_assign.decide.PolicyLookup) for a team of any size: the mission's
    artifact from `cache` (default: the station's cache), solved there if absent (gcs_assign.provision).
    Beyond the exact level 2 that is a team artifact: level 1 exact, the central level by multiagent rollout
    (policies.artifacts.TeamPolicies)."""
    from gcs_assign.provision import obtain_policies

    if cache is None:
        return obtain_policies(mission)
    return obtain_policies(mission, progress=None, say=lambda _s: None, cache=cache)


def demo_team(vehicles: int, goals: int, out_dir: Path) -> tuple[Path, object]:
    """What `gcs-assign demo --vehicles Z --goals K` needs: a generated mission in out_dir (demo_grid) and
    its station policy (team_policy, level 1 cached in out_dir)."""
    rows, cols = demo_grid(goals)
    mission_path, _ = write_mission(GridSpec(vehicles, goals, rows, cols), out_dir / f"team-{vehicles}x{goals}.toml")
    return mission_path, team_policy(load_mission(mission_path), out_dir)
