"""Link: address pinning, unicast send, conflicts, counters, hooks, heartbeat; loopback UDP/TCP integration tests."""

from __future__ import annotations

import random
import socket
import struct
import time
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink import mavutil

from gcs_assign.mavlink.link import (
    FrameInfo,
    Link,
    LinkError,
    MemoryTransport,
    format_addr,
    mavlink,
    open_transport,
)

A, B, C = ("10.0.0.1", 5001), ("10.0.0.2", 5002), ("10.0.0.66", 6666)


def frame(
    sysid: int, compid: int = 1, msg: Any = None, *, v1: bool = False, signing_key: bytes | None = None, ts: int = 1
) -> bytes:
    enc = mavlink.MAVLink(None, sysid, compid)
    if signing_key is not None:
        enc.signing.secret_key = signing_key
        enc.signing.sign_outgoing = True
        enc.signing.timestamp = ts
    if msg is None:
        msg = enc.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4)
    return msg.pack(enc, force_mavlink1=v1)


def decode_all(data: bytes) -> list[Any]:
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    return [m for m in (p.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]


def cmd(target: int, p1: float) -> Any:
    return mavlink.MAVLink(None).command_long_encode(target, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, p1, 0, 0, 0, 0, 0, 0)


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def mem_link(**kw: Any) -> tuple[Link, MemoryTransport]:
    tr = MemoryTransport(kw.pop("destinations", ()))
    return Link(transport=tr, **kw), tr


# ------------------------------------------------------------------------------------------- pure


def test_identity_defaults_and_validation():
    link, _ = mem_link()
    assert (link.sysid, link.compid) == (254, 191)
    with pytest.raises(LinkError):
        Link(transport=MemoryTransport(), sysid=0)
    with pytest.raises(LinkError):
        Link()
    with pytest.raises(LinkError):
        open_transport("carrier-pigeon")
    with pytest.raises(LinkError):
        open_transport("udpin:nohost")


def test_learns_addresses_and_sends_only_to_that_vehicle():
    link, tr = mem_link()
    tr.inject(frame(1), A)
    tr.inject(frame(2), B)
    got = link.poll()
    assert [(r.sysid, r.compid, r.addr, r.msg.get_type()) for r in got] == [
        (1, 1, A, "HEARTBEAT"),
        (2, 1, B, "HEARTBEAT"),
    ]
    assert link.peers() == {1: A, 2: B}
    assert link.send(1, cmd(1, 11.0)) and link.send(2, cmd(2, 22.0))
    assert [(addr, decode_all(data)[0].target_system) for data, addr in tr.sent] == [(A, 1), (B, 2)]
    assert not link.send(3, cmd(3, 0.0))
    assert link.counters["unroutable"] == 1 and link.counters["sent"] == 2 and link.counters["received"] == 2
    hdr = decode_all(tr.sent[0][0])[0].get_header()
    assert (hdr.srcSystem, hdr.srcComponent) == (254, 191)
    assert [e.kind for e in link.pop_events()] == ["pinned", "pinned"] and link.pop_events() == []


def test_second_address_for_a_sysid_is_not_adopted_and_raises_an_alarm():
    link, tr = mem_link()
    tr.inject(frame(1), A)
    link.poll()
    link.pop_events()
    for _ in range(3):
        tr.inject(frame(1), C)
    assert link.poll() == []
    assert link.address_of(1) == A
    assert link.counters["rejected"]["address_conflict"] == 3
    events = link.pop_events()
    assert [(e.kind, e.sysid, e.addr, e.pinned_addr) for e in events] == [("address_conflict", 1, C, A)]
    link.send(1, cmd(1, 1.0))
    assert [a for _, a in tr.sent] == [A]
    tr.inject(frame(1), A)
    assert len(link.poll()) == 1  # the pinned vehicle still gets through


def test_repin_after_silence_waits_for_the_given_timeout():
    clock = Clock()
    link, tr = mem_link(repin_after_s=10.0, clock=clock)
    tr.inject(frame(1), A)
    link.poll()
    clock.t += 5
    tr.inject(frame(1), C)
    assert link.poll() == [] and link.address_of(1) == A
    clock.t += 11
    tr.inject(frame(1), C)
    assert len(link.poll()) == 1 and link.address_of(1) == C
    assert "repinned" in [e.kind for e in link.pop_events()]


def test_accept_hook_filters_and_counts_and_rejected_frames_do_not_pin():
    seen: list[FrameInfo] = []

    def accept(info: FrameInfo) -> bool | str:
        seen.append(info)
        if info.sysid not in (1, 2):
            return "unknown_sysid"
        return info.msgid != mavlink.MAVLINK_MSG_ID_STATUSTEXT

    link, tr = mem_link(accept=accept)
    tr.inject(frame(9), C)
    tr.inject(frame(1), A)
    enc = mavlink.MAVLink(None, 2, 1)
    tr.inject(frame(2, msg=enc.statustext_encode(6, b"hello")), B)
    got = link.poll()
    assert [r.sysid for r in got] == [1]
    assert link.counters["rejected"]["unknown_sysid"] == 1 and link.counters["rejected"]["filtered"] == 1
    assert link.peers() == {1: A}
    info = seen[1]
    assert (info.sysid, info.addr, info.mavlink_version, info.signed, info.pinned_addr) == (1, A, 2, False, None)
    assert info.raw == frame(1)


def test_hook_can_repin_a_proven_newcomer():
    link, tr = mem_link()
    link.accept = lambda info: (link.pin(info.sysid, info.addr) or True) if info.addr == B else True
    tr.inject(frame(1), A)
    tr.inject(frame(1), B)
    assert len(link.poll()) == 2 and link.address_of(1) == B


def test_malformed_input_is_counted_and_valid_frames_survive():
    link, tr = mem_link()
    good = frame(1)
    bad_crc = bytearray(frame(1))
    bad_crc[-1] ^= 0xFF
    tr.inject(b"\x00garbage\x01\x02" + good, A)  # junk run, then a good frame in the same datagram
    tr.inject(bytes(bad_crc), A)
    tr.inject(good[:7], A)  # truncated frame at the end of a datagram
    tr.inject(good, A)  # next datagram parses cleanly (parser was reset)
    got = link.poll()
    assert len(got) == 2
    assert link.counters["rejected"]["malformed"] == 3
    rng = random.Random(1)
    for _ in range(200):
        tr.inject(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))), A)
    link.poll(10_000)
    assert link.counters["rejected"]["malformed"] >= 200
    tr.inject(good, A)
    assert len(link.poll()) == 1


