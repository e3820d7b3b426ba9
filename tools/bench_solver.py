#!/usr/bin/env python3
"""Benchmark: the factored solver on the paper preset (both levels) against an explicit scipy.sparse
value iteration of level 1 built from the same factors, with the same stopping rule (eq. 11).

The explicit baseline runs in a subprocess so that its peak RSS is measured separately. Prints seconds,
iterations, peak RSS, the speed ratio and whether the level-1 policies are identical.

    python tools/bench_solver.py [--preset paper] [--serial] [--no-explicit] [--repeats 5] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from policies._blas import blas_threads
from policies.artifacts import solve_model, uav_tie_order
from policies.config import Model, preset
from policies.factored import expand, explicit_matrices, explicit_q, explicit_value_iteration
from policies.solver import FactoredSolver, greedy_from_q
from policies.uav import build_uav


def peak_rss_mib() -> float:
    """Peak resident set size of this process (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def explicit_worker(preset_name: str, out: Path) -> None:
    """Subprocess: level 1 as explicit CSR matrices, plain VI from V = 0 until sup norm < threshold."""
    model = preset(preset_name)
    mdp = build_uav(model).mdp
    t0 = time.perf_counter()
    mats = explicit_matrices(mdp)
    cost = mdp.cost_matrix()
    build = time.perf_counter() - t0
    t0 = time.perf_counter()
    v, it, resid = explicit_value_iteration(mdp.gamma, cost, mats, mdp.threshold)
    vi = time.perf_counter() - t0
    policy = greedy_from_q(explicit_q(mdp.gamma, cost, mats, v), uav_tie_order(model.k))
    np.savez(out, values=v, policy=policy)
    info = {
        "build_seconds": build,
        "vi_seconds": vi,
        "iterations": it,
        "residual": resid,
        "nonzeros": int(sum(m.nnz for m in mats)),
        "peak_rss_mib": peak_rss_mib(),
    }
    print(json.dumps(info))


def factored_uav_run(model: Model) -> dict[str, float]:
    """One level-1 solve from the model: seconds of build + lump + plan, of value iteration, and in total."""
    with blas_threads(1):
        t0 = time.perf_counter()
        solver = FactoredSolver(build_uav(model).mdp)
        t1 = time.perf_counter()
        res = solver.solve()
        t2 = time.perf_counter()
    return {"build_plan": t1 - t0, "vi": res.seconds, "total": t2 - t0}


def main() -> int:
    """Run the benchmark and print the figures."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--serial", action="store_true", help="solve the two levels one after the other")
    ap.add_argument("--no-explicit", action="store_true", help="skip the explicit baseline")
    ap.add_argument("--repeats", type=int, default=5, help="runs of the factored level-1 solve (median reported)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--explicit-worker", metavar="OUT", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.explicit_worker:
        explicit_worker(args.preset, Path(args.explicit_worker))
        return 0

    model = preset(args.preset)
    t0 = time.perf_counter()
    sol = solve_model(model, parallel=not args.serial)
    both = time.perf_counter() - t0
    rss = peak_rss_mib()
    report: dict = {
        "preset": model.name,
        "model_hash": model.hash,
        "cpus": os.cpu_count(),
        "mode": "serial" if args.serial else "parallel (2 threads)",
        "factored": {
            "both_levels_seconds": both,
            "peak_rss_mib": rss,
            "uav": {k: getattr(sol["uav"], k) for k in ("states", "actions", "iterations", "residual", "seconds")},
            "central": {
                k: getattr(sol["central"], k) for k in ("states", "actions", "iterations", "residual", "seconds")
            },
        },
    }
    # level 1 alone (the explicit baseline solves level 1 alone too): the fair denominator of the ratio.
    # Build + lump + plan and VI are timed in the same run; a run this short is at the mercy of the machine
    # for a few ms, so it is repeated and the median of each figure is reported (the explicit run takes
    # about 20 s and runs once)
    runs = [factored_uav_run(model) for _ in range(max(1, args.repeats))]
    med = {key: float(np.median([r[key] for r in runs])) for key in runs[0]}
    report["factored"]["uav_alone_repeats"] = len(runs)
    report["factored"]["uav_alone_seconds"] = med["total"]
    report["factored"]["uav_alone_vi_seconds"] = med["vi"]
    report["factored"]["uav_alone_build_plan_seconds"] = med["build_plan"]
    report["factored"]["uav_alone_min_seconds"] = min(r["total"] for r in runs)
    # the optional MacQueen/Porteus bounds stop (not the paper's rule): iterations, time, same policy?
    with blas_threads(1):
        t0 = time.perf_counter()
        solver = FactoredSolver(build_uav(model).mdp)
        fast = solver.solve(extrapolate=True)
        fast_seconds = time.perf_counter() - t0
        fast_policy = expand(solver.greedy(fast.values, uav_tie_order(model.k)), solver.sizes)
    report["factored_extrapolated_uav"] = {
        "iterations": fast.iterations,
        "bound_width": fast.residual,
        "seconds": fast_seconds,
        "same_policy_as_default": bool(np.array_equal(fast_policy, sol["uav"].policy)),
        "max_value_difference": float(np.max(np.abs(expand(fast.values, solver.sizes) - sol["uav"].values))),
    }
    if not args.no_explicit:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "explicit.npz"
            cmd = [sys.executable, __file__, "--preset", args.preset, "--explicit-worker", str(out)]
            res = subprocess.run(cmd, capture_output=True, text=True, check=False)
            if res.returncode != 0:
                print(res.stderr, file=sys.stderr)
                return 1
            ex = json.loads(res.stdout.strip().splitlines()[-1])
            with np.load(out) as z:
                ev, ep = z["values"], z["policy"]
        u = sol["uav"]
        ex["identical_policy"] = bool(np.array_equal(ep, u.policy.astype(np.int64)))
        ex["max_value_difference"] = float(np.max(np.abs(ev - u.values)))
        ex["same_iterations"] = ex["iterations"] == u.iterations
        f = report["factored"]
        ex["ratio_vi"] = ex["vi_seconds"] / f["uav_alone_seconds"]  # explicit VI / factored build+plan+VI
        ex["ratio_vi_to_vi"] = ex["vi_seconds"] / f["uav_alone_vi_seconds"]  # VI only on both sides
        ex["ratio_build_and_vi"] = (ex["vi_seconds"] + ex["build_seconds"]) / f["uav_alone_seconds"]
        ex["target_80x_met"] = min(ex["ratio_vi"], ex["ratio_vi_to_vi"], ex["ratio_build_and_vi"]) >= 80.0
        report["explicit_uav"] = ex
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    f = report["factored"]
    print(f"preset {model.name} ({model.hash[:12]}), {report['cpus']} CPUs, {report['mode']}")
    for name in ("uav", "central"):
        d = f[name]
        print(
            f"  factored {name:8s} {d['states']:>8,} states x {d['actions']:>2}: {d['iterations']} iterations, "
            f"residual {d['residual']:.2e}, {d['seconds']:.2f} s"
        )
    print(f"  factored both levels: {f['both_levels_seconds']:.2f} s wall, peak RSS {f['peak_rss_mib']:.0f} MiB")
    print(
        f"  factored uav alone, median of {f['uav_alone_repeats']}: build + lump + plan "
        f"{f['uav_alone_build_plan_seconds']:.3f} s, VI {f['uav_alone_vi_seconds']:.3f} s, "
        f"total {f['uav_alone_seconds']:.3f} s (fastest run {f['uav_alone_min_seconds']:.3f} s)"
    )
    x = report["factored_extrapolated_uav"]
    print(
        f"  option --extrapolate (MacQueen/Porteus, uav): {x['iterations']} iterations, {x['seconds']:.2f} s, "
        f"same policy as the default rule: {x['same_policy_as_default']}, max |dV| {x['max_value_difference']:.1e}"
    )
    if "explicit_uav" in report:
        e = report["explicit_uav"]
        print(
            f"  explicit uav (scipy.sparse, {e['nonzeros']:,} nonzeros): build {e['build_seconds']:.1f} s, "
            f"VI {e['vi_seconds']:.1f} s, {e['iterations']} iterations, peak RSS {e['peak_rss_mib']:.0f} MiB"
        )
        print(
            f"  identical policy: {e['identical_policy']}, max |dV| {e['max_value_difference']:.1e}, "
            f"same iterations: {e['same_iterations']}"
        )
        print(
            f"  ratio explicit/factored uav: whole solve on both sides (build + VI) {e['ratio_build_and_vi']:.1f}x; "
            f"VI only on both sides {e['ratio_vi_to_vi']:.1f}x; explicit VI / factored whole solve "
            f"{e['ratio_vi']:.1f}x; target >= 80x on all three: {e['target_80x_met']}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
