"""`gcs-assign goals`: list or change goal priorities of a running station through its control API."""

from __future__ import annotations

import argparse
import json
from typing import Any

from gcs_assign.cli import CommandError
from gcs_assign.control import ControlError, parse_priority, resolve_client

DESCRIPTION = "List or change goal priorities of a running station through its control API."


TOKEN_HELP_CHANGE = (
    "the station's control API token, needed for this change (default: $GCS_ASSIGN_TOKEN, else the running "
    "station's control file)"
)
TOKEN_HELP_READ = (
    "the station's control API token: reads need it only when the API listens beyond loopback "
    "(default: $GCS_ASSIGN_TOKEN, else the running station's control file)"
)


def add_endpoint_options(parser: argparse.ArgumentParser, *, changes: bool = False) -> None:
    """Options shared by `goals`, `status` and `vehicle`: where the station's control API is and its token
    (`changes`: the command changes the station, so the token is always needed)."""
    parser.add_argument(
        "--control",
        metavar="HOST:PORT",
        help="the station's control API (default: the one running station's control-HOST-PORT.json)",
    )
    parser.add_argument(
        "--token",
        help=TOKEN_HELP_CHANGE if changes else TOKEN_HELP_READ,
    )
    parser.add_argument(
        "--state-dir",
        metavar="DIR",
        help="where stations write control-HOST-PORT.json (default: $GCS_ASSIGN_STATE_DIR, "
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
    add_endpoint_options(p_set, changes=True)


def _achieved(value: Any) -> str:
    """The server sends how often a goal was achieved (recurring goals can be achieved again): yes/no, with the
    count when more than once."""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return "no" if value <= 0 else ("yes" if value == 1 else f"yes ({value}x)")
    return "-"


def _assigned(value: Any) -> str:
    if isinstance(value, list):
        return ", ".join(f"UAV {v}" for v in value) if value else "-"
    return "-" if value is None else f"UAV {value}"


def format_goals(goals: list[dict[str, Any]]) -> str:
    """A small table of goals: id, region, priority, achieved (yes/no), assigned UAVs (as GET /goals sends)."""
    lines = [f"{'goal':>4}  {'region':>6}  {'priority':<8}  {'achieved':<9}  assigned"]
    for g in goals:
        region = g.get("region")
        lines.append(
            f"{g.get('id', '?')!s:>4}  {'-' if region is None else region!s:>6}  {g.get('priority', '?')!s:<8}  "
            f"{_achieved(g.get('achieved')):<9}  {_assigned(g.get('assigned'))}"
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
