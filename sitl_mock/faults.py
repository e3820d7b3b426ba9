"""Physical faults, their effects on flight, and how they show in SYS_STATUS sensor bits and STATUSTEXT."""

from __future__ import annotations

import math
import random
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from enum import StrEnum

from sitl_mock.mav import mavlink

S = mavlink  # short alias for the MAV_SYS_STATUS_* constants


class FaultKind(StrEnum):
    """The physical fault kinds a scenario can inject."""

    MOTOR_DEGRADED = "motor_degraded"
    MOTOR_FAILED = "motor_failed"
    GPS_LOST = "gps_lost"
    COMPASS_FAILED = "compass_failed"
    GYRO_FAILED = "gyro_failed"
    ACCEL_FAILED = "accel_failed"
    CAMERA_DEAD = "camera_dead"


#: Kinds for which `redundant` is meaningful (a second unit exists that can take over).
REDUNDANT_KINDS = frozenset({FaultKind.COMPASS_FAILED, FaultKind.GYRO_FAILED, FaultKind.ACCEL_FAILED})
CAMERA_HEARTBEAT_MODES = ("critical", "stop")


@dataclass(frozen=True)
class Fault:
    """One active fault; `redundant` = a backup unit took over; `camera` = dead camera's heartbeat style."""

    kind: FaultKind
    redundant: bool = False
    camera: str = "critical"

    def __post_init__(self) -> None:
        if self.camera not in CAMERA_HEARTBEAT_MODES:
            raise ValueError(f"camera must be one of {CAMERA_HEARTBEAT_MODES}, not {self.camera!r}")


#: Sensors present, enabled and healthy on an undamaged vehicle (two IMUs, two compasses, no RC receiver).
BASE_SENSORS = (
    S.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | S.MAV_SYS_STATUS_SENSOR_3D_MAG
    | S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | S.MAV_SYS_STATUS_SENSOR_GPS
    | S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | S.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | S.MAV_SYS_STATUS_SENSOR_PROPULSION
    | S.MAV_SYS_STATUS_SENSOR_3D_GYRO2
    | S.MAV_SYS_STATUS_SENSOR_3D_ACCEL2
    | S.MAV_SYS_STATUS_SENSOR_3D_MAG2
    | S.MAV_SYS_STATUS_AHRS
    | S.MAV_SYS_STATUS_LOGGING
    | S.MAV_SYS_STATUS_SENSOR_BATTERY
    | S.MAV_SYS_STATUS_PREARM_CHECK
)


def unhealthy_bits(fault: Fault) -> int:
    """The SYS_STATUS health bits one fault clears (present and enabled stay set)."""
    k = fault.kind
    if k is FaultKind.MOTOR_DEGRADED:
        return S.MAV_SYS_STATUS_SENSOR_PROPULSION  # degraded motor/ESC/propeller; outputs still work
    if k is FaultKind.MOTOR_FAILED:
        return (
            S.MAV_SYS_STATUS_SENSOR_PROPULSION
            | S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            | S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | S.MAV_SYS_STATUS_SENSOR_YAW_POSITION
        )
    if k is FaultKind.GPS_LOST:
        # real ArduCopter (SIM_GPS1_ENABLE 0, measured): GPS stays present, enabled and healthy in SYS_STATUS;
        # the loss shows as GPS_RAW_INT.fix_type 1, EKF_STATUS_REPORT flags and the EKF failsafe
        return 0
    if k is FaultKind.COMPASS_FAILED:
        if fault.redundant:
            return S.MAV_SYS_STATUS_SENSOR_3D_MAG
        return S.MAV_SYS_STATUS_SENSOR_3D_MAG | S.MAV_SYS_STATUS_SENSOR_3D_MAG2 | S.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    if k is FaultKind.GYRO_FAILED:
        if fault.redundant:
            return S.MAV_SYS_STATUS_SENSOR_3D_GYRO
        return (
            S.MAV_SYS_STATUS_SENSOR_3D_GYRO
            | S.MAV_SYS_STATUS_SENSOR_3D_GYRO2
            | S.MAV_SYS_STATUS_AHRS
            | S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
        )
    if k is FaultKind.ACCEL_FAILED:
        if fault.redundant:
            return S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        return (
            S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | S.MAV_SYS_STATUS_SENSOR_3D_ACCEL2
            | S.MAV_SYS_STATUS_AHRS
            | S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
        )
    return 0  # camera_dead: no SYS_STATUS bit; shown by the camera component's heartbeat


@dataclass(frozen=True)
class Effects:
    """What the active faults do to the vehicle."""

    grounded: bool = False  # arming refused (PreArm fails) until serviced
    must_land: bool = False  # lands at once when airborne (failsafe), CRITICAL while active
    gps_ok: bool = True  # position-needing modes allowed
    power_factor: float = 1.0  # multiplies the motor power p_m
    speed_factor: float = 1.0  # multiplies the horizontal speed
    camera: str = "ok"  # "ok", "critical" (heartbeat with MAV_STATE_CRITICAL) or "stop" (no heartbeat)


