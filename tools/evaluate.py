#!/usr/bin/env python3
"""Monte-Carlo evaluation of the MDP policy against baselines (issue 7): model-level simulator, a battery
drain stress test, a sensitivity grid over the uncertain parameters and, optionally, the MAVLink closed
loop with the mock fleet (random faults on). Writes docs/evaluation.md and docs/img/evaluation*.png.

    python tools/evaluate.py [--policies DIR] [--episodes 1000] [--epochs 200] [--sens-episodes 300]
                             [--no-sensitivity] [--mavlink-episodes 0] [--speed 25]

Without --mavlink-episodes (default 0) the MAVLink section of an existing docs/evaluation.md is kept as it
is; with N > 0 only that section is recomputed when --mavlink-only is given.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gcs_assign.commands.simulate import load  # noqa: E402
from policies.artifacts import ArtifactError, Policies, load_policies, solve_to_dir  # noqa: E402
from policies.baselines import Greedy, Hungarian, StationPolicy, battery_blind, fault_blind, myopic  # noqa: E402
from policies.config import Model, model_from_dict  # noqa: E402
from policies.simulate import CASES, BatchPolicy, MdpPolicy, Trace, case_world, central_h_table, run_batch  # noqa: E402
from policies.uav import fault_classes  # noqa: E402

ORDER = ("MDP", "greedy", "Hungarian", "MDP fault-blind", "MDP battery-blind")
NOFAULT = "MDP fault-blind, solved expecting no faults"  # fault-blind inputs, level 1 and 2 solved with no faults
ABLATION = "MDP, paper profile"  # both levels solved in the paper profile (docs/model.md section 4, "Profiles")
Z95 = 1.959963984540054
MAV_BEGIN, MAV_END = "<!-- mavlink:begin -->", "<!-- mavlink:end -->"


def policies_for(pol: Policies) -> list[BatchPolicy]:
    """The MDP and the four baselines, in report order."""
    return [MdpPolicy(pol), Greedy(pol.model), Hungarian(pol), fault_blind(pol), battery_blind(pol)]


# ------------------------------------------------------------------------------------------- metrics


def episode_metrics(tr: Trace) -> dict[str, np.ndarray]:
    """Per-episode metrics of a trace (definitions in docs/evaluation.md, 'Metrics')."""
    t = tr.epochs
    high = (tr.goals == 2).any(axis=2)  # (N, T+1)
    open_ = (tr.goals > 0).any(axis=2)
    t_high = np.where((~high).any(axis=1), np.argmax(~high, axis=1), t)
    t_all = np.where((~open_).any(axis=1), np.argmax(~open_, axis=1), t)
    cls = fault_classes()[tr.fault.astype(np.int64) - 1]
    sent = tr.available & (tr.assignment > 0)
    j = np.maximum(tr.assignment.astype(np.int64) - 1, 0)
    r = np.take_along_axis(tr.ranges, j[..., None], axis=3)[..., 0]
    achieved = ((tr.goals[:, :-1] > 0) & (tr.goals[:, 1:] == 0)).sum(axis=(1, 2))
    return {
        "cost": tr.discounted_cost(),
        "t_high": t_high.astype(np.float64),
        "t_high_censored": (~(~high).any(axis=1)).astype(np.float64),
        "t_all": t_all.astype(np.float64),
        "faulty": (sent & (cls > 0)).sum(axis=(1, 2)).astype(np.float64),
        "severe": (sent & (cls == 2)).sum(axis=(1, 2)).astype(np.float64),
        "depletions": (sent & (r == 0)).sum(axis=(1, 2)).astype(np.float64),
        "achieved": achieved.astype(np.float64),
    }


def ci(x: np.ndarray) -> tuple[float, float]:
    """Mean and the half-width of its 95 % interval with the t quantile (n - 1 degrees of freedom)."""
    from scipy import stats

    x = np.asarray(x, dtype=np.float64)
    if len(x) < 2:
        return float(x.mean()) if len(x) else math.nan, math.nan
    tq = float(stats.t.ppf(0.975, len(x) - 1))
    return float(x.mean()), float(tq * x.std(ddof=1) / math.sqrt(len(x)))


def fmt_ci(x: np.ndarray, digits: int = 1) -> str:
    """'mean ± half-width'."""
    m, h = ci(x)
    if math.isnan(h):
        return f"{m:.{digits}f}"
    return f"{m:,.{digits}f} ± {h:,.{digits}f}"


@dataclass
class Result:
    """Per policy and case, the per-episode metric arrays (same seeds for every policy)."""

    metrics: dict[str, dict[int, dict[str, np.ndarray]]]
    episodes: int
    epochs: int

    def pooled(self, policy: str) -> dict[str, np.ndarray]:
        """The metrics of all cases concatenated (case order 1, 2, 3)."""
        per = self.metrics[policy]
        return {k: np.concatenate([per[c][k] for c in sorted(per)]) for k in per[min(per)]}


def evaluate(
    ref: Policies,
    policies: list[BatchPolicy],
    episodes: int,
    epochs: int,
    range_loss: float = 0.0,
    seed0: int = 0,
) -> Result:
    """Run every policy from every Table 3 case on the same seeds seed0..seed0+episodes-1."""
    seeds = np.arange(seed0, seed0 + episodes)
    out: dict[str, dict[int, dict[str, np.ndarray]]] = {}
    for p in policies:
        out[p.name] = {}
        for case in CASES:
            tr = run_batch(ref, p, case_world(ref.model, case), seeds, epochs, range_loss=range_loss)
            out[p.name][case] = episode_metrics(tr)
    return Result(out, episodes, epochs)


# ------------------------------------------------------------------------------------------- tables


def ablation_model() -> Model:
    """The paper profile of the model: Table 2's f(f, r) as printed, no switching cost, achieved goals allowed."""
    from policies.config import preset

    return preset("paper", "paper")


