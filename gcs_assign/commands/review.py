"""`gcs-assign review`: print a summary of a recorded run (.rrd): decisions, uploads, goals achieved, faults."""

from __future__ import annotations

import argparse
import json
from typing import Any

from gcs_assign.cli import CommandError

DESCRIPTION = "Print a summary of a recorded run (.rrd): decisions, uploads, goals achieved, faults."


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare `review RRD [--json]`."""
    parser.add_argument("rrd", metavar="RUN.rrd", help="a recording written by `gcs-assign run` or `demo`")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def _t(value: Any) -> str:
    return "   -   " if value is None else f"{value:7.1f}"


UNKNOWN_FAULT = 0  # what the station records while a vehicle's fault index is not yet known (valid: 1..18)


def _fault(value: Any) -> str:
    """A fault index as read back: 1..18 (Table 1 rows), or 'unknown' for the station's 0 / a missing value."""
    if value is None or value == UNKNOWN_FAULT:
        return "unknown (0: not yet estimated)"
    return str(value)


def _fault_change(f: dict[str, Any]) -> str:
    if f.get("previous") is None:
        return f"fault index {_fault(f.get('fault_index'))} at its first sample"
    return f"fault index {_fault(f.get('previous'))} -> {_fault(f.get('fault_index'))}"


def format_summary(path: str, s: dict[str, Any]) -> str:
    """The summary as readable text: header, decisions, uploads, goals achieved, faults, vehicles."""
    footer = "complete" if s.get("complete") else "no footer (the writer did not close it)"
    lines = [
        f"{path}: recording {s.get('recording_id')} ({s.get('application_id')}), "
        f"{s.get('sim_seconds', 0.0):.1f} s simulated, {footer}"
    ]
    meta = s.get("meta") or {}
    if meta:
        lines.append("  " + ", ".join(f"{k} {v}" for k, v in meta.items()))
    decisions = s.get("decisions", [])
    lines.append(f"\ndecisions ({len(decisions)}):")
    lines.extend(
        f"  #{d['epoch']:<4} t={_t(d.get('sim_time'))} s  {d.get('trigger')!s:<16} assignment {tuple(d['assignment'])}"
        for d in decisions
    )
    uploads = s.get("uploads", [])
    failed = sum(1 for u in uploads if u.get("result") != "ok")
    lines.append(f"\nuploads ({len(uploads)}, {failed} not ok):")
    lines.extend(
        f"  t={_t(u.get('sim_time'))} s  UAV {u['sysid']} goal {u.get('goal')}: {u.get('n_items')} items, "
        f"{u.get('result')} ({u.get('retries')} retries)"
        for u in uploads
    )
    achieved = s.get("goals_achieved", [])
    lines.append(f"\ngoals achieved ({len(achieved)}):")
    lines.extend(f"  goal {g['goal']} at t={_t(g.get('sim_time'))} s" for g in achieved)
    faults = s.get("faults", [])
    lines.append(f"\nfault changes ({len(faults)}; fault index 1..18 as in Table 1, 1 = healthy):")
    lines.extend(f"  t={_t(f.get('sim_time'))} s  UAV {f['sysid']}: {_fault_change(f)}" for f in faults)
    vehicles = s.get("vehicles", [])
    lines.append(f"\nvehicles ({len(vehicles)}):")
    for v in vehicles:
        soc = (
            "soc "
            + " -> ".join("-" if v.get(k) is None else f"{v[k]:.2f}" for k in ("soc_first", "soc_last"))
            + ("" if v.get("soc_min") is None else f" (min {v['soc_min']:.2f})")
        )
        lines.append(
            f"  UAV {v['sysid']}: {v.get('samples')} samples, {soc}, fault {_fault(v.get('fault_index_last'))}, "
            f"{'available' if v.get('available_last') else 'unavailable'}, {v.get('distance_m', 0.0):.0f} m flown"
        )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Read the recording back and print its summary; a missing or corrupt file is a one-line error."""
    from gcs_assign.runlog import RunLogError, summarise  # rerun is slow to import: only when reviewing

    try:
        summary = summarise(args.rrd)
    except RunLogError as exc:
        raise CommandError(str(exc)) from None
    print(json.dumps(summary, indent=2) if args.json else format_summary(args.rrd, summary))
    return 0
