"""`gcs-assign run`: run the base station on a MAVLink link (telemetry -> state -> bids -> assignment -> missions)."""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gcs_assign.cli import CommandError

DESCRIPTION = (
    "Run the base station beside a GCS on a MAVLink link: it turns each vehicle's telemetry into the paper's "
    "state variables, looks up the bids and the central policy, and uploads search missions (or sends a "
    "vehicle home to charge or for service) whenever the state changes."
)


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare `run`'s arguments."""
    parser.add_argument(
        "--connect",
        required=True,
        metavar="URL",
        help="MAVLink link as pymavlink takes it: udpin:0.0.0.0:14550, tcp:HOST:PORT, /dev/ttyUSB0,57600",
    )
    add_station_arguments(parser)
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S wall seconds (default: run until Ctrl-C / SIGTERM)")  # fmt: skip


def add_station_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments shared by `run` and `demo`."""
    parser.add_argument("--mission", metavar="FILE", help="mission TOML (default: the built-in paper case study)")
    parser.add_argument(
        "--policies",
        metavar="DIR",
        help="solved policy artifacts (default: solve the mission's model, cached by model hash)",
    )
    parser.add_argument("--rrd", metavar="PATH", help="write the Rerun recording here")
    parser.add_argument("--rerun-connect", metavar="URL", help="also stream live to a running Rerun viewer")
    parser.add_argument(
        "--control",
        metavar="HOST:PORT",
        default="127.0.0.1:0",
        help="operator HTTP API address (default 127.0.0.1, ephemeral port); 'off' disables it",
    )
    parser.add_argument("--token", help="control API token (default: generated, written to the runtime file)")
    parser.add_argument("--journal", metavar="FILE", help="crash-safe journal (SQLite); restart resumes from it")
    parser.add_argument(
        "--signing-key",
        metavar="FILE",
        help="MAVLink 2 signing key: 32 raw bytes, or a passphrase (SHA-256, as MAVProxy)",
    )
    parser.add_argument(
        "--require-signing", action="store_true", help="reject (and count) unsigned frames; needs --signing-key"
    )
    parser.add_argument("--sysid", type=int, default=254, help="the station's own MAVLink system id (default 254)")
    parser.add_argument("--compid", type=int, default=191,
                        help="own component id (default 191, onboard computer: not 255, beside QGC)")  # fmt: skip


@dataclass
class Running:
    """A station with its link, run log, journal and control server, ready to step."""

    station: Any
    link: Any
    runlog: Any | None
    journal: Any | None
    control: Any | None
    state_dir: Path | None


def _host_port(spec: str) -> tuple[str, int]:
    host, sep, port = spec.rpartition(":")
    if not sep or not port.isdigit() or not host:
        raise CommandError(f"--control: expected HOST:PORT, got {spec!r}")
    return host, int(port)


@contextlib.contextmanager
def open_station(
    args: argparse.Namespace, connect: str, *, meta: dict[str, Any] | None = None, policy: Any | None = None
) -> Iterator[Running]:
    """Build the station from CLI arguments; closes link, log, journal and control server on exit."""
    from gcs_assign.journal import Journal, JournalError
    from gcs_assign.mavlink.link import Link, LinkError
    from gcs_assign.mission import MissionError, default_mission, load_mission
    from gcs_assign.provision import ProvisionError, obtain_policies
    from gcs_assign.station import Station

    if not 1 <= args.sysid <= 255 or not 0 <= args.compid <= 255:
        raise CommandError("--sysid must be 1..255 and --compid 0..255")
    signing = None
    if getattr(args, "require_signing", False) and not getattr(args, "signing_key", None):
        raise CommandError("--require-signing needs --signing-key FILE")
    if getattr(args, "signing_key", None):
        from gcs_assign.mavlink.signing import SigningConfig, SigningError, load_key

        try:
            signing = SigningConfig(load_key(args.signing_key), require=bool(args.require_signing))
        except SigningError as exc:
            raise CommandError(str(exc)) from exc
    try:
        mission = load_mission(args.mission) if args.mission else default_mission()
    except MissionError as exc:
        raise CommandError(str(exc)) from exc
    except OSError as exc:
        raise CommandError(f"{args.mission}: {exc.strerror or exc}") from exc
    if policy is None:  # a caller (tools/evaluate.py) may pass any object with the decide.PolicyLookup methods
        try:
            policy = obtain_policies(mission, args.policies)
        except ProvisionError as exc:
            raise CommandError(str(exc)) from exc
    with contextlib.ExitStack() as stack:
        try:
            link = stack.enter_context(Link(connect, sysid=args.sysid, compid=args.compid, signing=signing))
        except LinkError as exc:
            raise CommandError(f"--connect {connect}: {exc}") from exc
        runlog = None
        if args.rrd or args.rerun_connect:
            from gcs_assign.runlog import RunLog, RunLogError

            try:
                runlog = stack.enter_context(
                    RunLog(args.rrd, rerun_connect=args.rerun_connect, meta={"mission": mission.name, **(meta or {})})
                )
            except RunLogError as exc:
                raise CommandError(str(exc)) from exc
            runlog.log_layout(
                [(r.id, [r.frame.to_latlon(e, n) for e, n in r.polygon], r.frame.to_latlon(*r.centroid))
                 for r in mission.area.regions],
                [(g.id, g.region, g.priority_value) for g in mission.goals],
                (mission.base.lat, mission.base.lon),
                (mission.area.origin_lat, mission.area.origin_lon),
                sysids=mission.sysids,
                to_local=mission.frame.to_en,
            )  # fmt: skip
        journal = None
        if args.journal:
            try:
                journal = Journal(args.journal, mission_key=f"{mission.name}")
            except JournalError as exc:
                raise CommandError(str(exc)) from exc
            stack.callback(journal.close)
        try:
            station = Station(mission, policy, link, runlog=runlog, journal=journal)
        except ValueError as exc:
            raise CommandError(str(exc)) from exc
        control = None
        state_dir = None
        if args.control != "off":
            from gcs_assign.control import ControlServer, default_state_dir, remove_runtime_file, write_runtime_file

            host, port = _host_port(args.control)
            control = ControlServer(
                host,
                port,
                token=args.token,
                get_status=station.status,
                get_goals=station.goal_list,
                set_goal=station.set_goal,
            )
            try:
                control.start()
            except OSError as exc:
                raise CommandError(f"--control {args.control}: {exc.strerror or exc}") from exc
            stack.callback(control.stop)
            state_dir = default_state_dir()
            try:
                write_runtime_file(state_dir, control.url, control.token)
                stack.callback(remove_runtime_file, state_dir, control.url)
            except OSError:
                state_dir = None
        yield Running(station, link, runlog, journal, control, state_dir)


def run(args: argparse.Namespace) -> int:
    """Run the station until Ctrl-C, SIGTERM or --duration."""
    stop = threading.Event()
    with contextlib.suppress(ValueError):  # not in the main thread (tests): no signal handlers
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with open_station(args, args.connect) as r:
        print(f"gcs-assign: station sysid {args.sysid} on {args.connect}", file=sys.stderr)
        if r.control is not None:
            print(f"gcs-assign: control API {r.control.url}", file=sys.stderr)
        t_end = None if args.duration is None else time.monotonic() + args.duration
        with contextlib.suppress(KeyboardInterrupt):
            r.station.run(until=lambda: stop.is_set() or (t_end is not None and time.monotonic() >= t_end))
        st = r.station
        print(
            f"gcs-assign: stopped after {len(st.decisions)} decisions, {st.uploads['ok']} uploads; "
            f"goals {list(st.goals.priorities)}",
            file=sys.stderr,
        )
    return 0