def nofault_model() -> Model:
    """The paper model with Pr(f' in 2..4 | f = 1) = 0: no fault ever arises from a healthy UAV."""
    return model_from_dict({"base": "paper", "name": "paper-no-faults", "faults": {"healthy_to_partial": 0.0}})


MYOPIC = "MDP myopic (gamma = 0)"  # the central level with gamma = 0 on the same bids (issue 13)
EXTRA = (MYOPIC, NOFAULT, ABLATION)


def main_table(res: Result, names: tuple[str, ...] = (*ORDER, *EXTRA)) -> list[str]:
    """The pooled comparison table (all cases)."""
    head = (
        "| policy | discounted cost (eq. 21) | Δ cost vs MDP (paired) | epochs to all high goals | censored | "
        "epochs to all goals | faulty UAV given a goal (severe) | depletions | goals achieved |"
    )
    rows = [head, "|---|---|---|---|---|---|---|---|---|"]
    base = res.pooled("MDP")
    for name in names:
        if name not in res.metrics:
            continue
        m = res.pooled(name)
        d = m["cost"] - base["cost"]
        delta = "-" if name == "MDP" else fmt_ci(d)
        rows.append(
            f"| {name} | {fmt_ci(m['cost'])} | {delta} | {fmt_ci(m['t_high'], 2)} | "
            f"{100 * m['t_high_censored'].mean():.1f} % | {fmt_ci(m['t_all'], 2)} | {fmt_ci(m['faulty'], 2)} "
            f"({fmt_ci(m['severe'], 2)}) | {fmt_ci(m['depletions'], 2)} | {fmt_ci(m['achieved'], 1)} |"
        )
    return rows


def case_table(res: Result, names: tuple[str, ...] = (*ORDER, *EXTRA)) -> list[str]:
    """Per case: discounted cost and epochs to all high-priority goals."""
    head = "| policy | " + " | ".join(f"case {c}: cost / epochs to high goals" for c in CASES) + " |"
    rows = [head, "|---|" + "---|" * len(CASES)]
    for name in names:
        if name not in res.metrics:
            continue
        cells = []
        for c in CASES:
            m = res.metrics[name][c]
            cells.append(f"{fmt_ci(m['cost'], 0)} / {fmt_ci(m['t_high'], 2)}")
        rows.append(f"| {name} | " + " | ".join(cells) + " |")
    return rows


def verdict(d: np.ndarray) -> str:
    """'lower' / 'higher' / 'no significant difference' for a paired difference (baseline - MDP)."""
    m, h = ci(d)
    if m - h > 0:
        return f"costs more than the MDP by {m:,.0f} ± {h:,.0f}"
    if m + h < 0:
        return f"costs less than the MDP by {-m:,.0f} ± {h:,.0f}"
    return f"is not significantly different from the MDP ({m:+,.0f} ± {h:,.0f})"


def findings(res: Result, label: str) -> list[str]:
    """One bullet per baseline with the paired verdict on the discounted cost."""
    base = res.pooled("MDP")
    out = []
    for name in (*ORDER[1:], *EXTRA):
        if name in res.metrics:
            out.append(f"* {label}: {name} {verdict(res.pooled(name)['cost'] - base['cost'])}.")
    return out


# ------------------------------------------------------------------------------------------- plots


def plot_main(results: dict[str, Result], path: Path) -> None:
    """Bars with 95 % CIs: the four metrics per policy and case, one row per setting."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = [
        ("cost", "discounted cost (eq. 21)"),
        ("t_high", "epochs to all high goals"),
        ("faulty", "faulty UAV given a goal / episode"),
        ("depletions", "depletions / episode"),
    ]
    fig, axes = plt.subplots(len(results), len(metrics), figsize=(16, 3.6 * len(results)), squeeze=False)
    width = 0.8 / len(CASES)
    for r, (label, res) in enumerate(results.items()):
        names = [n for n in ORDER if n in res.metrics]
        x = np.arange(len(names))
        for c_i, case in enumerate(CASES):
            for col, (key, title) in enumerate(metrics):
                ax = axes[r, col]
                means, errs = zip(*(ci(res.metrics[n][case][key]) for n in names), strict=True)
                ax.bar(x + (c_i - 1) * width, means, width, yerr=errs, capsize=2, label=f"case {case}")
                ax.set_title(f"{title}\n({label})", fontsize=9)
                ax.set_xticks(x, [n.replace("MDP ", "").replace("-blind", "-\nblind") for n in names], fontsize=8)
                ax.grid(axis="y", alpha=0.3)
        axes[r, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_sensitivity(grid: list[dict[str, Any]], fault_values: list[float], ach_values: list[tuple[float, float]],
                     path: Path) -> None:  # fmt: skip
    """Heatmaps of the cost difference (baseline - MDP) over the grid, one per baseline."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n in (*ORDER[1:], "MDP (paper parameters)") if n in grid[0]["delta"]]
    fig, axes = plt.subplots(1, len(names), figsize=(3.6 * len(names), 3.4), squeeze=False)
    for a, name in enumerate(names):
        ax = axes[0, a]
        mat = np.zeros((len(fault_values), len(ach_values)))
        for cell in grid:
            mat[cell["fi"], cell["ai"]] = cell["delta"][name][0]
        lim = max(1.0, float(np.abs(mat).max()))
        im = ax.imshow(mat, cmap="RdBu", vmin=-lim, vmax=lim, origin="lower")
        for i in range(mat.shape[0]):
            for j in range(mat.shape[1]):
                ax.text(j, i, f"{mat[i, j]:,.0f}", ha="center", va="center", fontsize=8)
        ax.set_xticks(range(len(ach_values)), [f"{h:g}/{p:g}" for h, p in ach_values], fontsize=8)
        ax.set_yticks(range(len(fault_values)), [f"{f:g}" for f in fault_values], fontsize=8)
        ax.set_xlabel("achieve healthy/partial")
        if a == 0:
            ax.set_ylabel("Pr(healthy -> partial fault)")
        ax.set_title(f"{name} - MDP\n(discounted cost; > 0: MDP better)", fontsize=9)
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# ------------------------------------------------------------------------------------------- sensitivity


