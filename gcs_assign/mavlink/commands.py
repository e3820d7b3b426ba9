"""COMMAND_LONG builders, a pure COMMAND_ACK tracker with retries, and a Sequence of steps (upload, mode, arm, ...).

Same driving pattern as mavlink.mission_transfer: start(now), on_message(msg, now), tick(now) return messages to send to
the target vehicle; .state is idle/running/done/failed with .error, .result and .retries. See docs/link.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Protocol

from gcs_assign.autopilot.modes import ARDUCOPTER_MODES
from gcs_assign.mavlink.link import DEFAULT_COMPID, DEFAULT_SYSID, mavlink

CMD_TIMEOUT_S = 1.0
CMD_RETRIES = 3
IN_PROGRESS_TIMEOUT_S = 5.0
FORCE_MAGIC = 21196.0  # MAV_CMD_COMPONENT_ARM_DISARM param2 to force arm/disarm

# ArduCopter's mode table lives with its dialect (gcs_assign.autopilot.modes); kept importable here
COPTER_MODES: dict[str, int] = ARDUCOPTER_MODES
"""ArduCopter custom_mode numbers (HEARTBEAT.custom_mode, MAV_CMD_DO_SET_MODE param2)."""

_ENCODER = mavlink.MAVLink(None, DEFAULT_SYSID, DEFAULT_COMPID)


def result_name(value: int) -> str:
    """MAV_RESULT value -> enum name (e.g. 4 -> 'MAV_RESULT_FAILED')."""
    entry = mavlink.enums["MAV_RESULT"].get(value)
    return entry.name if entry is not None and not entry.name.endswith("_ENUM_END") else f"MAV_RESULT_{value}"


def command_name(command: int) -> str:
    """MAV_CMD value -> enum name."""
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD_{command}"


def mode_number(mode: str | int) -> int:
    """ArduCopter mode name (case-insensitive) or number -> custom_mode number."""
    if isinstance(mode, int):
        if mode < 0:
            raise ValueError(f"bad mode number {mode}")
        return mode
    key = mode.strip().upper()
    if key not in COPTER_MODES:
        raise ValueError(f"unknown ArduCopter mode {mode!r}; known: {', '.join(COPTER_MODES)}")
    return COPTER_MODES[key]


def mode_name(custom_mode: int) -> str:
    """custom_mode number -> ArduCopter mode name (or the number as text)."""
    for name, num in COPTER_MODES.items():
        if num == custom_mode:
            return name
    return str(custom_mode)


@dataclass(frozen=True, slots=True)
class Command:
    """A MAV_CMD with its seven params and a short name for logs."""

    name: str
    command: int
    params: tuple[float, float, float, float, float, float, float] = (0.0,) * 7


def _cmd(name: str, command: int, *params: float) -> Command:
    p = [float(v) for v in params] + [0.0] * (7 - len(params))
    return Command(name, command, tuple(p[:7]))  # type: ignore[arg-type]


def cmd_arm(force: bool = False) -> Command:
    """MAV_CMD_COMPONENT_ARM_DISARM param1=1."""
    return _cmd("arm", mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, FORCE_MAGIC if force else 0)


def cmd_disarm(force: bool = False) -> Command:
    """MAV_CMD_COMPONENT_ARM_DISARM param1=0."""
    return _cmd("disarm", mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_MAGIC if force else 0)


def cmd_takeoff(alt_m: float) -> Command:
    """MAV_CMD_NAV_TAKEOFF to alt_m above home (param7); ArduCopter needs GUIDED and armed."""
    if not math.isfinite(alt_m) or alt_m <= 0:
        raise ValueError(f"takeoff altitude must be > 0, got {alt_m}")
    return _cmd("takeoff", mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m)


def cmd_set_mode(mode: str | int) -> Command:
    """MAV_CMD_DO_SET_MODE base_mode=CUSTOM_MODE_ENABLED, custom_mode=ArduCopter mode."""
    num = mode_number(mode)
    return _cmd(
        f"set mode {mode_name(num)}", mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, num
    )


def cmd_mission_start(first: int = 0, last: int = 0) -> Command:
    """MAV_CMD_MISSION_START (first/last item; 0/0 = the whole mission)."""
    return _cmd("mission start", mavlink.MAV_CMD_MISSION_START, first, last)


def cmd_set_mission_current(seq: int) -> Command:
    """MAV_CMD_DO_SET_MISSION_CURRENT: continue at item seq."""
    return _cmd(f"set mission current {seq}", mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, seq)


def cmd_rtl() -> Command:
    """MAV_CMD_NAV_RETURN_TO_LAUNCH."""
    return _cmd("rtl", mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)


def cmd_land(lat: float = 0.0, lon: float = 0.0) -> Command:
    """MAV_CMD_NAV_LAND (lat/lon 0: land where it is)."""
    return _cmd("land", mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, lat, lon, 0)


def cmd_request_message(msgid: int, *params: float) -> Command:
    """MAV_CMD_REQUEST_MESSAGE param1=message id, params 2..7 message specific."""
    return _cmd(f"request message {msgid}", mavlink.MAV_CMD_REQUEST_MESSAGE, msgid, *params)


def command_long(
    target_sysid: int,
    target_compid: int,
    cmd: Command,
    confirmation: int = 0,
    encoder: Any = None,
) -> Any:
    """COMMAND_LONG message for cmd (confirmation counts retransmissions, 0 first)."""
    enc = encoder or _ENCODER
    return enc.command_long_encode(target_sysid, target_compid, cmd.command, min(confirmation, 255), *cmd.params)


class Step(Protocol):
    """Anything a Sequence can run: the start/on_message/tick pattern with state/error/name."""

    name: str
    state: str
    error: str | None

    def start(self, now: float) -> list[Any]:
        """Begin; messages to send."""
        ...

    def on_message(self, msg: Any, now: float) -> list[Any]:
        """Feed one message from the vehicle."""
        ...

    def tick(self, now: float) -> list[Any]:
        """Handle time."""
        ...


class _StepBase:
    """idle/running/done/failed bookkeeping."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.state = "idle"
        self.error: str | None = None
        self.result: str | None = None
        self.retries = 0
        self.started_at: float | None = None
        self.finished_at: float | None = None

    @property
    def finished(self) -> bool:
        """True once done or failed."""
        return self.state in ("done", "failed")

    def _begin(self, now: float) -> None:
        if self.state != "idle":
            raise RuntimeError(f"{self.name} already started")
        self.state, self.started_at = "running", now

    def _finish(self, now: float, state: str, result: str, error: str | None = None) -> list[Any]:
        self.state, self.result, self.error, self.finished_at = state, result, error, now
        return []

    def cancel(self, now: float, reason: str = "cancelled by station") -> list[Any]:
        """Stop waiting (nothing is sent)."""
        if self.state == "running":
            self._finish(now, "failed", "CANCELLED", f"CANCELLED: {reason}")
        return []

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name} {self.state}>"


