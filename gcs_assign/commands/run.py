"""`gcs-assign run`: run the base station on a MAVLink link (telemetry -> state -> bids -> assignment -> missions)."""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gcs_assign.cli import CommandError

DESCRIPTION = """\
Run the base station beside a GCS on a MAVLink link: it turns each vehicle's telemetry into the paper's
state variables, looks up the bids and the central policy, and uploads search missions (or sends a vehicle
home to charge or for service) whenever the state changes. One console line per decision, goal change,
failed upload and vehicle lost/back (--quiet: none)."""
EPILOG = """\
examples:
  gcs-assign run --connect udpin:0.0.0.0:14550 --mission my-mission.toml --policies policies/ --rrd run.rrd
  gcs-assign run --connect tcp:127.0.0.1:5760 --connect udpin:0.0.0.0:14550 --signing-key fleet.key

serial links (--connect /dev/ttyUSB0,57600) need pyserial: pip install 'gcs-assign[serial]'
"""


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare `run`'s arguments."""
    parser.add_argument(
        "--connect",
        required=True,
        action="append",
        metavar="URL",
        help="MAVLink link as pymavlink takes it: udpin:0.0.0.0:14550, udpout:HOST:PORT, tcp:HOST:PORT, "
        "tcpin:0.0.0.0:5760, or a serial port /dev/ttyUSB0,57600 (needs the serial extra, below); "
        "repeat --connect for several links",
    )
    parser.epilog = EPILOG
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    add_station_arguments(parser)
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S wall-clock (real) seconds, whatever the vehicles' clock says "
                             "(default: run until Ctrl-C / SIGTERM)")  # fmt: skip
    parser.add_argument("--quiet", action="store_true",
                        help="no live console lines (decisions, goals, failed uploads, vehicles lost/back); "
                             "warnings and errors still print")  # fmt: skip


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
    parser.add_argument(
        "--token", help="control API token (default: generated, written to this station's control file)"
    )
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
    if int(port) > 65535:
        raise CommandError(f"--control {spec}: port {port} is out of range (0..65535)")
    return host.strip("[]"), int(port)


def check_connect_url(url: str) -> None:
    """A one-line CommandError for a --connect URL that cannot work (bad port, bad baud, no pyserial), before any
    socket is opened or policy loaded (gcs_assign.mavlink.urls: no pymavlink import)."""
    from gcs_assign.mavlink.urls import LinkError, check_url

    try:
        check_url(url)
    except LinkError as exc:
        raise CommandError(f"--connect {exc}") from exc


def check_writable(path: str, option: str) -> None:
    """A one-line CommandError unless `path` can be written (tried for real; a new file is removed again)."""
    from gcs_assign.paths import unwritable_reason

    reason = unwritable_reason(path)
    if reason is not None:
        raise CommandError(f"{option} {path}: {reason}")


def _check_state_dir(folder: Path) -> None:
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        probe = folder / f".probe.{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise CommandError(
            f"cannot write the control file in {folder} ({exc.strerror or exc}): set GCS_ASSIGN_STATE_DIR to a "
            "writable directory, or --control off"
        ) from None


def _check_control_address(spec: str) -> tuple[str, int]:
    host, port = _host_port(spec)
    if port:  # a fixed port: find out now if it is taken, not after the policies are loaded
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        try:
            with socket.socket(family, socket.SOCK_STREAM) as probe:
                probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                probe.bind((host, port))
        except OSError as exc:
            raise CommandError(f"--control {spec}: cannot listen there ({exc.strerror or exc})") from None
    return host, port


def preflight(args: argparse.Namespace, urls: Sequence[str]) -> None:
    """Every cheap check of the arguments, before any slow work (policy loading or solving): link URLs, output
    files, the control address and its runtime-file directory. Each failure is one line (exit 2)."""
    if not 1 <= args.sysid <= 255 or not 0 <= args.compid <= 255:
        raise CommandError("--sysid must be 1..255 and --compid 0..255")
    if getattr(args, "require_signing", False) and not getattr(args, "signing_key", None):
        raise CommandError("--require-signing needs --signing-key FILE")
    for url in urls:
        check_connect_url(url)
    if getattr(args, "rrd", None):
        check_writable(args.rrd, "--rrd")
    if getattr(args, "journal", None):
        check_writable(args.journal, "--journal")
    if args.control != "off":
        from gcs_assign.control import default_state_dir

        _check_control_address(args.control)
        _check_state_dir(default_state_dir())


