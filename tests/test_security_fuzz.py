"""Hostile input (issue 6 item 3, station side): mutated frames through Link -> telemetry.parse -> VehicleEstimate.

Nothing may raise, every frame must be counted exactly once (received + rejected + own_echo == frames the parser
produced), and no estimate may become NaN/inf. A bounded run goes in CI; `-m slow` runs a million frames.
"""

from __future__ import annotations

import math
import random
import struct
import time
from collections.abc import Callable, Iterator
from types import SimpleNamespace
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs_assign import telemetry
from gcs_assign.estimation.vehicle import VehicleEstimate
from gcs_assign.mavlink.link import Link, MemoryTransport, mavlink
from gcs_assign.mavlink.signing import (
    BAD_SIGNATURE,
    SIGNED,
    SigningConfig,
    Verifier,
    mavlink_timestamp,
    sign_frame,
)
from gcs_assign.mission import default_mission

KEY = bytes(range(32))
MISSION = default_mission()
FLEET = MISSION.sysids  # (1, 2)
ADDRS = [("10.0.0.1", 5001), ("10.0.0.2", 5002), ("10.0.0.66", 6666)]
CONFIGS: dict[str, SigningConfig | None] = {
    "none": None,
    "require": SigningConfig(KEY, require=True),
    "optional": SigningConfig(KEY, require=False),
}
UINT_MAX = {"uint8_t": 0xFF, "uint16_t": 0xFFFF, "uint32_t": 0xFFFFFFFF, "uint64_t": 2**64 - 1}
INT_RANGE = {"int8_t": 7, "int16_t": 15, "int32_t": 31, "int64_t": 63}
NASTY_FLOATS = [math.nan, math.inf, -math.inf, 0.0, -0.0, 1e38, -1e38, 3.4e38, 1e-45]
MSG_TYPES = sorted(mavlink.mavlink_map.values(), key=lambda c: c.id)
TELEMETRY = [
    mavlink.MAVLink_heartbeat_message,
    mavlink.MAVLink_sys_status_message,
    mavlink.MAVLink_battery_status_message,
    mavlink.MAVLink_global_position_int_message,
    mavlink.MAVLink_extended_sys_state_message,
]


# ------------------------------------------------------------------------------------------- frame generation


def _value(rng: random.Random, ftype: str, n: int) -> Any:
    def one() -> Any:
        if ftype in ("float", "double"):
            r = rng.random()
            if r < 0.3:
                return rng.choice(NASTY_FLOATS)
            return rng.uniform(-1e6, 1e6) if r < 0.7 else struct.unpack("<f", rng.randbytes(4))[0]
        if ftype in UINT_MAX:
            hi = UINT_MAX[ftype]
            return rng.choice([0, hi, hi - 1, 1, rng.randint(0, hi)])
        bits = INT_RANGE[ftype]
        lo, hi = -(2**bits), 2**bits - 1
        return rng.choice([lo, hi, -1, 0, rng.randint(lo, hi)])

    if ftype == "char":
        return bytes(rng.randint(0, 255) for _ in range(rng.randint(0, max(1, n))))
    if n:
        return [one() for _ in range(n)]
    return one()


def random_msg(rng: random.Random, cls: Any = None) -> Any:
    """A message of a random (or given) type with random, often out-of-range or non-finite, field values."""
    if cls is None:
        cls = rng.choice(TELEMETRY) if rng.random() < 0.6 else rng.choice(MSG_TYPES)
    args = [_value(rng, t, n) for t, n in zip(cls.fieldtypes, cls.array_lengths, strict=True)]
    return cls(*args)


class Sender:
    """A fake vehicle (sysid, compid) packing frames with its own sequence and, optionally, signing."""

    def __init__(self, sysid: int, compid: int, key: bytes | None, link_id: int = 0) -> None:
        self.mav = mavlink.MAVLink(None, sysid, compid)
        self.key, self.link_id = key, link_id
        self.ts = mavlink_timestamp(time.time())

    def pack(self, msg: Any, v1: bool = False) -> bytes:
        try:
            buf = msg.pack(self.mav, force_mavlink1=v1)
        except Exception:  # a value pymavlink cannot pack (e.g. a v1 frame of an id > 255): a plain heartbeat
            buf = self.mav.heartbeat_encode(2, 3, 0, 0, 4).pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        if self.key is not None and not v1:
            self.ts += 1
            buf = sign_frame(buf, self.key, self.link_id, self.ts)
        return buf