def test_unknown_msgid_and_mavlink1_and_own_echo():
    link, tr = mem_link()
    payload = b"\x01\x02"
    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 1, 1, 0xBEEF, 0x7F)
    tr.inject(hdr + payload + b"\x00\x00", A)
    tr.inject(frame(1, v1=True), A)
    tr.inject(frame(254, 191), A)
    got = link.poll()
    assert link.counters["rejected"]["unknown_msgid"] == 1
    assert [r.msg.get_type() for r in got] == ["HEARTBEAT"]
    assert link.counters["own_echo"] == 1
    assert 254 not in link.peers()


def test_signature_rejections_are_split_into_unsigned_and_bad_signature():
    key = bytes(range(32))

    def setup(parser: Any) -> None:
        parser.signing.secret_key = key
        parser.signing.allow_unsigned_callback = lambda _mav, _msgid: False

    link, tr = mem_link(parser_setup=setup)
    tr.inject(frame(1), A)
    tr.inject(frame(1, signing_key=b"\x55" * 32), A)
    # a later timestamp: pymavlink records a stream's timestamp before checking the signature (issue 6 guards that)
    tr.inject(frame(1, signing_key=key, ts=100), A)
    got = link.poll()
    assert len(got) == 1 and got[0].msg._signed
    rej = link.counters["rejected"]
    assert (rej["unsigned"], rej["bad_signature"], rej["malformed"]) == (1, 1, 0)


def test_poll_limit_keeps_the_rest_for_later():
    link, tr = mem_link()
    tr.inject(b"".join(frame(1) for _ in range(10)), A)
    assert len(link.poll(3)) == 3
    assert len(link.poll(100)) == 7
    assert link.poll() == []


def test_heartbeat_at_1hz_to_every_destination():
    link, tr = mem_link(destinations=[("127.0.0.1", 14550)])
    link.tick(0.0)
    assert len(tr.sent) == 1
    tr.inject(frame(1), A)
    link.poll()
    link.tick(0.5)
    assert len(tr.sent) == 1
    link.tick(1.0)
    assert sorted(a for _, a in tr.sent[1:]) == sorted([A, ("127.0.0.1", 14550)])
    hb = decode_all(tr.sent[-1][0])[0]
    assert hb.get_type() == "HEARTBEAT" and hb.type == mavlink.MAV_TYPE_GCS
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_INVALID
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (254, 191)
    for t in (1.9, 2.05, 3.0, 4.0):
        link.tick(t)
    assert link.counters["heartbeats_sent"] == 5
    stats = link.stats()
    assert set(stats["rejected"]) >= {"unsigned", "bad_signature", "unknown_sysid", "malformed"}
    assert stats["peers"] == {"1": "10.0.0.1:5001"} and format_addr(None) == "-"


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=400), st.integers(0, 399))
def test_mutated_frames_never_raise(data: bytes, cut: int):
    link, tr = mem_link()
    good = bytearray(frame(1))
    pos = cut % len(good)
    good[pos] ^= 0x5A
    tr.inject(data, A)
    tr.inject(bytes(good), A)
    tr.inject(data + frame(2), B)
    for r in link.poll():
        assert r.sysid in range(256)


# ------------------------------------------------------------------------------------------- sockets


def _wait(pred: Any, timeout: float = 2.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.005)
    return False


def _drain(conn: Any, seconds: float = 0.3) -> list[Any]:
    out, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        m = conn.recv_match(blocking=True, timeout=0.05)
        if m is not None and m.get_type() != "BAD_DATA":
            out.append(m)
    return out


