"""HealthMonitor: the fault-index axes beyond SYS_STATUS and readiness to arm."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs_assign.estimation.faults import CONTROLLABLE, DETECTABLE, OBSERVABLE, STABILIZABLE, UNDETECTABLE
from gcs_assign.estimation.health import HealthMonitor
from gcs_assign.telemetry import EkfStatus, GpsRaw, SysStatus

GOOD = mavlink.EKF_ATTITUDE | mavlink.EKF_VELOCITY_HORIZ | mavlink.EKF_POS_HORIZ_ABS | mavlink.EKF_PRED_POS_HORIZ_ABS
PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK


def _ss(prearm_healthy: bool, enabled: bool = True) -> SysStatus:
    return SysStatus(1, 1, PREARM, PREARM if enabled else 0, PREARM if prearm_healthy else 0, 0, 0, 0, None, None,
                     None)  # fmt: skip


def test_a_healthy_report_says_nothing() -> None:
    h = HealthMonitor()
    h.gps(GpsRaw(1, 1, 3, 10, 1.0))
    h.ekf(EkfStatus(1, 1, GOOD, 0.1, 0.1, 0.1, 0.1))
    h.sys_status(_ss(True))
    h.heartbeat_status(mavlink.MAV_STATE_STANDBY)
    d = h.degradation(armed=False)
    assert (d.controllability, d.observability, d.reasons) == (CONTROLLABLE, OBSERVABLE, ())
    assert h.not_ready(0.0, armed=False) is None


def test_gps_loss_in_flight_critical_and_own_failsafe_worsen_both_axes() -> None:
    h = HealthMonitor()
    h.gps(GpsRaw(1, 1, 3, 10, 1.0))
    h.gps(GpsRaw(1, 1, 1, 0, None))
    h.heartbeat_status(mavlink.MAV_STATE_CRITICAL)
    h.failsafe_mode = "LAND"
    d = h.degradation(armed=True)
    assert (d.controllability, d.observability) == (STABILIZABLE, DETECTABLE)
    assert "GPS fix lost (fix_type 1)" in d.reasons and "failsafe LAND" in d.reasons
    h.heartbeat_status(mavlink.MAV_STATE_EMERGENCY)
    assert h.degradation(armed=True).controllability == "unstabilizable"


def test_no_fix_before_the_first_one_is_not_ready_but_no_fault() -> None:
    h = HealthMonitor()
    h.gps(GpsRaw(1, 1, 1, 0, None))
    assert h.degradation(armed=False).observability == OBSERVABLE
    assert h.not_ready(0.0, armed=False) == "no 3D GPS fix (fix_type 1)"


def test_ekf_attitude_lost_is_undetectable_and_variances_over_limit_detectable() -> None:
    h = HealthMonitor()
    h.ekf(EkfStatus(1, 1, mavlink.EKF_VELOCITY_HORIZ, 0.1, 0.1, 0.1, 0.1))
    assert h.degradation(armed=True).observability == UNDETECTABLE
    h.ekf(EkfStatus(1, 1, GOOD, 0.9, 1.2, 0.1, 0.1))
    d = h.degradation(armed=True)
    assert d.observability == DETECTABLE and "EKF variances over limit" in d.reasons
    assert h.not_ready(0.0, armed=False) == "EKF variances over limit"


def test_prearm_text_is_the_reason_while_the_bit_fails_and_is_dropped_once_it_passes() -> None:
    h = HealthMonitor(prearm_text_hold_s=15.0)
    h.statustext("PreArm: Need Position Estimate", 0.0)
    h.sys_status(_ss(False))
    assert h.not_ready(1.0, armed=False) == "PreArm: Need Position Estimate"
    assert h.not_ready(1.0, armed=True) is None  # armed: the checks are over
    h.sys_status(_ss(True))
    assert h.not_ready(2.0, armed=False) is None
    # a vehicle without the PREARM_CHECK bit: a fresh text blocks for the hold time only
    h2 = HealthMonitor(prearm_text_hold_s=15.0)
    h2.statustext("PreArm: Gyros inconsistent", 0.0)
    assert h2.not_ready(10.0, armed=False) == "PreArm: Gyros inconsistent"
    assert h2.not_ready(16.0, armed=False) is None