class CommandTracker(_StepBase):
    """Send one COMMAND_LONG, resend (confirmation+1) on no COMMAND_ACK, finish on the ack's MAV_RESULT."""

    def __init__(
        self,
        target_sysid: int,
        cmd: Command,
        target_compid: int = mavlink.MAV_COMP_ID_AUTOPILOT1,
        *,
        gcs_sysid: int | None = None,
        gcs_compid: int | None = None,
        timeout_s: float = CMD_TIMEOUT_S,
        max_retries: int = CMD_RETRIES,
        in_progress_timeout_s: float = IN_PROGRESS_TIMEOUT_S,
        confirm: Callable[[Any], bool] | None = None,
        encoder: Any = None,
    ) -> None:
        super().__init__(cmd.name)
        self.target_sysid, self.target_compid = target_sysid, target_compid
        self.cmd = cmd
        self.gcs_sysid, self.gcs_compid = gcs_sysid, gcs_compid
        self.timeout_s, self.max_retries = timeout_s, max_retries
        self.in_progress_timeout_s = in_progress_timeout_s
        self.confirm = confirm
        if encoder is None and gcs_sysid is not None:
            encoder = mavlink.MAVLink(None, gcs_sysid, gcs_compid if gcs_compid is not None else DEFAULT_COMPID)
        self.enc = encoder or _ENCODER
        self.confirmation = 0
        self.progress: int | None = None
        self._deadline: float | None = None
        self._in_progress = False

    def message(self) -> Any:
        """The COMMAND_LONG as it would be sent now."""
        return command_long(self.target_sysid, self.target_compid, self.cmd, self.confirmation, self.enc)

    def start(self, now: float) -> list[Any]:
        """Send the command (confirmation 0)."""
        self._begin(now)
        self._deadline = now + self.timeout_s
        return [self.message()]

    def _from_target(self, msg: Any) -> bool:
        hdr = msg.get_header()
        if hdr.srcSystem != self.target_sysid:
            return False
        return not (self.target_compid and hdr.srcComponent != self.target_compid)

    def on_message(self, msg: Any, now: float) -> list[Any]:
        """COMMAND_ACK for our command (or the confirm predicate) finishes it."""
        if self.state != "running" or not self._from_target(msg):
            return []
        if self.confirm is not None and self.confirm(msg):
            return self._finish(now, "done", "CONFIRMED")
        if msg.get_type() != "COMMAND_ACK" or int(msg.command) != self.cmd.command:
            return []
        if self.gcs_sysid is not None and getattr(msg, "target_system", 0) not in (0, self.gcs_sysid):
            return []  # an ack for another GCS's command
        if self.gcs_compid is not None and getattr(msg, "target_component", 0) not in (0, self.gcs_compid):
            return []
        res = int(msg.result)
        if res == mavlink.MAV_RESULT_ACCEPTED:
            return self._finish(now, "done", result_name(res))
        if res == mavlink.MAV_RESULT_IN_PROGRESS:
            self._in_progress = True
            self.progress = int(getattr(msg, "progress", 0))
            self._deadline = now + self.in_progress_timeout_s
            return []
        name = result_name(res)
        return self._finish(now, "failed", name, f"{name}: {command_name(self.cmd.command)} ({self.name}) refused")

    def tick(self, now: float) -> list[Any]:
        """Resend on timeout with confirmation+1; fail after max_retries (no resend once IN_PROGRESS)."""
        if self.state != "running" or self._deadline is None or now < self._deadline:
            return []
        if self._in_progress:
            return self._finish(
                now, "failed", "TIMEOUT", f"TIMEOUT: {self.name} stayed IN_PROGRESS past {self.in_progress_timeout_s} s"
            )
        if self.retries >= self.max_retries:
            return self._finish(
                now,
                "failed",
                "TIMEOUT",
                f"TIMEOUT: no COMMAND_ACK for {command_name(self.cmd.command)} ({self.name}) "
                f"after {self.retries} retries",
            )
        self.retries += 1
        self.confirmation += 1
        self._deadline = now + self.timeout_s
        return [self.message()]


