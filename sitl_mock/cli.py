"""Command-line entry point `sitl-mock`: run a mock ArduPilot (or PX4) SITL fleet on MAVLink 2 links."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from collections.abc import Sequence

from sitl_mock import __version__

EPILOG = """\
examples:
  sitl-mock --vehicles 2 --out udpout:127.0.0.1:14550
  sitl-mock --scenario builtin:case2 --speed 10 --out udpout:127.0.0.1:14550 --out udpout:127.0.0.1:14560
  sitl-mock --vehicles 3 --out udpin:0.0.0.0:14600      (vehicle i listens on port 14600 + i - 1)
  sitl-mock --out udpout:127.0.0.1:14550 --signing-key fleet.key --require-signing
  sitl-mock --autopilot px4 --camera none --out udpout:127.0.0.1:14550   (a PX4-like vehicle, no camera)
  sitl-mock --streams always --ready-s 0 --out udpout:127.0.0.1:14550    (the old mock: telemetry from boot)

link URLs: udpout:HOST:PORT (send to), udpin:HOST:PORT / tcpin:HOST:PORT (listen; port + index per vehicle),
tcp:HOST:PORT (connect). Built-in scenarios: builtin:paper, builtin:case1, builtin:case2, builtin:case3,
builtin:real (the paper's layout, vehicles as real ArduCopter SITL out of the box).
signing key file: exactly 32 bytes = the raw key, else a passphrase (SHA-256, as MAVProxy's signing setup).
like real ArduCopter, a vehicle sends only HEARTBEAT until a GCS asks for streams (SET_MESSAGE_INTERVAL or
REQUEST_DATA_STREAM), refuses to arm for --ready-s simulated seconds after boot, and never recharges unless
the scenario's [maintenance] charge (or --charge) says so. See docs/mock.md.
"""
DEFAULT_OUT = "udpout:127.0.0.1:14550"


def build_parser() -> argparse.ArgumentParser:
    """Build the `sitl-mock` argument parser."""
    p = argparse.ArgumentParser(
        prog="sitl-mock",
        description="A mock ArduPilot SITL fleet speaking MAVLink 2.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"sitl-mock {__version__}")
    p.add_argument("--vehicles", type=int, default=None, help="number of vehicles, sysids 1..N (default: scenario's)")
    p.add_argument(
        "--out",
        action="append",
        default=[],
        metavar="URL",
        help=f"output link, repeatable (default: {DEFAULT_OUT})",
    )
    p.add_argument(
        "--scenario", metavar="FILE|builtin:NAME", help="scenario TOML or built-in name (default: built-in defaults)"
    )
    p.add_argument("--speed", type=float, default=1.0, help="simulation speed-up factor (default 1)")
    p.add_argument("--seed", type=int, default=0, help="random seed (impairment, random faults; default 0)")
    p.add_argument("--sysid-base", type=int, default=1, help="sysid of the first vehicle (default 1)")
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="SIM_SECONDS",
        help="stop after this many simulated seconds (wall seconds = this / --speed; default: run until stopped)",
    )
    p.add_argument(
        "--autopilot",
        choices=("ardupilot", "px4"),
        default=None,
        help="firmware personality: HEARTBEAT autopilot, custom_mode layout, mission item 0 (default: scenario's, "
        "else ardupilot)",
    )
    p.add_argument(
        "--streams",
        choices=("request", "always"),
        default=None,
        help="request: only HEARTBEAT until a GCS asks, as ArduPilot; always: telemetry from boot, as the old mock "
        "(default: request for ardupilot, always for px4)",
    )
    p.add_argument(
        "--camera",
        metavar="none|COMPID",
        default=None,
        help="camera component: none, or its compid 100..105 (default: scenario's, else 100)",
    )
    p.add_argument(
        "--ready-s",
        type=float,
        default=None,
        metavar="SIM_SECONDS",
        help="simulated seconds after boot before arming is allowed (default: scenario's, else 9; real ~45)",
    )
    p.add_argument(
        "--charge",
        choices=("none", "home", "swap"),
        default=None,
        help="battery recharge: none (never, as real ArduPilot), home (charged at home, the paper's demo), swap "
        "(a reboot with a full pack at home) (default: scenario's, else none)",
    )
    p.add_argument(
        "--deny-missions",
        action="store_true",
        help="every vehicle answers each MISSION_COUNT with MAV_MISSION_DENIED (tests of refusals)",
    )
    p.add_argument(
        "--status", type=float, default=0.0, metavar="SECONDS", help="print a status line every SECONDS (0 = off)"
    )
    p.add_argument(
        "--signing-key",
        metavar="FILE",
        help="MAVLink 2 signing key: 32 raw bytes, or a passphrase (SHA-256, as MAVProxy); signs every frame",
    )
    p.add_argument(
        "--require-signing",
        action="store_true",
        help="reject (and count) unsigned incoming frames except RADIO_STATUS; needs a signing key",
    )
    return p


def _status_line(fleet) -> str:
    parts = [f"t={fleet.sim_time:7.1f}s"]
    for v in fleet.vehicles:
        parts.append(f"{v.sysid}:{v.mode}/{v.state}/{v.soc * 100:.0f}%")
    sig = fleet.signing_stats()
    if sig["enabled"]:
        parts.append(
            f"signing: in {sig['accepted_signed']} rejected unsigned={sig['unsigned']} "
            f"bad_signature={sig['bad_signature']} replay={sig['replay']}"
        )
    return " ".join(parts)


def _signing_note(fleet) -> str:
    if fleet.signing_key_id is None:
        return ""
    return f", signing key {fleet.signing_key_id} ({'required' if fleet.require_signing else 'unsigned accepted'})"


def main(argv: Sequence[str] | None = None) -> int:
    """Parse arguments and run the fleet until Ctrl-C, SIGTERM or --duration; returns the exit status."""
    args = build_parser().parse_args(argv)
    from sitl_mock.fleet import Fleet  # imported late: --help stays fast
    from sitl_mock.scenario import ScenarioError
    from sitl_mock.signing import key_file_warnings, load_key

    outs = args.out or [DEFAULT_OUT]
    try:
        if args.vehicles is not None and not 1 <= args.vehicles <= 255:
            raise ValueError("--vehicles must be 1..255")
        if not args.speed > 0:
            raise ValueError("--speed must be > 0")
        if args.duration is not None and not args.duration >= 0:
            raise ValueError("--duration must be >= 0")
        if args.ready_s is not None and not args.ready_s >= 0:
            raise ValueError("--ready-s must be >= 0")
        from sitl_mock.link import parse_url
        from sitl_mock.params import parse_camera

        camera = parse_camera(args.camera) if args.camera is not None else None
        for url in outs:
            parse_url(url)  # a bad URL or port is a one-line error before anything opens
        key = None
        if args.signing_key is not None:
            key = load_key(args.signing_key)
            for w in key_file_warnings(args.signing_key):
                print(f"sitl-mock: warning: {w}", file=sys.stderr)
        fleet = Fleet(
            n=args.vehicles,
            outs=outs,
            scenario=args.scenario,
            speed=args.speed,
            seed=args.seed,
            sysid_base=args.sysid_base,
            signing_key=key,
            require_signing=args.require_signing,
            autopilot=args.autopilot,
            streams=args.streams,
            camera=camera,
            ready_s=args.ready_s,
            charge=args.charge,
            deny_missions=True if args.deny_missions else None,
        )
        fleet.start()
    except (ScenarioError, ValueError, OSError) as e:
        print(f"sitl-mock: error: {e}", file=sys.stderr)
        return 2

    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    n = len(fleet.vehicles)
    print(
        f"sitl-mock: {n} vehicle(s), sysids {fleet.vehicles[0].sysid}..{fleet.vehicles[-1].sysid}, "
        f"speed {args.speed:g}, scenario {fleet.scenario.name}, out {' '.join(outs)}{_signing_note(fleet)}",
        file=sys.stderr,
        flush=True,
    )
    next_status = time.monotonic() + args.status if args.status > 0 else None
    try:
        while not stop.is_set():
            now = time.monotonic()
            if args.duration is not None and fleet.sim_time >= args.duration:
                break
            waits = [0.5]
            if args.duration is not None:
                waits.append(max(0.001, (args.duration - fleet.sim_time) / args.speed))
            if next_status is not None:
                if now >= next_status:
                    print(_status_line(fleet), file=sys.stderr, flush=True)
                    next_status += args.status
                waits.append(max(0.0, next_status - now))
            stop.wait(max(0.0, min(waits)))
    except KeyboardInterrupt:
        pass
    finally:
        fleet.stop()
        for s, h in old.items():
            signal.signal(s, h)
    errors = fleet.engine.errors
    print(f"sitl-mock: stopped after {fleet.sim_time:.1f} simulated s", file=sys.stderr, flush=True)
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
