"""Link with several transports, URL checks, TCP connect backoff, take-over of a silent pin, component addresses."""

from __future__ import annotations

import socket
import time
from typing import Any

import pytest

from gcs_assign.mavlink.link import (
    LINK_LOSS_S,
    Link,
    LinkError,
    MemoryTransport,
    TcpClientTransport,
    Via,
    format_addr,
    mavlink,
)
from gcs_assign.mavlink.signing import SigningConfig

A, B, C, D = ("10.0.0.1", 5001), ("10.0.0.2", 5002), ("10.0.0.3", 5003), ("10.0.0.66", 6666)
KEY = bytes(range(32))


def frame(sysid: int, compid: int = 1, key: bytes | None = None, ts: int = 0) -> bytes:
    enc = mavlink.MAVLink(None, sysid, compid)
    if key is not None:
        enc.signing.secret_key = key
        enc.signing.sign_outgoing = True
        enc.signing.timestamp = ts or int((time.time() - 1420070400) * 1e5)
    return enc.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4).pack(enc)


def cmd(target: int, p1: float) -> Any:
    return mavlink.MAVLink(None).command_long_encode(target, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, p1, 0, 0, 0, 0, 0, 0)


def decode(data: bytes) -> list[Any]:
    p = mavlink.MAVLink(None)
    return [m for m in (p.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def _free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# ------------------------------------------------------------------------------------------- URLs


@pytest.mark.parametrize(
    ("url", "words"),
    [
        ("udpin:0.0.0.0:99999", "port 99999 is out of range (0..65535)"),
        ("tcp:127.0.0.1:0", "port 0 is out of range (1..65535)"),
        ("udpout:127.0.0.1:70000", "port 70000 is out of range (1..65535)"),
        ("tcp:127.0.0.1", "expected tcp:HOST:PORT"),
        ("carrier-pigeon", "unknown link type"),
        ("", "empty"),
    ],
)
def test_bad_urls_are_one_line_errors(url: str, words: str) -> None:
    with pytest.raises(LinkError) as err:
        Link(url)
    assert words in str(err.value) and "\n" not in str(err.value)


def test_every_url_is_checked_before_any_is_opened() -> None:
    port = _free_port()
    with pytest.raises(LinkError, match="out of range"):
        Link([f"udpin:127.0.0.1:{port}", "udpin:0.0.0.0:99999"])
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", port))  # the first URL was never bound
    with pytest.raises(LinkError, match="given twice"):
        Link([f"udpin:127.0.0.1:{port}", f"udpin:127.0.0.1:{port}"])
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 0))
    try:  # the second cannot open: the first one opened is closed again (its port is free afterwards)
        with pytest.raises(LinkError, match="cannot open"):
            Link([f"udpin:127.0.0.1:{port}", f"udpin:127.0.0.1:{busy.getsockname()[1]}"])
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", port))
    finally:
        busy.close()


# ------------------------------------------------------------------------------------------- TCP backoff


@pytest.mark.timeout(20)
def test_tcp_refused_is_reported_at_once_then_retried_with_backoff() -> None:
    link = Link("tcp:127.0.0.1:1")
    tr = link.transport
    assert isinstance(tr, TcpClientTransport) and not tr.connected
    link.tick(0.0)
    ev = [e for e in link.pop_events() if e.kind == "connect_failed"]
    assert len(ev) == 1 and "connection refused" in ev[0].detail and ev[0].level == "warning"
    assert tr.attempts == 1
    link.tick(0.5)
    assert tr.attempts == 1  # first wait 1 s
    link.tick(1.05)
    assert tr.attempts == 2
    link.tick(1.1)  # an in-progress non-blocking connect completes (refused) on a later tick
    for t in (1.2, 1.3):
        link.tick(t)
    assert tr.failures == 2 and tr.backoff_s == 2.0
    times = [2.0, 3.0, 3.5, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0]
    tries = []
    for t in times:
        link.tick(t)
        tries.append(tr.attempts)
    # waits double (1, 2, 4 ... s): between 1.3 s and 12 s only two more attempts happen
    assert tries[-1] - 2 in (2, 3) and tries[-1] < 2 + len(times) // 2
    assert [e.kind for e in link.pop_events()].count("connect_failed") == 0  # one report per run of failures
    link.close()


