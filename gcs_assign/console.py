"""Live console lines of a running station, as MAVProxy's console prints them: one line per decision, goal
change, failed upload, vehicle lost/back or fault change, and a warning when nothing is heard on the link."""

from __future__ import annotations

import contextlib
import logging
import sys
from collections.abc import Callable, Sequence
from typing import Any, TextIO

__all__ = ["SILENCE_WARN_S", "ConsolePrinter", "SilenceWatch", "format_event"]

SILENCE_WARN_S = 10.0  # warn when nothing at all was heard on the link this long after the start


def _t(ev: dict[str, Any]) -> str:
    sim = ev.get("sim")
    return f"[t {sim:7.1f} s]" if isinstance(sim, int | float) else "[t    -    ]"


def format_event(ev: dict[str, Any]) -> str | None:
    """The console line of one station event (a `Station._event` dict), or None for events it does not show."""
    kind = ev.get("kind")
    if kind == "decision":
        prev = ev.get("previous")
        now = ev.get("assignment")
        change = "unchanged" if prev == now else f"was {prev}"
        return (
            f"{_t(ev)} decision {ev.get('epoch')} ({ev.get('trigger')}): goals {ev.get('goals')} -> "
            f"assignment {now} ({change})"
        )
    if kind == "goal":
        if ev.get("reason") == "achieved":
            return f"{_t(ev)} goal {ev.get('goal')} achieved (priority now {ev.get('priority')})"
        return f"{_t(ev)} goal {ev.get('goal')} -> {ev.get('priority')} ({ev.get('reason')})"
    if kind == "upload_failed":
        return f"{_t(ev)} UAV {ev.get('sysid')}: mission for goal {ev.get('goal')} failed: {ev.get('result')}"
    if kind == "vehicle_lost":
        return f"{_t(ev)} UAV {ev.get('sysid')} lost (unavailable: no heartbeat, failsafe or not ready)"
    if kind == "vehicle_back":
        return f"{_t(ev)} UAV {ev.get('sysid')} back (available)"
    if kind == "fault":
        before, after = (("unknown" if x is None else x) for x in (ev.get("before"), ev.get("after")))
        return f"{_t(ev)} UAV {ev.get('sysid')}: fault index {before} -> {after}"
    if ev.get("level") in ("WARN", "ERROR"):
        return f"{_t(ev)} {ev.get('level')}: {ev.get('text')}"
    return None


class ConsolePrinter:
    """A `station.listeners` callable: prints `format_event` lines to a stream (stderr by default). While one
    exists, the station's own warnings are not printed a second time by Python's last-resort log handler."""

    def __init__(self, stream: TextIO | None = None, prefix: str = "") -> None:
        self.stream = stream
        self.prefix = prefix
        self.lines = 0
        logger = logging.getLogger("gcs_assign")
        if not logger.handlers:  # no logging configured by the caller: our lines are the console
            logger.addHandler(logging.NullHandler())

    def __call__(self, ev: dict[str, Any]) -> None:
        line = format_event(ev)
        if line is None:
            return
        stream = self.stream if self.stream is not None else sys.stderr
        with contextlib.suppress(OSError, ValueError):  # a closed or broken console must not stop the station
            print(self.prefix + line, file=stream, flush=True)
            self.lines += 1


class SilenceWatch:
    """Says once, `window_s` after the start, that nothing was heard on the link (or nothing from the mission's
    vehicles), and once when they are then heard. Feed it `check(now, bytes_in, heard_sysids)` (the link's byte
    counter, the mission vehicles whose HEARTBEAT arrived); it returns the lines to print."""

    def __init__(
        self,
        urls: Sequence[str],
        started: float,
        *,
        window_s: float = SILENCE_WARN_S,
        details: Callable[[], dict[str, Any]] | None = None,
    ) -> None:
        self.urls = list(urls)
        self.started = started
        self.window_s = window_s
        self.details = details
        self.warned = False
        self.done = False

    def _where(self) -> str:
        return " or ".join(self.urls)

    def check(self, now: float, bytes_in: int, heard_sysids: Sequence[int] = ()) -> list[str]:
        """Lines to print now: the silence warning (once), then a note when the first frames come."""
        if self.done:
            return []
        elapsed = now - self.started
        if self.warned:
            if heard_sysids:
                self.done = True
                return [f"gcs-assign: vehicles {', '.join(map(str, heard_sysids))} heard after {elapsed:.0f} s"]
            return []
        if heard_sysids:
            self.done = True
            return []
        if elapsed < self.window_s:
            return []
        self.warned = True
        if bytes_in == 0:
            hint = "check that the vehicles, MAVProxy --out or mavlink-router send to this address"
            tcp = [u for u in self.urls if u.startswith("tcp:")]
            if tcp:
                hint += f"; for {', '.join(tcp)}: is anything listening there?"
            return [f"gcs-assign: warning: nothing heard on {self._where()} in {elapsed:.0f} s: {hint}"]
        info = self.details() if self.details is not None else {}
        frames = info.get("received", 0) + sum(v for v in (info.get("rejected") or {}).values() if isinstance(v, int))
        rejected = {k: v for k, v in (info.get("rejected") or {}).items() if v}
        why = ", ".join(f"{k} {v}" for k, v in rejected.items()) or "none rejected"
        sysids = info.get("sysids")
        want = f" (sysids {', '.join(map(str, sysids))})" if sysids else ""
        hint = ""
        if rejected.get("unknown_sysid"):
            hint = ": are the mission's sysids right?"
        elif rejected.get("unsigned") or rejected.get("bad_signature"):
            hint = ": do the vehicles sign with the same key?"
        return [
            f"gcs-assign: warning: {frames} frames ({bytes_in} bytes) heard on {self._where()} in {elapsed:.0f} s "
            f"but no HEARTBEAT from the mission's vehicles{want}; rejected: {why}{hint}"
        ]
