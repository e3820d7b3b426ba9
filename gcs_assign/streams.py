"""Asking each vehicle for the telemetry the station needs (real ArduPilot sends only HEARTBEAT until asked).

One `StreamRequester` per vehicle. It asks with MAV_CMD_SET_MESSAGE_INTERVAL, one message at a time (a
COMMAND_ACK names only the command, so two requests in flight could not be told apart), at the rates of the
mission's `[streams]` table. A message the vehicle answers UNSUPPORTED/DENIED/FAILED for, or every message when
the first request gets no COMMAND_ACK at all, is asked for again with the older REQUEST_DATA_STREAM (its stream
group at the highest rate wanted in it; no ack exists for that one). It asks again on the first heartbeat, when
heartbeats come back after a link loss, after a reboot (time_boot_ms went back), and when a requested message
has been silent for `stale_after_s` while heartbeats go on (with a doubling back-off, and a message that never
came after two rounds is given up: that vehicle does not send it). Pure logic: methods return the messages
to send to the vehicle; docs/estimation.md lists the defaults.
"""

from __future__ import annotations

from typing import Any

from gcs_assign.mavlink.commands import Command, CommandTracker
from gcs_assign.mavlink.link import mavlink
from gcs_assign.mission import StreamConfig

# ArduPilot's stream groups for REQUEST_DATA_STREAM (GCS_MAVLink's STREAM_* lists)
DATA_STREAM_OF: dict[str, int] = {
    "SYS_STATUS": mavlink.MAV_DATA_STREAM_EXTENDED_STATUS,
    "GPS_RAW_INT": mavlink.MAV_DATA_STREAM_EXTENDED_STATUS,
    "MISSION_CURRENT": mavlink.MAV_DATA_STREAM_EXTENDED_STATUS,
    "EXTENDED_SYS_STATE": mavlink.MAV_DATA_STREAM_EXTENDED_STATUS,
    "GLOBAL_POSITION_INT": mavlink.MAV_DATA_STREAM_POSITION,
    "ATTITUDE": mavlink.MAV_DATA_STREAM_EXTRA1,
    "VFR_HUD": mavlink.MAV_DATA_STREAM_EXTRA2,
    "BATTERY_STATUS": mavlink.MAV_DATA_STREAM_EXTRA3,
    "EKF_STATUS_REPORT": mavlink.MAV_DATA_STREAM_EXTRA3,
}
REFUSED = ("MAV_RESULT_UNSUPPORTED", "MAV_RESULT_DENIED", "MAV_RESULT_FAILED", "TIMEOUT")
MAX_BACKOFF_S = 60.0
GIVE_UP_ROUNDS = 2  # a message still never seen after this many rounds of requests is not asked for again


def cmd_set_message_interval(msg_name: str, hz: float) -> Command:
    """MAV_CMD_SET_MESSAGE_INTERVAL param1 = message id, param2 = interval in microseconds (hz > 0)."""
    msgid = getattr(mavlink, f"MAVLINK_MSG_ID_{msg_name}")
    if not hz > 0:
        raise ValueError(f"{msg_name}: rate must be > 0 Hz, got {hz}")
    params = (float(msgid), 1e6 / hz, 0.0, 0.0, 0.0, 0.0, 0.0)
    return Command(f"interval {msg_name} {hz:g} Hz", mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, params)