def recrc(frame: bytearray) -> bytearray:
    """Recompute the CRC of an (unsigned) frame after its header or payload was changed, when the id is known."""
    v2 = frame[0] == 0xFD
    hl = 10 if v2 else 6
    if len(frame) < hl + 2:
        return frame
    msgid = (frame[7] | frame[8] << 8 | frame[9] << 16) if v2 else frame[5]
    cls = mavlink.mavlink_map.get(msgid)
    end = hl + frame[1]
    if cls is None or end + 2 > len(frame):
        return frame
    crc = mavlink.x25crc(bytes(frame[1:end]))
    crc.accumulate(bytes([cls.crc_extra]))
    frame[end : end + 2] = struct.pack("<H", crc.crc)
    return frame


def mutate(rng: random.Random, frames: list[bytes]) -> bytes:
    """One hostile datagram made from valid frames."""
    f = bytearray(rng.choice(frames))
    op = rng.randrange(13)
    if op == 0:  # bit flips
        for _ in range(rng.randint(1, 4)):
            i = rng.randrange(len(f))
            f[i] ^= 1 << rng.randrange(8)
    elif op == 1:  # truncation
        f = f[: rng.randrange(len(f))]
    elif op == 2:  # duplication (a replay when signed)
        f = f * rng.randint(2, 4)
    elif op == 3:  # splice two frames
        g = rng.choice(frames)
        f = f[: rng.randrange(len(f) + 1)] + g[rng.randrange(len(g)) :]
    elif op == 4:  # random bytes, sometimes with a magic byte up front
        f = bytearray(rng.randbytes(rng.randint(0, 300)))
        if f and rng.random() < 0.5:
            f[0] = rng.choice([0xFD, 0xFE])
    elif op == 5:  # payload changed and CRC fixed: a CRC-valid hostile frame (signature now wrong if signed)
        hl = 10 if f[0] == 0xFD else 6
        for _ in range(rng.randint(1, 6)):
            if len(f) > hl + 3:
                f[rng.randrange(hl, len(f) - 2)] = rng.randrange(256)
        f = recrc(f)
    elif op == 6:  # unknown message id
        if f[0] == 0xFD:
            f[7:10] = rng.choice([9999, 0xFFFFFF, 42000]).to_bytes(3, "little")
    elif op == 7:  # length byte lies
        if len(f) > 2:
            f[1] = rng.randrange(256)
            if rng.random() < 0.5:
                f = recrc(f)
    elif op == 8:  # signed flag toggled, or unknown incompat flags
        if f[0] == 0xFD:
            f[2] ^= rng.choice([0x01, 0x02, 0x80])
            f = recrc(f)
    elif op == 9:  # junk around a valid frame
        f = bytearray(rng.randbytes(rng.randint(1, 20))) + f + bytearray(rng.randbytes(rng.randint(0, 20)))
    elif op == 10:  # several valid frames in one datagram
        f = bytearray(b"".join(rng.choice(frames) for _ in range(rng.randint(2, 8))))
    elif op == 11 and f[0] == 0xFD and f[2] & 1 and len(f) > 13:  # signature block changed (ts, link id, sig)
        f[len(f) - rng.randrange(1, 14)] = rng.randrange(256)
    # op 12: the valid frame unchanged
    return bytes(f)


def frame_source(rng: random.Random) -> Iterator[list[bytes]]:
    """Batches of valid frames: fleet and foreign sysids, camera compid, MAVLink 1, signed and unsigned."""
    senders = [
        Sender(1, 1, KEY),
        Sender(1, 100, KEY),
        Sender(2, 1, None),
        Sender(2, 1, KEY, link_id=3),
        Sender(77, 1, None),
        Sender(78, 1, KEY),  # signed, but not in the fleet
        Sender(254, 191, KEY),  # our own identity: an echo
    ]
    while True:
        batch = []
        for _ in range(32):
            s = rng.choice(senders)
            msg = random_msg(rng)
            batch.append(s.pack(msg, v1=rng.random() < 0.1 and msg.id < 256))
        yield batch


