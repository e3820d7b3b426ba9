"""MAVLink 2 signing (issue 6 items 1-2, station side): keys, wire format, the timestamp guard, Link integration."""

from __future__ import annotations

import hashlib
import os
import time
from datetime import UTC, datetime
from typing import Any

import pytest
from pymavlink import mavutil

from gcs_assign.mavlink.link import Link, MemoryTransport, mavlink
from gcs_assign.mavlink.signing import (
    BAD_SIGNATURE,
    REASON_AHEAD,
    REASON_BEHIND,
    REASON_OLD,
    REPLAY,
    SIGNED,
    UNSIGNED,
    Signer,
    SigningConfig,
    SigningError,
    Verifier,
    key_file_warnings,
    load_key,
    mavlink_timestamp,
    passphrase_key,
    sign_frame,
    signature_block,
    unix_time,
)

KEY = bytes(range(32))
OTHER = b"\x55" * 32
A, B, C = ("10.0.0.1", 5001), ("10.0.0.2", 5002), ("10.0.0.66", 6666)
YEAR_2100 = mavlink_timestamp(datetime(2100, 1, 1, tzinfo=UTC).timestamp())


def now_ts(offset_s: float = 0.0) -> int:
    return mavlink_timestamp(time.time() + offset_s)


_last_ts = [0]


def fresh_ts() -> int:
    """Now, but strictly after the last one handed out (two frames packed within 10 us must not collide)."""
    _last_ts[0] = max(now_ts(), _last_ts[0] + 1)
    return _last_ts[0]


def frame(
    sysid: int = 1,
    compid: int = 1,
    *,
    key: bytes | None = None,
    ts: int | None = None,
    link_id: int = 0,
    v1: bool = False,
    msg: Any = None,
) -> bytes:
    """One HEARTBEAT (or msg) from sysid/compid packed by pymavlink, signed by pymavlink when key is given."""
    enc = mavlink.MAVLink(None, sysid, compid)
    if key is not None:
        enc.signing.secret_key = key
        enc.signing.sign_outgoing = True
        enc.signing.link_id = link_id
        enc.signing.timestamp = fresh_ts() if ts is None else ts
    if msg is None:
        msg = enc.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4)
    return msg.pack(enc, force_mavlink1=v1)


def mavproxy_key(passphrase: str) -> bytes:
    """MAVProxy's signing module: SHA-256 of passphrase.encode('ascii') (modules/mavproxy_signing.py)."""
    h = hashlib.new("sha256")
    h.update(passphrase.encode("ascii"))
    return h.digest()


def mem_link(signing: SigningConfig | None, **kw: Any) -> tuple[Link, MemoryTransport]:
    tr = MemoryTransport(kw.pop("destinations", ()))
    return Link(transport=tr, signing=signing, **kw), tr