def solved(model: Model, say: Callable[[str], None]) -> Policies:
    """The solved policies of a model from the station's cache (solved there if missing)."""
    from gcs_assign.provision import cache_dir

    target = cache_dir() / model.hash
    if (target / "manifest.json").exists():
        with contextlib.suppress(ArtifactError):
            return load_policies(target, expect_hash=model.hash)
    say(f"  solving variant {model.name} ({model.hash[:12]})")
    tmp = target.with_name(target.name + f".tmp{os.getpid()}")
    solve_to_dir(model, tmp)
    with contextlib.suppress(OSError):
        os.replace(tmp, target)
    return load_policies(target if target.exists() else tmp, expect_hash=model.hash)


FAULT_GRID = [0.02, 0.1, 0.3]
ACH_GRID = [(0.6, 0.1), (0.9, 0.2), (0.9, 0.6)]


def sensitivity(paper: Policies, episodes: int, epochs: int, say: Callable[[str], None]) -> list[dict[str, Any]]:
    """The model-level comparison over the grid (healthy_to_partial x achieve (healthy, partial))."""
    grid = []
    for fi, hp in enumerate(FAULT_GRID):
        for ai, (ah, ap) in enumerate(ACH_GRID):
            m = model_from_dict(
                {
                    "base": "paper",
                    "name": f"paper-f{hp:g}-a{ah:g}-{ap:g}",
                    "faults": {"healthy_to_partial": hp},
                    "goals": {"achieve": [ah, ap, 0.0]},
                }
            )
            pol = solved(m, say)
            pols = [*policies_for(pol), MdpPolicy(paper, "MDP (paper parameters)")]
            res = evaluate(pol, pols, episodes, epochs)
            base = res.pooled("MDP")
            cell = {
                "fi": fi,
                "ai": ai,
                "healthy_to_partial": hp,
                "achieve": (ah, ap),
                "mdp_cost": ci(base["cost"]),
                "mdp_t_high": ci(base["t_high"]),
                "delta": {n: ci(res.pooled(n)["cost"] - base["cost"]) for n in res.metrics if n != "MDP"},
                "t_high": {n: ci(res.pooled(n)["t_high"]) for n in res.metrics},
            }
            grid.append(cell)
            say(f"  grid {hp:g} x {ah:g}/{ap:g}: MDP {cell['mdp_cost'][0]:,.0f}")
    return grid


def sens_table(grid: list[dict[str, Any]]) -> list[str]:
    """The grid as a markdown table: MDP cost and each baseline's paired difference."""
    names = [n for n in (*ORDER[1:], "MDP (paper parameters)") if n in grid[0]["delta"]]
    head = "| Pr(f: 1 -> 2..4) | achieve healthy / partial | MDP cost | "
    head += " | ".join(f"{n} - MDP" for n in names) + " |"
    rows = [head, "|---|---|---|" + "---|" * len(names)]
    for c in grid:
        cells = []
        for n in names:
            m, h = c["delta"][n]
            star = "**" if abs(m) > h else ""
            cells.append(f"{star}{m:+,.0f} ± {h:,.0f}{star}")
        rows.append(
            f"| {c['healthy_to_partial']:g} | {c['achieve'][0]:g} / {c['achieve'][1]:g} | "
            f"{c['mdp_cost'][0]:,.0f} ± {c['mdp_cost'][1]:,.0f} | " + " | ".join(cells) + " |"
        )
    return rows


# ------------------------------------------------------------------------------------------- MAVLink


RANDOM_FAULTS = {"motor_degraded": 1.5, "camera_dead": 1.0, "compass_failed": 1.0, "gps_lost": 0.5}


def scenario_files(tmp: Path) -> dict[int, Path]:
    """The mock's Table 3 cases with random faults on (docs/mavlink.md section 13)."""
    out = {}
    rates = ", ".join(f"{k} = {v}" for k, v in RANDOM_FAULTS.items())
    for case in CASES:
        p = tmp / f"case{case}_random_faults.toml"
        p.write_text(
            f'extends = "case{case}"\nname = "case{case}-random-faults"\n\n[random_faults]\n'
            f"rates_per_hour = {{ {rates} }}\nredundant = false\nairborne_only = true\n",
            encoding="utf-8",
        )
        out[case] = p
    return out


@contextlib.contextmanager
def station_policy(policy: Any) -> Iterator[None]:
    """Make the station use `policy` (monkeypatches gcs_assign.provision.obtain_policies)."""
    import gcs_assign.provision as prov

    old = prov.obtain_policies
    prov.obtain_policies = lambda mission, policies_dir=None, **kw: policy  # type: ignore[assignment]
    try:
        yield
    finally:
        prov.obtain_policies = old  # type: ignore[assignment]


BATTERY_RE = re.compile(r"^uav(\d+): Battery \d+ is (low|critical)")


EPOCH_S = 25.0  # one decision epoch in simulated seconds: a 250 m cell at 10 m/s (docs/mavlink.md section 13)


