"""MAVLink link for the station: own identity, per-sysid address pinning, unicast send, GCS heartbeat, counters.

The Link parses every frame itself (one pymavlink parser per datagram or per stream peer), so each frame is
attributed to the address it came from, and it writes each vehicle's traffic to that vehicle's pinned address only.
It may hold several transports at once (one per vehicle or radio, as MAVProxy's repeated `--master`): an address is
then a `Via` (which transport, which peer), and each vehicle's traffic goes out on the transport it was heard on.
See docs/link.md for the behaviour and the hooks the reliability/security layer uses; with `signing=` the Link signs
every outgoing frame and verifies incoming ones itself (gcs_assign.mavlink.signing, docs/security.md).
"""

from __future__ import annotations

import collections
import errno
import math
import os
import socket
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs_assign.mavlink.signing import (
    REASON_AHEAD,
    REASON_BEHIND,
    REPLAY,
    SIGNED,
    UNSIGNED,
    Signer,
    SigningConfig,
    Verifier,
)
from gcs_assign.mavlink.urls import LinkError, check_url, host_port, is_serial
from gcs_assign.telemetry import slot_constructor


class Via(NamedTuple):
    """A peer address on one of several transports: the transport's index and URL, and the address on it."""

    index: int
    addr: Any
    link: str


Addr = tuple[str, int] | str | Via
"""A peer address: (host, port) for UDP and TCP-server peers, a URL-like string for single-peer streams; a Via
when the Link holds several transports."""

DEFAULT_SYSID = 254
DEFAULT_COMPID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER  # 191: beside QGC (255/190), not instead of it
HEARTBEAT_INTERVAL_S = 1.0
UDP_MAX = 65535
_HEADER_MIN = mavlink.HEADER_LEN_V1 + 2  # the parser's idle expected_length
_V1_MARKER = bytes([mavlink.PROTOCOL_MARKER_V1])
_IFLAG_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
SIGNED_REPIN_HOLD_S = 2.0  # a verified newcomer re-pins only if the pinned address sent no verified frame this long
SYNC_PEER_S = 10.0  # how long heartbeats go to an address whose signed frames were too far behind our clock
MAX_SYNC_PEERS = 16
_MAX_SEEN = 4096  # bound on the (sysid, address) pairs remembered for once-only events
LINK_LOSS_S = 3.5  # the mission's default [link] heartbeat_timeout_s: a pinned address silent this long is lost
SILENCE_WARNING_S = 10.0  # warn when a transport has delivered no frame this long after the link opened
TCP_BACKOFF_S = (1.0, 16.0)  # first and largest wait between TCP connect attempts (doubling)
WARNING_KINDS = frozenset(
    {
        "address_conflict",
        "connect_failed",
        "transport_down",
        "transport_error",
        "frame_error",
        "signing_rejected",
        "signing_timestamp",
        "no_vehicle_heard",
    }
)
"""Link event kinds that an operator should see as warnings (LinkEvent.level == "warning")."""

REJECT_KEYS = (
    "unsigned",
    "bad_signature",
    "unknown_sysid",
    "malformed",
    "replay",
    "address_conflict",
    "unknown_msgid",
    "filtered",
)


@dataclass(frozen=True, slots=True)
class Received:
    """One accepted frame: source sysid/compid, the decoded message, the source address, wall time of receipt;
    `verified` when its signature and timestamp passed our signing check."""

    sysid: int
    compid: int
    msg: Any
    addr: Addr
    time: float
    verified: bool = False


@dataclass(frozen=True, slots=True)
class FrameInfo:
    """What the accept hook sees for each decoded frame, before address pinning (`signed`: the frame's flag;
    `verified`: it passed the Link's own signature and replay check)."""

    sysid: int
    compid: int
    msgid: int
    msg: Any
    addr: Addr
    time: float
    raw: bytes
    mavlink_version: int
    signed: bool
    pinned_addr: Addr | None
    verified: bool = False


@dataclass(frozen=True, slots=True)
class LinkEvent:
    """An alarm or state change on the link (address conflict, re-pin, peer closed, transport up/down, connect
    refused); `level` is "warning" for the kinds in WARNING_KINDS, "info" otherwise."""

    time: float
    kind: str
    sysid: int | None
    addr: Addr | None
    pinned_addr: Addr | None
    detail: str
    level: str = "info"


# the same frozen dataclasses, built by setting their slots directly (see telemetry.slot_constructor)
_new_received = slot_constructor(Received)
_new_frame_info = slot_constructor(FrameInfo)


AcceptHook = Callable[[FrameInfo], "bool | str"]
"""Return True to accept, False to reject as "filtered", or a string naming the rejected-counter key."""


class Transport(Protocol):
    """Byte transport under the Link: datagrams (one parse per datagram) or streams (a parser per peer)."""

    stream: bool

    def recv(self) -> tuple[bytes, Addr] | None:
        """Return one pending chunk and its source, or None when nothing is pending (never blocks)."""
        ...

    def send(self, data: bytes, addr: Addr) -> bool:
        """Write one frame to addr; False when it could not be written."""
        ...

    def default_destinations(self) -> list[Addr]:
        """Where heartbeats go before any peer is known (the udpout/tcp destination)."""
        ...

    def maintain(self, now: float) -> list[tuple[str, Addr | None, str]]:
        """Housekeeping (reconnects, accepts); returns (kind, addr, detail) events such as peer_closed."""
        ...

    def close(self) -> None:
        """Release the sockets."""
        ...