def decode(data: bytes, key: bytes | None = None) -> list[Any]:
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    if key is not None:
        p.signing.secret_key = key
        p.signing.allow_unsigned_callback = lambda _m, _i: False
    return [m for m in (p.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]


REQUIRE = SigningConfig(KEY, require=True)
OPTIONAL = SigningConfig(KEY, require=False)


# ------------------------------------------------------------------------------------------- keys


def test_raw_32_byte_key_file(tmp_path: Any) -> None:
    p = tmp_path / "k.bin"
    p.write_bytes(KEY)
    p.chmod(0o600)
    assert load_key(p) == KEY
    assert key_file_warnings(p) == []


def test_passphrase_file_gives_mavproxys_key(tmp_path: Any) -> None:
    p = tmp_path / "pass.txt"
    p.write_text("  correct-horse-battery-staple\n")
    p.chmod(0o600)
    assert load_key(p) == mavproxy_key("correct-horse-battery-staple") == passphrase_key("correct-horse-battery-staple")
    assert load_key(str(p)) == load_key(p)


@pytest.mark.parametrize("content", [b"", b"   \n\t\n"])
def test_empty_key_file_names_the_file(tmp_path: Any, content: bytes) -> None:
    p = tmp_path / "empty.key"
    p.write_bytes(content)
    with pytest.raises(SigningError, match=r"empty\.key.*empty"):
        load_key(p)


def test_unreadable_or_binary_key_file_names_the_file(tmp_path: Any) -> None:
    with pytest.raises(SigningError, match=r"missing\.key"):
        load_key(tmp_path / "missing.key")
    with pytest.raises(SigningError, match="cannot read"):
        load_key(tmp_path)  # a directory
    b = tmp_path / "junk.key"
    b.write_bytes(b"\xff\xfe" * 20)
    with pytest.raises(SigningError, match=r"junk\.key.*neither 32 raw bytes"):
        load_key(b)
    with pytest.raises(SigningError):
        load_key("")


@pytest.mark.skipif(os.name != "posix", reason="POSIX permissions")
def test_group_or_world_readable_key_file_warns(tmp_path: Any, caplog: pytest.LogCaptureFixture) -> None:
    p = tmp_path / "k.bin"
    p.write_bytes(KEY)
    p.chmod(0o644)
    with caplog.at_level("WARNING", logger="gcs_assign.mavlink.signing"):
        assert load_key(p) == KEY
    assert any("chmod 600" in r.getMessage() for r in caplog.records)
    assert KEY.hex() not in caplog.text
    assert any("0644" in w for w in key_file_warnings(p))


def test_32_printable_bytes_are_a_raw_key_with_a_warning(tmp_path: Any) -> None:
    p = tmp_path / "k.txt"
    p.write_bytes(b"a" * 32)
    p.chmod(0o600)
    assert load_key(p) == b"a" * 32
    assert any("raw key" in w for w in key_file_warnings(p))
    p.write_bytes(b"a" * 32 + b"\n")
    assert load_key(p) == passphrase_key("a" * 32)


def test_config_validation_and_no_key_in_repr() -> None:
    cfg = SigningConfig(KEY, require=True, link_id=3)
    assert KEY.hex() not in repr(cfg) and str(KEY) not in repr(cfg)
    assert len(cfg.key_id) == 8 and cfg.key_id not in KEY.hex()
    for bad in ({"key": b"short"}, {"link_id": 256}, {"link_id": -1}, {"timestamp_tolerance_s": 0}):
        with pytest.raises(SigningError):
            SigningConfig(**{"key": KEY, "require": True, **bad})


# ------------------------------------------------------------------------------------------- wire format


def test_timestamp_units_and_epoch() -> None:
    assert mavlink_timestamp(1420070400) == 0
    assert mavlink_timestamp(1420070401.5) == 150_000  # 10 us units
    assert mavlink_timestamp(0) == 0 and mavlink_timestamp(1e12) == (1 << 48) - 1
    assert unix_time(150_000) == pytest.approx(1420070401.5)


def test_our_signature_verifies_in_pymavlink_and_theirs_in_ours() -> None:
    ts = now_ts()
    ours = sign_frame(frame(7, 1), KEY, 9, ts)
    p = mavlink.MAVLink(None)
    p.signing.secret_key = KEY
    p.signing.timestamp = ts
    got = p.parse_buffer(ours)
    assert got and got[0].get_type() == "HEARTBEAT" and got[0]._signed and got[0]._link_id == 9
    block = signature_block(ours)
    assert block is not None and (block.link_id, block.timestamp) == (9, ts)
    assert sign_frame(ours, KEY, 9, ts) == ours  # re-signing replaces the block
    theirs = frame(7, 1, key=KEY, ts=ts, link_id=4)
    assert Verifier(REQUIRE).check(theirs).verdict == SIGNED
    assert sign_frame(frame(7, 1), KEY, 4, ts) == theirs  # byte-identical to pymavlink's signing
    with pytest.raises(ValueError):
        sign_frame(frame(7, 1, v1=True), KEY, 0, ts)


def test_signer_timestamps_strictly_increase() -> None:
    t = [time.time()]
    s = Signer(REQUIRE, clock=lambda: t[0])
    a, b = s.next_timestamp(), s.next_timestamp()
    assert b == a + 1  # clock did not move: last + 1
    t[0] -= 3600  # clock stepped back an hour
    assert s.next_timestamp() == b + 1
    t[0] += 7200
    assert s.next_timestamp() == mavlink_timestamp(t[0])


# ------------------------------------------------------------------------------------------- the verifier


def test_verifier_replay_per_stream() -> None:
    v = Verifier(REQUIRE)
    ts = now_ts()
    f = frame(1, 1, key=KEY, ts=ts)
    assert v.check(f).verdict == SIGNED
    assert v.check(f)[:2] == (REPLAY, REASON_OLD)  # the same frame again
    assert v.check(frame(1, 1, key=KEY, ts=ts - 5)).reason == REASON_OLD
    assert v.check(frame(1, 1, key=KEY, ts=ts + 1)).verdict == SIGNED
    # other streams of the same vehicle are independent: compid and link_id are part of the key
    assert v.check(frame(1, 100, key=KEY, ts=ts)).verdict == SIGNED
    assert v.check(frame(1, 1, key=KEY, ts=ts, link_id=2)).verdict == SIGNED
    assert set(v.streams) == {(1, 1, 0), (1, 100, 0), (1, 1, 2)}
    assert v.check(frame(1, v1=True)).verdict == UNSIGNED and v.check(frame(1)).verdict == UNSIGNED


def test_new_stream_must_be_within_tolerance_of_our_clock() -> None:
    v = Verifier(REQUIRE)
    assert v.check(frame(1, key=KEY, ts=now_ts(-61)))[:2] == (REPLAY, REASON_BEHIND)
    assert v.check(frame(1, key=KEY, ts=now_ts(+61)))[:2] == (REPLAY, REASON_AHEAD)
    assert v.check(frame(1, key=KEY, ts=YEAR_2100)).reason == REASON_AHEAD  # validly signed, still refused
    assert v.streams == {}
    assert v.check(frame(1, key=KEY, ts=now_ts(-50))).verdict == SIGNED
    v2 = Verifier(SigningConfig(KEY, True, timestamp_tolerance_s=5))
    assert v2.check(frame(1, key=KEY, ts=now_ts(-10))).reason == REASON_BEHIND


def test_bad_signature_never_touches_the_stream_table() -> None:
    v = Verifier(REQUIRE)
    forged = frame(1, key=OTHER, ts=YEAR_2100)
    assert v.check(forged).verdict == BAD_SIGNATURE
    assert v.streams == {}
    good = frame(1, key=KEY)
    assert v.check(good).verdict == SIGNED
    assert v.check(frame(1, key=OTHER, ts=YEAR_2100)).verdict == BAD_SIGNATURE
    assert v.check(frame(1, key=KEY, ts=signature_block(good).timestamp + 1)).verdict == SIGNED
    # a valid frame with one flipped payload bit: pymavlink's CRC would catch it first, our check catches it anyway
    t = bytearray(good)
    t[12] ^= 1
    assert v.check(bytes(t)).verdict == BAD_SIGNATURE


# ------------------------------------------------------------------------------------------- the pymavlink weakness


def _pymavlink_station() -> Any:
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    p.signing.secret_key = KEY
    p.signing.timestamp = now_ts()
    p.signing.allow_unsigned_callback = lambda _m, _i: False
    return p


def test_pymavlink_alone_is_locked_out_by_a_forged_far_future_frame() -> None:
    """Documents the weakness this module guards: pymavlink's check_signature stores the forged frame's timestamp
    for the stream *before* it compares the signature, so every later genuine frame is "old" and rejected. If a
    pymavlink release fixes this, this test fails: then docs/security.md can say so."""
    p = _pymavlink_station()
    assert [m.get_type() for m in p.parse_buffer(frame(1, key=KEY))] == ["HEARTBEAT"]
    forged = frame(1, key=OTHER, ts=YEAR_2100)  # anyone can make this: no key needed
    assert [m.get_type() for m in p.parse_buffer(forged)] == ["BAD_DATA"]
    assert p.signing.stream_timestamps[(0, 1, 1)] == YEAR_2100  # recorded although the signature was bad
    later = p.parse_buffer(frame(1, key=KEY)) or []
    assert [m.get_type() for m in later] == ["BAD_DATA"]  # the genuine vehicle is locked out until 2100


def test_link_parser_setup_with_pymavlink_signing_is_locked_out_too() -> None:
    """The legacy route (pymavlink signing through parser_setup) inherits the weakness."""

    def setup(parser: Any) -> None:
        parser.signing.secret_key = KEY
        parser.signing.timestamp = now_ts()
        parser.signing.allow_unsigned_callback = lambda _m, _i: False

    link, tr = mem_link(None, parser_setup=setup)
    tr.inject(frame(1, key=KEY), A)
    tr.inject(frame(1, key=OTHER, ts=YEAR_2100), C)
    tr.inject(frame(1, key=KEY), A)
    assert len(link.poll()) == 1
    assert link.counters["rejected"]["bad_signature"] == 2


@pytest.mark.parametrize("before_first", [True, False])
def test_far_future_forgery_does_not_lock_out_the_stream(before_first: bool) -> None:
    link, tr = mem_link(REQUIRE)
    if not before_first:
        tr.inject(frame(1, key=KEY), A)
    for compid in (1, 2):  # also a forged frame for a stream not seen yet
        tr.inject(frame(1, compid, key=OTHER, ts=YEAR_2100), C)
        tr.inject(frame(1, compid, key=OTHER, ts=YEAR_2100), A)  # even from the vehicle's own address
    for _ in range(3):
        tr.inject(frame(1, key=KEY), A)
    tr.inject(frame(1, 2, key=KEY), A)
    got = link.poll()
    assert [(r.sysid, r.compid, r.verified) for r in got][-4:] == [(1, 1, True)] * 3 + [(1, 2, True)]
    assert len(got) == (4 if before_first else 5)
    rej = link.counters["rejected"]
    assert (rej["bad_signature"], rej["replay"], rej["unsigned"]) == (4, 0, 0)
    assert link.address_of(1) == A


# ------------------------------------------------------------------------------------------- Link integration


def test_require_signing_rejects_unsigned_bad_key_replay_and_mavlink1() -> None:
    link, tr = mem_link(REQUIRE)
    good = frame(1, key=KEY)
    tr.inject(frame(1), C)  # unsigned spoofer, first on the wire: must not pin
    tr.inject(frame(1, v1=True), C)  # MAVLink 1: unsigned by definition
    tr.inject(frame(1, key=OTHER), C)
    tr.inject(good, A)
    tr.inject(good, A)  # duplicate / replay from the same address
    tr.inject(good, C)  # replay from another address
    got = link.poll()
    assert [(r.sysid, r.addr, r.verified) for r in got] == [(1, A, True)]
    rej = link.counters["rejected"]
    assert (rej["unsigned"], rej["bad_signature"], rej["replay"], rej["address_conflict"]) == (2, 1, 2, 0)
    assert link.address_of(1) == A
    assert link.counters["received"] == 1
    kinds = [e.kind for e in link.pop_events()]
    assert kinds.count("signing_rejected") == 2 and "pinned" in kinds  # unsigned and bad key, once per address
    st = link.stats()
    assert st["signing"]["require"] is True and st["signing"]["signed"] == 1 and st["signing"]["streams"] == 1
    assert KEY.hex() not in repr(st) and repr(KEY) not in repr(st)


def test_optional_signing_accepts_unsigned_but_not_bad_signatures_or_replays() -> None:
    link, tr = mem_link(OPTIONAL)
    good = frame(1, key=KEY)
    tr.inject(frame(2), B)
    tr.inject(frame(2, v1=True), B)
    tr.inject(frame(1, key=OTHER), A)
    tr.inject(good, A)
    tr.inject(good, A)
    got = link.poll()
    assert [(r.sysid, r.verified) for r in got] == [(2, False), (2, False), (1, True)]
    rej = link.counters["rejected"]
    assert (rej["unsigned"], rej["bad_signature"], rej["replay"]) == (0, 1, 1)


def test_accept_hook_sees_verified_flag_and_counters_add_up() -> None:
    seen: list[tuple[bool, bool]] = []

    def accept(info: Any) -> bool | str:
        seen.append((info.signed, info.verified))
        return True if info.sysid == 1 else "unknown_sysid"

    link, tr = mem_link(OPTIONAL, accept=accept)
    frames = [frame(1, key=KEY), frame(1), frame(9, key=KEY), frame(1, key=OTHER), b"\x00junk"]
    for f in frames:
        tr.inject(f, A)
    link.poll()
    assert seen == [(True, True), (False, False), (True, True)]
    c = link.counters
    total = c["received"] + sum(c["rejected"].values()) + c["own_echo"]
    assert (c["received"], c["rejected"]["unknown_sysid"], c["rejected"]["bad_signature"]) == (2, 1, 1)
    assert total == len(frames)


def test_outgoing_frames_are_signed_with_increasing_timestamps_and_our_link_id() -> None:
    link, tr = mem_link(SigningConfig(KEY, require=True, link_id=7), destinations=[A])
    tr.inject(frame(1, key=KEY), A)
    link.poll()
    link.send_heartbeat()
    link.send(1, link.heartbeat_msg())
    blocks = [signature_block(d) for d, _ in tr.sent]
    assert all(b is not None and b.link_id == 7 for b in blocks)
    assert blocks[1].timestamp > blocks[0].timestamp
    assert abs(unix_time(blocks[0].timestamp) - time.time()) < 5
    vehicle = Verifier(REQUIRE)  # the vehicle side checks us the same way
    assert [vehicle.check(d).verdict for d, _ in tr.sent] == [SIGNED, SIGNED]
    assert [m.get_srcSystem() for d, _ in tr.sent for m in decode(d, KEY)] == [254, 254]
    assert link.stats()["signing"]["signed_out"] == 2


def test_vehicle_clock_behind_gets_our_heartbeat_and_catches_up() -> None:
    """A vehicle whose signing clock is behind (no GPS, pymavlink's +1-per-frame counter) is rejected as a new stream,
    but the station heartbeats its address so a spec-following vehicle adopts our newer timestamp and is accepted."""
    link, tr = mem_link(REQUIRE)
    veh = mavlink.MAVLink(None, 1, 1)
    veh.signing.secret_key = KEY
    veh.signing.sign_outgoing = True
    veh.signing.timestamp = now_ts(-600)  # ten minutes behind
    veh.robust_parsing = True

    def vehicle_hb() -> bytes:
        return veh.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4).pack(veh)

    tr.inject(vehicle_hb(), A)
    assert link.poll() == [] and link.counters["rejected"]["replay"] == 1
    assert link.address_of(1) is None
    ev = [e for e in link.pop_events() if e.kind == "signing_timestamp"]
    assert len(ev) == 1 and "behind" in ev[0].detail
    link.tick(0.0)
    assert [a for _, a in tr.sent] == [A]  # heartbeat to the unpinned address so it can catch up
    msgs = veh.parse_buffer(tr.sent[0][0]) or []  # pymavlink adopts max(own, received) timestamp
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"]
    tr.inject(vehicle_hb(), A)
    got = link.poll()
    assert [(r.sysid, r.verified) for r in got] == [(1, True)] and link.address_of(1) == A


