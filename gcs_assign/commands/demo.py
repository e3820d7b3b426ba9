"""`gcs-assign demo`: the main job on its built-in default (mock fleet, paper case study, Rerun log written)."""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from gcs_assign.cli import CommandError

DESCRIPTION = (
    "Start the mock SITL fleet (its own process) with the paper's Figure 6 layout and a Table 3 initial "
    "situation, solve or load the policies, run the station until every goal is achieved (or a bound passes), "
    "write the Rerun recording and print a summary."
)
CASES = {1: "normal", 2: "UAV 2 severe fault", 3: "UAV 1 low battery"}


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare `demo`'s arguments."""
    parser.add_argument(
        "--case",
        type=int,
        choices=sorted(CASES),
        default=1,
        help="Table 3 initial situation: 1 normal, 2 UAV 2 severe fault, 3 UAV 1 low battery",
    )
    parser.add_argument("--speed", type=float, default=25.0, help="simulation speed-up of the mock fleet (default 25)")
    parser.add_argument("--rrd", metavar="PATH", help="Rerun recording path (default ./gcs-assign-demo-caseN.rrd)")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object on stdout")
    parser.add_argument("--quiet", action="store_true", help="no live progress lines on stderr, only the summary")
    parser.add_argument(
        "--policies",
        metavar="DIR",
        help="solved policy artifacts (default: solve the mission's model, cached by model hash)",
    )
    parser.add_argument("--max-sim-s", type=float, default=2400.0, metavar="S",
                        help="stop after S simulated seconds (the mock fleet's clock; default 2400)")  # fmt: skip
    parser.add_argument("--max-wall-s", type=float, default=110.0, metavar="S",
                        help="stop after S wall-clock (real) seconds (default 110)")  # fmt: skip
    parser.add_argument("--seed", type=int, default=0, help="seed of the mock fleet")
    parser.add_argument(
        "--scenario", metavar="FILE", help="mock fleet scenario (default: the mock's built-in case matching --case)"
    )
    parser.add_argument("--mission", metavar="FILE", help="mission TOML (default: the built-in paper case study)")
    parser.add_argument(
        "--mock-arg",
        action="append",
        default=[],
        metavar="ARG",
        help="extra argument passed to sitl-mock (repeatable), e.g. --mock-arg=--signing-key=K",
    )
    parser.add_argument("--journal", metavar="FILE", help="crash-safe journal (SQLite)")
    parser.add_argument(
        "--signing-key",
        metavar="FILE",
        help="sign the link (station and mock fleet) with this MAVLink 2 key or passphrase file",
    )
    parser.add_argument(
        "--require-signing", action="store_true", help="station and mock reject unsigned frames (needs --signing-key)"
    )
    parser.add_argument("--mock-out", action="append", default=[], metavar="URL",
                        help="a further --out of the mock fleet (QGC or MAVSDK beside the station)")  # fmt: skip
    parser.add_argument("--vehicles", type=int, metavar="Z",
                        help="a team beyond the paper: Z UAVs on a generated layout (with --goals; docs/teams.md), "
                        "decided by multiagent rollout")  # fmt: skip
    parser.add_argument("--goals", type=int, metavar="K", help="goals of the generated layout (with --vehicles)")


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_mock(case: int, port: int, speed: float, seed: int, scenario: str | None, extra: list[str],
               duration_s: float) -> subprocess.Popen[bytes]:  # fmt: skip
    """Start `sitl-mock` as its own process, sending to the station's UDP port on loopback."""
    cmd = [
        sys.executable, "-m", "sitl_mock.cli", "--vehicles", "2", "--out", f"udpout:127.0.0.1:{port}",
        "--scenario", scenario or f"builtin:case{case}", "--speed", str(speed), "--seed", str(seed),
        "--duration", str(duration_s), *extra,
    ]  # fmt: skip
    return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _station_args(args: argparse.Namespace, rrd: str) -> argparse.Namespace:
    return argparse.Namespace(
        mission=args.mission, policies=args.policies, rrd=rrd, rerun_connect=None, control="127.0.0.1:0",
        token=None, journal=args.journal, sysid=254, compid=191,
        signing_key=getattr(args, "signing_key", None), require_signing=getattr(args, "require_signing", False),
    )  # fmt: skip


