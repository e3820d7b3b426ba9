"""Fault -> SYS_STATUS bits (the documented mapping), effects, fault set semantics, seeded random faults."""

from __future__ import annotations

import random

import pytest
from test_mock_support import M

from sitl_mock.faults import BASE_SENSORS, Fault, FaultKind, FaultSet, RandomFaultRates, RandomFaults

GYRO, GYRO2 = M.MAV_SYS_STATUS_SENSOR_3D_GYRO, M.MAV_SYS_STATUS_SENSOR_3D_GYRO2
ACC, ACC2 = M.MAV_SYS_STATUS_SENSOR_3D_ACCEL, M.MAV_SYS_STATUS_SENSOR_3D_ACCEL2
MAG, MAG2 = M.MAV_SYS_STATUS_SENSOR_3D_MAG, M.MAV_SYS_STATUS_SENSOR_3D_MAG2
PROP = M.MAV_SYS_STATUS_SENSOR_PROPULSION
MOT, ATT, YAW = (
    M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS,
    M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION,
    M.MAV_SYS_STATUS_SENSOR_YAW_POSITION,
)
RATE, ZALT, AHRS = (
    M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL,
    M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL,
    M.MAV_SYS_STATUS_AHRS,
)
PREARM, BATT = M.MAV_SYS_STATUS_PREARM_CHECK, M.MAV_SYS_STATUS_SENSOR_BATTERY

# The mapping as documented in docs/mavlink.md: fault -> health bits cleared.
EXPECTED = [
    (Fault(FaultKind.MOTOR_DEGRADED), PROP),
    (Fault(FaultKind.MOTOR_FAILED), PROP | MOT | ATT | YAW),
    (Fault(FaultKind.GPS_LOST), 0),  # real ArduCopter keeps the GPS bits healthy (fix_type and EKF show it)
    (Fault(FaultKind.COMPASS_FAILED, redundant=True), MAG),
    (Fault(FaultKind.COMPASS_FAILED), MAG | MAG2 | YAW),
    (Fault(FaultKind.GYRO_FAILED, redundant=True), GYRO),
    (Fault(FaultKind.GYRO_FAILED), GYRO | GYRO2 | AHRS | RATE | ATT),
    (Fault(FaultKind.ACCEL_FAILED, redundant=True), ACC),
    (Fault(FaultKind.ACCEL_FAILED), ACC | ACC2 | AHRS | ZALT),
    (Fault(FaultKind.CAMERA_DEAD), 0),
]


def test_healthy_vehicle_bits() -> None:
    present, enabled, health = FaultSet().sensor_bits(armed=False, battery_failsafe=False, prearm_ok=True)
    assert present == enabled == health == BASE_SENSORS
    for bit in (GYRO, GYRO2, ACC, ACC2, MAG, MAG2, M.MAV_SYS_STATUS_SENSOR_GPS, MOT, PROP, AHRS, BATT, PREARM):
        assert present & bit
    assert not present & M.MAV_SYS_STATUS_SENSOR_RC_RECEIVER  # SITL-like: no RC


@pytest.mark.parametrize(("fault", "cleared"), EXPECTED, ids=lambda x: str(x))
def test_each_fault_clears_exactly_its_bits(fault: Fault, cleared: int) -> None:
    present, enabled, health = FaultSet([fault]).sensor_bits(armed=False, battery_failsafe=False, prearm_ok=True)
    assert present == BASE_SENSORS and enabled == BASE_SENSORS  # a failed sensor stays present and enabled
    assert BASE_SENSORS & ~health == cleared


def test_battery_failsafe_prearm_and_armed_bits() -> None:
    _, enabled, health = FaultSet().sensor_bits(armed=True, battery_failsafe=True, prearm_ok=False)
    assert not health & BATT
    assert not health & PREARM
    assert enabled & PREARM  # real ArduCopter keeps the bit enabled when armed (measured, docs/mock.md)


def test_effects() -> None:
    assert FaultSet().effects().camera == "ok"
    e = FaultSet([Fault(FaultKind.MOTOR_DEGRADED)]).effects()
    assert (e.grounded, e.must_land, e.power_factor, e.speed_factor) == (False, False, 1.3, 0.8)
    e = FaultSet([Fault(FaultKind.MOTOR_FAILED)]).effects()
    assert e.grounded and e.must_land
    e = FaultSet([Fault(FaultKind.GPS_LOST)]).effects()
    assert not e.gps_ok and not e.grounded and not e.must_land
    e = FaultSet([Fault(FaultKind.GYRO_FAILED, redundant=True)]).effects()
    assert e.grounded and not e.must_land  # flies on the backup; PreArm refuses the next arming
    e = FaultSet([Fault(FaultKind.ACCEL_FAILED)]).effects()
    assert e.grounded and e.must_land
    assert FaultSet([Fault(FaultKind.CAMERA_DEAD, camera="stop")]).effects().camera == "stop"
    assert FaultSet([Fault(FaultKind.CAMERA_DEAD)]).effects().camera == "critical"


def test_fault_set_upgrades_redundant_to_total_failure() -> None:
    fs = FaultSet()
    assert fs.add(Fault(FaultKind.GYRO_FAILED, redundant=True))
    assert fs.add(Fault(FaultKind.MOTOR_FAILED))
    assert fs.add(Fault(FaultKind.GYRO_FAILED, redundant=True))  # the backup failed too
    assert fs.get(FaultKind.GYRO_FAILED) == Fault(FaultKind.GYRO_FAILED, redundant=False)
    assert not fs.add(Fault(FaultKind.GYRO_FAILED, redundant=True))  # no way back
    assert not fs.add(Fault(FaultKind.MOTOR_FAILED))
    assert fs.remove(FaultKind.MOTOR_FAILED)
    fs.clear()
    assert len(fs) == 0


def test_prearm_messages() -> None:
    assert FaultSet().prearm_failure() is None
    assert FaultSet([Fault(FaultKind.CAMERA_DEAD), Fault(FaultKind.MOTOR_DEGRADED)]).prearm_failure() is None
    assert "Gyro" in FaultSet([Fault(FaultKind.GYRO_FAILED, redundant=True)]).prearm_failure()


def test_random_faults_are_seeded_and_poisson() -> None:
    rates = RandomFaultRates({FaultKind.GPS_LOST: 36.0, FaultKind.MOTOR_DEGRADED: 0.0}, airborne_only=False)

    def arrivals(seed: str) -> list[float]:
        rf = RandomFaults(rates, random.Random(seed))
        out = []
        for t in range(0, 36000, 5):
            if rf.due(float(t), airborne=True):
                out.append(float(t))
        return out

    a, b = arrivals("x"), arrivals("x")
    assert a == b  # deterministic
    assert a != arrivals("y")
    assert 300 < len(a) < 420  # 36/h over 10 h: ~360


def test_random_faults_airborne_only() -> None:
    rf = RandomFaults(RandomFaultRates({FaultKind.CAMERA_DEAD: 3600.0}), random.Random(1))
    assert rf.due(100.0, airborne=False) == []
    assert rf.due(200.0, airborne=True) == [Fault(FaultKind.CAMERA_DEAD)]


def test_bad_camera_mode() -> None:
    with pytest.raises(ValueError):
        Fault(FaultKind.CAMERA_DEAD, camera="blink")
