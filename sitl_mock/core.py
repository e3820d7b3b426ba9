"""The core of one mock ArduCopter: kinematics, energy, faults, failsafes, maintenance, modes, mission, arming.

Imports flow one way: params/flight/mission/battery/faults -> core -> telemetry -> commands -> vehicle.
The core is driven by `advance(t_sim)` and sends through `emit(comp, msg, dest)` (dest None = every link).
"""

from __future__ import annotations

import math
import random
import time
from collections import deque
from collections.abc import Callable, Hashable
from typing import Any

from sitl_mock.battery import Battery, BatteryParams
from sitl_mock.dialect import dialect_for
from sitl_mock.faults import Fault, FaultKind, FaultSet, RandomFaultRates, RandomFaults, fault_statustext
from sitl_mock.flight import EPS, Climb, Goto, Hover, Land, Task, Wait
from sitl_mock.geo import LocalFrame
from sitl_mock.mav import ARMABLE_MODES, COMP_AP, GPS_MODES, PX4_ARMABLE_MODES, CopterMode, mavlink, parse_mode
from sitl_mock.mission import RELATIVE_FRAMES, MissionItem, MissionServer
from sitl_mock.params import AutopilotParams, FlightParams, MaintenanceParams, PowerParams, ScheduledFault
from sitl_mock.signing import REJECT_KINDS, VehicleSigning

M = mavlink
SEV = M  # MAV_SEVERITY_* live on the dialect module
PREARM_REPORT_S = 30.0  # ArduPilot's PREARM_DISPLAY_PERIOD
HOVER = Hover()

Emit = Callable[[int, Any, Hashable | None], None]