class WaitFor(_StepBase):
    """Wait until predicate(msg) holds for a message from the vehicle; fail after timeout_s."""

    def __init__(self, name: str, predicate: Callable[[Any], bool], timeout_s: float) -> None:
        super().__init__(name)
        self.predicate, self.timeout_s = predicate, timeout_s
        self._deadline = 0.0

    def start(self, now: float) -> list[Any]:
        """Start the clock."""
        self._begin(now)
        self._deadline = now + self.timeout_s
        return []

    def on_message(self, msg: Any, now: float) -> list[Any]:
        """Done when the predicate holds."""
        if self.state == "running" and self.predicate(msg):
            self._finish(now, "done", "CONFIRMED")
        return []

    def tick(self, now: float) -> list[Any]:
        """Fail at the deadline."""
        if self.state == "running" and now >= self._deadline:
            self._finish(now, "failed", "TIMEOUT", f"TIMEOUT: {self.name} not seen within {self.timeout_s} s")
        return []


class Pause(_StepBase):
    """Wait a fixed time (e.g. let a mode change settle)."""

    def __init__(self, seconds: float, name: str | None = None) -> None:
        super().__init__(name or f"pause {seconds:g} s")
        self.seconds = seconds
        self._until = 0.0

    def start(self, now: float) -> list[Any]:
        """Start the clock."""
        self._begin(now)
        self._until = now + self.seconds
        return []

    def on_message(self, msg: Any, now: float) -> list[Any]:
        """Ignores messages."""
        return []

    def tick(self, now: float) -> list[Any]:
        """Done when the time is up."""
        if self.state == "running" and now >= self._until:
            self._finish(now, "done", "DONE")
        return []