def station_metrics(st: Any, ref: Policies) -> dict[str, float]:
    """Metrics of one finished station run (definitions in docs/evaluation.md, 'MAVLink').

    The eq. 21 cost of each decision's central state holds until the next decision (the last one until the
    run ends) and is discounted in simulated time, gamma^(t / EPOCH_S): the station's epochs are events, so
    a per-decision discount would reward policies that cause more decisions."""
    from gcs_assign.decide import commitment_of

    m = ref.model
    h_tab = central_h_table(m, ref.bids)
    lg = -math.log(m.gamma)
    cost = 0.0
    faulty = severe = 0
    t_high = None
    prev = (0,) * m.z
    times = [*st.decision_sim, max(st.sim_time, st.decision_sim[-1] if st.decision_sim else 0.0)]
    t0 = times[0] if st.decision_sim else 0.0
    for e, d in enumerate(st.decisions):
        eff = [a if u.available else 0 for a, u in zip(d.assignment, d.uavs, strict=True)]
        if t_high is None and 2 not in d.goals:
            t_high = times[e]
        j_cost = sum(m.central.zeta[j] * g * math.exp(g) for j, g in enumerate(d.goals))
        for i, u in enumerate(d.uavs):
            c = commitment_of(prev, d.goals, i)
            v = ref.uav_values(u.fault, u.range_flags, d.goals, u.location, c)
            p = ref.preference(v, c, d.goals)
            phi = m.fault_class(u.fault)
            d_c = int(u.available and p != m.k + 1)  # the central state's availability (away charging)
            gi = sum(g * 3 ** (m.k - 1 - j) for j, g in enumerate(d.goals))
            j_cost += float(h_tab[eff[i], gi, prev[i], d_c * 18 + u.fault - 1])  # eq. 21 H of the tied model
            if u.available and eff[i] > 0 and u.fault != 1:
                faulty += 1
                severe += int(phi == 2)
        a, b = (times[e] - t0) / EPOCH_S, (times[e + 1] - t0) / EPOCH_S
        cost += j_cost * (math.exp(-lg * a) - math.exp(-lg * b)) / lg
        prev = tuple(eff)
    if t_high is None and 2 not in st.goals.priorities:
        t_high = st.sim_time
    depl = sum(1 for ev in st.events if BATTERY_RE.match(ev["text"]))
    lost = sum(1 for ev in st.events if "vehicle lost" in ev["text"])
    return {
        "cost": cost,
        "t_high_s": t_high - t0 if t_high is not None else math.nan,
        "done": float(st.all_goals_achieved()),
        "faulty": float(faulty),
        "severe": float(severe),
        "depletions": float(depl),
        "lost": float(lost),
        "decisions": float(len(st.decisions)),
        "sim_s": float(st.sim_time),
    }


MAV_POLICIES = ("MDP", "greedy", "Hungarian")  # issue 13: the MAVLink loop compares these


def mavlink_eval(pol: Policies, episodes: int, speed: float, max_wall: float, say: Callable[[str], None],
                 save: Path | None = None) -> dict[str, list[dict[str, float]]]:  # fmt: skip
    """`episodes` runs per policy of the station + mock fleet (case i % 3 + 1, mock seed i); every finished
    episode is appended to `save` (JSON lines) so a run cut short keeps its data."""
    import argparse as ap
    import json

    from gcs_assign.commands.demo import execute

    out: dict[str, list[dict[str, float]]] = {}
    with tempfile.TemporaryDirectory(prefix="gcs-eval-") as tmpd:
        tmp = Path(tmpd)
        scen = scenario_files(tmp)
        for p in [q for q in policies_for(pol) if q.name in MAV_POLICIES]:
            station_pol = pol if p.name == "MDP" else StationPolicy(p, pol.model)
            out[p.name] = []
            for i in range(episodes):
                case = i % 3 + 1
                args = ap.Namespace(
                    case=case, speed=speed, rrd=str(tmp / f"{i}.rrd"), json=True, policies=None,
                    max_sim_s=2400.0, max_wall_s=max_wall, seed=i, scenario=str(scen[case]), mission=None,
                    mock_arg=[], mock_out=[], journal=None,
                )  # fmt: skip
                t0 = time.monotonic()
                with station_policy(station_pol):
                    _, st = execute(args)
                met = station_metrics(st, pol)
                met["case"] = float(case)
                met["wall_s"] = time.monotonic() - t0
                out[p.name].append(met)
                if save is not None:
                    with open(save, "a", encoding="utf-8") as fh:
                        fh.write(json.dumps({"policy": p.name, "episode": i, **met}) + "\n")
                say(
                    f"  mavlink {p.name} episode {i} (case {case}): done {bool(met['done'])}, "
                    f"{met['decisions']:.0f} decisions, {met['sim_s']:.0f} s sim, {met['wall_s']:.0f} s wall"
                )
                with contextlib.suppress(OSError):
                    os.remove(tmp / f"{i}.rrd")
    return out