# ------------------------------------------------------------------------------------------- the harness


def reference_count(datagram: bytes) -> int:
    """How many frames (incl. BAD_DATA and a trailing partial frame) a fresh robust parser makes of a datagram."""
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    n, chunk = 0, datagram
    while True:
        try:
            m = p.parse_char(chunk)
        except Exception:
            n += 1
            break
        chunk = b""
        if m is None:
            break
        n += 1
    return n + (1 if len(p.buf) - p.buf_index > 0 else 0)


def finite_snapshot(est: VehicleEstimate, now: float) -> Any:
    snap = est.snapshot(now)
    if snap.soc is not None:
        assert math.isfinite(snap.soc) and 0.0 <= snap.soc <= 1.0, snap.soc
    for seq in (snap.position, snap.position_en):
        if seq is not None:
            assert all(math.isfinite(x) for x in seq), seq
    if snap.heartbeat_age_s is not None:
        assert math.isfinite(snap.heartbeat_age_s)
    assert all(f in (0, 1) for f in snap.range_flags)
    assert snap.fault_index is None or 1 <= snap.fault_index <= 18
    assert snap.region is None or 1 <= snap.region <= MISSION.q
    est.changed(now)
    return snap


class Station:
    """The station's receive path without sockets: Link (MemoryTransport) -> telemetry.parse -> VehicleEstimate."""

    def __init__(self, signing: SigningConfig | None) -> None:
        self.tr = MemoryTransport()
        self.link = Link(transport=self.tr, signing=signing, accept=self._accept)
        self.est = {s: VehicleEstimate(MISSION, s) for s in FLEET}
        self.expected = 0
        self.frames = 0
        self.readings = 0
        self.wall = 0.0
        self.seen = {"soc": 0, "position": 0, "fault": 0}

    def _accept(self, info: Any) -> bool | str:
        return True if info.sysid in self.est else "unknown_sysid"

    def feed(self, datagram: bytes, addr: Any) -> None:
        self.tr.inject(datagram, addr)
        self.expected += reference_count(datagram)
        self.frames += 1

    def step(self, max_msgs: int = 2000) -> int:
        self.wall += 0.05
        got = self.link.poll(max_msgs)
        for r in got:
            reading = telemetry.parse(r.msg, r.msg.get_type())
            if reading is None:
                continue
            self.readings += 1
            boot = getattr(r.msg, "time_boot_ms", None)
            vs = boot / 1000.0 if isinstance(boot, int) and boot >= 0 else None
            est = self.est.get(r.sysid)
            if est is not None:
                est.ingest(reading, self.wall, vs)
        for est in self.est.values():
            snap = finite_snapshot(est, self.wall)
            self.seen["soc"] += snap.soc is not None
            self.seen["position"] += snap.position is not None
            self.seen["fault"] += snap.fault_index is not None
        self.link.tick(self.wall)
        return len(got)

    def drain(self) -> None:
        while self.tr.inbox or self.link._pending:
            self.step()

    def check_accounting(self) -> None:
        c = self.link.counters
        total = c["received"] + sum(c["rejected"].values()) + c["own_echo"]
        assert total == self.expected, (total, self.expected, c)
        assert not any(e.kind == "frame_error" for e in self.link.events), [
            e.detail for e in self.link.events if e.kind == "frame_error"
        ]


def run_fuzz(n_frames: int, seed: int, report: Callable[[str], None]) -> dict[str, Station]:
    rng = random.Random(seed)
    stations = {name: Station(cfg) for name, cfg in CONFIGS.items()}
    source = frame_source(rng)
    t0 = time.perf_counter()
    done = 0
    while done < n_frames:
        batch = next(source)
        for _ in range(64):
            d = mutate(rng, batch)
            addr = rng.choice(ADDRS) if rng.random() < 0.2 else ADDRS[0 if d[5:6] != b"\x02" else 1]
            for s in stations.values():
                s.feed(d, addr)
            done += 1
        for s in stations.values():
            s.step()
    for s in stations.values():
        s.drain()
        s.check_accounting()
    dt = time.perf_counter() - t0
    lines = [f"fuzz: {done} mutated datagrams x {len(stations)} signing configs in {dt:.1f} s (seed {seed})"]
    for name, s in stations.items():
        c = s.link.counters
        rej = {k: v for k, v in c["rejected"].items() if v}
        lines.append(
            f"  {name:8s} frames parsed {s.expected}, received {c['received']}, readings {s.readings}, "
            f"own_echo {c['own_echo']}, rejected {rej}, snapshots with soc/position/fault {s.seen}"
        )
    for line in lines:
        report(line)
    return stations