class Sequence(_StepBase):
    """Run steps in order; the first failure fails the sequence and names the step."""

    def __init__(self, steps: Iterable[Step | Callable[[], Step]], name: str = "sequence") -> None:
        super().__init__(name)
        self._specs = list(steps)
        self.steps: list[Step | None] = [None] * len(self._specs)
        self.index = -1
        self.failed_step: int | None = None
        self.failed_step_name: str | None = None

    @property
    def current(self) -> Step | None:
        """The running step, if any."""
        return self.steps[self.index] if 0 <= self.index < len(self.steps) else None

    def _build(self, i: int) -> Step:
        spec = self._specs[i]
        step = spec if hasattr(spec, "on_message") else spec()  # type: ignore[operator]
        self.steps[i] = step  # type: ignore[assignment]
        return step  # type: ignore[return-value]

    def _advance(self, now: float, out: list[Any]) -> list[Any]:
        while self.state == "running":
            step = self.current
            if step is not None and step.state == "running":
                return out
            if step is not None and step.state == "failed":
                self.failed_step, self.failed_step_name = self.index, step.name
                self._finish(
                    now,
                    "failed",
                    getattr(step, "result", None) or "FAILED",
                    f"step {self.index + 1}/{len(self.steps)} ({step.name}) failed: {step.error}",
                )
                return out
            if self.index + 1 >= len(self.steps):
                self._finish(now, "done", "DONE")
                return out
            self.index += 1
            out.extend(self._build(self.index).start(now))
        return out

    def start(self, now: float) -> list[Any]:
        """Start the first step."""
        self._begin(now)
        return self._advance(now, [])

    def on_message(self, msg: Any, now: float) -> list[Any]:
        """Feed the running step and move on when it finishes."""
        step = self.current
        if self.state != "running" or step is None:
            return []
        return self._advance(now, list(step.on_message(msg, now)))

    def tick(self, now: float) -> list[Any]:
        """Tick the running step and move on when it finishes."""
        step = self.current
        if self.state != "running" or step is None:
            return []
        return self._advance(now, list(step.tick(now)))

    def cancel(self, now: float, reason: str = "cancelled by station") -> list[Any]:
        """Cancel the running step (an upload tells the vehicle) and fail the sequence."""
        step = self.current
        out: list[Any] = []
        if self.state == "running":
            if step is not None and hasattr(step, "cancel"):
                out = list(step.cancel(now, reason))  # type: ignore[attr-defined]
            self.failed_step = self.index
            self.failed_step_name = step.name if step is not None else None
            self._finish(now, "failed", "CANCELLED", f"CANCELLED: {reason}")
        return out


class Fallback(_StepBase):
    """Try alternatives in order until one succeeds (e.g. MAV_CMD_NAV_RETURN_TO_LAUNCH, then the RTL mode): a refusal
    or a timeout of one moves to the next; the step fails only when every alternative failed, naming each."""

    def __init__(
        self, alternatives: Iterable[Step | Callable[[], Step]], name: str | None = None, *, required: bool = True
    ) -> None:
        self._specs = list(alternatives)
        if not self._specs:
            raise ValueError("Fallback needs at least one alternative")
        super().__init__(name or "fallback")
        self.required = required  # False: when every way failed, finish "done" with result SKIPPED (best effort)
        self.index = -1
        self.step: Step | None = None
        self.errors: list[str] = []

    def _next(self, now: float, out: list[Any]) -> list[Any]:
        while self.state == "running":
            if self.step is not None and self.step.state == "running":
                return out
            if self.step is not None and self.step.state == "done":
                self._finish(now, "done", getattr(self.step, "result", None) or "DONE")
                return out
            if self.step is not None:
                self.errors.append(f"{self.step.name}: {self.step.error}")
            if self.index + 1 >= len(self._specs):
                last = getattr(self.step, "result", None) or "FAILED"
                why = f"every way failed ({'; '.join(self.errors)})"
                if not self.required:
                    self._finish(now, "done", "SKIPPED", f"skipped: {why}")
                else:
                    self._finish(now, "failed", last, f"{last}: {why}")
                return out
            self.index += 1
            spec = self._specs[self.index]
            self.step = spec if hasattr(spec, "on_message") else spec()  # type: ignore[operator]
            out.extend(self.step.start(now))  # type: ignore[union-attr]
        return out

    def start(self, now: float) -> list[Any]:
        """Start the first alternative."""
        self._begin(now)
        return self._next(now, [])

    def on_message(self, msg: Any, now: float) -> list[Any]:
        """Feed the running alternative."""
        if self.state != "running" or self.step is None:
            return []
        return self._next(now, list(self.step.on_message(msg, now)))

    def tick(self, now: float) -> list[Any]:
        """Tick the running alternative."""
        if self.state != "running" or self.step is None:
            return []
        return self._next(now, list(self.step.tick(now)))

    def cancel(self, now: float, reason: str = "cancelled by station") -> list[Any]:
        """Cancel the running alternative and fail."""
        out: list[Any] = []
        if self.state == "running":
            if self.step is not None and hasattr(self.step, "cancel"):
                out = list(self.step.cancel(now, reason))  # type: ignore[attr-defined]
            self._finish(now, "failed", "CANCELLED", f"CANCELLED: {reason}")
        return out


