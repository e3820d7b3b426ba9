"""Benchmark the station's ingest and decision path: 200 vehicles' telemetry, without sockets and over loopback UDP.

Prints messages per CPU-second (per core) for the full path (MAVLink parse -> sysid filter -> telemetry parse ->
estimation -> event detection) and the decision latency distribution (level-1 bids for every UAV + the central
policy lookup, eq. 18 and eq. 12), each against its target and against the named baseline measured in the same
run: pymavlink's own parse of the same bytes (the floor any station built on pymavlink pays).

    python tools/bench_station.py [--vehicles 200] [--seconds 10] [--decisions 5000]
Targets: >= 30,000 msg/s per core; decision p99 <= 1 ms.
"""

from __future__ import annotations

import argparse
import importlib.resources
import multiprocessing
import os
import random
import socket
import statistics
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs_assign.decide import UavInput, decide
from gcs_assign.mavlink.link import Link, MemoryTransport
from gcs_assign.mission import default_mission, parse_mission
from gcs_assign.provision import obtain_policies
from gcs_assign.station import Station

ORIGIN = (-35.363261, 149.165230)
HEALTHY_BITS = 0x532EFC2F


def fleet_mission(n: int) -> str:
    """The paper layout with n vehicles (sysids 1..n) as mission TOML text."""
    base = importlib.resources.files("gcs_assign").joinpath("missions/paper.toml").read_text(encoding="utf-8")
    head = base.split("[[vehicles]]")[0]
    return head + "".join(f'\n[[vehicles]]\nsysid = {i}\nname = "uav{i}"\n' for i in range(1, n + 1))


class NoDecisions:
    """A policy stand-in for the ingest benchmark (200 UAVs exceed the paper's z = 2 central policy)."""

    def uav_values(self, *a: object) -> list[float]:
        raise AssertionError("no decisions in the ingest benchmark")