def _vehicle(url: str, sysid: int) -> Any:
    return mavutil.mavlink_connection(url, source_system=sysid, source_component=1, dialect="ardupilotmega")


def _hb(conn: Any) -> None:
    conn.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4)


@pytest.mark.integration
@pytest.mark.timeout(30)
def test_udp_two_vehicles_and_an_impostor_on_loopback():
    link = Link("udpin:127.0.0.1:0")
    port = link.transport.local_address[1]
    url = f"udpout:127.0.0.1:{port}"
    v1, v2, imp = _vehicle(url, 1), _vehicle(url, 2), _vehicle(url, 1)
    try:
        received: list[Any] = []
        _hb(v1)
        _hb(v2)
        assert _wait(lambda: received.extend(link.poll()) or len(link.peers()) == 2)
        assert {r.sysid for r in received} == {1, 2}
        assert link.address_of(1) != link.address_of(2)
        link.send(1, cmd(1, 101.0))
        link.send(2, cmd(2, 202.0))
        got1 = [m for m in _drain(v1) if m.get_type() == "COMMAND_LONG"]
        got2 = [m for m in _drain(v2) if m.get_type() == "COMMAND_LONG"]
        assert [(m.target_system, m.param1) for m in got1] == [(1, 101.0)]
        assert [(m.target_system, m.param1) for m in got2] == [(2, 202.0)]
        assert got1[0].get_srcSystem() == 254 and got1[0].get_srcComponent() == 191

        pinned = link.address_of(1)
        _hb(imp)
        assert _wait(lambda: (link.poll(), link.counters["rejected"]["address_conflict"] >= 1)[1])
        assert link.address_of(1) == pinned
        alarms = [e for e in link.pop_events() if e.kind == "address_conflict"]
        assert len(alarms) == 1 and alarms[0].sysid == 1 and alarms[0].pinned_addr == pinned
        link.send(1, cmd(1, 303.0))
        link.send_heartbeat()
        assert [m.param1 for m in _drain(v1) if m.get_type() == "COMMAND_LONG"] == [303.0]
        assert _drain(imp) == []  # the impostor hears nothing, not even heartbeats
        assert any(m.get_type() == "HEARTBEAT" for m in _drain(v2))

        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        bad = bytearray(frame(7))
        bad[-2] ^= 0x01
        raw.sendto(b"\xde\xad\xbe\xef" * 8, ("127.0.0.1", port))
        raw.sendto(bytes(bad), ("127.0.0.1", port))
        raw.sendto(frame(7), ("127.0.0.1", port))
        raw.close()
        got: list[Any] = []
        assert _wait(lambda: got.extend(link.poll()) or any(r.sysid == 7 for r in got))
        assert link.counters["rejected"]["malformed"] == 2
    finally:
        for c in (v1, v2, imp):
            c.close()
        link.close()


@pytest.mark.integration
@pytest.mark.timeout(30)
def test_tcpin_peers_and_close():
    link = Link("tcpin:127.0.0.1:0")
    port = link.transport.local_address[1]
    v3 = _vehicle(f"tcp:127.0.0.1:{port}", 3)
    try:
        _hb(v3)
        assert _wait(lambda: (link.tick(time.monotonic()), link.poll(), 3 in link.peers())[2])
        link.send(3, cmd(3, 33.0))
        assert [m.param1 for m in _drain(v3) if m.get_type() == "COMMAND_LONG"] == [33.0]
        v3.close()
        assert _wait(lambda: (link.poll(), link.tick(time.monotonic()), 3 not in link.peers())[2])
        assert "unpinned" in [e.kind for e in link.pop_events()]
    finally:
        link.close()


@pytest.mark.integration
@pytest.mark.timeout(30)
def test_tcp_client_to_a_server():
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    link = Link(f"tcp:127.0.0.1:{port}")
    conn, _ = srv.accept()
    conn.settimeout(2.0)
    try:
        link.tick(0.0)
        data = conn.recv(4096)
        assert decode_all(data)[0].get_type() == "HEARTBEAT"
        conn.sendall(frame(5))
        got: list[Any] = []
        assert _wait(lambda: got.extend(link.poll()) or bool(got))
        assert got[0].sysid == 5 and got[0].addr == f"tcp:127.0.0.1:{port}"
        assert link.send(5, cmd(5, 55.0))
        assert [m.param1 for m in decode_all(conn.recv(4096)) if m.get_type() == "COMMAND_LONG"] == [55.0]
        conn.close()  # server drops us: the link notices, reconnects without blocking, and carries on
        assert _wait(lambda: (link.poll(), link.tick(time.monotonic()), not link.transport.connected)[2])
        srv.settimeout(2.0)
        conn, _ = srv.accept()
        conn.settimeout(2.0)
        assert _wait(lambda: (link.tick(time.monotonic()), link.transport.connected)[1])
        assert {"transport_down", "transport_up"} <= {e.kind for e in link.pop_events()}
        assert link.send(5, cmd(5, 56.0))
        assert [m.param1 for m in decode_all(conn.recv(4096)) if m.get_type() == "COMMAND_LONG"] == [56.0]
    finally:
        conn.close()
        srv.close()
        link.close()
