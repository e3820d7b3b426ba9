"""Benchmark sitl_mock: N vehicles in one process for a bounded time; prints CPU use and message rates.

    python tools/bench_mock.py                 # 100 vehicles, speed 1, 20 s, all flying a mission
    python tools/bench_mock.py --vehicles 200 --seconds 10 --speed 2 --idle

The receiving ground station runs in a child process (it only counts datagrams and MAVLink 2 message ids),
so the CPU figures are the fleet's own: the whole process (getrusage) and the engine thread (thread_time).
Target: < 50 % of one core for 100 vehicles at speed 1.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import socket
import sys
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl_mock import Fleet
from sitl_mock.mav import CopterMode, mavlink
from sitl_mock.mission import MissionItem

TARGET_PCT = 50.0
NAMES = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: "HEARTBEAT",
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: "SYS_STATUS",
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: "BATTERY_STATUS",
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: "GLOBAL_POSITION_INT",
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: "GPS_RAW_INT",
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: "MISSION_CURRENT",
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "EXTENDED_SYS_STATE",
    mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT: "EKF_STATUS_REPORT",
    mavlink.MAVLINK_MSG_ID_MISSION_ITEM_REACHED: "MISSION_ITEM_REACHED",
    mavlink.MAVLINK_MSG_ID_STATUSTEXT: "STATUSTEXT",
}


def receiver(sock: socket.socket, seconds: float, conn) -> None:
    """Child process: count datagrams, bytes, message ids and sysids for `seconds` after the first packet."""
    sock.settimeout(0.5)
    ids: Counter[int] = Counter()
    sysids: set[int] = set()
    n = nbytes = 0
    t_first = t_last = None
    deadline = time.monotonic() + seconds + 10
    while time.monotonic() < deadline:
        try:
            data = sock.recv(65535)
        except TimeoutError:
            if t_first is not None and time.monotonic() - t_first > seconds:
                break
            continue
        now = time.monotonic()
        if t_first is None:
            t_first = now
        elif now - t_first > seconds:
            break
        t_last = now
        n += 1
        nbytes += len(data)
        if len(data) >= 10 and data[0] == 0xFD:
            ids[data[7] | data[8] << 8 | data[9] << 16] += 1
            sysids.add(data[5])
    span = (t_last - t_first) if t_first is not None and t_last is not None else 0.0
    conn.send({"packets": n, "bytes": nbytes, "ids": dict(ids), "sysids": len(sysids), "span": span})


def fly_everyone(fleet: Fleet) -> None:
    """Give every vehicle a long square mission and start it (engine thread)."""

    def setup() -> None:
        for i, v in enumerate(fleet.vehicles):
            lat0, lon0, alt0 = v.home
            items = [MissionItem(0, 0, 16, 1, 1, 0, 0, 0, 0, round(lat0 * 1e7), round(lon0 * 1e7), alt0)]
            items.append(MissionItem(1, 3, 22, 0, 1, 0, 0, 0, 0, 0, 0, 20.0 + i % 10))
            for k in range(12):
                e, n = [(300, 0), (300, 300), (0, 300), (0, 0)][k % 4]
                lat, lon = fleet.frame.to_latlon(v.home_e + e, v.home_n + n)
                items.append(MissionItem(len(items), 3, 16, 0, 1, 0, 0, 0, 0, round(lat * 1e7), round(lon * 1e7), 25))
            v.mission_server.set_items(items)
            v.set_mode(CopterMode.GUIDED)
            v.arm()
            ok, why = v.set_mode(CopterMode.AUTO)
            assert ok, why

    fleet.call(setup)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; exit 1 with --check when over the CPU target."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=100)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--speed", type=float, default=1.0)
    ap.add_argument("--idle", action="store_true", help="leave the vehicles landed (default: all fly a mission)")
    ap.add_argument(
        "--streams",
        choices=("always", "request"),
        default="always",
        help="always: every vehicle streams its full telemetry set (the load a station asks for; default); "
        "request: only HEARTBEAT, as ArduPilot before a GCS asks",
    )
    ap.add_argument("--check", action="store_true", help=f"exit 1 when the process uses >= {TARGET_PCT:g} %% of a core")
    args = ap.parse_args(argv)

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    parent, child = mp.Pipe()
    ctx = mp.get_context("fork") if hasattr(mp, "get_context") else mp
    proc = ctx.Process(target=receiver, args=(sock, args.seconds, child), daemon=True)
    proc.start()
    sock.close()

    # ready_s 0: the vehicles arm at once (the boot wait would only delay the flying load being measured)
    fleet = Fleet(
        n=args.vehicles, outs=[f"udpout:127.0.0.1:{port}"], speed=args.speed, seed=1, streams=args.streams, ready_s=0.0
    )
    ru0 = resource.getrusage(resource.RUSAGE_SELF)
    w0 = time.monotonic()
    fleet.start()
    if not args.idle:
        fly_everyone(fleet)
    time.sleep(args.seconds)
    fleet.stop()
    wall = time.monotonic() - w0
    ru1 = resource.getrusage(resource.RUSAGE_SELF)
    cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    got = parent.recv() if parent.poll(15) else {"packets": 0, "bytes": 0, "ids": {}, "sysids": 0, "span": 0.0}
    proc.join(5)

    stats = fleet.stats()
    proc_pct = 100.0 * cpu / wall
    engine_pct = 100.0 * stats["engine_cpu_s"] / wall
    span = got["span"] or wall
    flying = sum(1 for v in fleet.vehicles if v.airborne)
    print(
        f"sitl_mock benchmark: {args.vehicles} vehicles, speed {args.speed:g}, {wall:.1f} s wall, "
        f"{flying} airborne at the end, engine errors {stats['engine_errors']}"
    )
    print(
        f"  CPU: process {proc_pct:.1f} % of one core (user+sys), engine thread {engine_pct:.1f} %"
        f"  -> target < {TARGET_PCT:g} %: {'PASS' if proc_pct < TARGET_PCT else 'FAIL'}"
    )
    print(
        f"  sent: {stats['tx_packets'] / wall:.0f} msg/s, {stats['tx_bytes'] / wall / 1024:.1f} KiB/s; "
        f"received by the station: {got['packets'] / span:.0f} msg/s from {got['sysids']} sysids"
    )
    per_vehicle = max(1, args.vehicles)
    for mid, count in sorted(got["ids"].items(), key=lambda kv: -kv[1]):
        name = NAMES.get(mid, f"id {mid}")
        print(f"    {name:<22} {count / span:8.1f} /s total  {count / span / per_vehicle:6.2f} /s per vehicle")
    return 1 if args.check and proc_pct >= TARGET_PCT else 0


if __name__ == "__main__":
    sys.exit(main())
