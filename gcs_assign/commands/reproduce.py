"""`gcs-assign reproduce`: the paper's section 4.2 trajectories from the paper profile of the model."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from gcs_assign.cli import CommandError

DESCRIPTION = (
    "Reproduce the paper's section 4.2 sample trajectories (Table 3 cases 1-3) from the paper profile of the "
    "model, under the readings of docs/paper-reproduction.md, and print the Table 2 sizes."
)
PAPER = {1: [[2, 1], [3, 2], [0, 0]], 2: [[1, 0], [2, 0], [3, 2], [0, 0]], 3: [[0, 1], [3, 2], [0, 0]]}
VARIANTS = ("none", "h1-printed")


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare this subcommand's arguments."""
    parser.add_argument("--json", action="store_true", help='print {"sizes": {"n", "N", "x"}, "cases": [...]}')
    parser.add_argument("--policies", type=Path, metavar="DIR",
                        help="solved paper-profile artifacts (default: the station's cache, solved if "
                        "missing)")  # fmt: skip
    parser.add_argument("--variant", choices=VARIANTS, default="none",
                        help="h1-printed: Table 2's h1 as printed (100 for a healthy UAV) instead of our "
                        "reading")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    """Load (or solve) the paper profile, run the three cases, print them."""
    from gcs_assign.commands.simulate import cached_profile, load
    from policies.config import model_from_dict
    from policies.simulate import reproduce_paper

    if args.variant == "h1-printed":
        if args.policies is not None:
            raise CommandError("--variant h1-printed solves its own model; do not give --policies")
        base = load(None, "paper").model
        model = model_from_dict({**base.to_dict(), "name": "paper-h1-printed",
                                 "central": {**base.to_dict()["central"], "h1": [100.0, 50.0, 100.0]}})  # fmt: skip
        pol = cached_profile(model, "paper")
    else:
        pol = load(args.policies, "paper")
    out = reproduce_paper(pol)
    if args.json:
        print(json.dumps(out))
        return 0
    s = out["sizes"]
    print(f"sizes: n = {s['n']:,}, N = {s['N']:,}, x = {s['x']} (paper: 124,416, 559,872, 12)")
    for c in out["cases"]:
        got = " ".join("[" + ",".join(map(str, a)) + "]" for a in c["sequence"])
        want = " ".join("[" + ",".join(map(str, a)) + "]" for a in PAPER[c["case"]])
        mark = "=" if c["sequence"] == PAPER[c["case"]] else "!="
        print(f"case {c['case']}: {got}  {mark} paper {want}")
    return 0