@contextlib.contextmanager
def open_station(
    args: argparse.Namespace,
    connect: str | Sequence[str],
    *,
    meta: dict[str, Any] | None = None,
    policy: Any | None = None,
) -> Iterator[Running]:
    """Build the station from CLI arguments; closes link, log, journal and control server on exit. Cheap checks and
    the link come first, so that a bad port or an unwritable output is reported before policies are loaded."""
    urls = [connect] if isinstance(connect, str) else list(connect)
    if not urls:
        raise CommandError("--connect: give at least one link URL")
    preflight(args, urls)  # before the imports below too: pymavlink and filterpy take seconds on a busy machine

    from gcs_assign.journal import Journal, JournalError
    from gcs_assign.mavlink.link import Link, LinkError
    from gcs_assign.mission import MissionError, default_mission, load_mission
    from gcs_assign.provision import ProvisionError, obtain_policies
    from gcs_assign.station import Station

    signing = None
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
    with contextlib.ExitStack() as stack:
        try:  # a pinned address silent past the mission's link-loss timeout gives way to a new one (docs/link.md)
            link = stack.enter_context(
                Link(urls, sysid=args.sysid, compid=args.compid, signing=signing,
                     repin_after_s=mission.link.heartbeat_timeout_s,
                     silence_warning_s=None)  # run's SilenceWatch says it, with advice (console.py)
            )  # fmt: skip
        except LinkError as exc:
            raise CommandError(f"--connect {' '.join(urls)}: {exc}") from exc
        if policy is None:  # a caller (tools/evaluate.py) may pass any object with the decide.PolicyLookup methods
            try:
                policy = obtain_policies(mission, args.policies)
            except ProvisionError as exc:
                raise CommandError(str(exc)) from exc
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
        if runlog is not None:
            runlog.sim_clock = lambda: station.sim_time  # rows logged inside a decision get the vehicles' time
        control = None
        state_dir = None
        if args.control != "off":
            from gcs_assign.control import (
                ControlServer,
                default_state_dir,
                remove_runtime_file,
                station_views,
                write_runtime_file,
            )

            host, port = _host_port(args.control)
            control = ControlServer(host, port, token=args.token, **station_views(station))
            try:
                control.start()
            except OSError as exc:
                raise CommandError(f"--control {args.control}: {exc.strerror or exc}") from exc
            stack.callback(control.stop)
            state_dir = default_state_dir()
            try:
                write_runtime_file(
                    state_dir, control.url, control.token, warn=lambda m: print(f"gcs-assign: warning: {m}",
                                                                                file=sys.stderr)
                )  # fmt: skip
                stack.callback(remove_runtime_file, state_dir, control.url)
            except OSError as exc:
                raise CommandError(f"cannot write the control file in {state_dir}: {exc.strerror or exc}") from exc
        yield Running(station, link, runlog, journal, control, state_dir)


def heard_sysids(station: Any) -> list[int]:
    """The mission vehicles whose HEARTBEAT the station has received."""
    return sorted(s.sysid for s in station.vehicles.values() if s.est.last_heartbeat_wall is not None)


def run(args: argparse.Namespace) -> int:
    """Run the station until Ctrl-C, SIGTERM or --duration, printing live console lines unless --quiet."""
    from gcs_assign import console
    from gcs_assign.console import ConsolePrinter, SilenceWatch

    stop = threading.Event()
    with contextlib.suppress(ValueError):  # not in the main thread (tests): no signal handlers
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
    urls = list(args.connect)
    with open_station(args, urls) as r:
        print(f"gcs-assign: station sysid {args.sysid} on {' and '.join(urls)}", file=sys.stderr)
        if r.control is not None:
            print(f"gcs-assign: control API {r.control.url}", file=sys.stderr)
        st = r.station
        if not getattr(args, "quiet", False):
            st.listeners.append(ConsolePrinter())
        t_end = None if args.duration is None else time.monotonic() + args.duration
        watch = SilenceWatch(
            urls,
            time.monotonic(),
            window_s=console.SILENCE_WARN_S,
            details=lambda: {**st.link.stats(), "sysids": list(st.sysids)},
        )
        next_check = [0.0]

        def until() -> bool:
            now = time.monotonic()
            if now >= next_check[0]:
                next_check[0] = now + 0.5
                for line in watch.check(now, int(st.link.stats().get("bytes_in", 0)), heard_sysids(st)):
                    print(line, file=sys.stderr, flush=True)
            return stop.is_set() or (t_end is not None and now >= t_end)

        with contextlib.suppress(KeyboardInterrupt):
            st.run(until=until)
        print(
            f"gcs-assign: stopped after {len(st.decisions)} decisions, {st.uploads['ok']} uploads; "
            f"goals {list(st.goals.priorities)}",
            file=sys.stderr,
        )
    return 0
