"""What the autopilot says about its own health beyond SYS_STATUS's sensor bits, and whether it is ready to arm.

Real ArduCopter shows GPS loss, EKF trouble and its failsafes in HEARTBEAT.system_status, GPS_RAW_INT.fix_type,
EKF_STATUS_REPORT and the SYS_STATUS PREARM_CHECK bit while the GPS sensor bits stay healthy (../shared/sitl/
README.md). `HealthMonitor` keeps those inputs for one vehicle and gives:

* `degradation()`: the Table 1 axes (controllability, observability) these inputs force at least, with the reasons
  (the mapping and why is in docs/mavlink.md, "Station fault mapping");
* `not_ready(now)`: why the vehicle may not be armed now ("PreArm: Need Position Estimate", "no 3D GPS fix", ...),
  or None. Only a disarmed vehicle is judged: a flying one passed its checks and ArduPilot stops them once armed.

An input never received says nothing (a vehicle without EKF_STATUS_REPORT, such as PX4, is not held back by it).
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as _apm

from gcs_assign.estimation.faults import (
    CONTROL_LEVELS,
    CONTROLLABLE,
    DETECTABLE,
    OBSERVABLE,
    OBSERVE_LEVELS,
    STABILIZABLE,
    UNDETECTABLE,
    UNSTABILIZABLE,
)
from gcs_assign.telemetry import EkfStatus, GpsRaw, SysStatus

PREARM_BIT = _apm.MAV_SYS_STATUS_PREARM_CHECK
GPS_FIX_3D = _apm.GPS_FIX_TYPE_3D_FIX
EKF_ATTITUDE = _apm.EKF_ATTITUDE
EKF_VELOCITY_HORIZ = _apm.EKF_VELOCITY_HORIZ
EKF_POS_HORIZ_ABS = _apm.EKF_POS_HORIZ_ABS
EKF_PRED_POS_HORIZ_ABS = _apm.EKF_PRED_POS_HORIZ_ABS
EKF_CONST_POS_MODE = _apm.EKF_CONST_POS_MODE
EKF_UNINITIALIZED = _apm.EKF_UNINITIALIZED
EKF_VARIANCE_LIMIT = 0.8  # ArduCopter's FS_EKF_THRESH default: two variances above it are an EKF failsafe
PREARM_TEXT_HOLD_S = 15.0  # a "PreArm:" STATUSTEXT blocks arming this long unless the PREARM_CHECK bit is healthy
MAV_STATE_CRITICAL = _apm.MAV_STATE_CRITICAL
MAV_STATE_EMERGENCY = _apm.MAV_STATE_EMERGENCY


@dataclass(frozen=True, slots=True)
class Degradation:
    """The least-bad Table 1 axes the non-SYS_STATUS inputs allow, and why (empty when they say nothing)."""

    controllability: str = CONTROLLABLE
    observability: str = OBSERVABLE
    reasons: tuple[str, ...] = ()


def worse_control(a: str, b: str) -> str:
    """The worse of two controllability levels."""
    return a if CONTROL_LEVELS.index(a) >= CONTROL_LEVELS.index(b) else b


def worse_observe(a: str, b: str) -> str:
    """The worse of two observability levels."""
    return a if OBSERVE_LEVELS.index(a) >= OBSERVE_LEVELS.index(b) else b


class HealthMonitor:
    """One vehicle's GPS fix, EKF report, PREARM_CHECK bit, "PreArm:" text, system_status and failsafe mode."""

    def __init__(self, prearm_text_hold_s: float = PREARM_TEXT_HOLD_S) -> None:
        self.prearm_text_hold_s = prearm_text_hold_s
        self.fix_type: int | None = None
        self.had_fix = False  # a 3D fix since boot: a fix lost after it is a fault, before it only "not ready"
        self.ekf_flags: int | None = None
        self.ekf_variances: tuple[float | None, ...] = ()
        self.prearm_ok: bool | None = None  # None: the vehicle does not report the PREARM_CHECK bit
        self.prearm_text: str | None = None
        self.prearm_text_at: float | None = None
        self.system_status: int | None = None
        self.failsafe_mode: str | None = None  # a failsafe mode the vehicle entered by itself (set by the station)

    def reset(self) -> None:
        """The vehicle rebooted: forget what its previous boot reported."""
        self.__init__(self.prearm_text_hold_s)  # type: ignore[misc]

    # ------------------------------------------------------------------ inputs

    def gps(self, g: GpsRaw) -> None:
        """GPS_RAW_INT."""
        if g.fix_type is not None:
            self.fix_type = g.fix_type
            if g.fix_type >= GPS_FIX_3D:
                self.had_fix = True

    def ekf(self, e: EkfStatus) -> None:
        """EKF_STATUS_REPORT."""
        if e.flags is not None:
            self.ekf_flags = e.flags
        self.ekf_variances = (e.velocity_variance, e.pos_horiz_variance, e.compass_variance)

    def sys_status(self, s: SysStatus) -> None:
        """SYS_STATUS: the PREARM_CHECK bit (ArduPilot: enabled only while disarmed)."""
        if not s.masks_valid:
            return
        assert s.present is not None and s.enabled is not None and s.health is not None
        if s.present & PREARM_BIT and s.enabled & PREARM_BIT:
            self.prearm_ok = bool(s.health & PREARM_BIT)
            if self.prearm_ok:
                self.prearm_text = None  # the checks pass now: an earlier complaint is stale
        else:
            self.prearm_ok = None

    def statustext(self, text: str, now: float) -> None:
        """A STATUSTEXT: "PreArm: ..." and "Arm: ..." complaints are kept as the not-ready reason."""
        t = text.strip()
        if t.startswith("PreArm:") or t.startswith("Arm:"):
            self.prearm_text, self.prearm_text_at = t, now

    def heartbeat_status(self, system_status: int | None) -> None:
        """HEARTBEAT.system_status of the autopilot."""
        self.system_status = system_status

    # ------------------------------------------------------------------ derived

    def ekf_bad_variances(self) -> int:
        """How many of the velocity, horizontal-position and compass variances exceed the EKF limit."""
        return sum(1 for v in self.ekf_variances if v is not None and v > EKF_VARIANCE_LIMIT)

    def degradation(self, armed: bool | None) -> Degradation:
        """Table 1 axes forced by system_status, a self-chosen failsafe, GPS fix and EKF (docs/mavlink.md)."""
        c, o = CONTROLLABLE, OBSERVABLE
        why: list[str] = []
        if self.system_status == MAV_STATE_EMERGENCY:
            c = worse_control(c, UNSTABILIZABLE)
            why.append("system_status EMERGENCY")
        elif self.system_status == MAV_STATE_CRITICAL:
            c = worse_control(c, STABILIZABLE)
            why.append("system_status CRITICAL")
        if self.failsafe_mode is not None:
            c = worse_control(c, STABILIZABLE)
            why.append(f"failsafe {self.failsafe_mode}")
        if self.fix_type is not None and self.fix_type < GPS_FIX_3D and (self.had_fix or armed):
            o = worse_observe(o, DETECTABLE)
            why.append(f"GPS fix lost (fix_type {self.fix_type})")
        flags = self.ekf_flags
        if flags is not None and flags and not flags & EKF_UNINITIALIZED:
            if not flags & EKF_ATTITUDE:
                o = worse_observe(o, UNDETECTABLE)
                why.append("EKF attitude lost")
            elif armed and (flags & EKF_CONST_POS_MODE or not flags & EKF_POS_HORIZ_ABS):
                o = worse_observe(o, DETECTABLE)
                why.append("EKF position lost")
        if self.ekf_bad_variances() >= 2:
            o = worse_observe(o, DETECTABLE)
            why.append("EKF variances over limit")
        return Degradation(c, o, tuple(why))

    def not_ready(self, now: float, armed: bool | None) -> str | None:
        """Why a disarmed vehicle may not be armed now, or None (also None when armed: it flies already)."""
        if armed:
            return None
        text_fresh = (
            self.prearm_text is not None
            and self.prearm_text_at is not None
            and now - self.prearm_text_at <= self.prearm_text_hold_s
        )
        if self.prearm_ok is False:
            return self.prearm_text if self.prearm_text is not None else "pre-arm checks failing"
        if self.fix_type is not None and self.fix_type < GPS_FIX_3D:
            return f"no 3D GPS fix (fix_type {self.fix_type})"
        flags = self.ekf_flags
        if flags is not None:
            if flags & EKF_UNINITIALIZED or not flags & EKF_ATTITUDE:
                return "EKF not initialised"
            if not flags & (EKF_POS_HORIZ_ABS | EKF_PRED_POS_HORIZ_ABS) or flags & EKF_CONST_POS_MODE:
                return "EKF has no position estimate"
        if self.ekf_bad_variances() >= 2:
            return "EKF variances over limit"
        if text_fresh and self.prearm_ok is None:
            return self.prearm_text
        return None