def format_addr(addr: Addr | None) -> str:
    """Addresses as text for logs and JSON."""
    if addr is None:
        return "-"
    if isinstance(addr, Via):
        return f"{format_addr(addr.addr)} via {addr.link}"
    if isinstance(addr, tuple):
        return f"{addr[0]}:{addr[1]}"
    return str(addr)


# --------------------------------------------------------------------------------------------- transports


class MemoryTransport:
    """In-process datagram transport for tests: inject() frames from a fake address, read .sent back."""

    stream = False

    def __init__(self, destinations: Iterable[Addr] = ()) -> None:
        self.inbox: collections.deque[tuple[bytes, Addr]] = collections.deque()
        self.sent: list[tuple[bytes, Addr]] = []
        self._destinations = list(destinations)
        self.closed = False

    def inject(self, data: bytes, addr: Addr) -> None:
        """Queue one datagram as if it arrived from addr."""
        self.inbox.append((bytes(data), addr))

    def recv(self) -> tuple[bytes, Addr] | None:
        """Pop the next injected datagram."""
        return self.inbox.popleft() if self.inbox else None

    def send(self, data: bytes, addr: Addr) -> bool:
        """Record the frame."""
        self.sent.append((bytes(data), addr))
        return True

    def default_destinations(self) -> list[Addr]:
        """Configured default destinations."""
        return list(self._destinations)

    def maintain(self, now: float) -> list[tuple[str, Addr | None, str]]:
        """Nothing to maintain."""
        return []

    def close(self) -> None:
        """Mark closed."""
        self.closed = True


class UdpTransport:
    """UDP over a pymavlink mavudp socket; reads with recvfrom and writes with sendto to an explicit address."""

    stream = False

    def __init__(self, conn: Any) -> None:
        self.conn = conn
        self.sock: socket.socket = conn.port
        self._dest: list[Addr] = []
        if not conn.udp_server:
            host, port = conn.destination_addr
            try:
                host = socket.gethostbyname(host)
            except OSError as exc:
                raise LinkError(f"cannot resolve {host}: {exc}") from exc
            self._dest = [(host, int(port))]

    @property
    def local_address(self) -> tuple[str, int]:
        """The bound local (host, port); useful with port 0."""
        return self.sock.getsockname()

    def recv(self) -> tuple[bytes, Addr] | None:
        """One datagram or None."""
        try:
            data, addr = self.sock.recvfrom(UDP_MAX)
        except BlockingIOError:
            return None
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED):
                return None
            raise
        return data, (addr[0], addr[1])

    def send(self, data: bytes, addr: Addr) -> bool:
        """sendto the given address (never to every peer)."""
        if not isinstance(addr, tuple):
            return False
        try:
            self.sock.sendto(data, addr)
        except OSError:
            return False
        return True

    def default_destinations(self) -> list[Addr]:
        """The udpout/udpbcast destination, none for udpin."""
        return list(self._dest)

    def maintain(self, now: float) -> list[tuple[str, Addr | None, str]]:
        """Nothing to maintain for UDP."""
        return []

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()


class StreamTransport:
    """Any single-peer pymavlink mavfile (serial): reads with recv(n), writes with write()."""

    stream = True

    def __init__(self, conn: Any, addr: str) -> None:
        self.conn = conn
        self.addr = addr

    def recv(self) -> tuple[bytes, Addr] | None:
        """Whatever bytes are available."""
        data = self.conn.recv(4096)
        if not data:
            return None
        return (data.encode("latin-1") if isinstance(data, str) else bytes(data)), self.addr

    def send(self, data: bytes, addr: Addr) -> bool:
        """Write to the one peer."""
        try:
            self.conn.write(data)
        except OSError:
            return False
        return True

    def default_destinations(self) -> list[Addr]:
        """The one peer."""
        return [self.addr]

    def maintain(self, now: float) -> list[tuple[str, Addr | None, str]]:
        """Nothing to maintain."""
        return []

    def close(self) -> None:
        """Close the device."""
        self.conn.close()