# ------------------------------------------------------------------------------------------- pinning with signing


def test_signed_newcomer_is_repinned_unsigned_one_is_not() -> None:
    link, tr = mem_link(OPTIONAL)
    tr.inject(frame(1), A)  # vehicle 1 pinned at A while unsigned
    tr.inject(frame(1), B)  # unsigned newcomer: conflict, dropped
    tr.inject(frame(1, key=OTHER), B)  # badly signed newcomer: rejected before pinning
    got = link.poll()
    assert [r.addr for r in got] == [A] and link.address_of(1) == A
    assert link.counters["rejected"]["address_conflict"] == 1
    ps = link.pin_stats()
    assert ps["alarm"] and ps["conflicts"] == {"1": {"frames": 1, "addrs": ["10.0.0.2:5002"]}}
    link.pop_events()
    tr.inject(frame(1, key=KEY), B)  # the newcomer proves itself
    got = link.poll()
    assert [(r.addr, r.verified) for r in got] == [(B, True)] and link.address_of(1) == B
    ev = [e for e in link.pop_events() if e.kind == "repinned"]
    assert len(ev) == 1 and "repinned (signed)" in ev[0].detail and ev[0].pinned_addr == A
    assert link.pin_stats()["repinned_signed"] == {"1": 1}
    tr.inject(frame(1), A)  # the old, unsigned address is now the conflict
    assert link.poll() == [] and link.counters["rejected"]["address_conflict"] == 2
    link.send(1, link.heartbeat_msg())
    assert tr.sent[-1][1] == B
    assert link.stats()["conflicts"]["1"]["frames"] == 2