LEGEND = (
    "legend: goals [g1, g2, ...] are the goals' priorities just before a decision (2 high, 1 low, 0 none: achieved\n"
    "        or withdrawn); assignment [a1, a2] is the goal each UAV is given, UAV 1 first (0: no goal, it stays\n"
    "        home or goes home to charge or for service). Every event (a goal achieved, a fault, a range or\n"
    "        availability change, a UAV entering another region) triggers a decision; when it leaves every UAV\n"
    "        on its task the same assignment repeats (the sequence line collapses those repeats)."
)


def decision_epochs(events: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per decision, from the station's decision events: epoch, sim_s, trigger, goals (the priorities
    before that decision) and the assignment it made."""
    return [
        {
            "epoch": ev.get("epoch"),
            "sim_s": round(float(ev.get("sim") or 0.0), 3),
            "trigger": ev.get("trigger"),
            "goals": list(ev.get("goals") or []),
            "assignment": list(ev.get("assignment") or []),
        }
        for ev in events
        if ev.get("kind") == "decision"
    ]


def thrash(epochs: list[dict[str, Any]]) -> list[str]:
    """What an operator would call thrashing, from `decision_epochs` rows: a UAV assigned a goal already achieved
    (priority 0 before that decision), or taken off a goal that is still open straight to another goal (an
    abandoned sweep). A UAV sent home first (assignment 0) and later given another goal abandons nothing."""
    out: list[str] = []
    prev: list[int] | None = None
    for row in epochs:
        goals, assign = row["goals"], row["assignment"]
        for i, j in enumerate(assign):
            if j > 0 and goals[j - 1] == 0:
                out.append(f"epoch {row['epoch']}: UAV {i + 1} assigned achieved goal {j}")
            was = prev[i] if prev is not None else 0
            if was > 0 and j > 0 and j != was and goals[was - 1] > 0:
                out.append(f"epoch {row['epoch']}: UAV {i + 1} left open goal {was} for goal {j}")
        prev = assign
    return out


def short_trigger(trigger: Any, width: int = 18) -> str:
    """A decision's trigger list for a table cell: the first causes, then how many more."""
    parts = str(trigger).split(",")
    shown = parts[0]
    for n, part in enumerate(parts[1:], start=1):
        rest = len(parts) - n
        if len(f"{shown},{part}") + len(f" +{rest - 1}") > width:
            return f"{shown} +{rest}"
        shown = f"{shown},{part}"
    return shown


def summary_text(res: dict[str, Any]) -> str:
    """The readable summary: assignment sequence, each decision epoch (goals before -> assignment), a legend,
    uploads, time."""
    lines = [
        f"case {res['case']} ({CASES[res['case']]}): all goals achieved: {res['all_goals_achieved']}",
        "assignment sequence: " + " -> ".join(str(a) for a in res["assignments"]),
        "decision epochs (sim s, trigger, goals before -> assignment):",
    ]
    lines += [
        f"  #{e['epoch']:<3} t={e['sim_s']:7.1f}  {short_trigger(e['trigger']):<18} goals {e['goals']}  "
        f"assignment {e['assignment']}"
        for e in res.get("epochs", [])
    ]
    lines.append(LEGEND)
    lines.append(f"uploads: {res['uploads']}  decisions: {res['decisions']}")
    lines.append(f"time: {res['sim_seconds']:.1f} s simulated, {res['wall_seconds']:.1f} s wall")
    lines.append(f"run log: {res['rrd']}  (gcs-assign review {res['rrd']})")
    return "\n".join(lines)


