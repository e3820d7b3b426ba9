"""Helpers shared by the sitl_mock tests: messages over the wire, a vehicle harness, a UDP ground station.

Holds no tests itself. Everything here is an independent client: it uses pymavlink only, never sitl_mock's
own encoders, so a round trip through it checks the real wire format.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.geo import LocalFrame
from sitl_mock.params import AutopilotParams, MaintenanceParams
from sitl_mock.vehicle import Vehicle

M = mavlink
GCS_SYSID, GCS_COMPID = 255, 190
#: Fleet options of the mock before it learned real ArduCopter's boot: streams from boot, armable at once.
#: Tests of other behaviour (protocol, rates, signing, soak) use them; tests of the boot itself do not.
ARDUPILOT_OLD: dict[str, Any] = {"streams": "always", "ready_s": 0.0}
ORIGIN = (-35.363261, 149.165230, 584.0)


def wire(msg: Any, sysid: int = GCS_SYSID, compid: int = GCS_COMPID) -> Any:
    """Encode msg as a GCS would and decode it again (gives it a real header)."""
    data = msg.pack(M.MAVLink(None, srcSystem=sysid, srcComponent=compid))
    parser = M.MAVLink(None)
    out = parser.parse_buffer(data)
    assert out and len(out) == 1, out
    return out[0]


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A currently free loopback port."""
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class FakeClock:
    """Wall clock for mission-protocol timeouts in pure tests."""

    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


class Harness:
    """A Vehicle without sockets: messages in via handle(), everything it emits collected.

    Most tests fly rather than boot, so unless `autopilot` is given the vehicle is ready to arm at once
    (ready_s 0) and, unless `maintenance` is given, it charges at home as the paper's demo does.
    """

    def __init__(self, sysid: int = 1, **kw: Any) -> None:
        kw.setdefault("autopilot", AutopilotParams(ready_s=0.0))
        kw.setdefault("maintenance", MaintenanceParams(charge="home"))
        self.clock = FakeClock()
        self.out: list[tuple[int, Any, Any]] = []
        self.frame = LocalFrame(ORIGIN[0], ORIGIN[1])
        self.v = Vehicle(
            sysid,
            frame=self.frame,
            home_alt_amsl=ORIGIN[2],
            wall=self.clock,
            emit=lambda comp, msg, dest: self.out.append((comp, msg, dest)),
            **kw,
        )
        self.t = 0.0

    def run(self, seconds: float, step: float = 0.25) -> None:
        """Advance sim time by `seconds` in ticks of `step`, polling like the fleet does."""
        end = self.t + seconds
        while self.t < end - 1e-9:
            dt = min(end, self.t + step) - self.t
            self.t += dt
            self.clock.t += dt  # wall time passes with sim time (speed 1)
            self.v.advance(self.t)
            self.v.poll()

    def run_until(self, pred: Callable[[], bool], limit: float, step: float = 0.25) -> float:
        """Advance until pred() holds; returns the sim time taken (fails after `limit` s)."""
        start = self.t
        while not pred():
            assert self.t - start < limit, f"condition not met within {limit} s"
            self.run(step, step)
        return self.t - start

    def goto(self, east: float, north: float, alt: float) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT (GUIDED)."""
        lat, lon = offset(east, north)
        self.send(
            M.MAVLink_set_position_target_global_int_message(
                0,
                self.v.sysid,
                1,
                M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                0,
                round(lat * 1e7),
                round(lon * 1e7),
                alt,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        )

    def send(self, msg: Any, dest: Any = "link") -> list[Any]:
        """Deliver a GCS message; returns the messages emitted in response."""
        n = len(self.out)
        self.v.handle(wire(msg), dest)
        return [m for _, m, _ in self.out[n:]]

    def command(self, cmd: int, *params: float, comp: int = 1) -> int:
        """COMMAND_LONG to the vehicle; returns the COMMAND_ACK result."""
        p = (list(params) + [0.0] * 7)[:7]
        replies = self.send(M.MAVLink_command_long_message(self.v.sysid, comp, cmd, 0, *p))
        acks = [m for m in replies if m.get_type() == "COMMAND_ACK" and m.command == cmd]
        assert len(acks) == 1, replies
        return acks[0].result

    def set_mode(self, mode: int) -> int:
        """DO_SET_MODE with a custom mode; returns the result."""
        return self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)

    def of_type(self, mtype: str, since: int = 0) -> list[Any]:
        """Emitted messages of a type (from index `since`)."""
        return [m for _, m, _ in self.out[since:] if m.get_type() == mtype]

    def texts(self, since: int = 0) -> list[str]:
        """STATUSTEXT strings emitted."""
        return [m.text for m in self.of_type("STATUSTEXT", since)]

    def upload(self, items: list[Any]) -> int:
        """Upload MISSION_ITEM_INT messages through the vehicle's mission server; returns the ack type."""
        replies = self.send(M.MAVLink_mission_count_message(self.v.sysid, 1, len(items), 0))
        for it in items:
            assert any(m.get_type() == "MISSION_REQUEST_INT" and m.seq == it.seq for m in replies), replies
            replies = self.send(it)
        acks = [m for m in replies if m.get_type() == "MISSION_ACK"]
        assert acks, replies
        return acks[-1].type


