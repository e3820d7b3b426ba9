"""Link URLs (pymavlink style) and the non-blocking socket endpoints a vehicle owns, one per output."""

from __future__ import annotations

import errno
import socket
from collections.abc import Callable
from dataclasses import dataclass

KINDS = ("udpout", "udpin", "tcp", "tcpin")
RECONNECT_S = 1.0

Address = tuple[str, int]
Deliver = Callable[[bytes, object], None]  # (data, reply address or client key)


@dataclass(frozen=True)
class LinkSpec:
    """One --out: kind (udpout, udpin, tcp, tcpin), host and port."""

    kind: str
    host: str
    port: int

    def for_vehicle(self, index: int) -> LinkSpec:
        """Listening kinds give vehicle `index` (0-based) port + index, like separate SITL instances."""
        if self.kind in ("udpin", "tcpin"):
            return LinkSpec(self.kind, self.host, self.port + index)
        return self

    def __str__(self) -> str:
        return f"{self.kind}:{self.host}:{self.port}"


def parse_url(url: str) -> LinkSpec:
    """Parse `udpout:HOST:PORT`, `udpin:`, `udp:` (= udpin), `tcp:`, `tcpin:`; `kind://` is accepted too."""
    text = url.strip().replace("://", ":", 1)
    parts = text.split(":")
    if len(parts) != 3:
        raise ValueError(f"bad link URL {url!r}: expected KIND:HOST:PORT with KIND in {', '.join(KINDS)}")
    kind, host, port_s = parts
    kind = kind.lower()
    if kind == "udp":
        kind = "udpin"
    if kind not in KINDS:
        raise ValueError(f"bad link URL {url!r}: unknown kind {kind!r} (use {', '.join(KINDS)})")
    try:
        port = int(port_s)
    except ValueError:
        raise ValueError(f"bad link URL {url!r}: port {port_s!r} is not a number") from None
    if not 0 < port < 65536:
        raise ValueError(f"bad link URL {url!r}: port out of range")
    return LinkSpec(kind, host or "0.0.0.0", port)


Watch = Callable[[socket.socket, Callable[[], None]], None]
Unwatch = Callable[[socket.socket], None]


class Endpoint:
    """A non-blocking socket endpoint; it (un)registers its sockets with the engine through watch/unwatch."""

    spec: LinkSpec
    tx_errors = 0

    def send(self, data: bytes, to: object | None) -> None:
        """Send to `to` (a reply address / client key), or to every peer when None."""
        raise NotImplementedError

    def maintain(self) -> None:
        """Periodic housekeeping (reconnects)."""

    def close(self) -> None:
        """Close every socket."""
        raise NotImplementedError


class UdpEndpoint(Endpoint):
    """udpout (fixed destination, ephemeral local port) or udpin (bound port, peer learned from traffic)."""

    def __init__(self, spec: LinkSpec, deliver: Deliver, watch: Watch, unwatch: Unwatch) -> None:
        self.spec = spec
        self.deliver = deliver
        self.unwatch = unwatch
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        try:
            if spec.kind == "udpout":
                self.sock.bind(("0.0.0.0", 0))
                self.peer: Address | None = (socket.gethostbyname(spec.host), spec.port)
            else:
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self.sock.bind((spec.host, spec.port))
                self.peer = None
        except OSError:
            self.sock.close()
            raise
        watch(self.sock, self._readable)

    @property
    def local_address(self) -> Address:
        """The bound (host, port)."""
        return self.sock.getsockname()

    def _readable(self) -> None:
        for _ in range(64):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # e.g. ECONNREFUSED reported for an earlier send: nothing listening yet
            if self.spec.kind == "udpin":
                self.peer = addr
                self.deliver(data, addr)
            else:
                self.deliver(data, None)

    def send(self, data: bytes, to: object | None) -> None:
        addr = to if isinstance(to, tuple) else self.peer
        if addr is None:
            return
        try:
            self.sock.sendto(data, addr)
        except OSError:
            self.tx_errors += 1

    def close(self) -> None:
        self.unwatch(self.sock)
        self.sock.close()