class FaultSet:
    """Active faults by kind; injecting a kind twice keeps the worse (non-redundant) one."""

    def __init__(self, faults: Iterable[Fault] = ()) -> None:
        self._by_kind: dict[FaultKind, Fault] = {}
        for f in faults:
            self.add(f)

    def add(self, fault: Fault) -> bool:
        """Activate a fault; True when it changed the set."""
        old = self._by_kind.get(fault.kind)
        if old is not None:
            if fault.kind in REDUNDANT_KINDS and old.redundant and not fault.redundant:
                self._by_kind[fault.kind] = fault  # the backup unit failed as well
                return True
            if fault.kind is FaultKind.CAMERA_DEAD and old.camera != fault.camera:
                self._by_kind[fault.kind] = fault
                return True
            if fault.kind in REDUNDANT_KINDS and old.redundant and fault.redundant:
                self._by_kind[fault.kind] = Fault(fault.kind, redundant=False)  # second unit lost too
                return True
            return False
        self._by_kind[fault.kind] = fault
        return True

    def remove(self, kind: FaultKind) -> bool:
        """Clear one fault kind; True when it was active."""
        return self._by_kind.pop(kind, None) is not None

    def clear(self) -> None:
        """Service: clear all faults."""
        self._by_kind.clear()

    def __contains__(self, kind: object) -> bool:
        return kind in self._by_kind

    def __iter__(self):
        return iter(list(self._by_kind.values()))

    def __len__(self) -> int:
        return len(self._by_kind)

    def get(self, kind: FaultKind) -> Fault | None:
        """The active fault of a kind, if any."""
        return self._by_kind.get(kind)

    def effects(self) -> Effects:
        """The combined physical effects of all active faults."""
        grounded = must_land = False
        gps_ok = True
        power = speed = 1.0
        camera = "ok"
        for f in self._by_kind.values():
            k = f.kind
            if k is FaultKind.MOTOR_DEGRADED:
                power *= 1.3
                speed *= 0.8
            elif k is FaultKind.MOTOR_FAILED:
                grounded = must_land = True
            elif k is FaultKind.GPS_LOST:
                gps_ok = False  # arming in position modes is refused by the vehicle's GPS check
            elif k in REDUNDANT_KINDS:
                grounded = True  # ArduPilot's PreArm refuses any unhealthy IMU/compass
                if not f.redundant:
                    must_land = True
            elif k is FaultKind.CAMERA_DEAD:
                camera = f.camera
        return Effects(grounded, must_land, gps_ok, power, speed, camera)

    def prearm_failure(self) -> str | None:
        """The PreArm message for the first grounding fault, or None."""
        texts = {
            FaultKind.MOTOR_FAILED: "PreArm: Motor failure detected",
            FaultKind.COMPASS_FAILED: "PreArm: Compass not healthy",
            FaultKind.GYRO_FAILED: "PreArm: Gyros not healthy",
            FaultKind.ACCEL_FAILED: "PreArm: Accels not healthy",
        }
        for kind, text in texts.items():
            if kind in self._by_kind:
                return text
        return None

    def sensor_bits(self, *, armed: bool, battery_failsafe: bool, prearm_ok: bool) -> tuple[int, int, int]:
        """(present, enabled, health) for SYS_STATUS.onboard_control_sensors_*."""
        present = BASE_SENSORS
        enabled = BASE_SENSORS  # PREARM_CHECK stays enabled when armed (measured); its health then holds
        health = BASE_SENSORS
        for f in self._by_kind.values():
            health &= ~unhealthy_bits(f)
        if battery_failsafe:
            health &= ~S.MAV_SYS_STATUS_SENSOR_BATTERY
        if not prearm_ok:
            health &= ~S.MAV_SYS_STATUS_PREARM_CHECK
        return present, enabled, health


def fault_statustext(fault: Fault) -> tuple[int, str]:
    """(MAV_SEVERITY, text) announced when a fault occurs."""
    crit, warn = mavlink.MAV_SEVERITY_CRITICAL, mavlink.MAV_SEVERITY_WARNING
    k = fault.kind
    if k is FaultKind.MOTOR_DEGRADED:
        return warn, "Potential thrust loss: motor degraded"
    if k is FaultKind.MOTOR_FAILED:
        return crit, "Motor failure: landing"
    if k is FaultKind.GPS_LOST:
        return crit, "GPS 1: lost fix"
    unit = {
        FaultKind.COMPASS_FAILED: ("Compass", "compasses"),
        FaultKind.GYRO_FAILED: ("Gyro", "gyros"),
        FaultKind.ACCEL_FAILED: ("Accel", "accels"),
    }
    if k in unit:
        one, many = unit[k]
        if fault.redundant:
            return warn, f"{one} 1 failed, using {one} 2"
        return crit, f"All {many} failed: EKF failsafe"
    return crit, "Camera failure"


@dataclass(frozen=True)
class RandomFaultRates:
    """Random fault occurrence rates per simulated hour, per kind (Poisson)."""

    rates_per_hour: Mapping[FaultKind, float]
    redundant: bool = True  # redundant flag for IMU/compass faults drawn at random
    airborne_only: bool = True


class RandomFaults:
    """Seeded Poisson fault arrivals for one vehicle, on simulated time."""

    def __init__(self, rates: RandomFaultRates, rng: random.Random) -> None:
        self.rates = rates
        self.rng = rng
        self._next: dict[FaultKind, float] = {}
        for kind, rate in sorted(rates.rates_per_hour.items()):
            if rate > 0.0:
                self._next[kind] = self._draw(rate, 0.0)

    def _draw(self, rate_per_hour: float, t: float) -> float:
        return t + self.rng.expovariate(rate_per_hour / 3600.0)

    def due(self, t: float, airborne: bool) -> list[Fault]:
        """Faults whose arrival time has passed by sim time t (re-armed for the next arrival)."""
        out: list[Fault] = []
        for kind, when in list(self._next.items()):
            if when <= t:
                self._next[kind] = self._draw(self.rates.rates_per_hour[kind], t)
                if self.rates.airborne_only and not airborne:
                    continue
                out.append(Fault(kind, redundant=self.rates.redundant and kind in REDUNDANT_KINDS))
        return out

    def next_time(self) -> float:
        """Sim time of the next arrival (inf when none)."""
        return min(self._next.values(), default=math.inf)