class TcpClientTransport:
    """TCP client that connects with backoff and reconnects after a loss, never blocking the station's loop.

    A refused or failed connect is reported at once (a "connect_failed" event naming the reason, e.g. "connection
    refused"), then retried after 1, 2, 4 ... up to 16 s, as MAVProxy keeps retrying its TCP master."""

    stream = True

    def __init__(
        self,
        host: str,
        port: int,
        connect_timeout_s: float = 2.0,
        retry_s: float = TCP_BACKOFF_S[0],
        max_retry_s: float = TCP_BACKOFF_S[1],
    ) -> None:
        self.host, self.port = host, port
        self.addr = f"tcp:{host}:{port}"
        self.retry_s, self.max_retry_s = retry_s, max_retry_s
        self.sock: socket.socket | None = None
        self.connected = False
        self.failures = 0  # connect attempts that failed since the last success
        self.attempts = 0
        self._connecting = False
        self._lost = False
        self._next_try: float | None = None  # set from the first maintain() clock
        self._events: list[tuple[str, Addr | None, str]] = []
        self.attempts += 1
        try:
            sock = socket.create_connection((host, port), timeout=connect_timeout_s)
        except OSError as exc:
            sock = None
            self._failed(exc.errno, str(exc))
        if sock is not None:
            self._adopt(sock, report=False)

    @property
    def backoff_s(self) -> float:
        """The wait before the next attempt after the current run of failures."""
        return min(self.max_retry_s, self.retry_s * 2 ** max(0, self.failures - 1))

    def _failed(self, err: int | None, text: str) -> None:
        self.failures += 1
        self._next_try = None
        reason = os.strerror(err).lower() if err else (text or "connect failed")
        if self.failures == 1:  # a run of failures is reported once, with its first reason
            self._events.append(
                (
                    "connect_failed",
                    self.addr,
                    f"{self.addr}: {reason}; retrying every {self.retry_s:g}..{self.max_retry_s:g} s (backoff)",
                )
            )

    def _adopt(self, sock: socket.socket, report: bool = True) -> None:
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        if report:
            after = f" after {self.failures} failed attempts" if self.failures else ""
            self._events.append(("transport_up", self.addr, f"connected{after}"))
        self.sock, self.connected, self._connecting = sock, True, False
        self.failures = 0

    def _drop(self) -> None:
        if self.sock is not None:
            self.sock.close()
        self._lost = self._lost or self.connected
        self.sock, self.connected, self._connecting = None, False, False

    def recv(self) -> tuple[bytes, Addr] | None:
        """Available bytes, or None; EOF/reset drops the connection (maintain reconnects)."""
        if not self.connected or self.sock is None:
            return None
        try:
            data = self.sock.recv(4096)
        except BlockingIOError:
            return None
        except OSError:
            self._drop()
            return None
        if not data:
            self._drop()
            return None
        return data, self.addr

    def send(self, data: bytes, addr: Addr) -> bool:
        """Send to the server; False while disconnected."""
        if not self.connected or self.sock is None:
            return False
        try:
            self.sock.sendall(data)
        except BlockingIOError:
            return False
        except OSError:
            self._drop()
            return False
        return True

    def default_destinations(self) -> list[Addr]:
        """The server."""
        return [self.addr]

    def maintain(self, now: float) -> list[tuple[str, Addr | None, str]]:
        """Report connect failures and losses, and start or complete a non-blocking (re)connect with backoff."""
        events, self._events = self._events, []
        if self._lost:
            self._lost = False
            events.append(("transport_down", self.addr, "tcp connection lost; reconnecting"))
        if self.connected:
            return events
        if self._connecting and self.sock is not None:
            err = self.sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
            if err == 0:
                try:
                    self.sock.getpeername()
                except OSError:
                    return events  # still in progress
                self._adopt(self.sock)
                events += self._events
                self._events = []
            elif err not in (errno.EINPROGRESS, errno.EALREADY):
                self._drop()
                self._failed(err, "")
                events += self._events
                self._events = []
            return events
        if self._next_try is None:  # after a loss try at once; after failures wait the backoff
            self._next_try = now + (self.backoff_s if self.failures else 0.0)
        if now >= self._next_try or now < self._next_try - self.max_retry_s:  # a clock that went back: try now
            self._next_try = None
            self.attempts += 1
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            sock.setblocking(False)
            rc = sock.connect_ex((self.host, self.port))
            if rc in (0, errno.EINPROGRESS, errno.EWOULDBLOCK):
                self.sock, self._connecting = sock, True
            else:
                sock.close()
                self._failed(rc, "")
                events += self._events
                self._events = []
        return events

    def close(self) -> None:
        """Close the socket."""
        self._lost = False
        self._drop()
        self._lost = False


class TcpServerTransport:
    """TCP listener (tcpin:) accepting several peers; each connection is its own address."""

    stream = True

    def __init__(self, host: str, port: int, max_clients: int = 16) -> None:
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind((host, port))
        self.listener.listen(max_clients)
        self.listener.setblocking(False)
        self.max_clients = max_clients
        self.clients: dict[tuple[str, int], socket.socket] = {}
        self._closed: list[tuple[str, int]] = []

    @property
    def local_address(self) -> tuple[str, int]:
        """The bound local (host, port)."""
        return self.listener.getsockname()

    def _accept(self) -> None:
        while len(self.clients) < self.max_clients:
            try:
                sock, addr = self.listener.accept()
            except (BlockingIOError, OSError):
                return
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.clients[(addr[0], addr[1])] = sock

    def _drop(self, addr: tuple[str, int]) -> None:
        sock = self.clients.pop(addr, None)
        if sock is not None:
            sock.close()
            self._closed.append(addr)

    def recv(self) -> tuple[bytes, Addr] | None:
        """Bytes from the first client that has some."""
        self._accept()
        for addr, sock in list(self.clients.items()):
            try:
                data = sock.recv(4096)
            except BlockingIOError:
                continue
            except OSError:
                self._drop(addr)
                continue
            if not data:
                self._drop(addr)
                continue
            return data, addr
        return None

    def send(self, data: bytes, addr: Addr) -> bool:
        """Send on that client's connection."""
        sock = self.clients.get(addr) if isinstance(addr, tuple) else None
        if sock is None:
            return False
        try:
            sock.sendall(data)
        except BlockingIOError:
            return False
        except OSError:
            self._drop(addr)  # type: ignore[arg-type]
            return False
        return True

    def default_destinations(self) -> list[Addr]:
        """Every connected client (a tcpin peer is known by connecting)."""
        return list(self.clients)

    def maintain(self, now: float) -> list[tuple[str, Addr | None, str]]:
        """Accept new clients and report closed ones."""
        self._accept()
        closed, self._closed = self._closed, []
        return [("peer_closed", a, "tcp connection closed") for a in closed]

    def close(self) -> None:
        """Close listener and clients."""
        for addr in list(self.clients):
            self._drop(addr)
        self.listener.close()