def item(
    seq: int,
    cmd: int,
    lat: float = 0.0,
    lon: float = 0.0,
    alt: float = 0.0,
    p1: float = 0.0,
    frame: int = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    target: int = 1,
    mission_type: int = 0,
) -> Any:
    """A MISSION_ITEM_INT from degrees."""
    return M.MAVLink_mission_item_int_message(
        target, 1, seq, frame, cmd, 0, 1, p1, 0.0, 0.0, 0.0, round(lat * 1e7), round(lon * 1e7), alt, mission_type
    )


def offset(east: float, north: float) -> tuple[float, float]:
    """lat/lon of a point east/north metres of the origin."""
    return LocalFrame(ORIGIN[0], ORIGIN[1]).to_latlon(east, north)


def plan(
    *waypoints: tuple[float, float, float], takeoff: float = 20.0, land: bool = False, target: int = 1
) -> list[Any]:
    """home + takeoff + waypoints (east, north, alt) [+ land]."""
    lat0, lon0 = offset(0.0, 0.0)
    out = [
        item(0, M.MAV_CMD_NAV_WAYPOINT, lat0, lon0, ORIGIN[2], frame=M.MAV_FRAME_GLOBAL, target=target),
        item(1, M.MAV_CMD_NAV_TAKEOFF, alt=takeoff, target=target),
    ]
    for e, n, a in waypoints:
        lat, lon = offset(e, n)
        out.append(item(len(out), M.MAV_CMD_NAV_WAYPOINT, lat, lon, a, target=target))
    if land:
        out.append(item(len(out), M.MAV_CMD_NAV_LAND, target=target))
    return out


