"""`gcs-assign status`: show the state of a running station (vehicles, goals, link) through its control API."""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

from gcs_assign.cli import CommandError
from gcs_assign.commands.goals import add_endpoint_options, format_goals
from gcs_assign.control import ControlError, resolve_client

DESCRIPTION = "Show the state of a running station: vehicles, goals and link counters."


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare `status [--json]` and the endpoint options."""
    parser.add_argument("--json", action="store_true", help="print the raw GET /status document")
    add_endpoint_options(parser)


def _num(value: Any, fmt: str) -> str:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return "-"
    return format(value, fmt)


def _assignment(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, int) and not isinstance(value, bool):
        return "none" if value == 0 else f"goal {value}"
    return str(value)


def _vehicle_key(key: Any) -> int:
    return int(key) if str(key).isdigit() else 10**9


def format_status(status: dict[str, Any]) -> str:
    """Human-readable status as GET /status sends it: a header, the vehicle table (with flight mode and the
    vehicle's state phrase when the station sends one), the goals table and the link counters."""
    out = []
    head = []
    station = status.get("station")
    if isinstance(station, dict):
        head.append("station " + " ".join(f"{k} {v}" for k, v in station.items()))
    if isinstance(status.get("sim_time"), int | float):
        head.append(f"sim time {_num(status['sim_time'], '.1f')} s")
    if "epoch" in status:
        head.append(f"decision epoch {status['epoch']}")
    uploads = status.get("uploads")
    if isinstance(uploads, dict):
        head.append("uploads " + ", ".join(f"{k} {v}" for k, v in uploads.items()))
    if head:
        out.append("  ".join(head))
    vehicles = status.get("vehicles") or {}
    with_state = any(isinstance(v, dict) and "state" in v for v in vehicles.values())
    out.append(
        f"{'sysid':>5}  {'soc':>5}  {'range':<8}  {'fault':>5}  {'avail':<5}  {'region':>6}  {'mode':<10}  "
        f"{'assignment':<10}  {'hb age':>7}" + ("  state" if with_state else "")
    )
    for key in sorted(vehicles, key=_vehicle_key):
        v = vehicles[key] if isinstance(vehicles[key], dict) else {}
        flags = v.get("range_flags")
        flags_text = "".join(str(int(bool(f))) for f in flags) if isinstance(flags, list) else "-"
        age = _num(v.get("last_heartbeat_age_s"), ".1f")
        fault = v.get("fault_index")
        region = v.get("region")
        row = (
            f"{key!s:>5}  {_num(v.get('soc'), '.2f'):>5}  {flags_text:<8}  {'-' if fault is None else fault!s:>5}  "
            f"{'yes' if v.get('available') else 'no':<5}  {'-' if region is None else region!s:>6}  "
            f"{v.get('mode') or '-'!s:<10}  {_assignment(v.get('assignment')):<10}  "
            f"{age + ' s' if age != '-' else '-':>7}"
        )
        if with_state:
            state = v.get("state")
            row += f"  {state if state else '-'}"
        out.append(row)
    if not vehicles:
        out.append("  (no vehicles heard yet)")
    goals = status.get("goals")
    if isinstance(goals, list):
        out.append("")
        out.append(format_goals(goals))
    link = status.get("link")
    if isinstance(link, dict):
        rejected = link.get("rejected") if isinstance(link.get("rejected"), dict) else {}
        parts = ", ".join(f"{k} {v}" for k, v in rejected.items())
        out.append("")
        alarm = "  ALARM: a sysid was claimed from a second address" if link.get("alarm") else ""
        out.append(f"link: received {link.get('received', '-')}; rejected: {parts or '-'}{alarm}")
    return "\n".join(out)


def run(args: argparse.Namespace) -> int:
    """Fetch GET /status and print it as a table (or JSON with --json)."""
    try:
        client = resolve_client(args.control, args.token, state_dir=args.state_dir, timeout=args.timeout)
        status = client.get_status()
    except ControlError as exc:
        raise CommandError(str(exc)) from None
    print(json.dumps(status, indent=2) if args.json else format_status(status))
    return 0
