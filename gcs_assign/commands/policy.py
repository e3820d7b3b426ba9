"""`gcs-assign policy`: inspect policy artifacts: `export` the explicit matrices, `query` one situation, `trends`."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from gcs_assign.cli import CommandError
from gcs_assign.commands.solve import add_model_args, model_from_args

LEVELS = ("uav", "central")  # policies.export.LEVELS (not imported here: the parser must build fast)
POLICIES_HELP = (
    "solved policy artifacts (default: the cached solution of the built-in paper mission's model, solved and "
    "cached on first use, as run, demo and simulate do)"
)

DESCRIPTION = "Inspect policy artifacts: `export` the explicit matrices, `query` one situation, `trends`."


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare this subcommand's arguments."""
    sub = parser.add_subparsers(dest="policy_command", metavar="ACTION")
    ex = sub.add_parser(
        "export",
        help="write one level's explicit matrices (small models) to .npz",
        description="Write gamma, cost (S x A, to minimise) and P{a}_data/P{a}_indices/P{a}_indptr (CSR, S rows "
        "per action) of one level; with --policies also that artifact's values and policy.",
    )
    add_model_args(ex)
    ex.add_argument(
        "--level",
        choices=LEVELS,
        required=True,
        help="which MDP: uav (level 1, the per-UAV bidding) or central (level 2, the assignment)",
    )
    ex.add_argument("--out", type=Path, required=True, metavar="FILE.npz", help="the .npz file to write")
    ex.add_argument(
        "--policies",
        type=Path,
        metavar="DIR",
        help="also export the values and policy of this solved artifact (default: matrices only)",
    )
    q = sub.add_parser(
        "query",
        help="answer one situation (JSON on stdin) with bids, preferences and the assignment",
        description='Reads {"goals": [...], "assignment": [...], "uavs": [{"fault", "range", "location", '
        '"commitment", "available"}, ...]} on stdin and prints the bids, preferences and assignment.',
    )
    q.add_argument("--policies", type=Path, metavar="DIR", help=POLICIES_HELP)
    t = sub.add_parser(
        "trends",
        help="derive the paper's Tables 4 and 5 from solved policies: conditions under which each choice is made",
        description="For each top preference (level 1) and each central assignment: the conditions on the state "
        "variables under which it is chosen, with counts and shares.",
    )
    t.add_argument("--policies", type=Path, metavar="DIR", help=POLICIES_HELP)
    t.add_argument("--json", action="store_true", help="print the trends as JSON")


def load(policies_dir: Path | None, what: str) -> Any:
    """The solved policies with bids: `policies_dir`, else the cache of the default mission's model (solved if
    absent); a team artifact (no bids) is a one-line error naming `what` needs them."""
    from gcs_assign.provision import ProvisionError, policies_or_cache
    from policies.artifacts import ArtifactError, require_bids

    try:
        return require_bids(policies_or_cache(policies_dir), what)
    except (ProvisionError, ArtifactError) as exc:
        raise CommandError(str(exc)) from None


def _export(args: argparse.Namespace) -> int:
    from policies.artifacts import ArtifactError
    from policies.config import ModelError
    from policies.export import ExportError, export_npz

    model = model_from_args(args)
    try:
        info = export_npz(model, args.level, args.out, args.policies)
    except (ExportError, ArtifactError, ModelError) as exc:
        raise CommandError(str(exc)) from None
    except OSError as exc:
        raise CommandError(f"{args.out}: cannot write: {exc.strerror or exc}") from None
    size = f"{info['states']:,} states x {info['actions']} actions, {info['nonzeros']:,} nonzeros"
    print(f"{info['out']}: level {args.level}, {size}")
    return 0


def _query(args: argparse.Namespace) -> int:
    from policies.config import ModelError

    pol = load(args.policies, "policy query")
    text = sys.stdin.read()
    try:
        situation = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CommandError(f"stdin: not valid JSON ({exc})") from None
    try:
        answer = pol.query(situation)
    except (ValueError, ModelError) as exc:
        raise CommandError(str(exc)) from None
    print(json.dumps(answer))
    return 0


def _trends(args: argparse.Namespace) -> int:
    from policies.trends import format_trends, trends

    pol = load(args.policies, "policy trends")
    try:
        d = trends(pol)
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    print(json.dumps(d) if args.json else format_trends(d))
    return 0


def run(args: argparse.Namespace) -> int:
    """Dispatch to export / query / trends."""
    action = getattr(args, "policy_command", None)
    if action == "export":
        return _export(args)
    if action == "query":
        return _query(args)
    if action == "trends":
        return _trends(args)
    print("gcs-assign policy: choose an action: export, query or trends (see --help)", file=sys.stderr)
    return 2