@pytest.mark.timeout(20)
def test_tcp_connects_once_the_server_appears() -> None:
    port = _free_port(socket.SOCK_STREAM)
    link = Link(f"tcp:127.0.0.1:{port}")
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    conn = None
    try:
        link.tick(0.0)
        assert [e.kind for e in link.pop_events()] == ["connect_failed"]
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind(("127.0.0.1", port))
        srv.listen(1)
        t = 0.0
        while not link.transport.connected and t < 10:  # type: ignore[attr-defined]
            t += 0.25
            link.tick(t)
            time.sleep(0.01)
        assert link.transport.connected  # type: ignore[attr-defined]
        srv.settimeout(2)
        conn, _ = srv.accept()
        up = [e for e in link.pop_events() if e.kind == "transport_up"]
        assert len(up) == 1 and "after 1 failed" in up[0].detail
        conn.sendall(frame(4))
        got: list[Any] = []
        end = time.monotonic() + 2
        while not got and time.monotonic() < end:
            got = link.poll()
        assert [r.sysid for r in got] == [4]
    finally:
        if conn is not None:
            conn.close()
        srv.close()
        link.close()


# ------------------------------------------------------------------------------------------- several transports


@pytest.mark.integration
@pytest.mark.timeout(20)
def test_each_vehicle_is_answered_on_the_transport_it_was_heard_on() -> None:
    link = Link(["udpin:127.0.0.1:0", "udpin:127.0.0.1:0"])
    assert len(link.transports) == 2
    ports = [t.local_address[1] for t in link.transports]  # type: ignore[attr-defined]
    v1 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    v2 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for v in (v1, v2):
            v.bind(("127.0.0.1", 0))
            v.settimeout(1.0)
        v1.sendto(frame(1), ("127.0.0.1", ports[0]))
        v2.sendto(frame(2), ("127.0.0.1", ports[1]))
        got: list[Any] = []
        end = time.monotonic() + 2
        while len(got) < 2 and time.monotonic() < end:
            got += link.poll()
        by = {r.sysid: r.addr for r in got}
        assert isinstance(by[1], Via) and by[1].index == 0 and by[1].addr == v1.getsockname()
        assert isinstance(by[2], Via) and by[2].index == 1 and by[2].addr == v2.getsockname()
        assert "via udpin:127.0.0.1:0" in format_addr(by[1])
        assert link.send(1, cmd(1, 11.0)) and link.send(2, cmd(2, 22.0))
        data1, src1 = v1.recvfrom(4096)
        data2, src2 = v2.recvfrom(4096)
        # the reply leaves from the socket the vehicle sent to (a radio's own port), to the vehicle's address
        assert src1[1] == ports[0] and [m.param1 for m in decode(data1)] == [11.0]
        assert src2[1] == ports[1] and [m.param1 for m in decode(data2)] == [22.0]
        assert link.send_heartbeat() == 2
        assert decode(v1.recvfrom(4096)[0])[0].get_type() == "HEARTBEAT"
        assert decode(v2.recvfrom(4096)[0])[0].get_type() == "HEARTBEAT"
        # vehicle 1 heard on the second radio too, while the first is live: still a conflict, not a second pin
        v1.sendto(frame(1), ("127.0.0.1", ports[1]))
        end = time.monotonic() + 2
        while link.counters["rejected"]["address_conflict"] == 0 and time.monotonic() < end:
            link.poll()
        assert link.counters["rejected"]["address_conflict"] == 1 and link.address_of(1) == by[1]
    finally:
        v1.close()
        v2.close()
        link.close()


def test_no_vehicle_heard_is_a_warning_per_silent_transport() -> None:
    t0, t1 = MemoryTransport(), MemoryTransport()
    link = Link(transports=[t0, t1])
    link.tick(100.0)
    t0.inject(frame(1), A)
    link.poll()
    link.tick(105.0)
    assert not [e for e in link.pop_events() if e.kind == "no_vehicle_heard"]
    link.tick(110.5)
    link.tick(120.0)
    ev = [e for e in link.pop_events() if e.kind == "no_vehicle_heard"]
    assert len(ev) == 1 and ev[0].level == "warning" and "transport1" in ev[0].detail and "10 s" in ev[0].detail


# ------------------------------------------------------------------------------------------- take-over


def test_silent_pin_is_taken_over_and_the_dead_address_no_longer_commanded() -> None:
    clock = Clock()
    tr = MemoryTransport()
    link = Link(transport=tr, clock=clock)
    tr.inject(frame(1), A)
    link.poll()
    clock.t += 1.0
    tr.inject(frame(1), B)  # A is live: B is an impostor
    assert link.poll() == [] and link.counters["rejected"]["address_conflict"] == 1
    clock.t += LINK_LOSS_S + 0.1  # A silent past the link-loss timeout (MAVProxy restarted on a new port)
    tr.inject(frame(1), B)
    assert [r.addr for r in link.poll()] == [B] and link.address_of(1) == B
    ev = [e for e in link.pop_events() if e.kind == "repinned"]
    assert len(ev) == 1 and ev[0].pinned_addr == A and "no longer commanded" in ev[0].detail
    assert link.counters["repinned_after_silence"] == 1
    tr.sent.clear()
    link.send(1, cmd(1, 1.0))
    link.send_heartbeat()
    assert {a for _, a in tr.sent} == {B}  # nothing to the dead address, not even heartbeats
    clock.t += 1.0
    tr.inject(frame(1), A)  # the old address speaking again is now the conflict
    assert link.poll() == [] and link.address_of(1) == B


