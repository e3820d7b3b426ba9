"""The base station's event loop (section 3.3, Figures 4-5): link -> telemetry -> estimates -> decision -> missions.

The station is event-based: it decides when an input of the MDP state changes (a goal priority, a goal
achieved, a fault index, a range flag, availability, a location region, a failed task), never on a clock.
Everything it does is logged to the run log (Rerun) and, when a journal is given, committed to it first.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from gcs_assign import telemetry
from gcs_assign.autopilot import Autopilot, for_heartbeat
from gcs_assign.decide import Decision, UavInput, decide, preference_names
from gcs_assign.estimation.vehicle import EstimateSnapshot, VehicleEstimate
from gcs_assign.goals import PRIORITY_NAMES, GoalBook, GoalEvent
from gcs_assign.journal import Journal
from gcs_assign.mavlink.commands import Sequence
from gcs_assign.mavlink.link import FrameInfo, Link
from gcs_assign.mavlink.mission_transfer import MissionDownload, MissionUpload
from gcs_assign.mission import Mission
from gcs_assign.sweep import lawnmower

log = logging.getLogger("gcs_assign.station")

TASK_MSGS = frozenset(
    {"MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK", "MISSION_COUNT", "MISSION_ITEM_INT",
     "MISSION_ITEM", "COMMAND_ACK"}
)  # fmt: skip
READY_GRACE_S = 10.0  # decide without a vehicle that has not reported all its telemetry after this long
RETRY_BACKOFF_S = 3.0  # wait before retrying a failed mission upload / command sequence
MAX_TASK_ATTEMPTS = 5  # then report the task failed and let the next decision re-plan
IDLE_GRACE_S = 3.0  # wall seconds a started sweep may sit disarmed before it is launched again
VEHICLE_LOG_INTERVAL_S = 0.5  # wall seconds between per-vehicle run-log samples
LINK_LOG_INTERVAL_S = 1.0  # wall seconds between link-counter samples in the run log
FULL_DETECT_INTERVAL_S = 1.0  # wall seconds between event-detection passes over every vehicle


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
        self.uploads = {"ok": 0, "failed": 0, "retried": 0}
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
        """Only the mission's sysids may talk to the station; other senders are counted and ignored."""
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
        upload_failed, vehicle_lost, vehicle_back, fault, refused, warning, info (docs/station.md)."""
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
                }
            stats = self.link.stats()
            return {
                "goals": self.goals.as_list(),
                "assignment": list(self.assignment),
                "epoch": self.epoch,
                "sim_time": self.sim_time,
                "vehicles": vehicles,
                "uploads": dict(self.uploads),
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
                self._event("WARN" if ev.kind == "address_conflict" else "INFO", f"link {ev.kind}: {ev.detail}")
            self.link.tick(now)
            self._start_rereads(now)
            self._advance_tasks(now)
            for ev in self.goals.tick(self.sim_time):
                self._goal_event(ev)
            self._detect(now)
            if self._pending and self._can_decide(now):
                trigger = ",".join(dict.fromkeys(self._pending))
                self._pending.clear()
                self._decide(trigger, now)
            self._log_vehicles(now)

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
        reading = telemetry.parse(msg, mtype)
        if reading is not None:
            boot = getattr(msg, "time_boot_ms", None)
            vs = boot / 1000.0 if isinstance(boot, int) and boot >= 0 else None
            if vs is not None and slot.boot_s is not None and vs < slot.boot_s - 5.0:
                self._event("WARN", f"vehicle {sysid} rebooted (time_boot_ms went back)")
                self._pending.append(f"uav{sysid}:reboot")
                if slot.task is not None and slot.task.kind == "goal":
                    self._restart_task(slot, now, "vehicle rebooted")
            if vs is not None:
                slot.boot_s = vs
            if isinstance(reading, telemetry.Heartbeat) and reading.kind == "autopilot":
                slot.autopilot = for_heartbeat(reading.autopilot)
            slot.est.ingest(reading, now, vs)
            return
        if mtype == "STATUSTEXT":
            text = getattr(msg, "text", "")
            self._event("WARN" if getattr(msg, "severity", 6) <= 4 else "INFO", f"uav{sysid}: {text}")
            return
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
        if all(s.est.ready() for s in self.vehicles.values()):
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
            available=bool(snap.available and ready),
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
        flying = snap.landed is False and snap.mode not in ("RTL", "LAND")
        # Landed at base and wanting serv/charge: RTL there is the request (docs/station.md).
        at_base_request = snap.landed is not False and snap.available and preference in ("serv", "charge")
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
        upload = MissionUpload(s.sysid, 1, items, gcs_sysid=self.link.sysid, gcs_compid=self.link.compid)
        seq = s.autopilot.launch_sequence(
            upload,
            s.sysid,
            s.est.vehicle.altitude_m,
            airborne=airborne,
            gcs_sysid=self.link.sysid,
            gcs_compid=self.link.compid,
        )
        s.task = Task("goal", goal, seq, items=items, last_sweep_seq=last, attempts=attempts)
        self.mission_log.append((s.sysid, goal, items))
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
                if now >= task.retry_at and self.assignment[s.index] == task.goal and task.goal > 0:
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
        if snap is None or snap.armed is not False or not snap.available or now - task.done_at < IDLE_GRACE_S:
            return
        if task.attempts >= MAX_TASK_ATTEMPTS:
            self._event("ERROR", f"uav{s.sysid}: goal {task.goal} sweep never got airborne; given up")
            s.task = None
            self._pending.append(f"uav{s.sysid}:task-failed")
            return
        self._restart_task(s, now, "disarmed on the ground instead of flying its sweep")

    def _report_upload(self, s: VehicleSlot, task: Task, now: float) -> None:
        ok = task.seq.state == "done"
        upload = task.seq.steps[0] if hasattr(task.seq, "steps") else None
        retries = getattr(upload, "retries", 0) if upload is not None else 0
        result = "ok" if ok else (task.seq.error or "failed")
        self.uploads["ok" if ok else "failed"] += 1
        if self.runlog is not None:
            self.runlog.log_upload(s.sysid, task.goal, len(task.items), result, retries)
        self._journal("upload", sysid=s.sysid, goal=task.goal, result=result, attempt=task.attempts)
        if ok:
            self._event("INFO", f"uav{s.sysid}: goal {task.goal} mission uploaded and started", kind="upload",
                        sysid=s.sysid, goal=task.goal)  # fmt: skip
            return
        self._event("WARN", f"uav{s.sysid}: goal {task.goal} mission failed (attempt {task.attempts}): {result}",
                    kind="upload_failed", sysid=s.sysid, goal=task.goal, result=result)  # fmt: skip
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
