"""`gcs-assign vehicle`: operator actions on one vehicle of a running station (`charged`: battery swap done)."""

from __future__ import annotations

import argparse
import json

from gcs_assign.cli import CommandError
from gcs_assign.commands.goals import add_endpoint_options
from gcs_assign.control import ControlError, resolve_client

DESCRIPTION = (
    "Operator actions on one vehicle of a running station. `charged SYSID` tells the station that the vehicle's "
    "battery was swapped or charged at base, so that it can be given goals again (POST /vehicles/{sysid}/charged)."
)


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare `vehicle charged SYSID`."""
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    p = sub.add_parser(
        "charged",
        help="mark a vehicle's battery swap done",
        description="Tell the station that vehicle SYSID has a charged battery again (swap done at base).",
    )
    p.add_argument("sysid", type=int, metavar="SYSID", help="the vehicle's MAVLink system id (1..255)")
    p.add_argument("--json", action="store_true", help="print the station's answer as JSON")
    add_endpoint_options(p, changes=True)


def run(args: argparse.Namespace) -> int:
    """Send the action to the station; errors (no station, unknown sysid, token) are one line, exit 2."""
    if not 1 <= args.sysid <= 255:
        raise CommandError(f"bad sysid {args.sysid}: a MAVLink system id is 1..255")
    try:
        client = resolve_client(args.control, args.token, state_dir=args.state_dir, timeout=args.timeout)
        answer = client.mark_charged(args.sysid)
    except ControlError as exc:
        if exc.status == 404 and "no such endpoint" in str(exc):
            raise CommandError(f"{exc} (this station does not support marking a battery swap)") from None
        raise CommandError(str(exc)) from None
    if args.json:
        print(json.dumps(answer, indent=2))
    else:
        state = answer.get("state") if isinstance(answer, dict) else None
        print(f"vehicle {args.sysid}: battery swap recorded" + (f"; now {state}" if state else ""))
    return 0
