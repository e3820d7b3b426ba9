#!/usr/bin/env python3
"""Benchmark: teams beyond the paper (issue 14). Per (z, k, q): level-1 states, solve seconds and peak
memory (factored, lumped), the exact level 2 where it fits, decision latency of the planners and their
eq. 21 discounted cost on the same random numbers (exact, multiagent rollout, greedy).

Each solve runs in a subprocess (its own peak RSS); results are cached in $GCS_ASSIGN_CACHE (default
/tmp/gcs-assign-bench) by model hash. Decision latency is CPU time (time.process_time) of one decision
(one situation) on one thread, so other load on the machine counts less than in wall time.

    python tools/bench_scale.py [--json] [--configs paper 3:3:3x3 6:5:5x5 ...] [--episodes 100]
        [--epochs 40] [--decisions 200] [--horizon 10] [--samples 8] [--confidence 2]
        [--refine-samples 0 --refine-horizon H] [--budget-ms MS] [--base greedy-partial|greedy]

--budget-ms sets the rollout's CPU backstop per situation (RolloutPlanner's budget, off by default); each
start and the latency figures count the assign calls it cut (`budget_hits`).

A config is `paper` or `Z:K:RxC` (Z UAVs, K goals, an R x C grid from policies.layout).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from policies._blas import blas_threads
from policies.artifacts import solve_uav
from policies.baselines import Greedy
from policies.central import build_central, fault_blocks
from policies.config import Model, model_from_dict, preset
from policies.layout import default_priorities, grid_layout, layout_model
from policies.rollout import BASES, FastModel, RolloutPlanner, _State, solve_level1
from policies.simulate import World, decide_batch, episode_uniforms, make_world
from policies.solver import FactoredSolver

DEFAULT_CONFIGS = ("paper", "3:3:3x3", "6:5:5x5", "8:5:5x5", "10:5:5x5")


def peak_mib() -> float:
    """Peak RSS of this process in MiB (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def config_model(spec: str) -> Model:
    """`paper` or `Z:K:RxC` -> the model (policies.layout for generated grids)."""
    if spec == "paper":
        return preset("paper")
    try:
        z, k, grid = spec.split(":")
        rows, cols = grid.lower().split("x")
        return layout_model(grid_layout(int(z), int(k), int(rows), int(cols)), f"grid-{spec}")
    except ValueError:
        raise SystemExit(f"bench_scale: bad config {spec!r} (expected paper or Z:K:RxC)") from None


def cache_dir() -> Path:
    """Where solved levels are cached."""
    d = Path(os.environ.get("GCS_ASSIGN_CACHE", "/tmp/gcs-assign-bench")) / "bench_scale"
    d.mkdir(parents=True, exist_ok=True)
    return d


def level1_key(model: Model) -> str:
    """Level 1 does not depend on z: one cache entry for all team sizes of a layout."""
    data = model.to_dict()
    data["z"] = 1
    return "l1-" + model_from_dict(data).hash[:16]


# ------------------------------------------------------------------------------------------- workers


def worker(kind: str, model_json: str, out: str) -> None:
    """Subprocess: solve one level, save its arrays to `out` (.npz), print its figures as JSON."""
    data = json.loads(model_json)
    z = data["z"]
    data["z"] = min(z, 4)
    from dataclasses import replace

    model = replace(model_from_dict(data), z=z)
    c0 = time.process_time()
    with blas_threads(1):
        if kind == "level1":
            lv = solve_level1(model)
            np.savez(out, prefs=lv.prefs, h_table=lv.h_table)
            info = {
                "states": lv.states,
                "lumped": lv.lumped_states,
                "iterations": lv.iterations,
                "residual": lv.residual,
                "seconds": lv.seconds,
            }
        else:
            t0 = time.perf_counter()
            bids = solve_uav(model).bids  # dense level-1 bids (eq. 18): the tied central model reads them
            blocks = fault_blocks(model, bids)
            cm = build_central(model, bids, blocks)
            solver = FactoredSolver(cm.mdp)
            res = solver.solve()
            policy = solver.greedy(res.values).astype(np.int16)  # eq. 12, broadcast form over the variables
            np.savez(out, policy=policy, actions=np.array(cm.actions, dtype=np.int8), fault_digit=cm.fault_digit)
            info = {
                "states": model.n_central_states,
                "lumped": int(np.prod(solver.engine.rshape)),
                "fault_blocks": int(cm.n_fault_values),
                "actions": len(cm.actions),
                "iterations": res.iterations,
                "residual": res.residual,
                "seconds": time.perf_counter() - t0,
            }
    info["cpu_seconds"] = time.process_time() - c0
    info["peak_mib"] = peak_mib()
    print(json.dumps(info))


def solved(kind: str, model: Model, key: str) -> tuple[dict[str, Any], np.lib.npyio.NpzFile]:
    """The cached or freshly solved level (in a subprocess) and its figures."""
    d = cache_dir()
    npz, meta = d / f"{key}.npz", d / f"{key}.json"
    if not (npz.exists() and meta.exists()):
        cmd = [sys.executable, __file__, "--worker", kind, json.dumps(model.to_dict()), str(npz)]
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False, timeout=3600)
        if proc.returncode != 0:
            raise SystemExit(f"bench_scale: {kind} solve failed: {proc.stderr.strip().splitlines()[-1:]}")
        meta.write_text(proc.stdout.strip().splitlines()[-1])
    return json.loads(meta.read_text()), np.load(npz)