class SetCurrentMessage(_StepBase):
    """MISSION_SET_CURRENT (the message, for vehicles without MAV_CMD_DO_SET_MISSION_CURRENT): resend until the
    vehicle's MISSION_CURRENT shows seq; fail after max_retries."""

    def __init__(
        self,
        target_sysid: int,
        seq: int,
        target_compid: int = mavlink.MAV_COMP_ID_AUTOPILOT1,
        *,
        timeout_s: float = CMD_TIMEOUT_S,
        max_retries: int = CMD_RETRIES,
        encoder: Any = None,
        gcs_sysid: int | None = None,
        gcs_compid: int | None = None,
        **_ignored: Any,
    ) -> None:
        super().__init__(f"mission set current {seq}")
        self.target_sysid, self.target_compid, self.seq = target_sysid, target_compid, seq
        self.timeout_s, self.max_retries = timeout_s, max_retries
        if encoder is None and gcs_sysid is not None:
            encoder = mavlink.MAVLink(None, gcs_sysid, gcs_compid if gcs_compid is not None else DEFAULT_COMPID)
        self.enc = encoder or _ENCODER
        self._deadline = 0.0

    def _msg(self) -> Any:
        return self.enc.mission_set_current_encode(self.target_sysid, self.target_compid, self.seq)

    def start(self, now: float) -> list[Any]:
        """Send MISSION_SET_CURRENT."""
        self._begin(now)
        self._deadline = now + self.timeout_s
        return [self._msg()]

    def on_message(self, msg: Any, now: float) -> list[Any]:
        """Done on MISSION_CURRENT(seq) from the target."""
        if (
            self.state == "running"
            and msg.get_type() == "MISSION_CURRENT"
            and msg.get_header().srcSystem == self.target_sysid
            and int(msg.seq) == self.seq
        ):
            self._finish(now, "done", "CONFIRMED")
        return []

    def tick(self, now: float) -> list[Any]:
        """Resend, or fail after max_retries."""
        if self.state != "running" or now < self._deadline:
            return []
        if self.retries >= self.max_retries:
            return self._finish(
                now, "failed", "TIMEOUT", f"TIMEOUT: no MISSION_CURRENT {self.seq} after {self.retries} retries"
            )
        self.retries += 1
        self._deadline = now + self.timeout_s
        return [self._msg()]


def cmd_set_mode_raw(name: str, base_mode: int, custom_mode: float = 0.0, sub_mode: float = 0.0) -> Command:
    """MAV_CMD_DO_SET_MODE with explicit params (base mode, custom mode, custom sub mode), for any dialect."""
    return _cmd(f"set mode {name}", mavlink.MAV_CMD_DO_SET_MODE, base_mode, custom_mode, sub_mode)


def cmd_set_standard_mode(name: str, standard_mode: int) -> Command:
    """MAV_CMD_DO_SET_STANDARD_MODE (MAV_STANDARD_MODE_*), the autopilot-neutral mode switch."""
    return _cmd(f"set standard mode {name}", mavlink.MAV_CMD_DO_SET_STANDARD_MODE, standard_mode)


def launch_sequence(
    upload: Step,
    target_sysid: int,
    takeoff_alt_m: float,
    *,
    airborne: bool = False,
    target_compid: int = mavlink.MAV_COMP_ID_AUTOPILOT1,
    first_item: int = 1,
    **tracker_kw: Any,
) -> Sequence:
    """Upload, then fly: on the ground GUIDED, arm, takeoff, AUTO, mission start; airborne: jump to first_item, AUTO."""

    def tracker(cmd: Command) -> CommandTracker:
        return CommandTracker(target_sysid, cmd, target_compid, **tracker_kw)

    steps: list[Step] = [upload]
    if airborne:
        # MISSION_START too: ArduCopter leaves a completed mission stopped, so a re-tasked copter that finished its
        # last sweep would hover "in AUTO" without flying the new one (seen on real SITL, docs/sitl.md).
        steps += [
            tracker(cmd_set_mission_current(first_item)),
            tracker(cmd_set_mode("AUTO")),
            tracker(cmd_mission_start()),
        ]
    else:
        steps += [
            tracker(cmd_set_mode("GUIDED")),
            tracker(cmd_arm()),
            tracker(cmd_takeoff(takeoff_alt_m)),
            tracker(cmd_set_mode("AUTO")),
            tracker(cmd_mission_start()),
        ]
    return Sequence(steps, name="launch" if not airborne else "retask")


def rtl_sequence(target_sysid: int, target_compid: int = mavlink.MAV_COMP_ID_AUTOPILOT1, **tracker_kw: Any) -> Sequence:
    """serv/charge: return to launch (ArduCopter RTL lands at home)."""
    return Sequence([CommandTracker(target_sysid, cmd_rtl(), target_compid, **tracker_kw)], name="rtl")
