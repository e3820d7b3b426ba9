"""One scheduler thread for the whole fleet: a timer heap plus a selector over every socket."""

from __future__ import annotations

import contextlib
import heapq
import itertools
import logging
import selectors
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

log = logging.getLogger("sitl_mock")


class Timer:
    """A one-shot heap entry; `cancel()` makes it a no-op."""

    __slots__ = ("args", "cancelled", "due", "fn")

    def __init__(self, due: float, fn: Callable[..., Any], args: tuple) -> None:
        self.due = due
        self.fn = fn
        self.args = args
        self.cancelled = False

    def cancel(self) -> None:
        """Do not run."""
        self.cancelled = True


class Engine:
    """Runs timers and socket callbacks on one thread; wall time is monotonic, sim time is wall * speed."""

    def __init__(self, speed: float = 1.0) -> None:
        if speed <= 0:
            raise ValueError("speed must be > 0")
        self.speed = speed
        self.t0 = time.monotonic()
        self._heap: list[tuple[float, int, Timer]] = []
        self._seq = itertools.count()
        self._sel = selectors.DefaultSelector()
        self._registered: dict[int, socket.socket] = {}
        self._calls: deque[Callable[[], None]] = deque()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._sel.register(self._wake_r, selectors.EVENT_READ, self._drain_wake)
        self._thread: threading.Thread | None = None
        self._running = False
        self.errors = 0
        self.cpu_s = 0.0  # CPU time of the engine thread (thread_time) when it stopped
        self.loops = 0

    # ----- clocks -----
    @staticmethod
    def now() -> float:
        """Wall-clock monotonic seconds."""
        return time.monotonic()

    def sim_time(self, wall: float | None = None) -> float:
        """Simulated seconds since the engine was created."""
        return ((time.monotonic() if wall is None else wall) - self.t0) * self.speed

    # ----- scheduling (engine thread, or before start) -----
    def at(self, due: float, fn: Callable[..., Any], *args: Any) -> Timer:
        """Run fn(*args) at wall time `due`."""
        t = Timer(due, fn, args)
        heapq.heappush(self._heap, (due, next(self._seq), t))
        return t

    def after(self, delay: float, fn: Callable[..., Any], *args: Any) -> Timer:
        """Run fn(*args) after `delay` wall seconds."""
        return self.at(time.monotonic() + delay, fn, *args)

    def call_soon_threadsafe(self, fn: Callable[[], None]) -> None:
        """Queue fn to run on the engine thread (from any thread)."""
        self._calls.append(fn)
        with contextlib.suppress(OSError):
            self._wake_w.send(b"\0")

    def watch(self, sock: socket.socket, on_readable: Callable[[], None]) -> None:
        """Call on_readable when sock has data."""
        fd = sock.fileno()
        if fd in self._registered:  # a stale registration of a closed socket that reused this fd
            with contextlib.suppress(KeyError, ValueError, OSError):
                self._sel.unregister(sock)
        self._sel.register(sock, selectors.EVENT_READ, on_readable)
        self._registered[fd] = sock

    def unwatch(self, sock: socket.socket) -> None:
        """Stop watching sock (call before closing it)."""
        fd = sock.fileno()
        if fd < 0 or self._registered.pop(fd, None) is None:
            return
        with contextlib.suppress(KeyError, ValueError, OSError):
            self._sel.unregister(sock)

    def _drain_wake(self) -> None:
        try:
            while self._wake_r.recv(4096):
                pass
        except (BlockingIOError, InterruptedError):
            pass

    # ----- running -----
    def start(self) -> None:
        """Run the loop on a daemon thread."""
        if self._thread is not None:
            return
        self._running = True
        self._thread = threading.Thread(target=self._run, name="sitl-mock-engine", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the loop and wait for the thread."""
        self._running = False
        with contextlib.suppress(OSError):
            self._wake_w.send(b"\0")
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        self._thread = None

    def close(self) -> None:
        """Release the selector and the wake-up pair (after stop)."""
        self._sel.close()
        self._wake_r.close()
        self._wake_w.close()

    def _call(self, fn: Callable[..., Any], args: tuple) -> None:
        try:
            fn(*args)
        except Exception:
            self.errors += 1
            log.exception("sitl_mock: error in %r", fn)

    def _run(self) -> None:
        heap = self._heap
        cpu0 = time.thread_time()
        try:
            while self._running:
                self.loops += 1
                now = time.monotonic()
                while heap and heap[0][0] <= now:
                    _, _, timer = heapq.heappop(heap)
                    if not timer.cancelled:
                        self._call(timer.fn, timer.args)
                while self._calls:
                    self._call(self._calls.popleft(), ())
                timeout = 0.25
                if heap:
                    timeout = min(timeout, max(0.0, heap[0][0] - time.monotonic()))
                for key, _ in self._sel.select(timeout):
                    self._call(key.data, ())
        finally:
            self.cpu_s = time.thread_time() - cpu0
