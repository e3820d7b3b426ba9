"""The base station's event loop (section 3.3, Figures 4-5): link -> telemetry -> estimates -> decision -> missions.

The station is event-based: it decides when an input of the MDP state changes (a goal priority, a goal
achieved, a fault index, a range flag, availability, a location region, a failed task), never on a clock.
Everything it does is logged to the run log (Rerun) and, when a journal is given, committed to it first.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from gcs_assign import telemetry
from gcs_assign.autopilot import Autopilot, for_heartbeat
from gcs_assign.decide import CauseLimiter, Decision, UavInput, decide, preference_names
from gcs_assign.estimation.vehicle import EstimateSnapshot, VehicleEstimate
from gcs_assign.goals import PRIORITY_NAMES, GoalBook, GoalEvent
from gcs_assign.journal import Journal
from gcs_assign.mavlink.commands import Sequence
from gcs_assign.mavlink.link import FrameInfo, Link
from gcs_assign.mavlink.mission_transfer import MissionDownload, MissionUpload
from gcs_assign.mission import Mission
from gcs_assign.streams import StreamRequester
from gcs_assign.sweep import lawnmower
from gcs_assign.tasks import EnsureMission, RefusalBook, refusal_reason

log = logging.getLogger("gcs_assign.station")

TASK_MSGS = frozenset(
    {"MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK", "MISSION_COUNT", "MISSION_ITEM_INT",
     "MISSION_ITEM", "COMMAND_ACK", "MISSION_CURRENT"}
)  # fmt: skip
READY_GRACE_S = 10.0  # decide without a vehicle that has not reported all its telemetry after this long
RETRY_BACKOFF_S = 3.0  # wait before retrying a failed mission upload / command sequence
MAX_TASK_ATTEMPTS = 5  # then report the task failed and let the next decision re-plan
IDLE_GRACE_S = 3.0  # wall seconds a started sweep may sit disarmed before it is launched again
VEHICLE_LOG_INTERVAL_S = 0.5  # wall seconds between per-vehicle run-log samples
LINK_LOG_INTERVAL_S = 1.0  # wall seconds between link-counter samples in the run log
FULL_DETECT_INTERVAL_S = 1.0  # wall seconds between event-detection passes over every vehicle
BASE_RADIUS_M = 30.0  # a landed vehicle this close to the base is "at base" (swaps, failsafe landings)
SWAP_GRACE_S = 5.0  # landed at base for a charge without a charger reporting CHARGING: waiting for a battery swap
SWAP_FULL_SOC = 0.9  # a pack at least this full after a reboot at base, or risen to it while landed, was swapped
SWAP_RISE = 0.2  # ... having risen by at least this much from the lowest SOC seen while landed at base
REBOOT_SWAP_WINDOW_S = 30.0  # after a reboot at base, how long the first SOC may take to show a full pack
READINESS_MESSAGES = ("GPS_RAW_INT", "EKF_STATUS_REPORT")  # asked for: a landed vehicle waits for the first
READBACK_RETRIES = 2  # a mission read-back (before a re-upload) gives up early: the upload is the fallback


@dataclass
class Task:
    """One actuation in progress for one vehicle: a goal sweep mission, or a return to base."""

    kind: str  # "goal" | "rtl" | "land" | "resume"
    goal: int
    seq: Sequence | MissionDownload
    items: list[Any] = field(default_factory=list)
    last_sweep_seq: int = -1
    attempts: int = 1
    retry_at: float | None = None
    reported: bool = False
    camera_ok_throughout: bool = True
    reached: int = -1
    done_at: float | None = None


@dataclass
class VehicleSlot:
    """The station's bookkeeping for one mission vehicle."""

    sysid: int
    index: int
    est: VehicleEstimate
    task: Task | None = None
    last_snapshot: EstimateSnapshot | None = None
    last_logged: float = -math.inf
    boot_s: float | None = None
    preference: str = "none"
    bids: dict[str, float] = field(default_factory=dict)
    autopilot: Autopilot = field(default_factory=lambda: for_heartbeat(None))  # set from its HEARTBEAT
    streams: StreamRequester | None = None
    refusals: RefusalBook = field(default_factory=RefusalBook)
    onboard: list[Any] | None = None  # the mission the station last saw the vehicle accept or hold
    mode: str | None = None  # the last autopilot mode seen
    failsafe: str | None = None  # a failsafe mode the vehicle entered by itself while flying
    stranded: str | None = None  # "landed away from base after failsafe LAND": never relaunched automatically
    swap_wait_since: float | None = None  # landed at base wanting a charge, no charger seen, since
    waiting_swap: bool = False
    min_soc_at_base: float | None = None  # lowest SOC while landed at base (a rise means a swap)
    reboot_at: float | None = None  # station time of the last reboot, for the swap check
    blocked: str | None = None  # the station-side reason it cannot take a task (last detection pass)
    camera_warned: bool = False