def open_transport(url: str, sysid: int = DEFAULT_SYSID, compid: int = DEFAULT_COMPID) -> Transport:
    """Open a transport from a pymavlink-style URL: udpin:/udp:/udpout:/udpbcast:host:port, tcp:, tcpin:, serial."""
    url = check_url(url)
    try:
        if url.startswith(("udpin:", "udpout:", "udpbcast:", "udp:")):
            conn = mavutil.mavlink_connection(
                url, source_system=sysid, source_component=compid, dialect="ardupilotmega"
            )
            return UdpTransport(conn)
        if url.startswith("tcp:"):
            host, port = host_port(url[4:], url)
            try:
                host = socket.gethostbyname(host)
            except OSError as exc:
                raise LinkError(f"cannot open {url!r}: cannot resolve {host}: {exc}") from exc
            return TcpClientTransport(host, port)
        if url.startswith("tcpin:"):
            host, port = host_port(url[6:], url, listen=True)
            return TcpServerTransport(host, port)
        if is_serial(url):
            device, _, baud = url.partition(",")
            conn = mavutil.mavlink_connection(
                device,
                baud=int(baud or 57600),
                source_system=sysid,
                source_component=compid,
                dialect="ardupilotmega",
            )
            return StreamTransport(conn, f"serial:{device}")
        return open_transport("udpin:" + url, sysid, compid)
    except LinkError:
        raise
    except ImportError as exc:
        raise LinkError(f"cannot open {url!r}: {exc} (serial links need pyserial)") from exc
    except (OSError, ValueError, OverflowError) as exc:
        raise LinkError(f"cannot open {url!r}: {exc}") from exc


# --------------------------------------------------------------------------------------------- the link


def _new_parser() -> Any:
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    return p


def _reset_parser(p: Any) -> int:
    """Drop any partial frame left in the parser; return how many bytes were dropped."""
    left = len(p.buf) - p.buf_index
    p.buf = bytearray()
    p.buf_index = 0
    p.expected_length = _HEADER_MIN
    return left