def _printer(capsys: pytest.CaptureFixture[str]) -> Callable[[str], None]:
    def out(line: str) -> None:
        with capsys.disabled():
            print(line)

    return out


@pytest.mark.timeout(300)  # a bound, not a measurement: on a shared 2-core machine the wall time varies 4x
def test_fuzz_mutated_frames_bounded(capsys: pytest.CaptureFixture[str]) -> None:
    stations = run_fuzz(20_000, seed=6, report=_printer(capsys))
    req = stations["require"].link.counters
    none = stations["none"].link.counters
    # the run exercised every path: deliveries, each rejection kind, and real telemetry into the estimates
    assert req["received"] > 1000 and none["received"] > req["received"]
    for key in ("unsigned", "bad_signature", "replay", "malformed", "unknown_msgid", "unknown_sysid"):
        assert req["rejected"][key] > 0, key
    assert none["rejected"]["address_conflict"] > 0
    assert all(e.readings > 100 for e in stations["none"].est.values())
    assert all(n > 0 for n in stations["none"].seen.values())  # the finite checks saw real values


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_fuzz_mutated_frames_long(capsys: pytest.CaptureFixture[str]) -> None:
    run_fuzz(1_000_000, seed=2026, report=_printer(capsys))


# ------------------------------------------------------------------------------------------- burst


@pytest.mark.parametrize("signing", ["none", "require"])
def test_burst_of_10000_frames_is_fully_accounted(signing: str, capsys: pytest.CaptureFixture[str]) -> None:
    s = Station(CONFIGS[signing])
    snd = Sender(1, 1, KEY if signing == "require" else None)
    frames = [snd.pack(s.link.heartbeat_msg()) for _ in range(10_000)]
    t0 = time.perf_counter()
    for f in frames[:7000]:  # one frame per datagram ...
        s.feed(f, ADDRS[0])
    for i in range(7000, 10_000, 1000):  # ... and 1000 frames in each of three datagrams
        s.feed(b"".join(frames[i : i + 1000]), ADDRS[0])
    sizes = []
    while True:
        n = s.step(2000)  # the station's poll limit
        if n == 0:
            break
        sizes.append(n)
    dt = time.perf_counter() - t0
    with capsys.disabled():
        print(f"burst ({signing}): 10000 frames in {len(sizes)} polls of <= 2000, {dt:.2f} s")
    assert max(sizes) <= 2000 and sum(sizes) == 10_000
    assert s.link.counters["received"] == 10_000 and sum(s.link.counters["rejected"].values()) == 0
    s.check_accounting()
    assert dt < 10


def test_poll_limit_keeps_frames_of_a_big_datagram_queued() -> None:
    s = Station(None)
    snd = Sender(2, 1, None)
    s.feed(b"".join(snd.pack(s.link.heartbeat_msg()) for _ in range(2500)), ADDRS[1])
    assert [s.step(1000) for _ in range(4)] == [1000, 1000, 500, 0]


# ------------------------------------------------------------------------------------------- properties


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.binary(max_size=300), max_size=8), st.sampled_from(sorted(CONFIGS)))
def test_link_never_raises_and_counts_every_frame(datagrams: list[bytes], cfg: str) -> None:
    s = Station(CONFIGS[cfg])
    for i, d in enumerate(datagrams):
        s.feed(d, ADDRS[i % 3])
    s.drain()
    s.check_accounting()


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32), st.integers(1, 40), st.sampled_from(sorted(CONFIGS)))
def test_random_field_values_never_poison_the_estimate(seed: int, n: int, cfg: str) -> None:
    rng = random.Random(seed)
    s = Station(CONFIGS[cfg])
    snds = [Sender(1, 1, KEY), Sender(1, 100, KEY), Sender(2, 1, KEY, link_id=1)]
    for _ in range(n):
        snd = rng.choice(snds)
        s.feed(snd.pack(random_msg(rng, rng.choice(TELEMETRY))), ADDRS[snd.mav.srcSystem - 1])
        s.step()
    s.drain()
    s.check_accounting()