def test_replayed_signed_frame_from_a_newcomer_does_not_repin() -> None:
    link, tr = mem_link(REQUIRE)
    good = frame(1, key=KEY)
    tr.inject(good, A)
    tr.inject(good, C)  # captured and replayed from the attacker's address
    assert len(link.poll()) == 1
    assert link.address_of(1) == A and link.counters["rejected"]["replay"] == 1


def test_two_live_signed_paths_do_not_flap_the_pin() -> None:
    class Clock:
        t = 1000.0

        def __call__(self) -> float:
            return self.t

    clock = Clock()
    link, tr = mem_link(REQUIRE, clock=clock)
    ts = now_ts()
    tr.inject(frame(1, key=KEY, ts=ts, link_id=1), A)  # radio path (link id 1)
    tr.inject(frame(1, key=KEY, ts=ts, link_id=2), B)  # second path (link id 2) while A is live
    got = link.poll()
    assert [r.addr for r in got] == [A, B] and link.address_of(1) == A  # both delivered, pin kept
    clock.t += 5.0  # A silent for 5 s: the proven second path takes over
    tr.inject(frame(1, key=KEY, ts=ts + 1, link_id=2), B)
    link.poll()
    assert link.address_of(1) == B and link.pin_stats()["repinned_signed"] == {"1": 1}


