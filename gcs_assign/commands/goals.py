"""`gcs-assign goals`: list or change goal priorities of a running station through its control API."""

from __future__ import annotations

import argparse
import json
from typing import Any

from gcs_assign.cli import CommandError
from gcs_assign.control import ControlError, parse_priority, resolve_client

DESCRIPTION = "List or change goal priorities of a running station through its control API."


def add_endpoint_options(parser: argparse.ArgumentParser) -> None:
    """Options shared by `goals` and `status`: where the station's control API is and its token."""
    parser.add_argument(
        "--control",
        metavar="HOST:PORT",
        help="the station's control API (default: the URL in the running station's control.json)",
    )
    parser.add_argument(
        "--token",
        help="bearer token for changes (default: $GCS_ASSIGN_TOKEN, else the running station's control.json)",
    )
    parser.add_argument(
        "--state-dir",
        metavar="DIR",
        help="where control.json is (default: $GCS_ASSIGN_STATE_DIR, "
        "$XDG_RUNTIME_DIR/gcs-assign or ~/.cache/gcs-assign)",
    )
    parser.add_argument("--timeout", type=float, default=5.0, metavar="S", help="request timeout in seconds")


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare `goals list` and `goals set J PRIORITY`."""
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    p_list = sub.add_parser("list", help="list the goals and their priorities", description="List the goals.")
    p_list.add_argument("--json", action="store_true", help="print the goals as JSON")
    add_endpoint_options(p_list)
    p_set = sub.add_parser("set", help="change a goal's priority", description="Change a goal's priority.")
    p_set.add_argument("goal", type=int, metavar="J", help="goal number (1..k)")
    p_set.add_argument("priority", metavar="PRIORITY", help="none, low or high (or 0, 1, 2)")
    p_set.add_argument("--json", action="store_true", help="print the updated goal as JSON")
    add_endpoint_options(p_set)


def format_goals(goals: list[dict[str, Any]]) -> str:
    """A small table of goals: id, region, priority, achieved, assigned UAV."""
    lines = [f"{'goal':>4}  {'region':>6}  {'priority':<8}  {'achieved':<8}  assigned"]
    for g in goals:
        assigned = g.get("assigned_to")
        done = g.get("achieved")
        done_text = ("yes" if done else "no") if isinstance(done, bool) or done is None else str(done)
        lines.append(
            f"{g.get('id', '?')!s:>4}  {g.get('region', '-')!s:>6}  {g.get('priority', '?')!s:<8}  "
            f"{done_text:<8}  {'-' if assigned is None else f'UAV {assigned}'}"
        )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run `goals list` or `goals set` against the station; errors are one line (exit 2)."""
    try:
        client = resolve_client(args.control, args.token, state_dir=args.state_dir, timeout=args.timeout)
        if args.action == "list":
            goals = client.get_goals()
            print(json.dumps(goals, indent=2) if args.json else format_goals(goals))
            return 0
        try:
            priority = parse_priority(args.priority)
        except ValueError as exc:
            raise CommandError(str(exc)) from None
        if args.goal < 1:
            raise CommandError(f"bad goal number {args.goal}: goals are numbered from 1")
        goal = client.set_goal(args.goal, priority)
    except ControlError as exc:
        raise CommandError(str(exc)) from None
    if args.json:
        print(json.dumps(goal, indent=2))
    else:
        print(f"goal {goal.get('id', args.goal)}: priority {goal.get('priority', '?')}")
    return 0