class Station:
    """The closed loop for one mission on one link. Call `step(now)` repeatedly, or `run(...)`."""

    def __init__(
        self,
        mission: Mission,
        policy: Any,
        link: Link,
        *,
        runlog: Any | None = None,
        journal: Journal | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.mission = mission
        self.policy = policy
        self.link = link
        self.runlog = runlog
        self.journal = journal
        self.clock = clock
        self.lock = threading.RLock()
        self.k = mission.k
        self.vehicles: dict[int, VehicleSlot] = {
            v.sysid: VehicleSlot(v.sysid, v.index, VehicleEstimate(mission, v.sysid)) for v in mission.vehicles
        }
        for slot in self.vehicles.values():
            slot.streams = StreamRequester(
                slot.sysid,
                mission.streams,
                gcs_sysid=link.sysid,
                gcs_compid=link.compid,
                heartbeat_timeout_s=mission.link.heartbeat_timeout_s,
            )
        self.limiter = CauseLimiter()
        # the limiter's clock: advances at the faster of the station clock and the vehicles' simulated clock, so a
        # sped-up simulation is bounded per simulated minute and a stalled one still per wall minute
        self._mission_clock = 0.0
        self._clock_last: tuple[float, float] | None = None
        self._held: list[str] = []  # decision causes held by the limiter, admitted when its window has room
        self.sysids = tuple(mission.sysids)
        g = mission.goals
        self.goals = GoalBook(
            list(mission.initial_priorities),
            recurring=[x.recurring for x in g],
            recur_after_s=[float(x.recur_after_s or 0.0) for x in g],
            recur_priority=[
                {"none": 0, "low": 1, "high": 2}[x.recur_priority] if x.recur_priority else max(1, x.priority_value)
                for x in g
            ],
        )
        self.assignment: tuple[int, ...] = (0,) * mission.z
        self.epoch = 0
        self.decisions: list[Decision] = []
        self.decision_sim: list[float] = []
        self.mission_log: list[tuple[int, int, list[Any]]] = []  # (sysid, goal, items) of every mission sent
        # ok / failed / launch_failed: launch sequences that ended started / in their upload / in a later command
        # (the mission is on board); sent: MISSION_COUNTs started; held: read back and found already on board
        self.uploads = {"ok": 0, "failed": 0, "launch_failed": 0, "retried": 0, "held": 0, "sent": 0}
        self.refused_commands = 0  # commands and uploads the vehicles refused (COMMAND_ACK / MISSION_ACK errors)
        self.achievements: list[dict[str, Any]] = []
        self.events: list[dict[str, Any]] = []
        # Called with each event dict as it happens (the console printer of `run`/`demo`; docs/station.md).
        self.listeners: list[Callable[[dict[str, Any]], None]] = []
        self.started = clock()
        self._pending: list[str] = []
        self._dirty: set[int] = set()  # vehicles heard from since the last event detection
        self._full_detect_at = -math.inf
        self._link_logged = -math.inf
        self._first_decision_done = False
        self.link.accept = self._accept
        for v in mission.vehicles:  # a declared camera may speak from its own address (a companion computer)
            if v.camera is not None and v.camera != 1:
                self.link.allow_component_address(v.sysid, v.camera)
        self._resumed = False
        self._reread: set[int] = set()  # sysids whose mission in flight is re-read after a restart
        if journal is not None:
            self._resume(journal)
        if not self._resumed:
            self._pending.append("start")

    # ------------------------------------------------------------------ time

    @property
    def sim_time(self) -> float:
        """Simulated (vehicle) time: the latest time_boot_ms seen from any mission vehicle, in seconds."""
        ts = [s.est.vehicle_time_s for s in self.vehicles.values() if s.est.vehicle_time_s is not None]
        return max(ts) if ts else 0.0

    # ------------------------------------------------------------------ link filter

    def _accept(self, info: FrameInfo) -> bool | str:
        """Only the mission's sysids may talk to the station; other senders are counted and ignored. A declared
        camera on its own source address (a companion computer) is allowed by the Link's component pinning
        (`allow_component_address`, set up in __init__), not here."""
        return True if info.sysid in self.vehicles else "unknown_sysid"

    # ------------------------------------------------------------------ journal

    def _resume(self, journal: Journal) -> None:
        r = journal.resume()
        if r is None:
            journal.save_goals(self.goals.priorities, self.goals.achieved_count)
            journal.record("start", 0.0, goals=list(self.goals.priorities))
            return
        if len(r.priorities) != self.k or len(r.assignment) != self.mission.z:
            raise ValueError(f"{journal.path}: journal sizes do not match the mission (k={self.k}, z={self.mission.z})")
        self.goals.priorities = list(r.priorities)
        self.goals.achieved_count = list(r.achieved)
        self.assignment = tuple(r.assignment)
        self.epoch = r.epoch
        self._resumed = True
        self._reread = {s.sysid for s in self.vehicles.values() if self.assignment[s.index] > 0}
        journal.record("resume", 0.0, goals=list(r.priorities), assignment=list(r.assignment), epoch=r.epoch)
        self._pending.append("resume")
        self._event("INFO", f"resumed from journal: goals {list(r.priorities)}, assignment {list(r.assignment)}")

    # ------------------------------------------------------------------ events & logging

    def _event(self, level: str, text: str, kind: str = "info", **data: Any) -> None:
        """Record one station event. `kind` names what happened for listeners: decision, goal, upload,
        upload_failed, vehicle_lost, vehicle_back, fault, refused, failsafe, stranded, swap_wait, charged,
        warning, info (docs/station.md "Events")."""
        ev = {"sim": self.sim_time, "level": level, "kind": kind, "text": text, **data}
        self.events.append(ev)
        log.log(logging.WARNING if level in ("WARN", "ERROR") else logging.INFO, text)
        if self.runlog is not None:
            self.runlog.log_event(text, level=level)
        for listener in self.listeners:
            listener(ev)

    def _journal(self, kind: str, **data: Any) -> None:
        if self.journal is not None:
            self.journal.record(kind, self.sim_time, **data)

    def _goal_event(self, ev: GoalEvent) -> None:
        self._pending.append(f"goal{ev.goal}:{ev.reason}")
        if self.journal is not None:
            self.journal.save_goals(self.goals.priorities, self.goals.achieved_count)
        self._journal("goal", goal=ev.goal, priority=ev.priority, reason=ev.reason)
        if self.runlog is not None:
            self.runlog.log_goal(ev.goal, ev.priority, ev.reason == "achieved")
        self._event(
            "INFO",
            f"goal {ev.goal} -> {PRIORITY_NAMES[ev.priority]} ({ev.reason})",
            kind="goal",
            goal=ev.goal,
            priority=PRIORITY_NAMES[ev.priority],
            reason=ev.reason,
        )

    # ------------------------------------------------------------------ operator API (any thread)

    def set_goal(self, goal: int, priority: object) -> dict[str, Any]:
        """Operator change of a goal priority (control API); KeyError/ValueError for bad input."""
        with self.lock:
            ev = self.goals.set_priority(goal, priority, self.sim_time)
            if ev is not None:
                self._goal_event(ev)
            return self.goals.as_list()[goal - 1]

    def mark_charged(self, sysid: int) -> dict[str, Any]:
        """The operator swapped (or charged) this vehicle's battery and cleared it: a fresh SOC estimate, no battery-
        swap wait, no refusal back-off, no failsafe landing held against it. KeyError for an unknown sysid."""
        with self.lock:
            s = self.vehicles[sysid]
            self._swap_done(s, "operator marked it charged")
            s.stranded = None
            s.failsafe = None
            s.est.health.failsafe_mode = None
            s.refusals.reset()
            self._dirty.add(sysid)
            return self.status()["vehicles"][str(sysid)]

    def goal_list(self) -> list[dict[str, Any]]:
        """The goals for the control API."""
        with self.lock:
            return self.goals.as_list()

    def status(self) -> dict[str, Any]:
        """The station's state for `GET /status` (schema in docs/control.md)."""
        with self.lock:
            now = self.clock()
            vehicles = {}
            for s in self.vehicles.values():
                snap = s.est.snapshot(now)
                vehicles[str(s.sysid)] = {
                    "soc": snap.soc,
                    "range_flags": list(snap.range_flags),
                    "fault_index": snap.fault_index,
                    "available": snap.available,
                    "region": snap.region,
                    "assignment": self.assignment[s.index],
                    "last_heartbeat_age_s": snap.heartbeat_age_s,
                    "preference": s.preference,
                    "mode": snap.mode,
                    "task": None if s.task is None else {"kind": s.task.kind, "goal": s.task.goal},
                    "state": self._state(s, snap, now),
                    "ready": snap.ready and snap.not_ready is None,
                }
            stats = self.link.stats()
            return {
                "goals": self.goals.as_list(),
                "assignment": list(self.assignment),
                "epoch": self.epoch,
                "sim_time": self.sim_time,
                "vehicles": vehicles,
                "uploads": dict(self.uploads),
                "refused_commands": self.refused_commands,
                "link": {
                    "received": stats.get("received", 0),
                    "rejected": dict(stats.get("rejected", {})),
                    "pinning": self.link.pin_stats(),
                    "alarm": self.link.pin_stats()["alarm"],
                },
            }

    # ------------------------------------------------------------------ main loop

    def step(self, now: float | None = None) -> None:
        """Process received frames, advance tasks, detect events and decide if one happened."""
        now = self.clock() if now is None else now
        with self.lock:
            for rec in self.link.poll(2000):
                self._handle(rec.sysid, rec.compid, rec.msg, now)
            for ev in self.link.pop_events():
                self._event("WARN" if ev.level == "warning" else "INFO", f"link {ev.kind}: {ev.detail}",
                            kind="warning" if ev.level == "warning" else "info")  # fmt: skip
            self.link.tick(now)
            for slot in self.vehicles.values():
                if slot.streams is not None:
                    self._send(slot, slot.streams.tick(now))
            self._start_rereads(now)
            self._advance_tasks(now)
            for ev in self.goals.tick(self.sim_time):
                self._goal_event(ev)
            self._detect(now)
            self._advance_mission_clock(now)
            if (self._pending or self._held) and self._can_decide(now):
                self._admit_and_decide(now)
            self._log_vehicles(now)

    def _admit_and_decide(self, now: float) -> None:
        """Decide on the pending causes the limiter admits; the others wait for room (docs/station.md)."""
        causes = list(dict.fromkeys([*self._held, *self._pending]))
        self._pending.clear()
        allowed, held = self.limiter.admit(causes, self._mission_clock)
        for c in held:
            if c not in self._held:
                self._event("WARN", f"decisions caused by {c} exceed {self.limiter.per_cause} per "
                            f"{self.limiter.window_s:g} s (or {self.limiter.total} in all): held until the window "
                            "has room", kind="warning", cause=c)  # fmt: skip
        self._held = held
        if allowed:
            self._decide(",".join(allowed), now)

    def _advance_mission_clock(self, now: float) -> None:
        sim = self.sim_time
        if self._clock_last is not None:
            d_wall = max(0.0, now - self._clock_last[0])
            d_sim = min(5.0, max(0.0, sim - self._clock_last[1]))  # a reboot or a newcomer's boot time is no jump
            self._mission_clock += max(d_wall, d_sim)
        self._clock_last = (now, sim)

    def _send(self, s: VehicleSlot, msgs: list[Any]) -> None:
        if msgs:
            self.link.send_many(s.sysid, msgs)

    def run(
        self, until: Callable[[], bool] | None = None, max_wall_s: float | None = None, period_s: float = 0.01
    ) -> None:
        """Loop `step` until `until()` is true or max_wall_s passes."""
        t0 = self.clock()
        while True:
            self.step()
            if until is not None and until():
                return
            if max_wall_s is not None and self.clock() - t0 > max_wall_s:
                return
            time.sleep(period_s)

    # ------------------------------------------------------------------ ingest

    def _handle(self, sysid: int, compid: int, msg: Any, now: float) -> None:
        slot = self.vehicles.get(sysid)
        if slot is None:
            return
        mtype = msg.get_type()
        self._dirty.add(sysid)
        streams = slot.streams
        if compid == 1 and streams is not None:
            streams.seen(mtype, now)
        reading = telemetry.parse(msg, mtype)
        if reading is not None:
            boot = getattr(msg, "time_boot_ms", None)
            vs = boot / 1000.0 if isinstance(boot, int) and boot >= 0 else None
            if vs is not None and slot.boot_s is not None and vs < slot.boot_s - 5.0:
                self._rebooted(slot, now)
            if vs is not None:
                slot.boot_s = vs
            if isinstance(reading, telemetry.Heartbeat) and reading.kind == "autopilot":
                slot.autopilot = for_heartbeat(reading.autopilot)
                mode = slot.autopilot.mode_name(reading.mav_type, reading.base_mode, reading.custom_mode)
                if mode != reading.mode:  # the dialect names the mode (telemetry knows ArduCopter's table only)
                    reading = dataclasses.replace(reading, mode=mode)
                if streams is not None:
                    self._send(slot, streams.on_heartbeat(now))
                slot.est.ingest(reading, now, vs)
                if reading.mode != slot.mode:
                    self._mode_changed(slot, slot.mode, reading.mode)
                    slot.mode = reading.mode
                return
            slot.est.ingest(reading, now, vs)
            return
        if mtype == "STATUSTEXT":
            text = str(getattr(msg, "text", "")).rstrip("\x00")
            if compid == 1:
                slot.est.health.statustext(text, now)
            self._event("WARN" if getattr(msg, "severity", 6) <= 4 else "INFO", f"uav{sysid}: {text}")
            return
        if mtype == "COMMAND_ACK" and compid == 1 and streams is not None:
            self._send(slot, streams.on_message(msg, now))
        task = slot.task
        if mtype in TASK_MSGS and task is not None and task.seq.state == "running" and compid == 1:
            self.link.send_many(sysid, task.seq.on_message(msg, now))
            return
        if mtype == "MISSION_ITEM_REACHED" and task is not None and task.kind == "goal" and task.seq.state == "done":
            # Only once our upload and start are acknowledged: earlier reports belong to the previous mission.
            seq = int(msg.seq)
            if 1 <= seq < task.last_sweep_seq:
                task.reached = max(task.reached, seq)
            elif seq == task.last_sweep_seq and task.reached >= 1:
                self._sweep_done(slot, now)

    # ------------------------------------------------------------------ reboots, failsafes, battery swaps

    def _rebooted(self, s: VehicleSlot, now: float) -> None:
        """time_boot_ms went back: ask for streams again, forget refusals, re-run its goal (the mission is read
        back first: ArduPilot keeps it across a reboot)."""
        self._event("WARN", f"vehicle {s.sysid} rebooted (time_boot_ms went back)")
        self._pending.append(f"uav{s.sysid}:reboot")
        s.reboot_at = now
        s.refusals.reset()
        s.failsafe = None
        if s.streams is not None:
            self._send(s, s.streams.on_reboot(now))
        if s.task is not None and s.task.kind == "goal":
            self._restart_task(s, now, "vehicle rebooted")

    def _mode_changed(self, s: VehicleSlot, before: str | None, after: str | None) -> None:
        """A flying vehicle entering a failsafe mode (LAND, RTL, ...) the station did not command chose it itself:
        its fault index is worsened, it is unavailable, and its goal task is dropped (docs/mavlink.md)."""
        fs = s.autopilot.failsafe_modes
        # The mode the station's own running task asked for; any other failsafe mode was the vehicle's choice
        # (a LAND after an EKF failsafe during our RTL is the vehicle's, not ours: seen on real SITL).
        expected = {"rtl": "RTL", "land": "LAND"}.get(s.task.kind) if s.task is not None else None
        if after in fs and after != before:
            if expected == after or not s.est.armed:
                return
            s.failsafe = after
            s.est.health.failsafe_mode = after
            self._event("WARN", f"uav{s.sysid} entered {after} by itself (failsafe): its goal goes to another UAV",
                        kind="failsafe", sysid=s.sysid, mode=after)  # fmt: skip
            task = s.task
            if task is not None:  # a goal, or our own way home that the vehicle overrode
                if task.seq.state == "running":
                    self._send(s, task.seq.cancel(self.clock(), "vehicle in failsafe"))
                s.task = None
        elif s.failsafe is not None and after not in fs:
            self._event("INFO", f"uav{s.sysid} left failsafe {s.failsafe} (now {after})")
            s.failsafe = None
            s.est.health.failsafe_mode = None

    def _at_base(self, snap: EstimateSnapshot) -> bool:
        pos = snap.position_en
        base = self.mission.base
        return pos is not None and math.hypot(pos[0] - base.east_m, pos[1] - base.north_m) <= BASE_RADIUS_M

    def _watch_vehicle(self, s: VehicleSlot, snap: EstimateSnapshot, now: float) -> None:
        """Failsafe landings (at base: over; away: stranded until back at base) and battery swaps."""
        landed = snap.landed is True
        at_base = self._at_base(snap)
        if s.failsafe is not None and landed:
            if at_base:
                self._event("INFO", f"uav{s.sysid} landed at base after failsafe {s.failsafe}")
            else:
                s.stranded = f"landed away from base after failsafe {s.failsafe}"
                self._event("WARN", f"uav{s.sysid} {s.stranded}: not relaunched until it is back at base or "
                            "the operator clears it", kind="stranded", sysid=s.sysid)  # fmt: skip
            s.failsafe = None
            s.est.health.failsafe_mode = None
        if s.stranded is not None and landed and at_base:
            self._event("INFO", f"uav{s.sysid} is back at base: available again ({s.stranded} cleared)")
            s.stranded = None
        if not (landed and at_base):
            s.swap_wait_since = None
            s.min_soc_at_base = None
            return
        soc = snap.soc
        if soc is not None:
            s.min_soc_at_base = soc if s.min_soc_at_base is None else min(s.min_soc_at_base, soc)
        if s.waiting_swap and soc is not None:
            if s.reboot_at is not None and now - s.reboot_at <= REBOOT_SWAP_WINDOW_S and soc >= SWAP_FULL_SOC:
                self._swap_done(s, "rebooted at base with a full pack")
            elif s.min_soc_at_base is not None and soc >= SWAP_FULL_SOC and soc - s.min_soc_at_base >= SWAP_RISE:
                self._swap_done(s, "battery rose while landed at base")
            return
        # Wanting a charge, or drained (no goal in range: the paper's level 1 then prefers "none", not "charge")
        drained = soc is not None and not any(snap.range_flags)
        if snap.charging or (s.preference != "charge" and not drained) or self.assignment[s.index] != 0:
            s.swap_wait_since = None
            return
        if s.swap_wait_since is None:
            s.swap_wait_since = now
        elif now - s.swap_wait_since >= SWAP_GRACE_S:
            s.waiting_swap = True
            self._event("WARN", f"uav{s.sysid} is waiting for a battery swap (no charger reports CHARGING): swap "
                        f"it, or `gcs-assign vehicle charged {s.sysid}`", kind="swap_wait", sysid=s.sysid)  # fmt: skip

    def _swap_done(self, s: VehicleSlot, why: str) -> None:
        was = s.waiting_swap
        s.waiting_swap = False
        s.swap_wait_since = None
        s.min_soc_at_base = None
        s.reboot_at = None
        if why.startswith("operator"):
            s.est.soc_filter.reset()  # the next battery reading re-initialises the estimate
        self._event("INFO", f"uav{s.sysid}: battery swapped ({why})", kind="charged", sysid=s.sysid, waited=was)
        self._pending.append(f"uav{s.sysid}:charged")

    def _blocked(self, s: VehicleSlot, snap: EstimateSnapshot, now: float) -> str | None:
        """Why the station will not give this vehicle a task although its link is fine, or None."""
        if s.stranded is not None:
            return s.stranded
        if s.failsafe is not None:
            return f"in failsafe {s.failsafe} (chosen by the vehicle)"
        refused = s.refusals.blocked(now)
        if refused is not None:
            return refused
        if s.waiting_swap:
            return "waiting for battery swap"
        if snap.landed is not False:
            if snap.not_ready is not None:
                return f"not ready: {snap.not_ready}"
            for name in READINESS_MESSAGES:  # not judged ready on inputs it has not sent yet
                if s.streams is not None and s.streams.awaiting(name, now):
                    return f"not ready: waiting for {name}"
        return None

    def _state(self, s: VehicleSlot, snap: EstimateSnapshot, now: float) -> str:
        """One operator phrase for the vehicle: what it does, or why it does nothing."""
        if snap.heartbeat_age_s is None:
            return "no heartbeat yet"
        if snap.unavailable_reason == "link lost":
            return "link lost"
        blocked = self._blocked(s, snap, now)
        if blocked is not None:
            return blocked
        if snap.unavailable_reason is not None:
            return snap.unavailable_reason
        if not snap.ready:
            return "waiting for telemetry"
        t = s.task
        if t is not None:
            if t.kind == "goal":
                if t.retry_at is not None:
                    return f"retrying goal {t.goal}"
                if t.seq.state == "running":
                    return f"starting goal {t.goal}"
                return f"flying goal {t.goal}" if snap.landed is False else f"goal {t.goal} started, on the ground"
            if t.kind == "rtl":
                return "returning to base" if snap.landed is False else "at base (RTL)"
            if t.kind == "land":
                return "landing"
            return f"re-reading its mission (goal {t.goal})"
        if snap.landed is False:
            return "flying, no task"
        return "idle at base" if self._at_base(snap) else "landed, no task"

    # ------------------------------------------------------------------ goals achieved

    def _sweep_done(self, slot: VehicleSlot, now: float) -> None:
        task = slot.task
        assert task is not None
        j = task.goal
        if not task.camera_ok_throughout:
            self._event("WARN", f"uav{slot.sysid} finished the sweep of goal {j} with a failed camera: not achieved")
            self._pending.append(f"uav{slot.sysid}:sweep-without-camera")
        elif self.assignment[slot.index] != j:
            self._event("INFO", f"uav{slot.sysid} finished goal {j}'s sweep after reassignment: ignored")
        else:
            ev = self.goals.achieve(j, self.sim_time)
            self.achievements.append({"goal": j, "sysid": slot.sysid, "sim": self.sim_time})
            if ev is not None:
                self._goal_event(ev)
        task.last_sweep_seq = -1  # one achievement per sweep

    # ------------------------------------------------------------------ event detection

    def _detect(self, now: float) -> None:
        # Only vehicles heard from since the last pass, and all of them once a second (timeouts: link loss, camera).
        if now - self._full_detect_at >= FULL_DETECT_INTERVAL_S:
            self._full_detect_at = now
            slots = list(self.vehicles.values())
        else:
            slots = [self.vehicles[i] for i in self._dirty]
        self._dirty.clear()
        for s in slots:
            snap = s.est.snapshot(now)
            if s.task is not None and s.task.kind in ("goal", "resume") and not snap.camera_ok:
                s.task.camera_ok_throughout = False
            prev = s.last_snapshot
            s.last_snapshot = snap
            self._watch_vehicle(s, snap, now)
            if not s.camera_warned and s.est.camera_never_heard(now):
                s.camera_warned = True
                self._event("WARN", f"uav{s.sysid}: no camera heard: counted as having none (declare camera = "
                            '"none" in the mission file, or its compid to require one)', kind="warning")  # fmt: skip
            blocked = self._blocked(s, snap, now)
            if (blocked is None) != (s.blocked is None):
                self._pending.append(f"uav{s.sysid}:available")
                self._journal("blocked", sysid=s.sysid, before=s.blocked, after=blocked)
                text = f"uav{s.sysid}: {blocked}" if blocked else f"uav{s.sysid}: can take tasks again ({s.blocked})"
                self._event("WARN" if blocked else "INFO", text, kind="vehicle_lost" if blocked else "vehicle_back",
                            sysid=s.sysid, before=s.blocked, after=blocked)  # fmt: skip
            s.blocked = blocked
            if prev is None or (
                prev.fault_index == snap.fault_index
                and prev.range_flags == snap.range_flags
                and prev.available == snap.available
                and prev.region == snap.region
            ):
                continue  # nothing of the decision state changed (the common case)
            for name, a, b in (
                ("fault", prev.fault_index, snap.fault_index),
                ("range", prev.range_flags, snap.range_flags),
                ("available", prev.available, snap.available),
                ("region", prev.region, snap.region),
            ):
                if a != b:
                    self._pending.append(f"uav{s.sysid}:{name}")
                    if name in ("fault", "available"):
                        self._journal(name, sysid=s.sysid, before=a, after=b)
                        kind = "fault" if name == "fault" else ("vehicle_back" if b else "vehicle_lost")
                        self._event("INFO", f"uav{s.sysid} {name}: {a} -> {b}", kind=kind, sysid=s.sysid,
                                    before=a, after=b)  # fmt: skip

    def _can_decide(self, now: float) -> bool:
        if self._reread or any(s.task is not None and s.task.kind == "resume" for s in self.vehicles.values()):
            return False  # a restarted station first learns what the vehicles are flying
        if self._first_decision_done:
            return True
        # The first decision waits until every vehicle has reported its state and may be armed (a booting
        # ArduCopter refuses arming for ~40 simulated s): deciding earlier only assigns nothing and decides again.
        if all(s.est.ready() and s.est.not_ready(now) is None for s in self.vehicles.values()):
            return True
        return now - self.started > READY_GRACE_S and any(s.est.ready() for s in self.vehicles.values())

    # ------------------------------------------------------------------ decision

    def _uav_input(self, s: VehicleSlot, now: float) -> UavInput:
        snap = s.last_snapshot or s.est.snapshot(now)
        ready = snap.ready and snap.fault_index is not None and snap.region is not None
        return UavInput(
            sysid=s.sysid,
            fault=snap.fault_index if snap.fault_index is not None else 1,
            range_flags=tuple(snap.range_flags) if ready else (0,) * self.k,
            location=snap.region if snap.region is not None else self.mission.base.region,
            available=bool(snap.available and ready and s.blocked is None),
        )

    def _decide(self, trigger: str, now: float) -> None:
        self._first_decision_done = True
        slots = sorted(self.vehicles.values(), key=lambda s: s.index)
        uavs = [self._uav_input(s, now) for s in slots]
        d = decide(self.policy, self.epoch + 1, trigger, self.goals.snapshot(), self.assignment, uavs)
        # A UAV that is unavailable cannot take a task: the station keeps it idle (docs/station.md).
        new = tuple(a if u.available else 0 for a, u in zip(d.assignment, uavs, strict=True))
        self.epoch += 1
        self.decisions.append(d)
        self.decision_sim.append(self.sim_time)
        for s, bids, pref in zip(slots, d.bids, d.preferences, strict=True):
            s.bids, s.preference = bids, pref
            if self.runlog is not None:
                self.runlog.log_bids(s.sysid, bids, pref)
        if self.journal is not None:
            self.journal.save_assignment(new, self.epoch)
        self._journal("decision", epoch=self.epoch, trigger=trigger, inputs=d.inputs(), assignment=list(new))
        if self.runlog is not None:
            self.runlog.log_decision(self.epoch, trigger, d.inputs(), new)
        old = self.assignment
        self.assignment = new
        goals_before = list(self.goals.priorities)
        self._event(
            "INFO",
            f"decision {self.epoch} ({trigger}): goals {goals_before}, assignment {list(old)} -> {list(new)}",
            kind="decision", epoch=self.epoch, trigger=trigger, goals=goals_before, assignment=list(new),
            previous=list(old),
        )  # fmt: skip
        for s in slots:
            if new[s.index] != old[s.index] or (s.task is None and new[s.index] > 0):
                self._actuate(s, new[s.index], d.preferences[s.index], now)
            elif new[s.index] == 0 and s.task is None:
                self._idle(s, d.preferences[s.index], now)

    # ------------------------------------------------------------------ actuation

    def _actuate(self, s: VehicleSlot, goal: int, preference: str, now: float) -> None:
        if s.task is not None and s.task.seq.state == "running":
            self.link.send_many(s.sysid, s.task.seq.cancel(now, "re-tasked"))
        if s.task is not None and s.task.kind == "goal":
            self._note_onboard(s, s.task)
        s.task = None
        if goal > 0:
            self._start_goal(s, goal, now)
        else:
            self._idle(s, preference, now)

    def _home_failed(self, s: VehicleSlot, task: Task, now: float) -> None:
        """RTL (or LAND) was refused or never acknowledged: a refused RTL (e.g. no GPS) becomes LAND where the
        UAV is; anything else is retried after the backoff. Neither changes the MDP state, so no new epoch."""
        result = getattr(task.seq, "result", "") or ""
        self._event("WARN", f"uav{s.sysid}: {task.kind.upper()} failed (attempt {task.attempts}): {task.seq.error}")
        snap = s.last_snapshot or s.est.snapshot(now)
        if task.kind == "rtl" and "TIMEOUT" not in result and snap.landed is False:
            seq = s.autopilot.land_sequence(s.sysid, gcs_sysid=self.link.sysid, gcs_compid=self.link.compid)
            s.task = Task("land", 0, seq, attempts=task.attempts)
            self.link.send_many(s.sysid, seq.start(now))
            self._event("WARN", f"uav{s.sysid}: LAND where it is (RTL refused)")
        elif task.attempts < MAX_TASK_ATTEMPTS:
            task.retry_at = now + RETRY_BACKOFF_S
        else:
            self._event("ERROR", f"uav{s.sysid}: cannot bring it home after {task.attempts} attempts")

    def _idle(self, s: VehicleSlot, preference: str, now: float, attempts: int = 1) -> None:
        """No task: a flying UAV returns to base and lands (serv, charge or nothing to do)."""
        if (
            s.task is not None
            and s.task.kind in ("rtl", "land")
            and (s.task.seq.state == "running" or s.task.retry_at is not None)
        ):
            return  # already on its way home, or waiting to retry
        snap = s.last_snapshot or s.est.snapshot(now)
        own = s.autopilot.failsafe_modes
        going_home = snap.mode in s.autopilot.returning_modes or snap.mode in own
        flying = snap.landed is False and not going_home and not s.failsafe
        # Landed at base and wanting serv/charge: RTL there is the request (docs/station.md). Never for a vehicle
        # landed elsewhere (RTL would fly it home from the field) or one already waiting for a battery swap.
        at_base_request = (
            snap.landed is not False
            and snap.available
            and preference in ("serv", "charge")
            and self._at_base(snap)
            and s.stranded is None
            and not s.waiting_swap
        )
        if flying or at_base_request:
            seq = s.autopilot.rtl_sequence(s.sysid, gcs_sysid=self.link.sysid, gcs_compid=self.link.compid)
            s.task = Task("rtl", 0, seq, attempts=attempts)
            self.link.send_many(s.sysid, seq.start(now))
            self._event("INFO", f"uav{s.sysid}: RTL ({preference})")

    def _sweep_items(self, s: VehicleSlot, goal: int, now: float) -> tuple[list[Any], int, bool]:
        snap = s.last_snapshot or s.est.snapshot(now)
        v = s.est.vehicle
        base = self.mission.base
        start = (snap.position[0], snap.position[1]) if snap.position else (base.lat, base.lon)
        region = self.mission.region(self.mission.goal(goal).region)
        wps = lawnmower(region, v.spacing_m, v.altitude_m, start=start, end=(base.lat, base.lon))
        airborne = snap.landed is False
        items = s.autopilot.mission_items((base.lat, base.lon, 0.0), wps, v.altitude_m, takeoff=not airborne)
        return items, len(items) - 1, airborne

    def _start_goal(self, s: VehicleSlot, goal: int, now: float, attempts: int = 1) -> None:
        items, last, airborne = self._sweep_items(s, goal, now)
        gcs = {"gcs_sysid": self.link.sysid, "gcs_compid": self.link.compid}

        def on_upload() -> None:
            self.mission_log.append((s.sysid, goal, items))
            self.uploads["sent"] += 1

        # Read the vehicle's mission back first only when it may hold this one already (we sent or saw it).
        check = s.onboard is not None and s.autopilot.same_mission(s.onboard, items)
        ensure = EnsureMission(
            items,
            lambda: MissionUpload(s.sysid, 1, items, **gcs),
            (lambda: MissionDownload(s.sysid, 1, max_retries=READBACK_RETRIES, **gcs)) if check else None,
            same=s.autopilot.same_mission,
            on_upload=on_upload,
        )
        seq = s.autopilot.launch_sequence(
            ensure,
            s.sysid,
            s.est.vehicle.altitude_m,
            airborne=airborne,
            gcs_sysid=self.link.sysid,
            gcs_compid=self.link.compid,
        )
        s.task = Task("goal", goal, seq, items=items, last_sweep_seq=last, attempts=attempts)
        self.link.send_many(s.sysid, seq.start(now))
        self._event("INFO", f"uav{s.sysid}: mission for goal {goal} ({len(items)} items, attempt {attempts})")

    def _restart_task(self, s: VehicleSlot, now: float, why: str) -> None:
        task = s.task
        if task is None:
            return
        self._event("WARN", f"uav{s.sysid}: {why}: re-uploading goal {task.goal}")
        self._start_goal(s, task.goal, now, attempts=task.attempts + 1)

    def _start_rereads(self, now: float) -> None:
        """After a restart: download each assigned vehicle's mission (MISSION_REQUEST_LIST), never blindly re-upload."""
        for sysid in sorted(self._reread):
            s = self.vehicles[sysid]
            if self.link.address_of(sysid) is None or not s.est.ready():
                continue
            self._reread.discard(sysid)
            dl = MissionDownload(sysid, 1, gcs_sysid=self.link.sysid, gcs_compid=self.link.compid)
            s.task = Task("resume", self.assignment[s.index], dl)
            self.link.send_many(sysid, dl.start(now))
            self._event("INFO", f"uav{sysid}: re-reading its mission after restart (goal {s.task.goal})")

    def _mission_matches(self, goal: int, items: list[Any]) -> bool:
        """True if a downloaded mission is a sweep of `goal`'s region (every waypoint inside it, within 15 m)."""
        from gcs_assign.geo import distance_to_polygon

        region = self.mission.region(self.mission.goal(goal).region)
        wps = [it for it in items[1:] if it.command == 16]  # MAV_CMD_NAV_WAYPOINT
        if len(wps) < 2:
            return False
        for it in wps:
            e, n = self.mission.frame.to_en(it.x / 1e7, it.y / 1e7)
            if not region.contains(e, n) and distance_to_polygon((e, n), region.polygon) > 15.0:
                return False
        return True

    def _finish_reread(self, s: VehicleSlot, task: Task, now: float) -> None:
        dl = task.seq
        assert isinstance(dl, MissionDownload)
        snap = s.last_snapshot or s.est.snapshot(now)
        goal = task.goal
        if dl.state == "done" and self._mission_matches(goal, dl.items) and snap.landed is False:
            s.task = Task("goal", goal, dl, items=list(dl.items), last_sweep_seq=len(dl.items) - 1, reported=True)
            self._journal("reread", sysid=s.sysid, goal=goal, items=len(dl.items), adopted=True)
            self._event("INFO", f"uav{s.sysid}: mission for goal {goal} re-read ({len(dl.items)} items): adopted")
            return
        why = dl.error if dl.state != "done" else ("landed" if snap.landed is not False else "another mission")
        self._journal("reread", sysid=s.sysid, goal=goal, adopted=False, why=why)
        self._event("WARN", f"uav{s.sysid}: mission re-read not adopted ({why}): uploading goal {goal}")
        s.task = None
        if goal > 0 and self.goals.priorities[goal - 1] > 0 and snap.available:
            self._start_goal(s, goal, now)

    def _advance_tasks(self, now: float) -> None:
        for s in self.vehicles.values():
            task = s.task
            if task is None:
                continue
            if task.kind == "resume":
                if task.seq.state == "running":
                    self.link.send_many(s.sysid, task.seq.tick(now))
                else:
                    self._finish_reread(s, task, now)
                continue
            if task.retry_at is not None and task.kind in ("rtl", "land"):
                if now >= task.retry_at:
                    s.task = None
                    if self.assignment[s.index] == 0:
                        self._idle(s, s.preference, now, attempts=task.attempts + 1)
                continue
            if task.retry_at is not None:
                if (
                    now >= task.retry_at
                    and self.assignment[s.index] == task.goal
                    and task.goal > 0
                    and s.blocked is None
                ):
                    self.uploads["retried"] += 1
                    self._start_goal(s, task.goal, now, attempts=task.attempts + 1)
                continue
            if task.seq.state == "running":
                self.link.send_many(s.sysid, task.seq.tick(now))
            if task.kind == "goal" and task.seq.state == "done" and task.last_sweep_seq >= 0:
                self._watch_flight(s, task, now)
            if task.reported or task.seq.state == "running":
                continue
            task.reported = True
            if task.kind == "goal":
                self._report_upload(s, task, now)
            elif task.kind in ("rtl", "land") and task.seq.state == "failed":
                self._home_failed(s, task, now)

    def _watch_flight(self, s: VehicleSlot, task: Task, now: float) -> None:
        """A started sweep whose vehicle sits disarmed on the ground (e.g. it auto-disarmed while a lost ack was
        retried) is launched again, within the attempt budget."""
        if task.done_at is None:
            task.done_at = now
            return
        snap = s.last_snapshot
        if s.failsafe is not None or s.stranded is not None:
            s.task = None  # never relaunched after a failsafe: the next decision reassigns its goal
            return
        if snap is None or snap.armed is not False or not snap.available or now - task.done_at < IDLE_GRACE_S:
            return
        if s.blocked is not None:
            return  # not ready (or refused): the availability event re-plans; no relaunch now
        if task.attempts >= MAX_TASK_ATTEMPTS:
            self._event("ERROR", f"uav{s.sysid}: goal {task.goal} sweep never got airborne; given up")
            s.task = None
            self._pending.append(f"uav{s.sysid}:task-failed")
            return
        self._restart_task(s, now, "disarmed on the ground instead of flying its sweep")

    def _note_onboard(self, s: VehicleSlot, task: Task) -> None:
        """Remember what the vehicle holds once the upload step of a goal task is over."""
        steps = getattr(task.seq, "steps", None)
        ensure = steps[0] if steps else None
        if isinstance(ensure, EnsureMission):
            if ensure.state == "done":
                s.onboard = list(task.items)
            elif ensure.uploaded:
                s.onboard = None  # a partial or refused upload: unknown now

    def _report_upload(self, s: VehicleSlot, task: Task, now: float) -> None:
        ok = task.seq.state == "done"
        steps = getattr(task.seq, "steps", None)
        upload = steps[0] if steps else None
        retries = getattr(upload, "retries", 0) if upload is not None else 0
        held = isinstance(upload, EnsureMission) and upload.held
        self._note_onboard(s, task)
        if held:
            self.uploads["held"] += 1
        upload_failed = not ok and getattr(task.seq, "failed_step", None) in (0, None)
        result = "ok" if ok else (task.seq.error or "failed")
        if ok:
            self.uploads["ok"] += 1
        else:
            self.uploads["failed" if upload_failed else "launch_failed"] += 1
        if self.runlog is not None:
            self.runlog.log_upload(s.sysid, task.goal, len(task.items), result, retries)
        self._journal("upload", sysid=s.sysid, goal=task.goal, result=result, attempt=task.attempts, held=held)
        if ok:
            s.refusals.succeeded()
            how = "already on board (read back), started" if held else "uploaded and started"
            self._event("INFO", f"uav{s.sysid}: goal {task.goal} mission {how}", kind="upload",
                        sysid=s.sysid, goal=task.goal, held=held)  # fmt: skip
            return
        if upload_failed:
            self._event("WARN", f"uav{s.sysid}: goal {task.goal} mission failed (attempt {task.attempts}): {result}",
                        kind="upload_failed", sysid=s.sysid, goal=task.goal, result=result)  # fmt: skip
        else:  # the mission is on board; a command of the launch was refused or unanswered
            h = s.est.health
            seen = (f"fix_type {h.fix_type}, EKF flags {'-' if h.ekf_flags is None else hex(h.ekf_flags)}, "
                    f"PREARM_CHECK {'-' if h.prearm_ok is None else h.prearm_ok}")  # fmt: skip
            self._event("WARN", f"uav{s.sysid}: goal {task.goal} launch stopped (attempt {task.attempts}), mission "
                        f"kept on board: {result} (it had reported {seen})", kind="refused", sysid=s.sysid,
                        goal=task.goal, result=result)  # fmt: skip
        reason = refusal_reason(task.seq)
        if reason is not None:
            self.refused_commands += 1
            if s.refusals.refused(f"goal{task.goal}", reason, now):
                phrase = s.refusals.blocked(now)
                self._event("WARN", f"uav{s.sysid}: {phrase}: unavailable, its goal goes to another UAV",
                            kind="refused", sysid=s.sysid, goal=task.goal, result=reason)  # fmt: skip
                s.task = None
                self._pending.append(f"uav{s.sysid}:refused")
                return
        seq = task.seq
        snap = s.last_snapshot or s.est.snapshot(now)
        if getattr(seq, "failed_step_name", None) in ("takeoff", "arm") and snap.landed is False:
            # The first ack was lost and the vehicle is already up (ArduCopter refuses a second takeoff):
            # go on at once with the airborne sequence (upload, jump to the first item, AUTO).
            task.retry_at = now
        elif task.attempts < MAX_TASK_ATTEMPTS:
            task.retry_at = now + RETRY_BACKOFF_S
        else:
            self._event("ERROR", f"uav{s.sysid}: goal {task.goal} given up after {task.attempts} attempts")
            s.task = None
            self._pending.append(f"uav{s.sysid}:task-failed")

    # ------------------------------------------------------------------ run log

    def _log_vehicles(self, now: float) -> None:
        if self.runlog is None:
            return
        self.runlog.set_time(self.sim_time)
        if now - self._link_logged >= LINK_LOG_INTERVAL_S:
            self._link_logged = now
            stats = self.link.stats()
            self.runlog.log_link({"received": stats.get("received", 0), "rejected": stats.get("rejected", {})})
        for s in self.vehicles.values():
            if now - s.last_logged < VEHICLE_LOG_INTERVAL_S:
                continue
            snap = s.last_snapshot
            if snap is None or snap.position is None or snap.position_en is None:
                continue
            s.last_logged = now
            lat, lon, alt = snap.position
            self.runlog.log_vehicle(
                s.sysid,
                lat,
                lon,
                alt,
                snap.position_en[0],
                snap.position_en[1],
                snap.soc if snap.soc is not None else float("nan"),
                snap.range_flags,
                snap.fault_index if snap.fault_index is not None else 0,
                snap.available,
                snap.region if snap.region is not None else 0,
                snap.mode or "",
            )

    # ------------------------------------------------------------------ summary

    def all_goals_achieved(self) -> bool:
        """True when no goal has a priority left (every goal achieved or withdrawn)."""
        return all(p == 0 for p in self.goals.priorities)

    def assignment_sequence(self) -> list[list[int]]:
        """The distinct assignments in decision order (consecutive repeats collapsed)."""
        out: list[list[int]] = []
        for d in self.decisions:
            a = [a if u.available else 0 for a, u in zip(d.assignment, d.uavs, strict=True)]
            if not out or out[-1] != a:
                out.append(a)
        return out

    def preference_names(self) -> list[str]:
        """Preference names of this mission's k (Table 4)."""
        return preference_names(self.k)