class Link:
    """The station's MAVLink endpoint: poll() frames in, send(sysid, msg) to that vehicle's pinned address only.

    `urls` is one URL or a list (one transport per vehicle or radio); every URL is checked before any is opened,
    and a bad one is a one-line LinkError. A pinned address silent for `repin_after_s` (the link-loss timeout)
    gives way to a new address for that sysid; a second live address is rejected as "address_conflict"."""

    def __init__(
        self,
        urls: str | list[str] | None = None,
        *,
        sysid: int = DEFAULT_SYSID,
        compid: int = DEFAULT_COMPID,
        transport: Transport | None = None,
        transports: list[Transport] | None = None,
        accept: AcceptHook | None = None,
        parser_setup: Callable[[Any], None] | None = None,
        heartbeat_interval_s: float = HEARTBEAT_INTERVAL_S,
        repin_after_s: float | None = LINK_LOSS_S,
        silence_warning_s: float | None = SILENCE_WARNING_S,
        max_events: int = 1000,
        clock: Callable[[], float] = time.time,
        signing: SigningConfig | None = None,
        signing_clock: Callable[[], float] = time.time,
        max_poll_s: float | None = 0.2,
    ) -> None:
        if not (1 <= sysid <= 255 and 0 <= compid <= 255):
            raise LinkError(f"bad own identity sysid={sysid} compid={compid}")
        if repin_after_s is not None and not (math.isfinite(repin_after_s) and repin_after_s >= 0):
            raise LinkError(f"repin_after_s must be >= 0 s, got {repin_after_s}")
        url_list = [urls] if isinstance(urls, str) else list(urls or [])
        given = ([transport] if transport is not None else []) + list(transports or [])
        if not url_list and not given:
            raise LinkError("Link needs a URL or a transport")
        url_list = [check_url(u) for u in url_list]  # every URL checked before anything is opened
        dup = [u for i, u in enumerate(url_list) if u in url_list[:i] and not u.endswith(":0")]  # :0 = any port
        if dup:
            raise LinkError(f"connection URL {dup[0]!r} given twice")
        opened: list[Transport] = []
        try:
            for u in url_list:
                opened.append(open_transport(u, sysid, compid))
        except LinkError:
            for t in opened:
                t.close()
            raise
        self.urls: list[str] = url_list
        self.url: str | None = url_list[0] if url_list else None
        self.transports: list[Transport] = opened + given
        self.labels: list[str] = url_list + [f"transport{len(url_list) + i}" for i in range(len(given))]
        self.transport = self.transports[0]
        self._multi = len(self.transports) > 1
        self.sysid, self.compid = sysid, compid
        self.mav = mavlink.MAVLink(None, sysid, compid)  # outgoing encoder: seq; frames are signed by _signer
        self.signing = signing
        self._signer = Signer(signing, signing_clock) if signing is not None else None
        self._verifier = Verifier(signing, signing_clock) if signing is not None else None
        self.accept = accept
        self.parser_setup = parser_setup
        self.heartbeat_interval_s = heartbeat_interval_s
        self.repin_after_s = repin_after_s
        self.silence_warning_s = silence_warning_s
        self.clock = clock
        self.max_poll_s = max_poll_s
        self.counters: dict[str, Any] = {
            "received": 0,
            "rejected": dict.fromkeys(REJECT_KEYS, 0),
            "own_echo": 0,
            "sent": 0,
            "send_failed": 0,
            "unroutable": 0,
            "bytes_in": 0,
            "bytes_out": 0,
            "heartbeats_sent": 0,
            "poll_budget_hits": 0,
            "repinned_after_silence": 0,
        }
        self.events: collections.deque[LinkEvent] = collections.deque(maxlen=max_events)
        self._unread_events: collections.deque[LinkEvent] = collections.deque(maxlen=max_events)
        self._pinned: dict[int, Addr] = {}
        self._own_address: set[tuple[int, int]] = set()  # (sysid, compid) allowed an address of its own
        self._comp_pinned: dict[tuple[int, int], Addr] = {}
        self._last_seen: dict[int | tuple[int, int], float] = {}
        self._conflicts_seen: set[tuple[int, Addr]] = set()
        self._conflicts: dict[int, dict[str, Any]] = {}
        self._repins_signed: dict[int, int] = {}
        self._verified_at: dict[int | tuple[int, int], float] = {}  # key -> last verified frame from its pin
        self._signing_seen: set[tuple[str, int, Addr]] = set()
        self._sync_peers: collections.OrderedDict[Addr, float] = collections.OrderedDict()
        self._pending: collections.deque[Received] = collections.deque()
        self._datagram_parser = self._make_parser()
        self._stream_parsers: collections.OrderedDict[Addr, Any] = collections.OrderedDict()
        self._last_heartbeat: float | None = None
        self._heard = [False] * len(self.transports)  # a transport delivered an accepted frame
        self._opened_at: float | None = None  # first tick's clock: the silence warning counts from there
        self._silence_warned = [False] * len(self.transports)

    def _wrap(self, index: int, addr: Addr | None) -> Addr | None:
        """The Link-wide address of a transport's peer (a Via when there are several transports)."""
        if addr is None or not self._multi:
            return addr
        return Via(index, addr, self.labels[index])

    def _route(self, addr: Addr) -> tuple[Transport, Addr]:
        if isinstance(addr, Via):
            return self.transports[addr.index], addr.addr
        return self.transport, addr

    # ---------------------------------------------------------------- parsing

    def _make_parser(self) -> Any:
        p = _new_parser()
        if self.parser_setup is not None:
            self.parser_setup(p)
        return p

    def _parser_for(self, addr: Addr) -> Any:
        p = self._stream_parsers.get(addr)
        if p is None:
            p = self._make_parser()
            self._stream_parsers[addr] = p
            while len(self._stream_parsers) > 64:
                self._stream_parsers.popitem(last=False)
        else:
            self._stream_parsers.move_to_end(addr)
        return p

    def _reject(self, key: str) -> None:
        rej = self.counters["rejected"]
        rej[key] = rej.get(key, 0) + 1

    def _event(self, kind: str, sysid: int | None, addr: Addr | None, pinned: Addr | None, detail: str) -> None:
        level = "warning" if kind in WARNING_KINDS else "info"
        ev = LinkEvent(self.clock(), kind, sysid, addr, pinned, detail, level)
        self.events.append(ev)
        self._unread_events.append(ev)

    def _bad_data(self, m: Any) -> None:
        """Count one BAD_DATA (a junk run, bad CRC or length, or a signature rejection when signing is set up)."""
        if getattr(m, "reason", "") == "Invalid signature":
            data = bytes(m.data)
            signed = len(data) > 2 and data[0] == mavlink.PROTOCOL_MARKER_V2 and bool(data[2] & 1)
            self._reject("bad_signature" if signed else "unsigned")
            return
        self._reject("malformed")

    def _feed(self, data: bytes, addr: Addr, now: float, stream: bool = False) -> None:
        self.counters["bytes_in"] += len(data)
        parser = self._parser_for(addr) if stream else self._datagram_parser
        chunk = data
        while True:
            before = parser.buf_len() + len(chunk)
            try:
                m = parser.parse_char(chunk)
            except Exception:  # pymavlink should not raise with robust_parsing; never let it kill the loop
                self._reject("malformed")
                if parser.buf_len() >= before:  # no progress: drop the buffer rather than loop
                    _reset_parser(parser)
                    break
                chunk = b""
                continue
            chunk = b""
            if m is None:
                break
            self._frame(m, addr, now)
            if parser.buf_index == len(parser.buf):
                break  # nothing left: parse_char(b"") would return None and change nothing
        # A datagram left nothing in the parser in the common case: then parse_char has already emptied the buffer
        # and only expected_length differs from a reset, which the next datagram's header overwrites before use.
        if not stream and len(parser.buf) != parser.buf_index and _reset_parser(parser) > 0:
            self._reject("malformed")  # truncated frame at the end of a datagram

    def _frame(self, m: Any, addr: Addr, now: float) -> None:
        """Count or deliver one parser output; exactly one counter moves per frame, and nothing raises."""
        try:
            mtype = m.get_type()
            if mtype == "BAD_DATA":
                self._bad_data(m)
            elif mtype.startswith("UNKNOWN_"):
                self._reject("unknown_msgid")
            else:
                self._deliver(m, addr, now)
        except Exception as exc:  # a hostile frame or a failing accept hook must not stop the station
            self._reject("malformed")
            self._event("frame_error", None, addr, None, f"{type(exc).__name__}: {exc}"[:200])

    def _once(self, kind: str, sysid: int, addr: Addr) -> bool:
        """True the first time (kind, sysid, addr) is seen (bounded memory)."""
        key = (kind, sysid, addr)
        if key in self._signing_seen:
            return False
        if len(self._signing_seen) >= _MAX_SEEN:
            self._signing_seen.clear()
        self._signing_seen.add(key)
        return True

    def _check_signing(self, sysid: int, compid: int, raw: bytes, addr: Addr) -> bool | None:
        """Our signature/replay check: True verified, False acceptable unsigned, None rejected (and counted)."""
        assert self._verifier is not None and self.signing is not None
        res = self._verifier.check(raw)
        if res.verdict == SIGNED:
            return True
        if res.verdict == UNSIGNED:
            if not self.signing.require:
                return False
            self._reject("unsigned")
            if self._once("unsigned", sysid, addr):
                self._event(
                    "signing_rejected",
                    sysid,
                    addr,
                    self._pinned.get(sysid),
                    f"unsigned frames for sysid {sysid} from {format_addr(addr)} rejected (signing required)",
                )
            return None
        self._reject(res.verdict)
        if res.verdict == REPLAY and res.reason in (REASON_BEHIND, REASON_AHEAD):
            if res.reason == REASON_BEHIND and self._pinned.get(sysid) != addr:
                self._sync_peers[addr] = self.clock() + SYNC_PEER_S  # our heartbeat lets it catch up
                self._sync_peers.move_to_end(addr)
                while len(self._sync_peers) > MAX_SYNC_PEERS:
                    self._sync_peers.popitem(last=False)
            if self._once(res.reason, sysid, addr):
                side = "behind" if res.reason == REASON_BEHIND else "ahead of"
                self._event(
                    "signing_timestamp",
                    sysid,
                    addr,
                    self._pinned.get(sysid),
                    f"sysid {sysid} from {format_addr(addr)}: signed timestamps {abs(res.offset_s or 0):.0f} s "
                    f"{side} our clock, rejected (tolerance {self.signing.timestamp_tolerance_s:g} s)",
                )
        elif res.verdict == "bad_signature" and self._once("bad_signature", sysid, addr):
            self._event(
                "signing_rejected",
                sysid,
                addr,
                self._pinned.get(sysid),
                f"frames for sysid {sysid} from {format_addr(addr)} signed with another key, rejected",
            )
        return None

    def _conflict(self, sysid: int, addr: Addr, pinned: Addr) -> None:
        self._reject("address_conflict")
        c = self._conflicts.setdefault(sysid, {"frames": 0, "addrs": []})
        c["frames"] += 1
        if addr not in c["addrs"]:
            c["addrs"] = [*c["addrs"], addr][-8:]
        if (sysid, addr) not in self._conflicts_seen:
            if len(self._conflicts_seen) >= _MAX_SEEN:
                self._conflicts_seen.clear()
            self._conflicts_seen.add((sysid, addr))
            self._event(
                "address_conflict",
                sysid,
                addr,
                pinned,
                f"sysid {sysid} claimed from {format_addr(addr)}; pinned to {format_addr(pinned)}, ignored",
            )

    def _deliver(self, m: Any, addr: Addr, now: float) -> None:
        hdr = m.get_header()
        sysid, compid = hdr.srcSystem, hdr.srcComponent
        if sysid == self.sysid and compid == self.compid:
            self.counters["own_echo"] += 1
            return
        raw: bytes | None = None
        verified = False
        if self._verifier is not None:
            raw = bytes(m.get_msgbuf())
            ok = self._check_signing(sysid, compid, raw, addr)
            if ok is None:
                return
            verified = ok
        pinned = self._pinned.get(sysid)
        if self.accept is not None:
            if raw is None:
                raw = bytes(m.get_msgbuf())
            # FrameInfo(sysid, compid, msgid, msg, addr, time, raw, mavlink_version, signed, pinned_addr, verified)
            info = _new_frame_info(
                sysid,
                compid,
                m.get_msgId(),
                m,
                addr,
                now,
                raw,
                1 if raw[:1] == _V1_MARKER else 2,
                bool(hdr.incompat_flags & _IFLAG_SIGNED),
                pinned,
                verified,
            )
            verdict = self.accept(info)
            if verdict is not True and (isinstance(verdict, str) or not verdict):
                self._reject(verdict if isinstance(verdict, str) and verdict else "filtered")
                return
            pinned = self._pinned.get(sysid)  # the hook may have re-pinned
        if pinned == addr:  # the common case: the vehicle's own address (any component routed through it)
            self._last_seen[sysid] = now
            if verified:
                self._verified_at[sysid] = now
        elif (sysid, compid) in self._own_address:
            # a declared component on its own address (a camera on a companion computer)
            comp = (sysid, compid)
            if not self._admit(comp, self._comp_pinned, sysid, addr, now, verified, f"sysid {sysid} compid {compid}"):
                return
        elif not self._admit(sysid, self._pinned, sysid, addr, now, verified, f"sysid {sysid}"):
            return
        self.counters["received"] += 1
        self._pending.append(_new_received(sysid, compid, m, addr, now, verified))

    def _admit(
        self,
        key: int | tuple[int, int],
        pins: dict[Any, Addr],
        sysid: int,
        addr: Addr,
        now: float,
        verified: bool,
        who: str,
    ) -> bool:
        """Pin on first sight; accept the pinned address; take over a silent or (signed) proven-dead pin; otherwise
        reject the frame as an address conflict. Returns whether the frame is delivered."""
        pinned = pins.get(key)
        if pinned is None:
            pins[key] = addr
            self._event("pinned", sysid, addr, None, f"{who} pinned to {format_addr(addr)}")
        elif pinned != addr:
            silent = now - self._last_seen.get(key, 0.0)
            if verified:
                proven = self._verified_at.get(key)
                if proven is None or now - proven >= SIGNED_REPIN_HOLD_S:
                    pins[key] = addr
                    self._repins_signed[sysid] = self._repins_signed.get(sysid, 0) + 1
                    self._event(
                        "repinned",
                        sysid,
                        addr,
                        pinned,
                        f"{who} repinned (signed) to {format_addr(addr)} from {format_addr(pinned)}",
                    )
                # else: a second proven path while the pinned one is live: deliver, keep the pin (no flapping)
            elif (
                self.repin_after_s is not None
                and silent >= self.repin_after_s
                and not (self.signing is not None and key in self._verified_at)  # a signed pin wants a signed heir
            ):
                pins[key] = addr
                self.counters["repinned_after_silence"] += 1
                self._sync_peers.pop(pinned, None)
                self._event(
                    "repinned",
                    sysid,
                    addr,
                    pinned,
                    f"{who} moved to {format_addr(addr)} after {silent:.1f} s silence from {format_addr(pinned)}"
                    " (no longer commanded)",
                )
            else:
                self._conflict(sysid, addr, pinned)
                return False
        if pins.get(key) == addr:
            self._last_seen[key] = now
            if verified:
                self._verified_at[key] = now
        return True

    def poll(self, max_msgs: int = 1000) -> list[Received]:
        """Read whatever is pending (never blocks) and return up to max_msgs accepted frames.

        Reading also stops after max_poll_s of work (a flood of junk must not stall the caller's loop); unread data
        stays in the transport and parsed frames stay queued, so nothing is lost by stopping."""
        now = self.clock()
        deadline = None if self.max_poll_s is None else time.perf_counter() + self.max_poll_s
        live = list(range(len(self.transports)))  # round robin: a flood on one radio cannot starve another
        multi, heard = self._multi, self._heard
        while live and len(self._pending) < max_msgs:
            if deadline is not None and time.perf_counter() > deadline:
                self.counters["poll_budget_hits"] += 1
                break
            for i in list(live):
                tr = self.transports[i]
                try:
                    chunk = tr.recv()
                except OSError as exc:
                    self._event("transport_error", None, None, None, f"{self.labels[i]}: {exc}")
                    chunk = None
                if chunk is None:
                    live.remove(i)
                    continue
                before = self.counters["received"]
                self._feed(chunk[0], self._wrap(i, chunk[1]) if multi else chunk[1], now, tr.stream)
                if not heard[i] and self.counters["received"] != before:
                    heard[i] = True
                if len(self._pending) >= max_msgs:
                    break
        pending = self._pending
        if len(pending) <= max_msgs:
            out = list(pending)
            pending.clear()
            return out
        return [pending.popleft() for _ in range(max_msgs)]

    # ---------------------------------------------------------------- sending

    def _pack(self, msg: Any) -> bytes:
        buf = msg.pack(self.mav)
        if self._signer is not None:
            buf = self._signer.sign(buf)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.mav.total_packets_sent += 1
        self.mav.total_bytes_sent += len(buf)
        return buf

    def _write(self, data: bytes, addr: Addr) -> bool:
        tr, peer = self._route(addr)
        ok = tr.send(data, peer)
        if ok:
            self.counters["sent"] += 1
            self.counters["bytes_out"] += len(data)
        else:
            self.counters["send_failed"] += 1
        return ok

    def send(self, sysid: int, msg: Any, compid: int | None = None) -> bool:
        """Send msg to the pinned address of sysid only (of its component `compid` when that one was allowed an
        address of its own and has been heard there); False if the sysid is unknown or the write failed."""
        addr = self._comp_pinned.get((sysid, compid)) if compid is not None else None
        if addr is None:
            addr = self._pinned.get(sysid)
        if addr is None:
            self.counters["unroutable"] += 1
            return False
        return self._write(self._pack(msg), addr)

    def send_many(self, sysid: int, msgs: Iterable[Any]) -> int:
        """Send several messages to one vehicle; returns how many were written."""
        return sum(1 for m in msgs if self.send(sysid, m))

    def send_to(self, addr: Addr, msg: Any) -> bool:
        """Send to an explicit address (tools and tests; the station uses send)."""
        return self._write(self._pack(msg), addr)

    def destinations(self) -> list[Addr]:
        """Distinct addresses that get broadcast traffic: every pinned address plus the transport default."""
        out: list[Addr] = []
        defaults = [self._wrap(i, a) for i, t in enumerate(self.transports) for a in t.default_destinations()]
        for a in [*self._pinned.values(), *self._comp_pinned.values(), *defaults, *self._live_sync_peers()]:
            if a not in out:
                out.append(a)
        return out

    def _live_sync_peers(self) -> list[Addr]:
        """Addresses whose validly signed frames were too far behind our clock: heartbeats let them catch up."""
        if not self._sync_peers:
            return []
        t = self.clock()
        for a in [a for a, until in self._sync_peers.items() if until < t]:
            del self._sync_peers[a]
        return list(self._sync_peers)

    def broadcast(self, msg: Any) -> int:
        """Send one frame (packed once) to every destination; returns the number written."""
        dests = self.destinations()
        if not dests:
            return 0
        data = self._pack(msg)
        return sum(1 for a in dests if self._write(data, a))

    def heartbeat_msg(self) -> Any:
        """This station's HEARTBEAT: MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, active."""
        return self.mav.heartbeat_encode(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE
        )

    def send_heartbeat(self) -> int:
        """Send the GCS heartbeat to every destination now."""
        n = self.broadcast(self.heartbeat_msg())
        self.counters["heartbeats_sent"] += 1
        return n

    def tick(self, now: float) -> None:
        """Periodic work: transport housekeeping and the 1 Hz heartbeat (now in any monotonic seconds)."""
        for i, tr in enumerate(self.transports):
            for kind, raw_addr, detail in tr.maintain(now):
                addr = self._wrap(i, raw_addr)
                self._event(kind, None, addr, None, detail)
                if kind == "peer_closed" and addr is not None:
                    self._unpin_addr(addr, "its connection closed")
                    self._stream_parsers.pop(addr, None)
        self._check_silence(now)
        last = self._last_heartbeat
        if last is None or now - last >= self.heartbeat_interval_s or now < last:
            self.send_heartbeat()
            if last is None or now - last >= 2 * self.heartbeat_interval_s or now < last:
                self._last_heartbeat = now
            else:
                self._last_heartbeat = last + self.heartbeat_interval_s

    def _check_silence(self, now: float) -> None:
        """Warn once per transport that has delivered no frame within silence_warning_s of the first tick."""
        if self.silence_warning_s is None:
            return
        if self._opened_at is None or now < self._opened_at:
            self._opened_at = now
            return
        if now - self._opened_at < self.silence_warning_s:
            return
        for i, heard in enumerate(self._heard):
            if not heard and not self._silence_warned[i]:
                self._silence_warned[i] = True
                self._event(
                    "no_vehicle_heard",
                    None,
                    self._wrap(i, self.labels[i]),
                    None,
                    f"no vehicle heard on {self.labels[i]} within {self.silence_warning_s:g} s",
                )

    def _unpin_addr(self, addr: Addr, why: str) -> None:
        for sid in [s for s, a in self._pinned.items() if a == addr]:
            del self._pinned[sid]
            self._event("unpinned", sid, None, addr, f"sysid {sid} unpinned: {why}")
        for key in [k for k, a in self._comp_pinned.items() if a == addr]:
            del self._comp_pinned[key]
            self._event("unpinned", key[0], None, addr, f"sysid {key[0]} compid {key[1]} unpinned: {why}")

    # ---------------------------------------------------------------- peers and events

    def allow_component_address(self, sysid: int, compid: int) -> None:
        """Let component (sysid, compid) (e.g. a camera, compid 100, on a companion computer) speak from an address
        of its own: pinned separately, with the same conflict and take-over rules; not an impostor of sysid."""
        if not (1 <= sysid <= 255 and 1 <= compid <= 255):
            raise ValueError(f"bad component sysid={sysid} compid={compid}")
        if compid == mavlink.MAV_COMP_ID_AUTOPILOT1:
            raise ValueError("the autopilot (compid 1) is the sysid's own address, not a separate component")
        self._own_address.add((sysid, compid))

    def component_address_of(self, sysid: int, compid: int) -> Addr | None:
        """The own pinned address of an allowed component, if it has been heard there."""
        return self._comp_pinned.get((sysid, compid))

    def address_of(self, sysid: int) -> Addr | None:
        """The pinned address of sysid, if any."""
        return self._pinned.get(sysid)

    def peers(self) -> dict[int, Addr]:
        """sysid -> pinned address."""
        return dict(self._pinned)

    def pin(self, sysid: int, addr: Addr) -> None:
        """Pin (or re-pin) sysid to addr; for the security layer once a signature proves the newcomer."""
        old = self._pinned.get(sysid)
        self._pinned[sysid] = addr
        self._conflicts_seen.discard((sysid, addr))
        if old != addr:
            self._event("repinned" if old is not None else "pinned", sysid, addr, old, "pinned explicitly")

    def forget(self, sysid: int) -> None:
        """Unpin sysid; its next frame pins again."""
        old = self._pinned.pop(sysid, None)
        self._last_seen.pop(sysid, None)
        self._verified_at.pop(sysid, None)
        if old is not None:
            self._event("unpinned", sysid, None, old, "forgotten")
        for key in [k for k in self._comp_pinned if k[0] == sysid]:
            self._event("unpinned", sysid, None, self._comp_pinned.pop(key), f"compid {key[1]} forgotten")
            self._last_seen.pop(key, None)
            self._verified_at.pop(key, None)

    def pop_events(self) -> list[LinkEvent]:
        """Events since the last call (pinned, address_conflict, repinned, unpinned, transport_*)."""
        out = list(self._unread_events)
        self._unread_events.clear()
        return out

    def stats(self) -> dict[str, Any]:
        """A JSON-ready copy of the counters (the status API's "link" object)."""
        out = dict(self.counters)
        out["rejected"] = dict(self.counters["rejected"])
        out["peers"] = {str(s): format_addr(a) for s, a in sorted(self._pinned.items())}
        out["conflicts"] = self.pin_stats()["conflicts"]
        if self.signing is not None and self._verifier is not None and self._signer is not None:
            out["signing"] = {
                "require": self.signing.require,
                "link_id": self.signing.link_id,
                "key_id": self.signing.key_id,
                "signed_out": self._signer.signed,
                **self._verifier.stats(),
            }
        return out

    def pin_stats(self) -> dict[str, Any]:
        """JSON-ready pinning state: pinned addresses, address conflicts per sysid, signed re-pins; `alarm` if any
        sysid was claimed from a second address."""
        conflicts = {
            str(s): {"frames": c["frames"], "addrs": [format_addr(a) for a in c["addrs"]]}
            for s, c in sorted(self._conflicts.items())
        }
        return {
            "pinned": {str(s): format_addr(a) for s, a in sorted(self._pinned.items())},
            "components": {f"{s}/{c}": format_addr(a) for (s, c), a in sorted(self._comp_pinned.items())},
            "conflicts": conflicts,
            "repinned_signed": {str(s): n for s, n in sorted(self._repins_signed.items())},
            "alarm": bool(conflicts),
        }

    def close(self) -> None:
        """Close every transport."""
        for tr in self.transports:
            tr.close()

    def __enter__(self) -> Link:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
