"""One vehicle's fused state from its parsed telemetry: SOC, range flags, fault index, region, availability.

Clocks. Every `ingest` takes `wall_s`, the station's monotonic clock (seconds), and optionally
`vehicle_s`, the vehicle's own time (time_boot_ms / 1000 of the message, when it has one).
Link loss and the camera timeout use wall time, like QGC's 3.5 s heartbeat timeout: when the
link dies no vehicle time arrives at all, so only the station's clock can measure the silence.
(A station running a sped-up simulation passes its simulated clock as `wall_s`.) Coulomb counting
from current x dt uses vehicle time when known (the last time_boot_ms seen), so link latency and
jitter do not enter the integral; vehicle time going backwards (a reboot) resets the SOC filter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gcs_assign.estimation.faults import TABLE1, Classification, FaultMap
from gcs_assign.estimation.health import HealthMonitor, worse_control, worse_observe
from gcs_assign.estimation.range import range_m, range_model
from gcs_assign.estimation.soc import SocFilter
from gcs_assign.geo import distance_to_polygon
from gcs_assign.mission import Mission, Vehicle
from gcs_assign.telemetry import (
    BatteryStatus,
    EkfStatus,
    ExtendedSysState,
    GlobalPosition,
    GpsRaw,
    Heartbeat,
    Reading,
    SysStatus,
    slot_constructor,
)


@dataclass(frozen=True, slots=True)
class EstimateSnapshot:
    """What the station needs about one vehicle at one instant; `key` holds the event-relevant part."""

    sysid: int
    index: int
    soc: float | None
    range_flags: tuple[int, ...]
    fault_index: int | None
    available: bool
    unavailable_reason: str | None
    region: int | None
    region_inside: bool
    position: tuple[float, float, float] | None
    position_en: tuple[float, float] | None
    mode: str | None
    armed: bool | None
    landed: bool | None
    charging: bool
    camera_ok: bool
    heartbeat_age_s: float | None
    ready: bool
    not_ready: str | None = None  # why a disarmed vehicle may not be armed now (estimation/health.py)
    fault_reasons: tuple[str, ...] = ()  # the health inputs beyond SYS_STATUS that worsened fault_index

    @property
    def key(self) -> tuple[int | None, tuple[int, ...], int | None, bool]:
        """(region, range_flags, fault_index, available): a change here is a decision event."""
        return self.region, self.range_flags, self.fault_index, self.available


_new_snapshot = slot_constructor(EstimateSnapshot)  # the same dataclass, built by setting its slots directly


class VehicleEstimate:
    """Fused estimate for one sysid of a mission; feed it readings, ask it for a snapshot."""

    def __init__(
        self,
        mission: Mission,
        sysid: int,
        fault_map: FaultMap | None = None,
        *,
        flag_hysteresis_m: float = 25.0,
        region_hysteresis_m: float = 5.0,
        soc_filter: SocFilter | None = None,
    ) -> None:
        self.mission = mission
        self.vehicle: Vehicle = mission.vehicle(sysid)
        self.sysid = sysid
        self.fault_map = fault_map or mission.faults
        self.flag_hysteresis_m = flag_hysteresis_m
        self.region_hysteresis_m = region_hysteresis_m
        v = self.vehicle
        self.soc_filter = soc_filter or SocFilter(v.capacity_mah, v.cells, v.internal_resistance_ohm)
        self._range = range_model(mission, v)
        self._unavail_states = mission.link.unavailable_state_values
        self.hb_timeout = mission.link.heartbeat_timeout_s
        self.cam_timeout = mission.link.camera_timeout_s
        # heartbeat / mode
        self.first_heartbeat_wall: float | None = None
        self.last_heartbeat_wall: float | None = None
        self.system_status: int | None = None
        self.mode: str | None = None
        self.custom_mode: int | None = None
        self.armed: bool | None = None
        self._on_ground: bool | None = None
        # camera
        self.camera_last_wall: float | None = None
        self.camera_status: int | None = None
        # faults
        self.classification: Classification | None = None
        self._masks: tuple | None = None  # (fault_map, masks...) that `classification` was made from
        # battery
        self.charging = False
        # position
        self.position: tuple[float, float, float] | None = None
        self.position_en: tuple[float, float] | None = None
        self._region: int | None = None
        self._region_inside = False
        # clocks
        self.vehicle_time_s: float | None = None
        self._soc_clock: str | None = None
        # flags (with hysteresis) and change detection
        self._flags: tuple[int, ...] | None = None
        self._flags_inputs: tuple[float, float, float, bool] | None = None
        # (r, east, north, airborne, hysteresis, margin) of the last full flag computation (see range_flags)
        self._flags_margin: tuple[float, float, float, bool, float, float] | None = None
        self._range_soc: float | None = None  # the SOC that _range_r (eq. 7 range, metres) was computed for
        self._range_r = 0.0
        self._last_key: tuple | None = None
        # health beyond SYS_STATUS (GPS fix, EKF, PREARM_CHECK, PreArm text, failsafe) and readiness to arm
        self.health = HealthMonitor()
        # counters
        self.readings = 0
        self.issues = 0
        self.foreign = 0

    # ------------------------------------------------------------------ ingest

    def ingest(self, reading: Reading | None, wall_s: float, vehicle_s: float | None = None) -> None:
        """Feed one parsed reading of this vehicle received at station time wall_s (None / other sysids ignored)."""
        if reading is None:
            return
        if reading.sysid is not None and reading.sysid != self.sysid:
            self.foreign += 1
            return
        self.readings += 1
        self.issues += len(reading.issues)
        if vehicle_s is not None and math.isfinite(vehicle_s):
            self._vehicle_clock(vehicle_s)
        if isinstance(reading, GlobalPosition):  # the most frequent reading first (the types are disjoint)
            self._position(reading)
        elif isinstance(reading, Heartbeat):
            self._heartbeat(reading, wall_s)
        elif isinstance(reading, SysStatus):
            self._sys_status(reading, wall_s)
        elif isinstance(reading, BatteryStatus):
            self._battery(reading, wall_s)
        elif isinstance(reading, ExtendedSysState) and reading.on_ground is not None:
            self._on_ground = reading.on_ground
        elif isinstance(reading, GpsRaw):
            self.health.gps(reading)
        elif isinstance(reading, EkfStatus):
            self.health.ekf(reading)

    def _vehicle_clock(self, t: float) -> None:
        if self.vehicle_time_s is not None and t < self.vehicle_time_s - 1.0:
            self.soc_filter.reset()  # the vehicle rebooted: possibly a fresh battery
            self._soc_clock = None
            self.health.reset()
        self.vehicle_time_s = t

    def _soc_time(self, wall_s: float) -> float:
        clock = "vehicle" if self.vehicle_time_s is not None else "wall"
        if self._soc_clock is not None and clock != self._soc_clock:
            self.soc_filter.rebase_time()
        self._soc_clock = clock
        return self.vehicle_time_s if self.vehicle_time_s is not None else wall_s

    def _heartbeat(self, hb: Heartbeat, wall_s: float) -> None:
        if hb.kind == "camera":
            if self.is_camera(hb.compid, hb.mav_type):
                self.camera_last_wall = wall_s
                self.camera_status = hb.system_status
            return
        if hb.kind != "autopilot":
            return
        if self.first_heartbeat_wall is None:
            self.first_heartbeat_wall = wall_s
        self.last_heartbeat_wall = wall_s
        self.system_status = hb.system_status
        self.health.heartbeat_status(hb.system_status)
        self.custom_mode = hb.custom_mode
        self.mode = hb.mode
        if hb.armed is not None:
            self.armed = hb.armed

    def _sys_status(self, s: SysStatus, wall_s: float) -> None:
        if s.masks_valid:
            masks = (self.fault_map, s.present, s.enabled, s.health, s.present_ext, s.enabled_ext, s.health_ext)
            key = self._masks
            # a pure function of the (immutable) map and the masks: reuse it while both are unchanged
            if key is None or key[0] is not masks[0] or key[1:] != masks[1:]:
                self.classification = self.fault_map.classify_bits(*masks[1:])  # type: ignore[arg-type]
                self._masks = masks
            self.health.sys_status(s)
        self.soc_filter.update_sys_status(s, self._soc_time(wall_s))

    def _battery(self, b: BatteryStatus, wall_s: float) -> None:
        self.soc_filter.update_battery_status(b, self._soc_time(wall_s))
        if self.soc_filter.battery_id is None or b.battery_id in (None, self.soc_filter.battery_id):
            self.charging = b.charging

    def _position(self, p: GlobalPosition) -> None:
        if p.time_boot_s is not None:
            self._vehicle_clock(p.time_boot_s)
        if p.lat is None or p.lon is None:
            return
        alt = p.relative_alt_m if p.relative_alt_m is not None else 0.0
        self.position = (p.lat, p.lon, alt)
        e, n = self.mission.frame.to_en(p.lat, p.lon)
        self.position_en = (e, n)
        self._update_region(e, n)

    def _update_region(self, e: float, n: float) -> None:
        rid, inside = self.mission.region_of(e, n)
        cur = self._region
        # keep the current region while within region_hysteresis_m of it (GPS noise at a border)
        if (
            cur is not None
            and rid != cur
            and distance_to_polygon((e, n), self.mission.region(cur).polygon) <= self.region_hysteresis_m
        ):
            self._region_inside = inside
            return
        self._region, self._region_inside = rid, inside

    # ------------------------------------------------------------------ derived state

    @property
    def soc(self) -> float | None:
        """Filtered SOC 0..1 (None until a battery measurement arrives)."""
        return self.soc_filter.soc

    @property
    def region(self) -> int | None:
        """Region 1..q of the last position (nearest region if outside all); None before a fix."""
        return self._region

    @property
    def landed(self) -> bool | None:
        """EXTENDED_SYS_STATE on-ground if the vehicle sends it, else not armed; None if unknown."""
        if self._on_ground is not None:
            return self._on_ground
        return None if self.armed is None else not self.armed

    def heartbeat_age(self, now_wall: float) -> float | None:
        """Seconds since the last autopilot heartbeat, None if never heard."""
        return None if self.last_heartbeat_wall is None else max(0.0, now_wall - self.last_heartbeat_wall)

    def link_lost(self, now_wall: float) -> bool:
        """True if no autopilot heartbeat for more than the heartbeat timeout (or never)."""
        age = self.heartbeat_age(now_wall)
        return age is None or age > self.hb_timeout

    def is_camera(self, compid: int | None, mav_type: int | None) -> bool:
        """True if a camera heartbeat is this vehicle's payload: its declared compid, else the [faults] map's."""
        v = self.vehicle
        if not v.camera_declared:
            return self.fault_map.is_camera(compid, mav_type)
        return v.camera is not None and compid == v.camera

    def camera_ok(self, now_wall: float) -> bool:
        """Camera heartbeat fresh and not CRITICAL/EMERGENCY. A vehicle never sent to service for a component it
        never had: declared without one (camera = "none"), always True; not declared and never heard, True too
        (`camera_never_heard` tells); a declared compid never heard fails after camera_timeout_s of grace."""
        v = self.vehicle
        if v.camera is None and v.camera_declared:
            return True
        if self.camera_last_wall is None:
            if self.first_heartbeat_wall is None or not v.camera_declared:
                return True
            return now_wall - self.first_heartbeat_wall <= self.cam_timeout
        if now_wall - self.camera_last_wall > self.cam_timeout:
            return False
        return not self.fault_map.camera_failed_state(self.camera_status)

    def camera_never_heard(self, now_wall: float) -> bool:
        """True when a camera is expected by default (not declared) but none spoke within camera_timeout_s."""
        first = self.first_heartbeat_wall
        return (
            not self.vehicle.camera_declared
            and self.camera_last_wall is None
            and first is not None
            and now_wall - first > self.cam_timeout
        )

    def fault_index(self, now_wall: float) -> int | None:
        """Fault index 1..18 from the last SYS_STATUS and the camera; None before any SYS_STATUS."""
        if self.classification is None:
            return None
        return self._index(self.classification, self.camera_ok(now_wall))[0]

    def _index(self, cls: Classification, camera_ok: bool) -> tuple[int, tuple[str, ...]]:
        """Table 1 row from SYS_STATUS's axes worsened by the health inputs, +9 with a failed camera."""
        d = self.health.degradation(self.armed)
        if not d.reasons:
            return cls.index(camera_ok), ()
        c = worse_control(cls.controllability, d.controllability)
        o = worse_observe(cls.observability, d.observability)
        return TABLE1[(c, o)] + (0 if camera_ok else 9), d.reasons

    def not_ready(self, now_wall: float) -> str | None:
        """Why the vehicle may not be armed now (PreArm text, GPS fix, EKF), None if ready or already armed."""
        return self.health.not_ready(now_wall, self.armed)

    def unavailable_reason(self, now_wall: float) -> str | None:
        """Why the vehicle is unavailable (no heartbeat, link lost, charging, MAV_STATE), or None."""
        if self.last_heartbeat_wall is None:
            return "no heartbeat"
        if self.link_lost(now_wall):
            return "link lost"
        if self.charging:
            return "charging"
        if self.system_status is not None and self.system_status in self._unavail_states:
            return f"system_status {self.system_status}"
        return None

    def available(self, now_wall: float) -> bool:
        """Heartbeat fresh, not charging, not in an unavailable system_status."""
        return self.unavailable_reason(now_wall) is None

    def range_flags(self) -> tuple[int, ...]:
        """Eq. 8 flags per goal with hysteresis: 0 -> 1 only once r >= d + flag_hysteresis_m.

        The flags are re-evaluated once SOC or position moved beyond a small threshold. The evaluation is exact
        but skips the route distances while no flag can change: each d_j moves by at most the distance the
        vehicle moved (a minimum of 1-Lipschitz functions of the position), so while |r - r0| + |p - p0| stays
        below the smallest margin left at the last full evaluation (r0 - d_j for a set flag, d_j + hysteresis -
        r0 for a clear one, less 1e-6 m for rounding), every flag keeps its value."""
        soc, pos = self.soc, self.position_en
        k = self.mission.k
        if soc is None or pos is None:
            self._flags, self._flags_inputs, self._flags_margin = (0,) * k, None, None
            return self._flags
        airborne = self.landed is False
        inputs = (soc, pos[0], pos[1], airborne)
        prev = self._flags if self._flags is not None and self._flags_inputs is not None else None
        if prev is not None:
            s0, e0, n0, a0 = self._flags_inputs  # type: ignore[misc]
            if a0 == airborne and abs(s0 - soc) < 5e-5 and abs(e0 - pos[0]) < 1.0 and abs(n0 - pos[1]) < 1.0:
                return prev
        if soc != self._range_soc:  # eq. 5-7 for this SOC (it changes with the battery readings only)
            self._range_soc, self._range_r = soc, range_m(soc, self.vehicle)
        r = self._range_r
        hysteresis = self.flag_hysteresis_m
        mg = self._flags_margin
        if (
            prev is not None
            and mg is not None
            and mg[3] == airborne
            and mg[4] == hysteresis
            and abs(r - mg[0]) + math.hypot(pos[0] - mg[1], pos[1] - mg[2]) < mg[5]
        ):
            self._flags_inputs = inputs  # re-evaluated: the same flags
            return prev
        ds = self._range.distances_m(pos, airborne)
        out = []
        margin = math.inf
        for j, d in enumerate(ds):
            need = d if prev is None or prev[j] == 1 else d + hysteresis
            flag = 1 if r >= need else 0
            out.append(flag)
            left = r - d if flag else d + hysteresis - r  # what the next evaluation compares (prev = this flag)
            if left < margin:
                margin = left
        self._flags, self._flags_inputs = tuple(out), inputs
        self._flags_margin = (r, pos[0], pos[1], airborne, hysteresis, margin - 1e-6)
        return self._flags

    def ready(self) -> bool:
        """True once heartbeat, SYS_STATUS, a SOC and a position have all been received."""
        return (
            self.last_heartbeat_wall is not None
            and self.classification is not None
            and self.soc is not None
            and self.position_en is not None
        )

    def snapshot(self, now_wall: float) -> EstimateSnapshot:
        """The current estimate at station time now_wall."""
        reason = self.unavailable_reason(now_wall)
        camera_ok = self.camera_ok(now_wall)
        cls = self.classification
        soc = self.soc
        position_en = self.position_en
        last_hb = self.last_heartbeat_wall
        index, reasons = (None, ()) if cls is None else self._index(cls, camera_ok)
        # EstimateSnapshot(sysid, index, soc, range_flags, fault_index, available, unavailable_reason, region,
        #   region_inside, position, position_en, mode, armed, landed, charging, camera_ok, heartbeat_age_s, ready)
        return _new_snapshot(
            self.sysid,
            self.vehicle.index,
            soc,
            self.range_flags(),
            index,
            reason is None,
            reason,
            self._region,
            self._region_inside,
            self.position,
            position_en,
            self.mode,
            self.armed,
            self.landed,
            self.charging,
            camera_ok,
            None if last_hb is None else max(0.0, now_wall - last_hb),
            last_hb is not None and cls is not None and soc is not None and position_en is not None,
            self.health.not_ready(now_wall, self.armed),
            reasons,
        )

    def changed(self, now_wall: float) -> bool:
        """True if (region, range_flags, fault_index, available) differs from the previous call's."""
        key = self.snapshot(now_wall).key
        if key != self._last_key:
            self._last_key = key
            return True
        return False