class Gcs:
    """A minimal UDP ground station (pymavlink parser, own socket): learns each sysid's address."""

    def __init__(self, sysid: int = GCS_SYSID, compid: int = GCS_COMPID, port: int = 0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.parser = M.MAVLink(None)
        self.parser.robust_parsing = True
        self.addr: dict[int, tuple[str, int]] = {}
        self.log: list[tuple[float, Any]] = []
        self.magics: set[int] = set()

    @property
    def url(self) -> str:
        """The udpout URL a fleet should send to."""
        return f"udpout:127.0.0.1:{self.port}"

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()

    def background(self) -> Background:
        """Keep receiving on a thread (a context manager) so the socket buffer never overflows."""
        return Background(self)

    def pump(self, seconds: float) -> None:
        """Receive for `seconds`."""
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            self.sock.settimeout(min(0.05, max(left, 0.001)))
            try:
                data, addr = self.sock.recvfrom(65535)
            except (TimeoutError, BlockingIOError):
                continue
            now = time.monotonic()
            self.magics.add(data[0])
            for m in self.parser.parse_buffer(data) or []:
                if m.get_type() == "BAD_DATA":
                    continue
                self.addr.setdefault(m.get_srcSystem(), addr)
                self.log.append((now, m))

    def wait(self, pred: Callable[[Any], bool], timeout: float = 3.0, since: int | None = None) -> Any:
        """The first message for which pred holds, logged from index `since` on (default: from now on)."""
        start = len(self.log) if since is None else since
        end = time.monotonic() + timeout
        i = start
        while True:
            while i < len(self.log):
                m = self.log[i][1]
                i += 1
                if pred(m):
                    return m
            if time.monotonic() > end:
                raise AssertionError("timed out waiting for a message")
            self.pump(0.02)

    def expect(
        self, mtype: str, sysid: int | None = None, timeout: float = 3.0, since: int | None = None, **fields: Any
    ) -> Any:
        """Wait for a message of a type (from sysid) whose fields equal `fields` (new ones unless `since`)."""

        def ok(m: Any) -> bool:
            if m.get_type() != mtype or (sysid is not None and m.get_srcSystem() != sysid):
                return False
            return all(getattr(m, k) == v for k, v in fields.items())

        return self.wait(ok, timeout, since)

    def discover(self, sysids: list[int], timeout: float = 5.0) -> None:
        """Wait until every sysid has been heard."""
        end = time.monotonic() + timeout
        while not all(s in self.addr for s in sysids):
            assert time.monotonic() < end, f"not heard: {set(sysids) - set(self.addr)}"
            self.pump(0.05)

    def send(self, sysid: int, msg: Any) -> None:
        """Send msg to the vehicle with this sysid (its learned address)."""
        self.sock.sendto(msg.pack(self.mav), self.addr[sysid])

    def command(self, sysid: int, cmd: int, *params: float, comp: int = 1, timeout: float = 3.0) -> Any:
        """COMMAND_LONG; returns the COMMAND_ACK."""
        p = (list(params) + [0.0] * 7)[:7]
        mark = len(self.log)
        self.send(sysid, M.MAVLink_command_long_message(sysid, comp, cmd, 0, *p))
        end = time.monotonic() + timeout
        i = mark
        while True:
            while i < len(self.log):
                m = self.log[i][1]
                i += 1
                if m.get_type() == "COMMAND_ACK" and m.get_srcSystem() == sysid and m.command == cmd:
                    return m
            assert time.monotonic() < end, f"no COMMAND_ACK for {cmd}"
            self.pump(0.02)

    def upload(self, sysid: int, items: list[Any], legacy: bool = False, timeout: float = 5.0) -> int:
        """Upload a mission (MISSION_ITEM_INT, or legacy MISSION_ITEM); returns the final MISSION_ACK type."""
        mtype = items[0].mission_type if items else 0
        mark = len(self.log)
        self.send(sysid, M.MAVLink_mission_count_message(sysid, 1, len(items), mtype))
        end = time.monotonic() + timeout
        i = mark
        while True:
            while i < len(self.log):
                m = self.log[i][1]
                i += 1
                if m.get_srcSystem() != sysid:
                    continue
                if m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                    it = items[m.seq]
                    if legacy:
                        scale = 1e-7
                        it = M.MAVLink_mission_item_message(
                            it.target_system,
                            it.target_component,
                            it.seq,
                            it.frame,
                            it.command,
                            it.current,
                            it.autocontinue,
                            it.param1,
                            it.param2,
                            it.param3,
                            it.param4,
                            it.x * scale,
                            it.y * scale,
                            it.z,
                            it.mission_type,
                        )
                    self.send(sysid, it)
                elif m.get_type() == "MISSION_ACK":
                    return m.type
            assert time.monotonic() < end, "upload timed out"
            self.pump(0.02)

    def download(self, sysid: int, legacy: bool = False, mission_type: int = 0, timeout: float = 5.0) -> list[Any]:
        """Download a mission item by item (MISSION_REQUEST_INT, or legacy MISSION_REQUEST)."""
        self.send(sysid, M.MAVLink_mission_request_list_message(sysid, 1, mission_type))
        count = self.expect("MISSION_COUNT", sysid, timeout).count
        out = []
        want = "MISSION_ITEM" if legacy else "MISSION_ITEM_INT"
        req = M.MAVLink_mission_request_message if legacy else M.MAVLink_mission_request_int_message
        for seq in range(count):
            self.send(sysid, req(sysid, 1, seq, mission_type))
            out.append(self.expect(want, sysid, timeout, seq=seq))
        self.send(sysid, M.MAVLink_mission_ack_message(sysid, 1, M.MAV_MISSION_ACCEPTED, mission_type))
        return out

    def of(self, mtype: str, sysid: int | None = None, comp: int | None = None) -> list[tuple[float, Any]]:
        """(arrival time, message) pairs logged so far of a type."""
        return [
            (t, m)
            for t, m in self.log
            if m.get_type() == mtype
            and (sysid is None or m.get_srcSystem() == sysid)
            and (comp is None or m.get_srcComponent() == comp)
        ]


class Background:
    """Pumps a Gcs on a thread while the test does something else (e.g. runs MAVSDK)."""

    def __init__(self, gcs: Gcs) -> None:
        self.gcs = gcs
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.gcs.pump(0.05)

    def __enter__(self) -> Gcs:
        self._thread.start()
        return self.gcs

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(2)