def execute(args: argparse.Namespace, policy: Any | None = None) -> tuple[dict[str, Any], Any]:
    """Run the demo once; returns the JSON result and the finished Station (for tests and tools)."""
    from gcs_assign.commands.run import open_station

    if args.speed <= 0 or not args.speed < 1000:
        raise CommandError(f"--speed must be in (0, 1000), got {args.speed}")
    rrd = args.rrd or f"gcs-assign-demo-case{args.case}.rrd"
    t0 = time.monotonic()
    port = _free_udp_port()
    sargs = _station_args(args, rrd)
    extra = list(args.mock_arg) + [f"--out={o}" for o in getattr(args, "mock_out", [])]
    if getattr(args, "signing_key", None):
        extra += ["--signing-key", str(args.signing_key)] + (["--require-signing"] if args.require_signing else [])
    meta = {"case": args.case, "speed": args.speed}
    with open_station(sargs, f"udpin:127.0.0.1:{port}", meta=meta, policy=policy) as r:
        # The demo stops the mock itself; --duration only bounds an orphaned mock. It is given as simulated
        # seconds large enough for both of the demo's bounds, so it is long enough whether sitl-mock counts it in
        # simulated or in wall seconds.
        bound_s = max(args.max_sim_s, args.max_wall_s * args.speed) + 60.0
        mock = start_mock(args.case, port, args.speed, args.seed, args.scenario, extra, duration_s=bound_s)
        st = r.station
        st.started = st.clock()
        if not getattr(args, "quiet", True):  # the CLI says; a tool's own Namespace gets no progress lines
            from gcs_assign.console import ConsolePrinter

            print(f"demo: case {args.case} ({CASES[args.case]}) at speed {args.speed:g}; progress:", file=sys.stderr)
            st.listeners.append(ConsolePrinter(prefix="  "))
        try:
            finished_epoch: list[int] = []

            def done() -> bool:
                if mock.poll() is not None:
                    return True
                if st.all_goals_achieved() and not finished_epoch:
                    finished_epoch.append(st.epoch)
                # one more decision after the last goal (the paper's trajectories end in [0, 0])
                if finished_epoch and (st.epoch > finished_epoch[0] or all(a == 0 for a in st.assignment)):
                    return True
                return st.sim_time > args.max_sim_s

            st.run(until=done, max_wall_s=args.max_wall_s)
        finally:
            if mock.poll() is None:
                mock.terminate()
            try:
                _, err = mock.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                mock.kill()
                _, err = mock.communicate()
        if mock.returncode not in (0, -15, None) and not st.decisions:
            raise CommandError(
                f"the mock fleet exited with status {mock.returncode}: {err.decode(errors='replace')[-300:]}"
            )
        res = {
            "case": args.case,
            "all_goals_achieved": st.all_goals_achieved(),
            "assignments": st.assignment_sequence(),
            "decisions": len(st.decisions),
            "epochs": decision_epochs(st.events),
            "uploads": st.uploads["ok"],
            "rrd": str(Path(rrd).resolve()),
            "sim_seconds": round(st.sim_time, 3),
            "wall_seconds": round(time.monotonic() - t0, 3),
        }
    return res, st


def _team(args: argparse.Namespace) -> Any | None:
    """--vehicles Z --goals K: a generated mission (level 1 solved and cached) and its rollout station policy."""
    if args.vehicles is None and args.goals is None:
        return None
    if args.vehicles is None or args.goals is None or args.mission or args.policies:
        raise CommandError("--vehicles and --goals go together, without --mission or --policies")
    from gcs_assign.layout_model import LayoutError, demo_team
    from gcs_assign.provision import cache_dir

    out = cache_dir() / "teams"
    out.mkdir(parents=True, exist_ok=True)
    try:
        mission_path, policy = demo_team(args.vehicles, args.goals, out)
    except LayoutError as exc:
        raise CommandError(str(exc)) from None
    args.mission = str(mission_path)
    args.mock_arg = [*args.mock_arg, f"--vehicles={args.vehicles}"]
    return policy


def run(args: argparse.Namespace) -> int:
    """Run the demo and print the summary (or the JSON result)."""
    res, _ = execute(args, policy=_team(args))
    if args.json:
        print(json.dumps(res))
    else:
        print(summary_text(res))
    return 0 if res["all_goals_achieved"] else 1