class VehicleCore:
    """The state and physics of one mock ArduCopter: flight, battery, faults, failsafes, modes, mission, arming.

    It speaks no MAVLink itself beyond STATUSTEXT and mission events; telemetry and commands are components
    (sitl_mock.telemetry, sitl_mock.commands) that receive the core and read or drive it.
    """

    def __init__(
        self,
        sysid: int,
        *,
        frame: LocalFrame,
        home_en: tuple[float, float] = (0.0, 0.0),
        home_alt_amsl: float = 584.0,
        flight: FlightParams | None = None,
        power: PowerParams | None = None,
        battery: BatteryParams | None = None,
        maintenance: MaintenanceParams | None = None,
        initial_soc: float = 1.0,
        faults: list[ScheduledFault] | None = None,
        random_faults: RandomFaultRates | None = None,
        rng: random.Random | None = None,
        wall: Callable[[], float] = time.monotonic,
        emit: Emit | None = None,
        autopilot: AutopilotParams | None = None,
    ) -> None:
        self.sysid = sysid
        self.ap = autopilot or AutopilotParams()
        self.dialect = dialect_for(self.ap.autopilot)
        self.frame = frame
        self.params = flight or FlightParams()
        self.power_params = power or PowerParams()
        self.maint = maintenance or MaintenanceParams()
        self.battery = Battery(battery or BatteryParams(), initial_soc)
        self.wall = wall
        self.emit: Emit = emit or (lambda comp, msg, dest: None)
        self.rng = rng or random.Random(f"vehicle:{sysid}")
        # kinematic state (local east/north metres, altitude above home)
        self.home_e, self.home_n = home_en
        self.home_alt_amsl = home_alt_amsl
        self.x, self.y, self.alt = self.home_e, self.home_n, 0.0
        self.vx = self.vy = self.vz = 0.0
        self.heading_deg = 0.0
        self.landed = True
        self.armed = False
        self.lost = False
        self.falling = False
        self.crashed = False
        self._mode = parse_mode(self.params.initial_mode)
        self.speed_override: float | None = None
        self.t = 0.0  # sim time of the last advance
        self.boot_t = 0.0  # sim time of the last boot (time_boot_ms counts from here)
        self.boots = 1
        self.pending_reboot = False  # set by a reboot command, done once its ACK is out
        self.powered = True  # False while powered off for a battery swap: silent, deaf
        self._prearm_report_t = -math.inf  # last periodic "PreArm:" STATUSTEXT (ArduPilot: every 30 s)
        self._prearm_ok_armed = True  # the PREARM_CHECK health as of arming (checks only run disarmed)
        #: called after every reboot (the assembled Vehicle resets its streams)
        self.on_reboot: Callable[[], None] = lambda: None
        self._plan: deque[Task] = deque()
        self._plan_done: Callable[[], None] | None = None
        self._armed_idle_s = 0.0
        # faults and failsafes
        self.faults = FaultSet()
        self._schedule = sorted(faults or [], key=lambda f: f.t)
        self._clear_at: list[tuple[float, FaultKind]] = []
        self._random = RandomFaults(random_faults, self.rng) if random_faults else None
        self.batt_failsafe = 0  # latched battery failsafe level: 0 none, 1 low (RTL), 2 critical (LAND)
        self.gps_failsafe = False
        self.gps_lost_t: float | None = None  # sim time GPS was lost airborne, until the EKF failsafe
        # maintenance (charge/service at home)
        self.charge_left = 0.0
        self.swap_left = 0.0  # powered off while the pack is swapped ("swap" charge mode)
        self.service_left = 0.0
        self._charge_rate = 0.0
        self._away_grounded_s = 0.0
        # mission execution
        self.mission_server = MissionServer(
            sysid,
            COMP_AP,
            self._home_item,
            capacity=self.params.mission_capacity,
            on_change=self._mission_changed,
            can_clear=self._can_clear_mission,
            home_item=self.ap.autopilot == "ardupilot",
            deny_uploads=self.ap.deny_missions,
        )
        self.mission_seq = 0
        self.mission_state = M.MISSION_STATE_NO_MISSION
        #: called whenever MISSION_CURRENT should go out (the assembled Vehicle sends its telemetry)
        self.on_mission_current: Callable[[], None] = lambda: None
        self.counters: dict[str, int] = {}
        self.signing: VehicleSigning | None = None  # set by the Fleet when a signing key is configured

    # ------------------------------------------------------------------ public read-only view
    @property
    def signing_rejected(self) -> dict[str, int]:
        """Incoming frames rejected by signing on all links: unsigned, bad_signature, replay (zeros when off)."""
        if self.signing is None:
            return dict.fromkeys(REJECT_KINDS, 0)
        return self.signing.rejected()

    @property
    def soc(self) -> float:
        """State of charge 0..1."""
        return self.battery.soc

    @property
    def mode(self) -> str:
        """Flight mode name (ArduCopter): STABILIZE, GUIDED, AUTO, RTL, LAND, LOITER, ..."""
        return self._mode.name

    @property
    def copter_mode(self) -> CopterMode:
        """The flight mode as a CopterMode."""
        return self._mode

    @property
    def phase(self) -> str:
        """The present flight task's kind: hold, takeoff, goto or land."""
        return self._plan[0].kind if self._plan else "hold"

    @property
    def custom_mode(self) -> int:
        """ArduCopter custom_mode number."""
        return int(self._mode)

    @property
    def position(self) -> tuple[float, float, float]:
        """(lat deg, lon deg, altitude AMSL m), as GLOBAL_POSITION_INT reports it."""
        lat, lon = self.frame.to_latlon(self.x, self.y)
        return lat, lon, self.home_alt_amsl + self.alt

    @property
    def relative_alt(self) -> float:
        """Altitude above home in metres."""
        return self.alt

    @property
    def home(self) -> tuple[float, float, float]:
        """Home (lat, lon, alt AMSL)."""
        lat, lon = self.frame.to_latlon(self.home_e, self.home_n)
        return lat, lon, self.home_alt_amsl

    @property
    def mission(self) -> list[MissionItem]:
        """The stored flight plan as a download returns it (seq 0 = home)."""
        return self.mission_server.items()

    @property
    def in_maintenance(self) -> bool:
        """Charging, swapping the pack or being serviced at home: unavailable."""
        return self.charge_left > 0.0 or self.swap_left > 0.0 or self.service_left > 0.0

    @property
    def silent(self) -> bool:
        """Sends and hears nothing: lost, or powered off for a battery swap."""
        return self.lost or not self.powered

    @property
    def ready(self) -> bool:
        """Past the boot-time wait for the EKF and GPS (arming possible as far as boot goes)."""
        return self.t - self.boot_t >= self.ap.ready_s - EPS

    @property
    def airborne(self) -> bool:
        """Not on the ground."""
        return not self.landed

    @property
    def state(self) -> str:
        """A one-word summary: lost, charging, service, landed, flying."""
        if self.lost:
            return "lost"
        if self.swap_left > 0:
            return "swapping"
        if self.charge_left > 0:
            return "charging"
        if self.service_left > 0:
            return "service"
        return "landed" if self.landed else "flying"

    def at_home(self) -> bool:
        """Within home_radius of home (horizontally)."""
        return math.hypot(self.x - self.home_e, self.y - self.home_n) <= self.params.home_radius

    def speed(self) -> float:
        """Present horizontal speed limit (cruise, DO_CHANGE_SPEED, motor degradation)."""
        base = self.speed_override or self.params.cruise_speed
        return max(0.1, base * self.faults.effects().speed_factor)

    def parameters(self) -> list[tuple[str, float]]:
        """The read-only parameters the vehicle reports (ArduPilot names and units)."""
        b, f = self.battery.params, self.params
        return [
            ("SYSID_THISMAV", float(self.sysid)),
            ("BATT_CAPACITY", b.capacity_mah),
            ("BATT_LOW_MAH", b.low_soc * b.capacity_mah),
            ("BATT_CRT_MAH", b.critical_soc * b.capacity_mah),
            ("BATT_FS_LOW_ACT", float(self.ap.batt_fs_low_act)),  # 0 none, 1 LAND, 2 RTL
            ("BATT_FS_CRT_ACT", float(self.ap.batt_fs_crt_act)),
            ("BATT_ARM_VOLT", 0.0),
            ("WPNAV_SPEED", f.cruise_speed * 100.0),
            ("WPNAV_SPEED_UP", f.climb_rate * 100.0),
            ("WPNAV_SPEED_DN", f.descent_rate * 100.0),
            ("LAND_SPEED", f.land_speed * 100.0),
            ("RTL_ALT", f.rtl_alt * 100.0),
            ("DISARM_DELAY", f.disarm_delay),
            ("FS_EKF_ACTION", 1.0 if f.gps_lost_action == "land" else 2.0),
            ("MIS_TOTAL", float(self.mission_server.count() - self.mission_server.first_seq)),
        ]

    # ------------------------------------------------------------------ output helpers
    def send(self, msg: Any, dest: Hashable | None = None, comp: int = COMP_AP) -> None:
        """Send msg from component comp to dest (None = every link)."""
        self.emit(comp, msg, dest)

    def text(self, severity: int, text: str) -> None:
        """Broadcast a STATUSTEXT (truncated to 50 characters)."""
        if not self.silent:
            self.send(M.MAVLink_statustext_message(severity, text[:50].encode("ascii", "replace")))

    def _send_mission_current(self) -> None:
        self.on_mission_current()

    # ------------------------------------------------------------------ time stepping
    def advance(self, t_sim: float) -> None:
        """Simulate from the last advance up to sim time t_sim."""
        dt = t_sim - self.t
        if dt <= 0.0:
            return
        self._run_schedule(self.t)
        remaining = dt
        guard = 0
        while remaining > EPS and guard < 10000:
            guard += 1
            step = min(remaining, 1.0)
            used = self._step(step)
            self.t += used
            remaining -= used
            self._run_schedule(self.t)
            if used <= EPS and guard > 500:
                break  # nothing can progress (should not happen): avoid spinning
        self.t = t_sim

    def _step(self, dt: float) -> float:
        if not self.powered:
            return self._swap_step(dt)
        if self.lost:
            if self.falling:
                self.alt = max(0.0, self.alt - self.params.fall_speed * dt)
                self.vz = -self.params.fall_speed
                if self.alt <= 0.0:
                    self.falling = False
                    self.landed = True
                    self.crashed = True
                    self.vx = self.vy = self.vz = 0.0
            return dt
        if self.landed and not self._taking_off():
            return self._ground_step(dt)
        task = self._plan[0] if self._plan else HOVER
        used = task.step(self, dt)
        if self.landed and used > 0:
            self.landed = False  # lift-off
        if abs(self.vx) + abs(self.vy) > 0.1:
            self.heading_deg = math.degrees(math.atan2(self.vx, self.vy)) % 360.0
        self._consume(used)
        if self.gps_lost_t is not None and not self.gps_failsafe:
            self._apply_fault_effects()  # waiting for the EKF failsafe
        if task.done and self._plan and self._plan[0] is task:
            self._plan.popleft()
            cb = None
            if not self._plan:
                cb, self._plan_done = self._plan_done, None
            if isinstance(task, Land):
                self._touchdown()
            if cb is not None:
                cb()
        self._check_battery()
        return used

    def _taking_off(self) -> bool:
        return bool(self.armed and self._plan and isinstance(self._plan[0], Climb | Goto))

    def _ground_step(self, dt: float) -> float:
        """On the ground: electronics draw, auto-disarm, maintenance progress, retrieval."""
        self.vx = self.vy = self.vz = 0.0
        if self.in_maintenance:
            return self._maintenance_step(dt)
        if not self.armed and self.t - self._prearm_report_t >= PREARM_REPORT_S:
            why = self.prearm_failure()
            if why:  # ArduPilot repeats its first pre-arm failure every 30 s while disarmed
                self._prearm_report_t = self.t
                self.text(SEV.MAV_SEVERITY_CRITICAL, why)
        p = self.power_params
        power = p.electronics_w + self._payload_w() + (p.idle_w if self.armed else 0.0)
        self.battery.draw(power, dt)
        if self.armed:
            self._armed_idle_s += dt
            if self.params.disarm_delay > 0 and self._armed_idle_s >= self.params.disarm_delay:
                self.text(SEV.MAV_SEVERITY_INFO, "Disarming motors")
                self._disarm()
        elif self.maint.retrieve_s > 0 and not self.at_home() and self._needs_retrieval():
            self._away_grounded_s += dt
            if self._away_grounded_s >= self.maint.retrieve_s:
                self._retrieve()
        self._check_battery()
        return dt

    def _needs_retrieval(self) -> bool:
        eff = self.faults.effects()
        return eff.grounded or not eff.gps_ok or self.battery.level() >= 2

    def _retrieve(self) -> None:
        self._away_grounded_s = 0.0
        self.x, self.y, self.alt = self.home_e, self.home_n, 0.0
        self.text(SEV.MAV_SEVERITY_INFO, "Vehicle retrieved to home")
        self.maybe_start_maintenance()

    def _payload_w(self) -> float:
        return 0.0 if FaultKind.CAMERA_DEAD in self.faults else self.power_params.payload_w

    def _consume(self, dt: float) -> None:
        """Battery draw for dt seconds of flight in the present phase."""
        if dt <= 0.0:
            return
        p = self.power_params
        h = math.hypot(self.vx, self.vy)
        if self.vz > 0.05:
            pm = p.climb_w
        elif h > 0.5:
            pm = p.cruise_w
        elif self.vz < -0.05:
            pm = p.descent_w
        else:
            pm = p.hover_w
        pm *= self.faults.effects().power_factor
        self.battery.draw(pm + self._payload_w() + p.electronics_w, dt)

    def _touchdown(self) -> None:
        """Land complete: disarm (LAND, RTL and AUTO do), then check for charge/service at home."""
        self.landed = True
        self.alt = 0.0
        self.vx = self.vy = self.vz = 0.0
        self.text(SEV.MAV_SEVERITY_INFO, "Land complete")
        if self._mode is CopterMode.AUTO:
            return  # AUTO continues with the next item; it disarms when the mission ends on the ground
        if self.armed:
            self._disarm()
        self.maybe_start_maintenance()

    def _disarm(self) -> None:
        self.armed = False
        self._armed_idle_s = 0.0
        if self.landed:
            self._plan.clear()
            self._plan_done = None

    # ------------------------------------------------------------------ battery / failsafes
    def _check_battery(self) -> None:
        b = self.battery
        if b.soc <= 0.0 and not self.lost:
            self._go_lost("Battery 1 depleted: vehicle lost")
            return
        level = b.level()
        if level <= self.batt_failsafe:
            return
        self.batt_failsafe = level
        used = f"used {b.consumed_mah:.0f} mAh"
        word = "low" if level == 1 else "critical"
        self.text(SEV.MAV_SEVERITY_CRITICAL, f"Battery 1 is {word} {b.voltage_v:.2f}V {used}")
        action = self.ap.batt_fs_low_act if level == 1 else self.ap.batt_fs_crt_act
        if not self.airborne or action == 0 or self.landing() or self._mode is CopterMode.LAND:
            return  # BATT_FS_*_ACT 0: report only; never undo a landing
        if action == 2 and self._mode is not CopterMode.RTL and self._force_mode(CopterMode.RTL):
            return
        if action == 1 or self._mode is not CopterMode.RTL:
            self._force_mode(CopterMode.LAND)  # LAND, or RTL impossible (no position)

    def landing(self) -> bool:
        """Descending in a LAND task now."""
        return bool(self._plan) and isinstance(self._plan[0], Land)

    def _go_lost(self, why: str) -> None:
        self.text(SEV.MAV_SEVERITY_EMERGENCY, why)
        self.lost = True
        self.armed = False
        self.battery.set_idle()
        self._plan.clear()
        self._plan_done = None
        self.falling = self.airborne
        self.charge_left = self.service_left = 0.0

    # ------------------------------------------------------------------ faults
    def _run_schedule(self, t: float) -> None:
        while self._schedule and self._schedule[0].t <= t + EPS:
            sf = self._schedule.pop(0)
            self.inject_fault(sf.fault)
            if sf.duration > 0:
                self._clear_at.append((sf.t + sf.duration, sf.fault.kind))
        if self._clear_at:
            for item in [c for c in self._clear_at if c[0] <= t + EPS]:
                self._clear_at.remove(item)
                if self.faults.remove(item[1]):
                    self.text(SEV.MAV_SEVERITY_INFO, f"{item[1].value} recovered")
                    if item[1] is FaultKind.GPS_LOST:
                        self.gps_failsafe = False  # the EKF failsafe clears once the EKF has GPS again
                        self.gps_lost_t = None
        if self._random is not None and self._random.next_time() <= t:
            for f in self._random.due(t, self.airborne):
                self.inject_fault(f)

    def inject_fault(self, fault: Fault) -> None:
        """Activate a fault now: STATUSTEXT, then its physical effect (e.g. land)."""
        if self.lost or not self.faults.add(fault):
            return
        sev, text = fault_statustext(fault)
        self.text(sev, text)
        self._apply_fault_effects()

    def clear_faults(self) -> None:
        """Remove every fault (what service does)."""
        self.faults.clear()
        self.gps_failsafe = False
        self.gps_lost_t = None

    def _apply_fault_effects(self) -> None:
        eff = self.faults.effects()
        if not self.airborne:
            return
        if eff.must_land and self._mode is not CopterMode.LAND and not self.landing():
            self._force_mode(CopterMode.LAND)
        elif not eff.gps_ok and self._mode in GPS_MODES and not self.gps_failsafe:
            if self.gps_lost_t is None:
                self.gps_lost_t = self.t  # the EKF dead-reckons until its variances grow too large
            if self.t - self.gps_lost_t < self.params.ekf_failsafe_s - EPS:
                return
            self.gps_failsafe = True
            self.text(SEV.MAV_SEVERITY_CRITICAL, "EKF variance")
            if self.params.gps_lost_action == "land":
                self.text(SEV.MAV_SEVERITY_CRITICAL, "EKF Failsafe: changed to LAND Mode")
                self._force_mode(CopterMode.LAND)
            else:
                self.text(SEV.MAV_SEVERITY_CRITICAL, "EKF Failsafe: changed to ALT_HOLD Mode")
                self._force_mode(CopterMode.ALT_HOLD)

    def failsafe_active(self) -> bool:
        """Any failsafe or flight-critical fault: HEARTBEAT system_status CRITICAL.

        A GPS lost on the ground raises none (ArduCopter's EKF failsafe only runs armed); one lost in flight
        latches the EKF failsafe until GPS returns, landed and disarmed included (measured, docs/mock.md).
        """
        eff = self.faults.effects()
        return self.batt_failsafe > 0 or eff.must_land or self.gps_failsafe

    # ------------------------------------------------------------------ maintenance
    def maybe_start_maintenance(self) -> bool:
        """Landed and disarmed at home with low SOC or a fault: start charge and/or service."""
        if self.lost or self.airborne or self.armed or self.in_maintenance or not self.at_home():
            return False
        charge = self.maint.charge != "none" and self.battery.soc < self.maint.charge_below_soc
        service = len(self.faults) > 0
        if not (charge or service):
            return False
        if charge and self.maint.charge == "swap":
            self.text(SEV.MAV_SEVERITY_INFO, f"Battery swap: powering off ({self.maint.charge_s:.0f} s)")
            self.swap_left = max(self.maint.charge_s, EPS)
            self.powered = False
            self.battery.set_idle()
            charge = False
        if charge:
            self.charge_left = max(self.maint.charge_s, EPS)
            self._charge_rate = (1.0 - self.battery.soc) / self.charge_left
            self.battery.charging = True
            self.text(SEV.MAV_SEVERITY_INFO, f"Charging started ({self.maint.charge_s:.0f} s)")
        if service:
            self.service_left = max(self.maint.service_s, EPS)
            self.text(SEV.MAV_SEVERITY_INFO, f"Service started ({self.maint.service_s:.0f} s)")
        return True

    def _swap_step(self, dt: float) -> float:
        """Powered off for a battery swap: nothing but the clock (and service) runs; then boot on a full pack."""
        used = min(dt, self.swap_left)
        self.swap_left -= used
        if self.service_left > 0:
            self.service_left = max(0.0, self.service_left - used)
            if self.service_left <= EPS:
                self.service_left = 0.0
                self.clear_faults()
        if self.swap_left <= EPS:
            self.reboot(full_pack=True)
            self.boot_t = self.t + used  # booted at the end of this step
            self.text(SEV.MAV_SEVERITY_INFO, "Battery swapped: booted on a full pack")
        return used

    def reboot(self, full_pack: bool = False) -> bool:
        """A power cycle (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, or the end of a battery swap); False when armed/lost.

        time_boot_ms restarts, streams return to their boot state, the EKF/GPS wait starts again, the mode is
        the initial one and home is where the vehicle stands; the stored mission survives (it is in storage).
        full_pack: a fresh battery (a swap); a plain reboot keeps the pack as it is.
        """
        if self.armed or self.lost:
            return False  # a lost vehicle (crashed, empty) does not come back
        self.powered = True
        self.swap_left = 0.0
        self.boot_t = self.t
        self.boots += 1
        self._prearm_report_t = -math.inf
        self._mode = parse_mode(self.params.initial_mode)
        self._plan.clear()
        self._plan_done = None
        self.speed_override = None
        self.home_e, self.home_n = self.x, self.y
        self.gps_failsafe = False
        if full_pack:
            self.battery.replace(1.0)
            self.batt_failsafe = 0
        if self.mission_server.count() > self.mission_server.first_seq:
            self.mission_seq = self.mission_server.first_seq
            self.mission_state = M.MISSION_STATE_NOT_STARTED
        self.on_reboot()
        return True

    def _maintenance_step(self, dt: float) -> float:
        """Advance charge/service by up to dt; returns the time used (stops at a completion)."""
        ends = [x for x in (self.charge_left, self.service_left) if x > 0]
        used = min(dt, min(ends))
        self.battery.set_idle()
        if self.charge_left > 0:
            self.battery.soc = min(1.0, self.battery.soc + self._charge_rate * used)
            self.charge_left -= used
            if self.charge_left <= EPS:
                self.charge_left = 0.0
                self.battery.replace(1.0)
                self.battery.charging = False
                self.batt_failsafe = 0
                self.text(SEV.MAV_SEVERITY_INFO, "Charging complete")
        if self.service_left > 0:
            self.service_left -= used
            if self.service_left <= EPS:
                self.service_left = 0.0
                self.clear_faults()
                self.text(SEV.MAV_SEVERITY_INFO, "Service complete")
        if not self.in_maintenance:
            self.text(SEV.MAV_SEVERITY_INFO, "Maintenance complete: ready")
        return used

    # ------------------------------------------------------------------ modes
    def _force_mode(self, mode: CopterMode) -> bool:
        """Failsafe mode change (bypasses the GCS-facing checks except a needed GPS)."""
        if mode in GPS_MODES and not self.faults.effects().gps_ok:
            return False
        self.enter_mode(mode)
        self.text(SEV.MAV_SEVERITY_WARNING, f"Failsafe: mode {mode.name}")
        return True

    def mode_refusal(self, mode: CopterMode) -> str | None:
        """Why a GCS mode change would be refused (ArduPilot-like), or None."""
        eff = self.faults.effects()
        if mode in GPS_MODES and not eff.gps_ok:
            return f"Mode change to {mode.name} failed: need position estimate"
        if self.airborne and eff.must_land and mode is not CopterMode.LAND:
            return f"Mode change to {mode.name} failed: failsafe landing"
        if mode is CopterMode.AUTO:
            if self.mission_server.count() <= self.mission_server.first_seq:
                return "Mode change to AUTO failed: no mission"
            if self.armed and self.landed:
                seq = self._auto_start_seq()
                item = self.mission_server.item(seq)
                if item is None or item.command != M.MAV_CMD_NAV_TAKEOFF:
                    return "Auto: Missing Takeoff Cmd"
        return None

    def set_mode(self, mode: CopterMode) -> tuple[bool, str | None]:
        """A GCS mode change: (accepted, refusal text)."""
        if mode is self._mode:
            if mode in (CopterMode.RTL, CopterMode.LAND) and self.landed:
                self.maybe_start_maintenance()
            return True, None
        why = self.mode_refusal(mode)
        if why:
            return False, why
        self.enter_mode(mode)
        return True, None

    def enter_mode(self, mode: CopterMode) -> None:
        """Switch mode now, without the GCS-facing checks (callers check), and plan what the mode flies."""
        self._mode = mode
        self._plan.clear()
        self._plan_done = None
        self.speed_override = None
        if mode is CopterMode.AUTO:
            self._auto_begin()
        elif mode is CopterMode.RTL:
            self._begin_rtl()
        elif mode is CopterMode.LAND:
            if self.landed:
                if self.armed:
                    self._disarm()
                self.maybe_start_maintenance()
            else:
                self._plan.append(Land())
        if mode is not CopterMode.AUTO and self.mission_state == M.MISSION_STATE_ACTIVE:
            self.mission_state = M.MISSION_STATE_PAUSED

    def _begin_rtl(self) -> None:
        """Plan RTL: climb to rtl_alt if lower, fly home, land (on the ground: disarm at once)."""
        if self.landed:
            if self.armed:
                self._disarm()
            self.maybe_start_maintenance()
            return
        alt = max(self.alt, self.params.rtl_alt)
        if alt > self.alt + EPS:
            self._plan.append(Climb(alt))
        self._plan.append(Goto(self.home_e, self.home_n, alt))
        self._plan.append(Land())

    # ------------------------------------------------------------------ mission execution
    def _home_item(self) -> MissionItem:
        lat, lon, alt = self.home
        return MissionItem(
            0,
            M.MAV_FRAME_GLOBAL,
            M.MAV_CMD_NAV_WAYPOINT,
            1,
            1,
            0.0,
            0.0,
            0.0,
            0.0,
            round(lat * 1e7),
            round(lon * 1e7),
            float(alt),
        )

    def _mission_changed(self, mission_type: int) -> None:
        if mission_type != M.MAV_MISSION_TYPE_MISSION:
            return
        first = self.mission_server.first_seq
        if self.mission_server.count() <= first:
            self.mission_seq = 0
            self.mission_state = M.MISSION_STATE_NO_MISSION
            if self._mode is CopterMode.AUTO:
                self._plan.clear()  # nothing left to fly: hold
                self._plan_done = None
        else:
            self.mission_seq = first
            if self._mode is CopterMode.AUTO and self.airborne:
                self._start_item(first)
            else:
                self.mission_state = M.MISSION_STATE_NOT_STARTED
        self._send_mission_current()

    def _can_clear_mission(self) -> bool:
        return not (self._mode is CopterMode.AUTO and self.mission_state == M.MISSION_STATE_ACTIVE)

    def _auto_start_seq(self) -> int:
        first, last = self.mission_server.first_seq, self.mission_server.count() - 1
        if self.mission_state == M.MISSION_STATE_COMPLETE or not first <= self.mission_seq <= last:
            return first
        return self.mission_seq

    def _auto_begin(self) -> None:
        seq = self._auto_start_seq()
        if self.landed and not self.armed:
            self.mission_seq = seq
            self.mission_state = M.MISSION_STATE_NOT_STARTED
            self._send_mission_current()
            return
        self._start_item(seq)

    def _item_alt(self, item: MissionItem) -> float:
        if item.frame in RELATIVE_FRAMES or item.frame == M.MAV_FRAME_MISSION:
            return float(item.z)
        return float(item.z) - self.home_alt_amsl

    def _item_en(self, item: MissionItem) -> tuple[float, float]:
        if item.x == 0 and item.y == 0:
            return self.x, self.y  # ArduPilot: 0/0 means the present position
        return self.frame.to_local(item.lat, item.lon)

    def _start_item(self, seq: int) -> None:
        """Begin flying item seq; DO/CONDITION items complete at once (MISSION_ITEM_REACHED each)."""
        server = self.mission_server
        for _ in range(server.count() + 1):
            item = server.item(seq)
            if item is None:
                return
            self.mission_seq = seq
            self.mission_state = M.MISSION_STATE_ACTIVE
            self._send_mission_current()
            self._plan.clear()
            cmd = item.command
            if cmd == M.MAV_CMD_NAV_TAKEOFF:
                alt = self._item_alt(item)
                self._plan.append(Climb(alt if alt > 0 else self.params.takeoff_alt))
            elif cmd in (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME):
                e, n = self._item_en(item)
                self._plan.append(Goto(e, n, self._item_alt(item)))
                self._plan.append(Wait(item.param1))
            elif cmd == M.MAV_CMD_NAV_LOITER_UNLIM:
                e, n = self._item_en(item)
                self._plan.append(Goto(e, n, self._item_alt(item)))
                self._plan.append(Hover())
            elif cmd == M.MAV_CMD_NAV_LAND:
                if item.x or item.y:
                    e, n = self._item_en(item)
                    self._plan.append(Goto(e, n, self.alt))
                self._plan.append(Land())
            elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                if not self.landed:
                    self._begin_rtl()
            else:
                if cmd == M.MAV_CMD_DO_CHANGE_SPEED and item.param2 > 0:
                    self.speed_override = float(item.param2)
                if self._finish_item(seq):
                    seq += 1
                    continue
                return
            if self.landed and not self._taking_off():
                # landed with a non-flying item (e.g. LAND reached on the ground): complete it
                if self._finish_item(seq):
                    seq += 1
                    continue
                return
            self._plan_done = lambda s=seq: self._complete_item(s)
            return

    def _finish_item(self, seq: int) -> bool:
        """Report seq reached; True when another item follows (the caller starts it)."""
        self.send(M.MAVLink_mission_item_reached_message(seq))
        if seq >= self.mission_server.count() - 1:
            self._mission_complete()
            return False
        return True

    def _complete_item(self, seq: int) -> None:
        if self._mode is not CopterMode.AUTO or seq != self.mission_seq:
            return
        if self._finish_item(seq):
            self._start_item(seq + 1)

    def _mission_complete(self) -> None:
        self.mission_state = M.MISSION_STATE_COMPLETE
        self._plan.clear()
        self._plan_done = None
        self.text(SEV.MAV_SEVERITY_INFO, "Mission complete")
        self._send_mission_current()
        if self.landed:
            if self.armed:
                self._disarm()
            self.maybe_start_maintenance()

    def set_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: jump to item seq (ArduPilot: 0 means 1)."""
        first, last = self.mission_server.first_seq, self.mission_server.count() - 1
        if seq == 0 and last >= first:
            seq = first
        if not first <= seq <= last:
            return False
        if self._mode is CopterMode.AUTO and self.airborne:
            self._start_item(seq)
        else:
            self.mission_seq = seq
            if self.mission_state in (M.MISSION_STATE_COMPLETE, M.MISSION_STATE_ACTIVE):
                self.mission_state = M.MISSION_STATE_NOT_STARTED
            self._send_mission_current()
        return True

    # ------------------------------------------------------------------ arming
    def prearm_failure(self) -> str | None:
        """The first failing pre-arm check in the present mode, or None.

        Position checks apply only in modes that need a position (ArduCopter: a disarmed copter in LAND
        without GPS passes its pre-arm checks; in GUIDED it fails with "Need Position Estimate", measured).
        """
        why = self.faults.prearm_failure()
        if why:
            return why
        if not self.ready:
            if self._mode in GPS_MODES:
                return "PreArm: Need Position Estimate"
            return "PreArm: AHRS: waiting for home"
        if self._mode in GPS_MODES and not self.faults.effects().gps_ok:
            return "PreArm: Need Position Estimate"
        if self.battery.level() > 0 or self.batt_failsafe > 0:
            return "PreArm: Battery 1 below minimum"
        return None

    def prearm_healthy(self) -> bool:
        """SYS_STATUS PREARM_CHECK health: the checks run only while disarmed; armed, the last result holds."""
        if self.armed:
            return self._prearm_ok_armed
        return self.prearm_failure() is None

    def arm(self, force: bool = False) -> tuple[int, str | None]:
        """COMPONENT_ARM_DISARM(1): (MAV_RESULT, text)."""
        if self.in_maintenance:
            return M.MAV_RESULT_TEMPORARILY_REJECTED, "Arm: vehicle in maintenance"
        if self.armed:
            return M.MAV_RESULT_ACCEPTED, None
        armable = PX4_ARMABLE_MODES if self.ap.autopilot == "px4" else ARMABLE_MODES
        if self._mode not in armable:
            return M.MAV_RESULT_FAILED, "Arm: Mode not armable"
        why = self.prearm_failure()
        if not force and why:
            if why.startswith("PreArm: Need Position") or why.startswith("PreArm: AHRS"):
                why = "Arm: " + why.removeprefix("PreArm: ")  # the arm-time check words it so (measured)
            return M.MAV_RESULT_FAILED, why
        self._prearm_ok_armed = why is None
        self.armed = True
        self._armed_idle_s = 0.0
        self.text(SEV.MAV_SEVERITY_INFO, "Arming motors")
        return M.MAV_RESULT_ACCEPTED, None

    def disarm(self, force: bool = False) -> tuple[int, str | None]:
        """COMPONENT_ARM_DISARM(0): refused in flight unless forced (then the vehicle falls)."""
        if not self.armed:
            return M.MAV_RESULT_ACCEPTED, None
        if self.airborne and not force:
            return M.MAV_RESULT_FAILED, "Disarm: vehicle is flying"
        if self.airborne:
            self._go_lost("Disarmed in flight: vehicle lost")
            return M.MAV_RESULT_ACCEPTED, None
        self._disarm()
        self.text(SEV.MAV_SEVERITY_INFO, "Disarming motors")
        return M.MAV_RESULT_ACCEPTED, None

    def takeoff(self, alt: float) -> tuple[int, str | None]:
        """NAV_TAKEOFF in GUIDED: climb to alt (m above home)."""
        if self.in_maintenance:
            return M.MAV_RESULT_TEMPORARILY_REJECTED, "Takeoff: vehicle in maintenance"
        if self._mode is not CopterMode.GUIDED or not self.armed or self.airborne or self._taking_off():
            return M.MAV_RESULT_FAILED, None
        if not self.faults.effects().gps_ok or self.faults.effects().must_land:
            return M.MAV_RESULT_FAILED, None
        self._plan.clear()
        self._plan.append(Climb(alt if alt > 0 else self.params.takeoff_alt))
        self._plan_done = None
        return M.MAV_RESULT_ACCEPTED, None

    def px4_takeoff(self, alt: float) -> tuple[int, str | None]:
        """PX4 AUTO_TAKEOFF (mode or MAV_CMD_NAV_TAKEOFF): armed on the ground, climb to alt, then hold."""
        if self.in_maintenance:
            return M.MAV_RESULT_TEMPORARILY_REJECTED, "Takeoff: vehicle in maintenance"
        if not self.armed or self.airborne:
            return M.MAV_RESULT_DENIED, "Takeoff denied: arm on the ground first"
        ok, why = self.set_mode(CopterMode.LOITER)
        if not ok or self.faults.effects().must_land:
            return M.MAV_RESULT_FAILED, why
        self._plan.clear()
        self._plan.append(Climb(alt if alt > 0 else self.params.takeoff_alt))
        self._plan_done = None
        return M.MAV_RESULT_ACCEPTED, None

    def guided_goto(self, lat: float, lon: float, alt_rel: float) -> bool:
        """Fly to a point in GUIDED (SET_POSITION_TARGET_GLOBAL_INT, DO_REPOSITION)."""
        if self._mode is not CopterMode.GUIDED or self.landed or not self.armed:
            return False
        e, n = self.frame.to_local(lat, lon)
        self._plan.clear()
        self._plan.append(Goto(e, n, alt_rel))
        self._plan_done = None
        return True