def _field_values() -> st.SearchStrategy[Any]:
    return st.one_of(
        st.none(),
        st.integers(-(2**64), 2**64),
        st.floats(allow_nan=True, allow_infinity=True),
        st.text(max_size=5),
        st.binary(max_size=5),
        st.lists(st.one_of(st.integers(-(2**17), 2**17), st.floats()), max_size=12),
    )


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.sampled_from(TELEMETRY),
    st.dictionaries(st.sampled_from(sorted({f for c in TELEMETRY for f in c.fieldnames})), _field_values()),
    st.floats(allow_nan=True, allow_infinity=True),
)
def test_telemetry_and_estimate_on_duck_typed_junk(cls: Any, fields: dict[str, Any], vs: float) -> None:
    """Not pymavlink objects at all: any attribute values (wrong types, NaN, huge ints) must not raise or poison."""
    msg = SimpleNamespace(**fields)
    msg.get_type = lambda: cls.msgname
    msg.get_srcSystem = lambda: 1
    msg.get_srcComponent = lambda: 1
    reading = telemetry.parse(msg)
    est = VehicleEstimate(MISSION, 1)
    for t in (0.0, 1.0):
        est.ingest(reading, t, vs)
        finite_snapshot(est, t + 0.5)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_verifier_never_raises_and_forgeries_never_advance_streams(data: bytes) -> None:
    v = Verifier(CONFIGS["require"])
    res = v.check(data)
    assert res.verdict != SIGNED and v.streams == {}


@settings(max_examples=200, deadline=None)
@given(
    st.integers(0, 2**32),
    st.integers(0, 255),
    st.integers(-30 * 100_000, 30 * 100_000),
    st.binary(min_size=32, max_size=32),
)
def test_sign_verify_round_trip_and_wrong_key(seed: int, link_id: int, dt: int, other: bytes) -> None:
    rng = random.Random(seed)
    snd = Sender(rng.randint(1, 255), rng.randint(0, 255), None)
    raw = snd.pack(random_msg(rng))
    ts = mavlink_timestamp(time.time()) + dt
    signed = sign_frame(raw, KEY, link_id, ts)
    v = Verifier(CONFIGS["require"])
    assert v.check(signed).verdict == SIGNED
    assert list(v.streams.values()) == [ts]
    if other != KEY:
        v2 = Verifier(CONFIGS["require"])
        assert v2.check(sign_frame(raw, other, link_id, ts)).verdict == BAD_SIGNATURE and v2.streams == {}


class EndlessJunk(MemoryTransport):
    """A flood faster than the station can parse: every recv returns another 64 KB of 8-byte junk frames."""

    def recv(self) -> tuple[bytes, Any] | None:
        return bytes([0xFE, 0]) * 32000, ADDRS[2]


def test_a_junk_flood_does_not_stall_poll() -> None:
    link = Link(transport=EndlessJunk(), max_poll_s=0.05)
    t0 = time.perf_counter()
    assert link.poll() == []
    assert time.perf_counter() - t0 < 1.0  # returns after its budget instead of reading forever
    assert link.counters["poll_budget_hits"] == 1 and link.counters["rejected"]["malformed"] >= 8000


def test_poll_budget_loses_nothing() -> None:
    s = Station(None)
    s.link.max_poll_s = 0.01
    snd = Sender(1, 1, None)
    for _ in range(12):
        s.feed(bytes([0xFE, 0]) * 32000, ADDRS[2])
    s.feed(snd.pack(s.link.heartbeat_msg()), ADDRS[0])
    polls = 0
    while s.tr.inbox or s.link._pending:
        s.step()
        polls += 1
    assert polls > 1 and s.link.counters["poll_budget_hits"] >= 1
    assert s.link.counters["received"] == 1
    s.check_accounting()