def telemetry_frames(n: int, seconds: float, seed: int = 0) -> list[tuple[bytes, tuple[str, int]]]:
    """One simulated stream: per vehicle 1 Hz HEARTBEAT x2 (autopilot, camera), SYS_STATUS, BATTERY_STATUS,
    MISSION_CURRENT and 4 Hz GLOBAL_POSITION_INT, each vehicle from its own source port."""
    rng = random.Random(seed)
    out: list[tuple[float, bytes, tuple[str, int]]] = []
    for sysid in range(1, n + 1):
        ap = mavlink.MAVLink(None, sysid, 1)
        cam = mavlink.MAVLink(None, sysid, 100)
        addr = ("127.0.0.1", 20000 + sysid)
        soc = rng.uniform(0.3, 1.0)
        e0, n0 = rng.uniform(0, 1000), rng.uniform(0, 500)
        for k in range(int(seconds * 4)):
            t = k / 4.0 + rng.random() * 0.01
            e, no = e0 + 10 * t, n0
            lat = ORIGIN[0] + no / 111_320.0
            lon = ORIGIN[1] + e / (111_320.0 * 0.8154)
            msgs = [ap.global_position_int_encode(int(t * 1000), int(lat * 1e7), int(lon * 1e7), 30000, 30000,
                                                  1000, 0, 0, 9000)]  # fmt: skip
            if k % 4 == 0:
                soc -= 0.0005
                mv = int(4 * (3.3 + 0.9 * soc) * 1000)
                out.append((t, cam.heartbeat_encode(30, 8, 0, 0, 4).pack(cam), addr))
                msgs += [
                    ap.heartbeat_encode(2, 3, 0x59, 3, 4),
                    ap.sys_status_encode(HEALTHY_BITS, HEALTHY_BITS, HEALTHY_BITS, 500, mv, 2000, int(soc * 100),
                                         0, 0, 0, 0, 0, 0),
                    ap.battery_status_encode(0, 1, 3, 3000, [mv // 4] * 4 + [65535] * 6, 2000,
                                             int((1 - soc) * 5000), -1, int(soc * 100)),
                    ap.mission_current_encode(1),
                ]  # fmt: skip
            for m in msgs:
                out.append((t, m.pack(ap), addr))
    out.sort(key=lambda x: x[0])
    return [(b, a) for _, b, a in out]


def bench_pymavlink_parse(frames: list[tuple[bytes, tuple[str, int]]]) -> float:
    """Baseline: pymavlink's parse of the same datagrams (messages per CPU second)."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    t0 = time.process_time()
    n = 0
    for data, _ in frames:
        n += len(parser.parse_buffer(data) or [])
    return n / (time.process_time() - t0)


def bench_ingest_memory(mission_text: str, frames: list[tuple[bytes, tuple[str, int]]]) -> tuple[float, Station]:
    """The full station ingest path without sockets: Link(MemoryTransport) -> Station.step."""
    mission = parse_mission(mission_text, "bench")
    transport = MemoryTransport()
    link = Link(transport=transport, max_poll_s=None)
    st = Station(mission, NoDecisions(), link)
    st._pending.clear()
    st._first_decision_done = True
    st._can_decide = lambda now: False  # type: ignore[method-assign]
    chunk = 2000
    t0 = time.process_time()
    now = 0.0
    for i in range(0, len(frames), chunk):
        for data, addr in frames[i : i + chunk]:
            transport.inject(data, addr)
        now += 0.05
        st.step(now)
    dt = time.process_time() - t0
    return link.counters["received"] / dt, st


def _udp_sender(frames: list[tuple[bytes, tuple[str, int]]], port: int, seconds: float, rate: float) -> None:
    """Child process: replay the stream to 127.0.0.1:port from one socket per vehicle, paced at `rate` frames/s."""
    socks: dict[int, socket.socket] = {}
    t0 = time.monotonic()
    i = 0
    while True:
        t = time.monotonic() - t0
        if t >= seconds:
            break
        due = int(t * rate)
        while i < due:
            data, addr = frames[i % len(frames)]
            s = socks.get(addr[1])
            if s is None:
                s = socks[addr[1]] = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.sendto(data, ("127.0.0.1", port))
            i += 1
        time.sleep(0.001)
    for s in socks.values():
        s.close()


def bench_ingest_udp(mission_text: str, frames: list[tuple[bytes, tuple[str, int]]], seconds: float,
                     rate: float) -> dict:  # fmt: skip
    """The same path through a real udpin socket on 127.0.0.1, fed by a sender process from 200 source ports."""
    mission = parse_mission(mission_text, "bench")
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    link = Link(f"udpin:127.0.0.1:{port}", max_poll_s=None)
    link.transport.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)  # type: ignore[attr-defined]
    st = Station(mission, NoDecisions(), link)
    st._can_decide = lambda now: False  # type: ignore[method-assign]
    ctx = multiprocessing.get_context("fork")
    proc = ctx.Process(target=_udp_sender, args=(frames, port, seconds, rate), daemon=True)
    cpu0 = time.process_time()
    proc.start()
    while proc.is_alive():
        st.step()
        time.sleep(0.002)
    for _ in range(20):
        st.step()
        time.sleep(0.002)
    cpu = time.process_time() - cpu0
    link.close()
    recv = link.counters["received"]
    offered = int(seconds * rate)
    return {"offered": offered, "received": recv, "cpu_s": cpu, "per_core": recv / cpu if cpu else 0.0,
            "cpu_share": cpu / seconds}  # fmt: skip


def bench_decisions(n: int, seed: int = 1) -> list[float]:
    """Decision latency on the paper mission with its solved policy: random level-1 states for both UAVs."""
    mission = default_mission()
    pol = obtain_policies(mission, progress=None)
    rng = random.Random(seed)
    lat: list[float] = []
    for _ in range(n):
        goals = tuple(rng.randrange(3) for _ in range(3))
        assignment = tuple(rng.choice([(0, 0), (1, 2), (2, 1), (3, 0), (0, 3)]))
        uavs = [
            UavInput(sysid=i + 1, fault=rng.randint(1, 18), range_flags=tuple(rng.randrange(2) for _ in range(3)),
                     location=rng.randint(1, 8), available=rng.random() < 0.9)
            for i in range(2)
        ]  # fmt: skip
        t0 = time.perf_counter()
        decide(pol, 1, "bench", goals, assignment, uavs)
        lat.append(time.perf_counter() - t0)
    return lat


def main() -> int:
    """Run all parts and print figures with targets and ratios."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=200)
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds of telemetry generated")
    ap.add_argument("--udp-seconds", type=float, default=5.0, help="wall seconds of the loopback UDP run")
    ap.add_argument("--udp-rate", type=float, default=20_000.0, help="frames/s offered in the UDP run")
    ap.add_argument("--decisions", type=int, default=5000)
    args = ap.parse_args()
    text = fleet_mission(args.vehicles)
    frames = telemetry_frames(args.vehicles, args.seconds)
    print(f"stream: {len(frames)} frames from {args.vehicles} vehicles over {args.seconds:.0f} s simulated")
    base = bench_pymavlink_parse(frames)
    print(f"baseline  pymavlink parse only          : {base:10,.0f} msg/s per core")
    rate, st = bench_ingest_memory(text, frames)
    issues = sum(s.est.issues for s in st.vehicles.values())
    ok = "PASS" if rate >= 30_000 else "FAIL"
    print(f"station   ingest, no sockets            : {rate:10,.0f} msg/s per core  "
          f"(target >= 30,000: {ok}; {rate / base:.2f}x of parse-only; {issues} field issues)")  # fmt: skip
    ready = sum(1 for s in st.vehicles.values() if s.est.ready())
    print(f"          vehicles with a full estimate : {ready}/{args.vehicles}")
    n_udp = int(args.udp_seconds * args.udp_rate)
    udp_frames = telemetry_frames(args.vehicles, 1.0 + n_udp / (9 * args.vehicles), seed=1)  # 9 frames/vehicle/s
    udp = bench_ingest_udp(text, udp_frames, args.udp_seconds, args.udp_rate)
    ok = "PASS" if udp["per_core"] >= 30_000 else "FAIL"
    print(f"station   ingest, loopback UDP          : {udp['per_core']:10,.0f} msg/s per core  (target >= 30,000: "
          f"{ok}; {udp['received']:,} of {udp['offered']:,} offered in {args.udp_seconds:.0f} s, "
          f"station CPU {100 * udp['cpu_share']:.0f} % of one core)")  # fmt: skip
    lat = sorted(bench_decisions(args.decisions))
    q = statistics.quantiles(lat, n=100)
    p50, p90, p99 = q[49] * 1e3, q[89] * 1e3, q[98] * 1e3
    ok = "PASS" if p99 <= 1.0 else "FAIL"
    print(f"decision  latency (2 UAVs, paper policy): p50 {p50:.3f} ms  p90 {p90:.3f} ms  p99 {p99:.3f} ms  "
          f"max {lat[-1] * 1e3:.3f} ms  (target p99 <= 1 ms: {ok}; n={len(lat)})")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