# ------------------------------------------------------------------------------------------- planners


class ExactCentral:
    """The solved exact level 2 (eq. 12, policy13's tied central model on fault blocks) with the level-1
    preferences (the solved bids): the MDP policy, for teams where it fits."""

    name = "exact"

    def __init__(self, model: Model, fast: FastModel, arrays: Any) -> None:
        self.model, self.fast = model, fast
        self.policy = arrays["policy"]  # broadcast form over (g..., w_1..w_z), w_i = (a_i, u_i), u = d * B + block
        self.actions = np.asarray(arrays["actions"], dtype=np.int64)
        self.fault_digit = np.asarray(arrays["fault_digit"], dtype=np.int64)
        self.nf = int(self.fault_digit.max()) + 1

    def uav_preferences(
        self, fault: np.ndarray, ranges: np.ndarray, goals: np.ndarray, location: np.ndarray, commitment: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Level-1 preferences of N UAV states (values unused by assign)."""
        n = len(fault)
        one = np.zeros((n, 1), np.int64)
        s = _State(
            np.asarray(goals),
            np.asarray(fault)[:, None],
            np.asarray(ranges)[:, None, :],
            np.asarray(location)[:, None],
            np.asarray(commitment)[:, None],
            np.ones((n, 1), bool),
            one,
            one,
        )
        p = self.fast.ref_prefs(s)[:, 0]
        return np.zeros((n, self.model.k + 3)), p

    def assign(self, world: World, prefs: np.ndarray, values: np.ndarray) -> np.ndarray:
        """The exact central policy's assignment for each central state (a UAV preferring charge is away)."""
        k, z = self.model.k, self.model.z
        d = world.available & (prefs != k + 1)
        u = d.astype(np.int64) * self.nf + self.fault_digit[world.fault - 1]
        if self.policy.ndim == k + z:  # today's central model: one variable (a_i, d_i, f_i) per UAV
            w = world.assignment * (2 * self.nf) + u
            digits = [*(world.goals[:, j] for j in range(k)), *(w[:, i] for i in range(z))]
        else:  # a cache solved when the assignment A was one variable: (g..., A, u_1..u_z)
            a = world.assignment @ ((k + 1) ** np.arange(z - 1, -1, -1))
            digits = [*(world.goals[:, j] for j in range(k)), a, *(u[:, i] for i in range(z))]
        idx = tuple(np.zeros_like(x) if self.policy.shape[v] == 1 else x for v, x in enumerate(digits))
        return self.actions[self.policy[idx]]


class BasePlanner(Greedy):
    """A rollout base policy on its own (FastModel.base_assign; greedy's preferences): for --base."""

    def __init__(self, model: Model, fast: FastModel, base: str) -> None:
        super().__init__(model, name=f"base {base}")
        self.fast, self.base = fast, base

    def assign(self, world: World, prefs: np.ndarray, values: np.ndarray) -> np.ndarray:
        """The base policy's joint assignment."""
        s = _State.of(world)
        return self.fast.base_assign(s, self.fast.greedy_keys(s), None, self.base)


# ------------------------------------------------------------------------------------------- runs


def start_world(model: Model, start: str, seeds: np.ndarray) -> World:
    """`nominal`: all UAVs healthy at the base with range, the layout's priorities (Table 3 case 1);
    `faults`: per episode (seeded) a third of the UAVs partially faulty, one in six severe, one in six
    without range."""
    k, z = model.k, model.z
    goals = list(default_priorities(k))  # (2, 2, 1) for k = 3: Table 3
    n = len(seeds)
    w = make_world(model, goals, [1] * z, [[1] * k] * z, n=n)
    if start == "faults":
        for r, s in enumerate(seeds):
            rng = np.random.default_rng([int(s), 14])
            x = rng.random(z)
            w.fault[r] = np.where(x < 1 / 3, rng.integers(2, 5, z), np.where(x < 0.5, rng.integers(5, 19, z), 1))
            w.ranges[r][rng.random(z) < 1 / 6] = 0
    return w


def closed_loop(model: Model, fast: FastModel, planner: Any, w0: World, seeds: np.ndarray, epochs: int) -> np.ndarray:
    """eq. 21 discounted cost per episode: the planner decides, the model moves (policies.simulate's
    dynamics and uniforms, so every planner faces the same random numbers), eq. 21 is charged with the
    level-1 preferences."""
    u = episode_uniforms(seeds, epochs, fast.n_uniforms)
    w = w0.copy()
    total = np.zeros(len(seeds))
    for t in range(epochs):
        prefs, mu = decide_batch(planner, w)
        s = _State.of(w)
        ref = np.where(s.available, fast.ref_prefs(s), s.away)
        total += model.gamma**t * fast.cost(s, mu, ref)
        w = fast.step(s, prefs, mu, u[:, t]).world()
    return total


def latencies(planner: Any, w0: World, n: int) -> dict[str, float]:
    """CPU ms of single decisions at the first n states of the rows of w0 (p50, p99)."""
    ts = []
    for r in range(min(n, w0.n)):
        w = w0.take([r])
        t = time.process_time()
        decide_batch(planner, w)
        ts.append(time.process_time() - t)
    return {"p50": round(float(np.percentile(ts, 50)) * 1e3, 2), "p99": round(float(np.percentile(ts, 99)) * 1e3, 2)}


def visited(model: Model, fast: FastModel, planner: Any, w0: World, seeds: np.ndarray, epochs: int) -> World:
    """The states a planner visits (all episodes, all epochs) as one batch, for latency samples."""
    u = episode_uniforms(seeds, epochs, fast.n_uniforms)
    w, out = w0.copy(), []
    for t in range(epochs):
        out.append(w)
        prefs, mu = decide_batch(planner, w)
        w = fast.step(_State.of(w), prefs, mu, u[:, t]).world()
    return World(
        *(
            np.concatenate([getattr(x, f) for x in out])
            for f in ("goals", "assignment", "fault", "ranges", "location", "commitment", "available", "away_pref")
        )
    )


def mean_ci(x: np.ndarray) -> tuple[float, float]:
    """Mean and t-quantile 95 % half-width."""
    n = len(x)
    half = float(stats.t.ppf(0.975, n - 1) * x.std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan
    return round(float(x.mean()), 1), round(half, 1)


def bench(spec: str, args: argparse.Namespace) -> dict[str, Any]:
    """One row of the table."""
    model = config_model(spec)
    l1, l1_arr = solved("level1", model, level1_key(model))
    fast = FastModel(model, l1_arr["prefs"], l1_arr["h_table"])
    row: dict[str, Any] = {
        "config": spec,
        "z": model.z,
        "k": model.k,
        "q": model.q,
        "level1": {kk: l1[kk] for kk in ("states", "lumped", "iterations", "seconds", "cpu_seconds", "peak_mib")},
    }
    planners: dict[str, Any] = {
        "greedy": Greedy(model),
        "rollout": RolloutPlanner(
            model,
            l1_arr["prefs"],
            l1_arr["h_table"],
            horizon=args.horizon,
            samples=args.samples,
            confidence=args.confidence,
            refine_samples=args.refine_samples,
            refine_horizon=args.refine_horizon,
            budget=None if args.budget_ms is None else args.budget_ms / 1e3,
            base=args.base,
        ),
    }
    if args.base != "greedy":
        planners["base"] = BasePlanner(model, fast, args.base)  # the base alone (JSON: base_vs_greedy)
    # exact level 2 where it fits: z <= 3 and k <= 3 (the lumped z = 3, k = 3 level 2 has 884,736 states)
    if model.z <= 3 and model.k <= 3:
        c, c_arr = solved("central", model, "l2-" + model.hash[:16])
        row["central"] = {
            kk: c[kk]
            for kk in (
                "states",
                "lumped",
                "fault_blocks",
                "actions",
                "iterations",
                "seconds",
                "cpu_seconds",
                "peak_mib",
            )
        }
        planners = {"exact": ExactCentral(model, fast, c_arr), **planners}
    else:
        row["central"] = {"states": model.n_central_states, "exact": "does not fit"}
    seeds = np.arange(args.episodes)
    ro = planners["rollout"]
    for start in args.starts:
        w0 = start_world(model, start, seeds)
        hits = ro.budget_hits
        costs = {name: closed_loop(model, fast, p, w0, seeds, args.epochs) for name, p in planners.items()}
        res: dict[str, Any] = {name: dict(zip(("mean", "ci95"), mean_ci(c), strict=True)) for name, c in costs.items()}
        for ref in ("exact", "greedy", "base"):
            if ref in costs:
                d = costs["rollout"] - costs[ref]
                m, h = mean_ci(d)
                res[f"rollout_vs_{ref}"] = {"diff": m, "ci95": h, "pct": round(100 * m / costs[ref].mean(), 2)}
        if "base" in costs:
            m, h = mean_ci(costs["base"] - costs["greedy"])
            res["base_vs_greedy"] = {"diff": m, "ci95": h, "pct": round(100 * m / costs["greedy"].mean(), 2)}
        res["budget_hits"] = ro.budget_hits - hits
        row[start] = res
    states = visited(model, fast, planners["greedy"], start_world(model, args.starts[-1], seeds[:10]), seeds[:10], 20)
    pick = np.random.default_rng(0).permutation(states.n)[: args.decisions]
    sample = states.take(pick)
    hits = ro.budget_hits
    row["decision_ms"] = {name: latencies(p, sample, args.decisions) for name, p in planners.items()}
    row["decision_ms"]["rollout"]["budget_hits"] = ro.budget_hits - hits
    row["decision_ms"]["rollout"]["decisions"] = min(args.decisions, sample.n)
    row["rollout_refined"] = ro.refined
    return row


def table(rows: list[dict[str, Any]]) -> str:
    """The markdown table of docs/teams.md."""
    out = [
        "| z | k | q | level-1 states (lumped) | L1 s | L1 MiB | central states | L2 s | L2 MiB | "
        "rollout p50/p99 ms | start | exact | rollout | greedy | rollout - exact | rollout - greedy |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        l1, c = r["level1"], r["central"]
        l2s = f"{c['seconds']:.0f}" if "seconds" in c else "-"
        l2m = f"{c['peak_mib']:.0f}" if "peak_mib" in c else "-"
        cs = f"{c['states']:,}" + (f" ({c['lumped']:,})" if "lumped" in c else " (online)")
        dm = r["decision_ms"]["rollout"]
        for start in ("nominal", "faults"):
            if start not in r:
                continue
            s = r[start]

            def cell(name: str, s: dict[str, Any] = s) -> str:
                return f"{s[name]['mean']:.0f} +- {s[name]['ci95']:.0f}" if name in s else "-"

            def diff(name: str, s: dict[str, Any] = s) -> str:
                if name not in s:
                    return "-"
                return f"{s[name]['diff']:+.0f} +- {s[name]['ci95']:.0f} ({s[name]['pct']:+.1f} %)"

            out.append(
                f"| {r['z']} | {r['k']} | {r['q']} | {l1['states']:,} ({l1['lumped']:,}) | {l1['seconds']:.0f} | "
                f"{l1['peak_mib']:.0f} | {cs} | {l2s} | {l2m} | {dm['p50']:.1f} / {dm['p99']:.1f} | {start} | "
                f"{cell('exact')} | {cell('rollout')} | {cell('greedy')} | {diff('rollout_vs_exact')} | "
                f"{diff('rollout_vs_greedy')} |"
            )
    return "\n".join(out)


def main() -> None:
    """Parse arguments, run every config, print the table or JSON."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--configs", nargs="+", default=list(DEFAULT_CONFIGS))
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--epochs", type=int, default=40)
    p.add_argument("--decisions", type=int, default=200)
    p.add_argument("--horizon", type=int, default=10)
    p.add_argument("--samples", type=int, default=8)
    p.add_argument("--confidence", type=float, default=2.0)
    p.add_argument("--refine-samples", type=int, default=0)
    p.add_argument("--refine-horizon", type=int, default=None)
    p.add_argument("--budget-ms", type=float, default=None)
    p.add_argument("--base", default="greedy-partial", choices=list(BASES))
    p.add_argument("--starts", nargs="+", default=["nominal", "faults"], choices=["nominal", "faults"])
    p.add_argument("--json", action="store_true")
    p.add_argument("--worker", nargs=3, metavar=("KIND", "MODEL", "OUT"), help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        worker(*args.worker)
        return
    rows = []
    with blas_threads(1):
        for spec in args.configs:
            t0 = time.perf_counter()
            row = bench(spec, args)
            row["bench_seconds"] = round(time.perf_counter() - t0, 1)
            rows.append(row)
            print(f"bench_scale: {spec} done in {row['bench_seconds']} s", file=sys.stderr, flush=True)
    load = os.getloadavg()
    meta = {
        "load_avg": [round(x, 2) for x in load],
        "cpus": os.cpu_count(),
        "horizon": args.horizon,
        "samples": args.samples,
        "confidence": args.confidence,
        "refine_samples": args.refine_samples,
        "refine_horizon": args.refine_horizon,
        "budget_ms": args.budget_ms,
        "base": args.base,
        "episodes": args.episodes,
        "epochs": args.epochs,
    }
    if args.json:
        print(json.dumps({"meta": meta, "rows": rows}, indent=1))
    else:
        print(table(rows))
        print(f"\nload average {meta['load_avg']} on {meta['cpus']} CPUs")


if __name__ == "__main__":
    main()