class StreamRequester:
    """Gets one vehicle's telemetry streams going and keeps them going (see the module docstring)."""

    def __init__(
        self,
        sysid: int,
        config: StreamConfig,
        *,
        gcs_sysid: int,
        gcs_compid: int,
        heartbeat_timeout_s: float = 3.5,
        target_compid: int = mavlink.MAV_COMP_ID_AUTOPILOT1,
    ) -> None:
        self.sysid, self.config = sysid, config
        self.gcs_sysid, self.gcs_compid, self.target_compid = gcs_sysid, gcs_compid, target_compid
        self.hb_timeout = heartbeat_timeout_s
        self.rates = dict(config.rates)
        self.last_seen: dict[str, float] = {}
        self.last_heartbeat: float | None = None
        self.fallback: set[str] = set()  # asked for with REQUEST_DATA_STREAM
        self.accepted_at: dict[str, float] = {}  # SET_MESSAGE_INTERVAL accepted, by message
        self.given_up: set[str] = set()
        self.rounds_missing: dict[str, int] = {}
        self.rounds = 0  # request rounds started
        self.reasons: list[str] = []  # why each round started (first heartbeat, reboot, stale, ...)
        self.data_stream_requests = 0
        self._queue: list[str] = []
        self._tracker: CommandTracker | None = None
        self._tracker_msg = ""
        self._round_done_at: float | None = None
        self._next_allowed = 0.0
        self._backoff = config.stale_after_s
        self._acked_any = False

    @property
    def busy(self) -> bool:
        """True while SET_MESSAGE_INTERVAL requests are in flight."""
        return self._tracker is not None or bool(self._queue)

    def awaiting(self, msg_name: str, now: float) -> bool:
        """True while the first `msg_name` is still to be expected: the vehicle accepted its interval (so it has
        it) less than stale_after_s ago and it has not arrived yet. Readiness waits for it: a vehicle is not judged
        ready on inputs it has promised and not sent yet; one that refused or never answered is not waited for."""
        t = self.accepted_at.get(msg_name)
        if t is None or msg_name in self.last_seen or msg_name in self.given_up:
            return False
        return now - t < self.config.stale_after_s

    def wanted(self) -> list[str]:
        """Messages asked for and not given up."""
        return [m for m in self.rates if m not in self.given_up]

    # ------------------------------------------------------------------ triggers

    def request(self, now: float, why: str) -> list[Any]:
        """Start a round of requests (unless one is running or the mission says request = false)."""
        if not self.config.request or not self.rates or self.busy:
            return []
        self.rounds += 1
        self.reasons.append(why)
        self._queue = self.wanted()
        return self._next(now)

    def on_heartbeat(self, now: float) -> list[Any]:
        """The autopilot's HEARTBEAT: the first one, or the first after a link loss, starts a round."""
        last, self.last_heartbeat = self.last_heartbeat, now
        if last is None:
            return self.request(now, "first heartbeat")
        if now - last > self.hb_timeout:
            return self.request(now, "heartbeat back after link loss")
        return []

    def on_reboot(self, now: float) -> list[Any]:
        """time_boot_ms went back: the vehicle forgot every interval it was given."""
        self.fallback.clear()
        self.accepted_at.clear()
        self.last_seen.clear()
        self.given_up.clear()
        self.rounds_missing.clear()
        self._backoff = self.config.stale_after_s
        self._tracker = None
        self._queue = []
        return self.request(now, "vehicle rebooted")

    def seen(self, msg_name: str, now: float) -> None:
        """A message of this type arrived from the vehicle's autopilot."""
        self.last_seen[msg_name] = now

    # ------------------------------------------------------------------ protocol

    def on_message(self, msg: Any, now: float) -> list[Any]:
        """Feed a COMMAND_ACK (anything else is ignored)."""
        t = self._tracker
        if t is None or msg.get_type() != "COMMAND_ACK":
            return []
        out = t.on_message(msg, now)
        if t.finished:
            out += self._finished(t, now)
        return out

    def tick(self, now: float) -> list[Any]:
        """Retries, the next request, and the staleness check."""
        t = self._tracker
        if t is not None:
            out = t.tick(now)
            if t.finished:
                out += self._finished(t, now)
            return out
        return self._check_stale(now)

    def _next(self, now: float) -> list[Any]:
        if self._queue:
            name = self._queue.pop(0)
            self._tracker = CommandTracker(
                self.sysid,
                cmd_set_message_interval(name, self.rates[name]),
                self.target_compid,
                gcs_sysid=self.gcs_sysid,
                gcs_compid=self.gcs_compid,
            )
            self._tracker_msg = name
            return self._tracker.start(now)
        self._tracker = None
        self._round_done_at = now
        return self._send_data_streams()

    def _finished(self, t: CommandTracker, now: float) -> list[Any]:
        name = self._tracker_msg
        self._tracker = None
        if t.state == "done":
            self._acked_any = True
            self.fallback.discard(name)
            self.accepted_at[name] = now
        elif t.result in REFUSED or t.result is None:
            self.fallback.add(name)
            if t.result == "TIMEOUT" and not self._acked_any:
                # no answer at all: an autopilot without SET_MESSAGE_INTERVAL; the old way for everything
                self.fallback.update(self._queue)
                self._queue = []
        return self._next(now)

    def _send_data_streams(self) -> list[Any]:
        groups: dict[int, float] = {}
        for name in self.fallback:
            sid = DATA_STREAM_OF.get(name)
            if sid is not None and name not in self.given_up:
                groups[sid] = max(groups.get(sid, 0.0), self.rates.get(name, 1.0))
        out = []
        for sid, hz in sorted(groups.items()):
            out.append(
                mavlink.MAVLink_request_data_stream_message(self.sysid, self.target_compid, sid, max(1, round(hz)), 1)
            )
        self.data_stream_requests += len(out)
        return out

    def _check_stale(self, now: float) -> list[Any]:
        if not self.config.request or self._round_done_at is None or self.last_heartbeat is None:
            return []
        if now - self.last_heartbeat > self.hb_timeout or now < self._next_allowed:
            return []  # the link is down (streams cannot help), or we asked recently
        stale_s = self.config.stale_after_s
        if now - self._round_done_at < stale_s:
            return []
        stale = [m for m in self.wanted() if now - self.last_seen.get(m, -1e18) > stale_s]
        if not stale:
            self._backoff = stale_s
            self.rounds_missing.clear()
            return []
        for m in stale:
            if m not in self.last_seen:
                self.rounds_missing[m] = self.rounds_missing.get(m, 0) + 1
                if self.rounds_missing[m] >= GIVE_UP_ROUNDS:
                    self.given_up.add(m)
        if all(m in self.given_up for m in stale):
            return []
        self._next_allowed = now + self._backoff
        self._backoff = min(MAX_BACKOFF_S, self._backoff * 2)
        return self.request(now, "messages stopped: " + ",".join(m for m in stale if m not in self.given_up))