# ------------------------------------------------------------------------------------------- loopback UDP


def _wait(pred: Any, timeout: float = 3.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.005)
    return False


@pytest.mark.integration
@pytest.mark.timeout(30)
def test_signed_round_trip_between_two_links_on_loopback() -> None:
    station = Link("udpin:127.0.0.1:0", signing=REQUIRE)
    port = station.transport.local_address[1]
    vehicle = Link(f"udpout:127.0.0.1:{port}", sysid=1, compid=1, signing=SigningConfig(KEY, True, link_id=1))
    try:
        got: list[Any] = []
        vehicle.send_heartbeat()
        assert _wait(lambda: got.extend(station.poll()) or bool(got))
        assert (got[0].sysid, got[0].verified) == (1, True)
        assert station.send(1, station.heartbeat_msg())
        back: list[Any] = []
        assert _wait(lambda: back.extend(vehicle.poll()) or bool(back))
        assert (back[0].sysid, back[0].compid, back[0].verified) == (254, 191, True)
        assert sum(station.counters["rejected"].values()) == 0 == sum(vehicle.counters["rejected"].values())
    finally:
        vehicle.close()
        station.close()


@pytest.mark.integration
@pytest.mark.timeout(30)
def test_require_signing_with_an_unsigned_spoofer_on_loopback() -> None:
    station = Link("udpin:127.0.0.1:0", signing=REQUIRE)
    port = station.transport.local_address[1]
    url = f"udpout:127.0.0.1:{port}"
    spoofer = mavutil.mavlink_connection(url, source_system=1, source_component=1, dialect="ardupilotmega")
    badkey = mavutil.mavlink_connection(url, source_system=1, source_component=1, dialect="ardupilotmega")
    badkey.setup_signing(OTHER, sign_outgoing=True, link_id=0)
    real = mavutil.mavlink_connection(url, source_system=1, source_component=1, dialect="ardupilotmega")
    real.setup_signing(KEY, sign_outgoing=True, link_id=0)
    try:

        def hb(c: Any) -> None:
            c.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4)

        for _ in range(5):
            hb(spoofer)
            hb(badkey)
        rej = station.counters["rejected"]
        assert _wait(lambda: station.poll() == [] and rej["unsigned"] == 5 and rej["bad_signature"] == 5)
        assert station.address_of(1) is None  # the spoofer was first but pinned nothing
        got: list[Any] = []
        for _ in range(3):
            hb(real)
            hb(spoofer)
        assert _wait(lambda: got.extend(station.poll()) or len(got) == 3)
        assert all(r.verified and r.sysid == 1 for r in got)
        assert _wait(lambda: station.poll() == [] and rej["unsigned"] == 8)
        real_addr = station.address_of(1)
        assert real_addr is not None and real_addr[1] == real.port.getsockname()[1]
        station.send(1, station.heartbeat_msg())
        assert _wait(lambda: real.recv_match(type="HEARTBEAT", blocking=False) is not None)
        assert spoofer.recv_match(blocking=True, timeout=0.2) is None  # the spoofer hears nothing
    finally:
        for c in (spoofer, badkey, real):
            c.close()
        station.close()