def mavlink_section(res: dict[str, list[dict[str, float]]], episodes: int, speed: float) -> list[str]:
    """The MAVLink results as markdown (between the section markers)."""
    rates = ", ".join(f"{k} {v:g}" for k, v in RANDOM_FAULTS.items())
    rows = [
        MAV_BEGIN,
        f"{episodes} episodes per policy (episode i: Table 3 case i mod 3 + 1, mock seed i), mock speed {speed:g}, "
        f"random faults per vehicle and simulated hour: {rates} (airborne only, not redundant). The baselines drive "
        "the station through `policies.baselines.StationPolicy` (the station's policy look-up interface). A run "
        "ends one decision after all goals are achieved, or at 2,400 s simulated / the wall bound.",
        "",
        "Metrics: *discounted cost* - the eq. 21 cost of each decision's central state (true goals, the "
        "station's fault index and availability, the MDP's preference from the decision's level-1 inputs, the "
        "assignment the station applied) held until the next decision and discounted in simulated time, "
        f"gamma^(t / {EPOCH_S:g} s) (one epoch = a 250 m cell at 10 m/s); integrated over each run, so a run cut "
        "at the bound is under-counted. *Sim s to all high goals*: from the first decision to the first one with "
        "no high goal. *Faulty UAV given a goal*: decisions that leave an available UAV with fault index > 1 on "
        "a goal. *Battery failsafes*: the mock's 'Battery 1 is low' (SOC <= 20 %, RTL) and 'is critical' "
        "(<= 10 %, LAND) messages, each a depletion; *vehicles lost*: SOC 0.",
        "",
        "| policy | discounted cost (eq. 21, in time) | Δ cost vs MDP (same case and mock seed) | sim s to all high "
        "goals | all goals achieved | faulty UAV given a goal (severe) | battery failsafes | vehicles lost | "
        "decisions |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    base = np.array([r["cost"] for r in res.get("MDP", [])])
    for name in ORDER:
        if name not in res or not res[name]:
            continue
        col = {k: np.array([r[k] for r in res[name]]) for k in res[name][0]}
        delta = "-" if name == "MDP" or len(base) != len(col["cost"]) else fmt_ci(col["cost"] - base, 0)
        th = col["t_high_s"][~np.isnan(col["t_high_s"])]
        th_s = fmt_ci(th, 0) + ("" if len(th) == len(col["t_high_s"]) else f" ({len(col['t_high_s']) - len(th)} never)")
        rows.append(
            f"| {name} | {fmt_ci(col['cost'], 0)} | {delta} | {th_s} | {int(col['done'].sum())}/{len(col['done'])} | "
            f"{fmt_ci(col['faulty'], 1)} ({fmt_ci(col['severe'], 1)}) | {fmt_ci(col['depletions'], 1)} | "
            f"{int(col['lost'].sum())} | {fmt_ci(col['decisions'], 1)} |"
        )
    means = sorted((float(np.mean([r["cost"] for r in res[n]])), n) for n in ORDER if res.get(n))
    sig = []
    for n in ORDER[1:]:
        if res.get(n) and len(res[n]) == len(base):
            m, h = ci(np.array([r["cost"] for r in res[n]]) - base)
            if abs(m) > h:
                sig.append(f"{n} {m:+,.0f} ± {h:,.0f}")
    rows += [
        "",
        "Ranking by mean discounted cost: "
        + " < ".join(f"{n} ({m:,.0f})" for m, n in means)
        + ". "
        + (
            ("Paired differences vs the MDP that exclude 0: " + "; ".join(sig) + ".")
            if sig
            else "None of the paired differences vs the MDP excludes 0 at 95 %."
        ),
        "",
        "Intervals use the t quantile with n - 1 degrees of freedom. The pairing is loose (the mock's random "
        "faults arrive in flight time, which differs between policies): read the MAVLink rows as a check of the "
        "model-level ranking in the real loop (telemetry, event-based epochs, sweeps of finite duration, real "
        "battery drain).",
        MAV_END,
    ]
    return rows


# ------------------------------------------------------------------------------------------- page


def page(res_model: Result, res_drain: Result, drain: float, grid: list[dict[str, Any]] | None, sens_episodes: int,
         mav: list[str], pol: Policies, img_rel: str) -> str:  # fmt: skip
    """The whole docs/evaluation.md."""
    from policies.trends import uav_trends

    checks = {c["statement"]: c for c in uav_trends(pol)["checks"]}
    charge_share = checks["healthy, open goals, none in reach -> charge"]["share"] or 0.0
    m = pol.model
    t = res_model.epochs
    tail = m.gamma**t / (1 - m.gamma)
    lines = [
        "# Evaluation: the MDP policy against baselines",
        "",
        f"Generated by `python tools/evaluate.py` (model {m.name}, hash {m.hash[:12]}); do not edit by hand. "
        "The paper's claims are qualitative; these are measured.",
        "",
        "## Setup",
        "",
        "**Simulator** (`policies/simulate.py`, the model-level closed loop of `gcs-assign simulate`): each epoch "
        "every UAV's bids (eq. 18) and preference are computed from its level-1 state, the policy assigns, and the "
        "next state is sampled from the model's probabilities: faults from the 18 x 18 fault matrix, goal "
        "achievement 0.9 / 0.2 / 0 by fault class when the UAV is in range, the exogenous priority chain, a UAV "
        "that leaves for service or charging back with 0.5 per epoch, repaired or charged "
        "([model.md](model.md) sections 3-4). "
        f"Episodes start from the three Table 3 cases, {res_model.episodes:,} per case and policy "
        f"({3 * res_model.episodes:,} per policy), horizon T = {t} epochs. Episode seed s "
        "(`numpy.random.default_rng(s)`, s = 0, 1, ...) draws a fixed block of uniforms per epoch, so every "
        "policy meets the same random numbers (common random numbers): differences are paired.",
        "",
        "**Policies** (`policies/baselines.py`; each also drives the MAVLink station through `StationPolicy`):",
        "",
        "* *MDP*: the solved two-level policy (bids eq. 18, central policy eq. 12).",
        "* *greedy*: each free (available) healthy UAV to the highest-priority open goal it can reach (r_j = 1), "
        "nearest first (Table 2's search cost hbar(d_j, l) from its region), resolved jointly pair by pair; "
        "a faulty UAV prefers service and a healthy one with goals open but none in reach prefers charging "
        "(an unassigned UAV preferring either leaves for the base).",
        "* *Hungarian*: `scipy.optimize.linear_sum_assignment` maximising the sum of the level-1 bids over UAVs "
        "and open goals, each UAV with a private no-task column worth its best non-goal bid; preferences as the "
        "MDP's.",
        "* *MDP fault-blind*: the same solved policies with every UAV treated as healthy (fault 1) in both "
        "levels' inputs; the simulator applies the true faults (so it never asks for service).",
        "* *MDP battery-blind*: the same solved policies with all range flags 1 in the level-1 inputs.",
        f"* *{NOFAULT}*: the other reading of 'solved without fault awareness': both levels solved with "
        "`faults.healthy_to_partial = 0` (the model never expects a fault) and fed healthy inputs.",
        f"* *{MYOPIC}*: the central level with gamma = 0 on the same level-1 bids: each epoch the assignment of "
        "least immediate eq. 21 cost (ties to the first action); it isolates what planning ahead adds.",
        f"* *{ABLATION}* (ablation, not a baseline): both levels solved in the paper profile (Table 2's f(f, r) "
        "as printed, no switching cost, achieved goals allowed; docs/model.md section 4, 'Profiles'); it "
        "isolates what the operation profile changes.",
        "",
        "**Metrics** (per episode; mean ± 95 % CI with the t quantile, t s / sqrt(n); Δ vs MDP is the paired "
        "difference):",
        "",
        "* *discounted cost*: sum over t < T of gamma^t J(s_t, mu_t), eq. 21 with H = h1 + h2 + h3 "
        "([model.md](model.md) section 4, 'Cost'), evaluated on the true central state: true goals, fault classes "
        "and availability, and as preferences the solved level-1 bids' preferences on the true level-1 states "
        "(the same reference for every policy, whatever it uses itself). It is the MDP's own objective, so the "
        f"MDP is favoured by construction where the simulator equals its model. Truncation: the neglected tail is "
        f"at most gamma^T / (1 - gamma) = {tail:.2g} times the largest epoch cost.",
        "* *epochs to all high goals*: the first t with no goal of priority 2 in s_t (a low goal can become high "
        "with 0.05 per epoch, an achieved one recur with 0.02, the first time counts); episodes where it never "
        "happens count as T (share: 'censored'). *Epochs to all goals* likewise for priority 0 everywhere.",
        "* *faulty UAV given a goal*: the number of (epoch, UAV) pairs in which an available UAV with fault index "
        "> 1 is assigned a goal (in brackets: with a severe fault, index >= 5, which cannot achieve anything).",
        "* *depletions*: the number of (epoch, UAV) pairs in which an available UAV is sent to goal j with range "
        "flag r_j = 0, i.e. eq. 8 says the sweep is longer than its remaining range: in the model it cannot "
        "achieve the goal, in flight the battery would run out before the sweep is done. (Model-level proxy; the "
        "MAVLink rows count the mock's battery failsafes.)",
        "* *goals achieved*: goal achievements over the T epochs (goals recur, so this grows with T).",
        "",
        "## Results: the model's dynamics (range flags persistent, as in the MDP)",
        "",
        "All cases pooled:",
        "",
        *main_table(res_model),
        "",
        "Per Table 3 case (mean ± 95 % CI):",
        "",
        *case_table(res_model),
        "",
        *findings(res_model, "model dynamics"),
        "",
        f"## Stress: battery drain (simulator only, range_loss = {drain:g})",
        "",
        f"The MDP assumes range flags persist until a charge (docs/model.md section 3). Here a UAV flying a goal "
        f"loses all its range flags with probability {drain:g} per epoch (its battery reaches the reserve), so "
        "battery handling matters in every case, not only in case 3. No policy was solved for this; it tests "
        "how each reacts to range flags as they come (the station recomputes them from telemetry every epoch).",
        "",
        *main_table(res_drain),
        "",
        *case_table(res_drain),
        "",
        *findings(res_drain, "battery drain"),
        "",
        f"![evaluation]({img_rel}/evaluation.png)",
        "",
        "*Means with 95 % CIs per policy and Table 3 case; top row the model's dynamics, bottom row the battery "
        "drain stress.*",
        "",
    ]
    if grid is not None:
        lines += [
            "## Sensitivity: fault and achievement probabilities",
            "",
            "Each cell is a variant of the paper model (`model_from_dict({'base': 'paper', ...})`: "
            "`faults.healthy_to_partial` and `goals.achieve` healthy / partial, severe stays 0), solved on its own; "
            "the simulator uses the variant's probabilities. Model dynamics, the three cases pooled, "
            f"{3 * sens_episodes:,} episodes per policy and cell ({sens_episodes:,} per case), T = {t}. Entries are "
            "the paired difference of the discounted cost, baseline minus MDP (positive: the MDP is better), "
            "bold where the 95 % CI excludes 0. *MDP (paper parameters)* is the policy solved with Table 2's "
            "numbers run in the variant world (misspecified probabilities).",
            "",
            *sens_table(grid),
            "",
            f"![sensitivity]({img_rel}/evaluation_sensitivity.png)",
            "",
            *sens_findings(grid),
            "",
        ]
    lines += ["## MAVLink closed loop (station + mock fleet, random faults)", "", *mav, ""]
    lines += interpretation(res_model, res_drain, grid, charge_share)
    lines += tied_notes(res_model, res_drain)
    return "\n".join(lines).rstrip() + "\n"


def sens_findings(grid: list[dict[str, Any]]) -> list[str]:
    """Where the MDP's advantage over the best heuristic is largest / smallest."""
    out = []
    for name in ("greedy", "Hungarian", "MDP (paper parameters)"):
        cells = [(c["delta"][name][0], c) for c in grid if name in c["delta"]]
        if not cells:
            continue
        lo = min(cells, key=lambda x: x[0])
        hi = max(cells, key=lambda x: x[0])
        out.append(
            f"* {name} - MDP ranges from {lo[0]:+,.0f} (fault {lo[1]['healthy_to_partial']:g}, achieve "
            f"{lo[1]['achieve'][0]:g}/{lo[1]['achieve'][1]:g}) to {hi[0]:+,.0f} (fault "
            f"{hi[1]['healthy_to_partial']:g}, achieve {hi[1]['achieve'][0]:g}/{hi[1]['achieve'][1]:g})."
        )
    return out


def tied_notes(res_model: Result, res_drain: Result) -> list[str]:
    """What issue 13 changed and what it shows (the tied central model, profiles, eq. 8 feasibility)."""
    b, g, my = res_model.pooled("MDP"), res_model.pooled("greedy"), res_model.pooled(MYOPIC)
    bd, gd = res_drain.pooled("MDP"), res_drain.pooled("greedy")
    pa = res_model.pooled(ABLATION)
    return [
        "",
        "## The tied central model (issue 13)",
        "",
        "The MDP row is the **operation profile** of the tied model: the central level's preferences are level "
        "1's at the implied level-1 state, it pays our switching cost for taking a healthy UAV off an open goal, "
        "never assigns an achieved goal, and a healthy UAV pays no f(f, r) for its range (docs/model.md section "
        "4). Its assignment is filtered by eq. 8's feasibility (no available UAV sent to a goal out of range; "
        "the central state itself has no range flags).",
        "",
        f"* **Planning ahead** is what the central MDP adds: the myopic central level (gamma = 0, same bids) "
        f"{verdict(my['cost'] - b['cost']).replace('the MDP', 'the MDP')}; it behaves like Hungarian (it takes "
        "the preferred goals of the bids and leaves high goals for later).",
        f"* **MDP vs greedy**: greedy {verdict(g['cost'] - b['cost'])} on the model's dynamics and "
        f"{verdict(gd['cost'] - bd['cost'])} under battery drain. Why not better: with two UAVs, three goals, "
        "achievement 0.9 for a healthy UAV and service that repairs in one return, greedy's rule (healthy UAVs "
        "to the nearest highest-priority reachable goal, faulty ones to service, empty ones to charge) is what "
        "the optimal policy does in almost every reachable state; the only systematic difference is that the "
        f"MDP also sends partially faulty UAVs ({ci(b['faulty'])[0]:.2f} such assignments per episode; they "
        "achieve with 0.2 and cost h1 = 50), which pays off only slightly. We did not tune the baselines down.",
        "* **What the tie exposed**: before the eq. 8 filter the MDP was significantly *worse* than greedy from "
        "random starts (`gcs-assign simulate --start random --episodes 300 --epochs 60`: greedy - MDP = -682 +- "
        "314; 240 assignments of an available UAV to a goal out of its range in 300 episodes), because eq. 19 "
        "has no range flags and the implied level-1 state assumes full range. With the filter: -55 +- 91 (not "
        "significant), 0 such assignments (tests/test_central_tied.py).",
        f"* **Paper vs operation profile** on these dynamics: the paper profile {verdict(pa['cost'] - b['cost'])}: "
        "the profile's gains are in the MAVLink loop (no re-flown achieved goals, no abandoned sweeps), where "
        "a reassignment costs transit time and battery that the model's one-epoch transitions do not charge.",
    ]


def interpretation(res_model: Result, res_drain: Result, grid: list[dict[str, Any]] | None,
                   charge_share: float) -> list[str]:  # fmt: skip
    """Reading guide computed from the numbers (no claim without its figure)."""
    b, bd = res_model.pooled("MDP"), res_drain.pooled("MDP")
    g, gd = res_model.pooled("greedy"), res_drain.pooled("greedy")
    h = res_model.pooled("Hungarian")
    fb = res_model.pooled("MDP fault-blind")
    bb, bbm = res_drain.pooled("MDP battery-blind"), res_model.metrics["MDP battery-blind"][3]
    ab = res_drain.pooled(ABLATION)
    lines = [
        "## Reading the results",
        "",
        f"* **Model dynamics, MDP vs greedy**: greedy {verdict(g['cost'] - b['cost'])}. With two UAVs, three goals "
        "and persistent range, 'send every healthy UAV to the most urgent goal it can reach, service the faulty "
        "ones, charge the empty ones' is close to the optimum of this model. The visible difference in behaviour: "
        f"the MDP gives partially faulty UAVs work ({ci(b['faulty'])[0]:.2f} assignments per episode; they achieve "
        "with 0.2 and their h1 = 50 is cheap, docs/model.md section 4), greedy never does.",
        f"* **Fault awareness** is what matters most: the fault-blind MDP {verdict(fb['cost'] - b['cost'])}; it "
        f"keeps flying faulty UAVs ({ci(fb['faulty'])[0]:.0f} faulty assignments per episode, "
        f"{ci(fb['severe'])[0]:.0f} of them severe, which never achieve) and never has them serviced.",
        f"* **Battery awareness** matters where range is lost: in case 3 of the model dynamics the battery-blind "
        f"MDP makes {ci(bbm['depletions'])[0]:.1f} depletion assignments per episode (the MDP none), under the drain "
        f"stress {ci(bb['depletions'])[0]:.1f} against the MDP's {ci(bd['depletions'])[0]:.1f}.",
        f"* **Battery drain, MDP vs greedy**: greedy {verdict(gd['cost'] - bd['cost'])}. The MDP (operation "
        "profile) was solved for persistent range; a UAV whose level-1 preference is charge enters the central "
        "state as away charging, so the central level never assigns it. The paper-profile row (f(f, r) as "
        f"printed, no switching cost) makes {ci(ab['depletions'])[0]:.2f} depletion assignments per episode and "
        f"{verdict(ab['cost'] - bd['cost']).replace('the MDP', 'the operation MDP')} "
        f"({100 * charge_share:.1f} % of the healthy level-1 states with goals open but none in reach prefer "
        "charge in the solved level 1).",
        f"* **Hungarian on the bids** {verdict(h['cost'] - b['cost'])}: the level-1 bids rank goals by eta_j g_j "
        "(eq. 15), so at the start it sends a UAV to the low-priority goal 3 (eta_3 g_3 = 100 = eta_1 g_1) instead "
        "of the high-priority goal 1; the central cost that weighs priorities (zeta_j g_j e^g_j, eq. 21) is not in "
        "the bids, which is the reason for the paper's second level.",
    ]
    if grid is not None:
        by_f = {}
        for c in grid:
            by_f.setdefault(c["healthy_to_partial"], []).append(c["delta"]["greedy"][0])
        by_a = {}
        for c in grid:
            by_a.setdefault(c["achieve"], []).append(c["delta"]["greedy"][0])
        sig = [c for c in grid if c["delta"]["greedy"][0] - c["delta"]["greedy"][1] > 0]
        sig_s = ", ".join(f"{c['healthy_to_partial']:g} x {c['achieve'][0]:g}/{c['achieve'][1]:g}" for c in sig)
        mis = max(abs(c["delta"]["MDP (paper parameters)"][0]) for c in grid)
        lines.append(
            "* **Sensitivity**: the MDP's advantage over greedy (mean over the achievement columns) is "
            + ", ".join(f"{np.mean(v):+,.0f} at fault probability {k:g}" for k, v in by_f.items())
            + "; over the fault rows it is "
            + ", ".join(f"{np.mean(v):+,.0f} at achievement {k[0]:g}/{k[1]:g}" for k, v in by_a.items())
            + f". Significant (CI above 0) in {len(sig)} of {len(grid)} cells"
            + (f" ({sig_s})" if sig else "")
            + ". The policy solved with the paper's probabilities, run in each variant, is within "
            f"{mis:,.0f} of the variant's own solution"
            + (
                ": the decisions hardly depend on these probabilities."
                if mis < 0.02 * min(c["mdp_cost"][0] for c in grid)
                else "."
            )
        )
    return lines


def load_mavlink(path: Path) -> dict[str, list[dict[str, float]]]:
    """Saved MAVLink episodes (JSON lines of mavlink_eval) per policy, each list cut to the episodes every
    policy finished (so the paired differences stay paired)."""
    import json

    out: dict[str, dict[int, dict[str, float]]] = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.strip():
            r = json.loads(line)
            out.setdefault(r.pop("policy"), {})[int(r.pop("episode"))] = r
    common = set.intersection(*(set(v) for v in out.values())) if out else set()
    return {name: [v[i] for i in sorted(common)] for name, v in out.items()}


def keep_mavlink(path: Path) -> list[str] | None:
    """The MAVLink section of an existing page, if any."""
    if not path.exists():
        return None
    text = path.read_text(encoding="utf-8")
    if MAV_BEGIN in text and MAV_END in text:
        a = text.index(MAV_BEGIN)
        b = text.index(MAV_END) + len(MAV_END)
        return text[a:b].split("\n")
    return None


def main(argv: list[str] | None = None) -> int:
    """Parse arguments, run, write the page and the plots."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policies", type=Path, help="solved paper policies (default: the station's cache)")
    ap.add_argument("--episodes", type=int, default=1000, help="episodes per case and policy (default 1000)")
    ap.add_argument("--epochs", type=int, default=200, help="horizon T in epochs (default 200)")
    ap.add_argument("--drain", type=float, default=0.1, help="range_loss of the stress test (default 0.1)")
    ap.add_argument("--sens-episodes", type=int, default=300, help="episodes per case in each grid cell")
    ap.add_argument("--no-sensitivity", action="store_true", help="skip the grid (no solves)")
    ap.add_argument("--mavlink-episodes", type=int, default=0, help="MAVLink episodes per policy (default 0: keep)")
    ap.add_argument("--mavlink-only", action="store_true", help="recompute only the MAVLink section of the page")
    ap.add_argument("--speed", type=float, default=25.0, help="mock fleet speed-up (default 25)")
    ap.add_argument("--mavlink-max-wall", type=float, default=120.0, help="wall-time bound per MAVLink episode")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "evaluation.md")
    ap.add_argument("--mavlink-save", type=Path, help="append each MAVLink episode's metrics here (JSON lines)")
    ap.add_argument("--mavlink-load", type=Path, help="build the MAVLink section from saved JSON lines (no runs)")
    args = ap.parse_args(argv)

    def say(s: str) -> None:
        print(s, file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    pol = load(args.policies)
    img = args.out.parent / "img"
    img.mkdir(parents=True, exist_ok=True)
    mav = keep_mavlink(args.out) or [MAV_BEGIN, "Not run yet (`python tools/evaluate.py --mavlink-episodes 5`).",
                                     MAV_END]  # fmt: skip
    if args.mavlink_episodes > 0 or args.mavlink_load is not None:
        tm = time.perf_counter()
        if args.mavlink_load is not None:
            mres = load_mavlink(args.mavlink_load)
            n_ep = min(len(v) for v in mres.values())
        else:
            mres = mavlink_eval(pol, args.mavlink_episodes, args.speed, args.mavlink_max_wall, say, args.mavlink_save)
            n_ep = args.mavlink_episodes
        mav = mavlink_section(mres, n_ep, args.speed)
        say(f"evaluate: MAVLink part {time.perf_counter() - tm:.0f} s")
        if args.mavlink_only:
            text = args.out.read_text(encoding="utf-8")
            old = keep_mavlink(args.out)
            if old is None:
                raise SystemExit(f"{args.out}: no MAVLink section to replace; run without --mavlink-only")
            args.out.write_text(text.replace("\n".join(old), "\n".join(mav)), encoding="utf-8")
            say(f"evaluate: wrote the MAVLink section of {args.out}")
            return 0
    tm = time.perf_counter()
    pols = [
        *policies_for(pol),
        myopic(pol),
        MdpPolicy(solved(nofault_model(), say), NOFAULT, blind_faults=True),
        MdpPolicy(solved(ablation_model(), say), ABLATION),
    ]
    res_model = evaluate(pol, pols, args.episodes, args.epochs)
    res_drain = evaluate(pol, pols, args.episodes, args.epochs, range_loss=args.drain)
    say(f"evaluate: model-level runs {time.perf_counter() - tm:.1f} s")
    plot_main({"model dynamics": res_model, f"battery drain {args.drain:g}": res_drain}, img / "evaluation.png")
    grid = None
    if not args.no_sensitivity:
        tm = time.perf_counter()
        grid = sensitivity(pol, args.sens_episodes, args.epochs, say)
        plot_sensitivity(grid, FAULT_GRID, ACH_GRID, img / "evaluation_sensitivity.png")
        say(f"evaluate: sensitivity {time.perf_counter() - tm:.1f} s")
    text = page(res_model, res_drain, args.drain, grid, args.sens_episodes, mav, pol, "img")
    args.out.write_text(text, encoding="utf-8")
    say(f"evaluate: wrote {args.out} in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