class TcpClientEndpoint(Endpoint):
    """tcp: connect to HOST:PORT (one connection per vehicle), reconnecting every second while down."""

    def __init__(
        self, spec: LinkSpec, deliver: Deliver, watch: Watch, unwatch: Unwatch, now: Callable[[], float]
    ) -> None:
        self.spec = spec
        self.deliver = deliver
        self.watch = watch
        self.unwatch = unwatch
        self.now = now
        self.sock: socket.socket | None = None
        self.connected = False
        self._next_try = 0.0
        self._outbuf = bytearray()
        self.maintain()

    def maintain(self) -> None:
        """Start a connection attempt when down."""
        if self.sock is not None or self.now() < self._next_try:
            return
        self._next_try = self.now() + RECONNECT_S
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setblocking(False)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        err = s.connect_ex((self.spec.host, self.spec.port))
        if err not in (0, errno.EINPROGRESS, errno.EWOULDBLOCK):
            s.close()
            return
        self.sock = s
        self.connected = err == 0
        self.watch(s, self._readable)

    def _drop(self) -> None:
        if self.sock is not None:
            self.unwatch(self.sock)
            self.sock.close()
        self.sock = None
        self.connected = False
        self._outbuf.clear()

    def _readable(self) -> None:
        if self.sock is None:
            return
        try:
            data = self.sock.recv(65535)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._drop()
            return
        if not data:
            self._drop()
            return
        self.connected = True
        self.deliver(data, None)

    def send(self, data: bytes, to: object | None) -> None:
        if self.sock is None:
            return
        if not self.connected:
            err = self.sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
            if err:
                self._drop()
                return
            try:
                self.sock.getpeername()
            except OSError:
                return  # still connecting
            self.connected = True
        self._outbuf += data
        try:
            n = self.sock.send(self._outbuf)
            del self._outbuf[:n]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            self._drop()
            return
        if len(self._outbuf) > 1 << 20:
            self._outbuf.clear()  # a stalled peer: drop rather than grow without bound
            self.tx_errors += 1

    def close(self) -> None:
        self._drop()


class TcpServerEndpoint(Endpoint):
    """tcpin: listen on HOST:PORT(+index); every accepted client gets telemetry; replies go to the asker."""

    def __init__(self, spec: LinkSpec, deliver: Deliver, watch: Watch, unwatch: Unwatch) -> None:
        self.spec = spec
        self.deliver = deliver
        self.watch = watch
        self.unwatch = unwatch
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.listener.bind((spec.host, spec.port))
        except OSError:
            self.listener.close()
            raise
        self.listener.listen(4)
        self.listener.setblocking(False)
        self.clients: dict[int, socket.socket] = {}
        self._next_key = 0
        watch(self.listener, self._accept)

    @property
    def local_address(self) -> Address:
        """The listening (host, port)."""
        return self.listener.getsockname()

    def _accept(self) -> None:
        try:
            c, _ = self.listener.accept()
        except OSError:
            return
        c.setblocking(False)
        c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._next_key += 1
        key = self._next_key
        self.clients[key] = c
        self.watch(c, lambda: self._readable(key))

    def _close_client(self, key: int) -> None:
        c = self.clients.pop(key, None)
        if c is not None:
            self.unwatch(c)
            c.close()

    def _readable(self, key: int) -> None:
        c = self.clients.get(key)
        if c is None:
            return
        try:
            data = c.recv(65535)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._close_client(key)
            return
        if not data:
            self._close_client(key)
            return
        self.deliver(data, key)

    def send(self, data: bytes, to: object | None) -> None:
        keys = [to] if isinstance(to, int) else list(self.clients)
        for key in keys:
            c = self.clients.get(key)
            if c is None:
                continue
            try:
                c.send(data)
            except (BlockingIOError, InterruptedError):
                self.tx_errors += 1  # the client does not keep up: drop this packet
            except OSError:
                self._close_client(key)

    def close(self) -> None:
        for key in list(self.clients):
            self._close_client(key)
        self.unwatch(self.listener)
        self.listener.close()