def test_take_over_can_be_switched_off() -> None:
    clock = Clock()
    tr = MemoryTransport()
    link = Link(transport=tr, clock=clock, repin_after_s=None)
    tr.inject(frame(1), A)
    link.poll()
    clock.t += 100
    tr.inject(frame(1), B)
    assert link.poll() == [] and link.address_of(1) == A


def test_with_signing_a_signed_pin_is_taken_over_only_by_a_signed_newcomer() -> None:
    clock = Clock()
    tr = MemoryTransport()
    link = Link(transport=tr, clock=clock, signing=SigningConfig(KEY, require=False))
    tr.inject(frame(1, key=KEY), A)
    assert [r.verified for r in link.poll()] == [True]
    clock.t += 60  # long silent, but the newcomer is unsigned
    tr.inject(frame(1), B)
    assert link.poll() == [] and link.address_of(1) == A
    tr.inject(frame(1, key=KEY), C)  # a verified newcomer takes over at once
    assert [r.addr for r in link.poll()] == [C] and link.address_of(1) == C


@pytest.mark.integration
@pytest.mark.timeout(20)
def test_restarted_hub_on_a_new_port_is_followed_on_loopback() -> None:
    link = Link("udpin:127.0.0.1:0", repin_after_s=0.3)
    port = link.transport.local_address[1]  # type: ignore[attr-defined]
    old = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    new = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for s in (old, new):
            s.bind(("127.0.0.1", 0))
            s.settimeout(0.5)
        old.sendto(frame(1), ("127.0.0.1", port))
        end = time.monotonic() + 2
        while link.address_of(1) is None and time.monotonic() < end:
            link.poll()
        assert link.address_of(1) == old.getsockname()
        time.sleep(0.4)  # the hub dies; its successor speaks from another port
        new.sendto(frame(1), ("127.0.0.1", port))
        end = time.monotonic() + 2
        while link.address_of(1) != new.getsockname() and time.monotonic() < end:
            link.poll()
        assert link.address_of(1) == new.getsockname()
        link.send(1, cmd(1, 7.0))
        assert [m.param1 for m in decode(new.recvfrom(4096)[0])] == [7.0]
        with pytest.raises(TimeoutError):
            old.recvfrom(4096)
    finally:
        old.close()
        new.close()
        link.close()


# ------------------------------------------------------------------------------------------- components


def test_declared_component_may_use_its_own_address() -> None:
    tr2 = MemoryTransport()
    strict = Link(transport=tr2)  # without the declaration the same camera would be an impostor
    tr2.inject(frame(1, 1), A)
    tr2.inject(frame(1, 100), C)
    assert [r.compid for r in strict.poll()] == [1]
    assert strict.counters["rejected"]["address_conflict"] == 1

    tr3 = MemoryTransport()
    link = Link(transport=tr3)
    link.allow_component_address(1, 100)
    tr3.inject(frame(1, 100), C)  # camera first: it must not take the autopilot's pin
    tr3.inject(frame(1, 1), A)
    tr3.inject(frame(1, 100), A)  # the camera routed through the autopilot is fine too
    tr3.inject(frame(1, 100), D)  # a second own address for the camera while C is live: conflict
    tr3.inject(frame(1, 154), D)  # an undeclared component elsewhere: conflict
    got = link.poll()
    assert [(r.compid, r.addr) for r in got] == [(100, C), (1, A), (100, A)]
    assert link.address_of(1) == A and link.component_address_of(1, 100) == C
    assert link.counters["rejected"]["address_conflict"] == 2
    assert link.pin_stats()["components"] == {"1/100": "10.0.0.3:5003"}
    link.send(1, cmd(1, 1.0))
    link.send(1, cmd(1, 2.0), compid=100)
    link.send(1, cmd(1, 3.0), compid=154)
    assert [(a, decode(d)[0].param1) for d, a in tr3.sent] == [(A, 1.0), (C, 2.0), (A, 3.0)]
    with pytest.raises(ValueError):
        link.allow_component_address(1, 1)
    link.forget(1)
    assert link.component_address_of(1, 100) is None and link.address_of(1) is None
