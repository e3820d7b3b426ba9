"""FaultMap: SYS_STATUS bit patterns -> Table 1 axes -> fault index 1..18 (all reachable)."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mav

from gcs_assign.estimation.faults import (
    SENSOR_BITS,
    FaultConfigError,
    FaultMap,
    decompose_index,
    fault_index,
)

B = {name: 1 << bit for name, bit in SENSOR_BITS.items() if bit < 32}
# What an ArduCopter in AUTO reports present/enabled/healthy (GCS.cpp + GCS_Copter.cpp), single IMU.
COPTER = (
    B["3D_GYRO"]
    | B["3D_ACCEL"]
    | B["3D_MAG"]
    | B["ABSOLUTE_PRESSURE"]
    | B["GPS"]
    | B["AHRS"]
    | B["BATTERY"]
    | B["MOTOR_OUTPUTS"]
    | B["PREARM_CHECK"]
    | B["ANGULAR_RATE_CONTROL"]
    | B["ATTITUDE_STABILIZATION"]
    | B["YAW_POSITION"]
    | B["Z_ALTITUDE_CONTROL"]
    | B["XY_POSITION_CONTROL"]
    | B["RC_RECEIVER"]
    | B["LOGGING"]
)
FM = FaultMap.default()


def classify(unhealthy: tuple[str, ...] = (), extra_present: tuple[str, ...] = (), disabled: tuple[str, ...] = ()):
    present = COPTER
    for n in extra_present:
        present |= B[n]
    enabled = present
    for n in disabled:
        enabled &= ~B[n]
    health = present
    for n in unhealthy:
        health &= ~B[n]
    return FM.classify_bits(present, enabled, health)


def test_bit_table_follows_pymavlink() -> None:
    assert B["3D_GYRO"] == mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
    assert B["MOTOR_OUTPUTS"] == mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    assert B["PROPULSION"] == mav.MAV_SYS_STATUS_SENSOR_PROPULSION
    assert B["REVERSE_MOTOR"] == mav.MAV_SYS_STATUS_REVERSE_MOTOR
    assert B["3D_GYRO2"] == mav.MAV_SYS_STATUS_SENSOR_3D_GYRO2
    assert SENSOR_BITS["RECOVERY_SYSTEM"] == 32 and SENSOR_BITS["LEAK"] == 33
    assert "EXTENSION_USED" not in SENSOR_BITS


@pytest.mark.parametrize(
    ("unhealthy", "extra", "row"),
    [
        ((), (), 1),  # controllable, observable
        (("GPS",), (), 2),  # controllable, detectable
        (("ANGULAR_RATE_CONTROL",), (), 3),  # stabilizable, observable
        (("PROPULSION", "3D_MAG"), ("PROPULSION",), 4),  # stabilizable, detectable
        (("3D_GYRO",), (), 5),  # controllable, undetectable (single gyro)
        (("REVERSE_MOTOR", "3D_ACCEL"), ("REVERSE_MOTOR",), 6),  # stabilizable, undetectable
        (("MOTOR_OUTPUTS",), (), 7),  # unstabilizable, observable
        (("MOTOR_OUTPUTS", "ABSOLUTE_PRESSURE"), (), 8),  # unstabilizable, detectable
        (("MOTOR_OUTPUTS", "3D_GYRO", "GPS"), (), 9),  # unstabilizable, undetectable
    ],
)
def test_all_18_indices_reachable(unhealthy: tuple[str, ...], extra: tuple[str, ...], row: int) -> None:
    c = classify(unhealthy, extra)
    assert c.index(camera_ok=True) == row
    assert c.index(camera_ok=False) == row + 9
    assert set(unhealthy) <= c.failed
    assert decompose_index(row) == (c.controllability, c.observability, True)
    assert decompose_index(row + 9) == (c.controllability, c.observability, False)


def test_table1_order() -> None:
    assert fault_index("controllable", "observable", True) == 1
    assert fault_index("controllable", "detectable", True) == 2
    assert fault_index("stabilizable", "observable", True) == 3
    assert fault_index("stabilizable", "detectable", True) == 4
    assert fault_index("controllable", "undetectable", True) == 5
    assert fault_index("stabilizable", "undetectable", True) == 6
    assert fault_index("unstabilizable", "observable", True) == 7
    assert fault_index("unstabilizable", "detectable", True) == 8
    assert fault_index("unstabilizable", "undetectable", False) == 18
    assert sorted(fault_index(c, o, cam) for c, o, cam in map(decompose_index, range(1, 19))) == list(range(1, 19))
    with pytest.raises(ValueError):
        decompose_index(0)


def test_failed_only_if_present_and_enabled_and_unhealthy() -> None:
    # present, enabled, unhealthy -> failed
    assert FM.failed_bits(B["GPS"], B["GPS"], 0) == {"GPS"}
    # present but not enabled (e.g. XY position control in STABILIZE) -> not failed
    assert FM.failed_bits(B["XY_POSITION_CONTROL"], 0, 0) == frozenset()
    # enabled and unhealthy but not present -> not failed
    assert FM.failed_bits(0, B["GPS"], 0) == frozenset()
    # healthy -> not failed
    assert FM.failed_bits(B["GPS"], B["GPS"], B["GPS"]) == frozenset()
    c = classify(("XY_POSITION_CONTROL", "Z_ALTITUDE_CONTROL"), disabled=("XY_POSITION_CONTROL", "Z_ALTITUDE_CONTROL"))
    assert c.index(True) == 1


def test_redundant_pairs() -> None:
    # two gyros present, one lost -> detectable (redundancy gone); both lost -> undetectable
    assert classify(("3D_GYRO",), ("3D_GYRO2",)).index(True) == 2
    assert classify(("3D_GYRO2",), ("3D_GYRO2",)).index(True) == 2
    assert classify(("3D_GYRO", "3D_GYRO2"), ("3D_GYRO2",)).index(True) == 5
    assert classify(("3D_ACCEL",), ("3D_ACCEL2",)).index(True) == 2
    # two compasses, one lost -> still observable; both lost -> detectable
    assert classify(("3D_MAG",), ("3D_MAG2",)).index(True) == 1
    assert classify(("3D_MAG", "3D_MAG2"), ("3D_MAG2",)).index(True) == 2
    # second gyro present but disabled: the first is alone again
    assert classify(("3D_GYRO",), ("3D_GYRO2",), disabled=("3D_GYRO2",)).index(True) == 5


def test_ignored_bits_do_not_count() -> None:
    assert classify(("RC_RECEIVER", "LOGGING", "BATTERY", "PREARM_CHECK")).index(True) == 1


def test_extended_bits_and_config() -> None:
    fm = FaultMap.from_table({"control": {"RECOVERY_SYSTEM": "stabilizable"}, "sensors": {"LEAK": "detectable"}})
    base = COPTER | mav.MAV_SYS_STATUS_EXTENSION_USED
    ok = fm.classify_bits(base, COPTER, COPTER, 0b11, 0b11, 0b11)
    assert ok.index(True) == 1
    c = fm.classify_bits(base, COPTER, COPTER, 0b11, 0b11, 0b10)  # recovery system unhealthy
    assert c.failed == {"RECOVERY_SYSTEM"} and c.index(True) == 3
    c = fm.classify_bits(base, COPTER, COPTER, 0b11, 0b11, 0b00)
    assert c.index(True) == 4
    # the default map ignores the extended bits
    assert FM.classify_bits(base, COPTER, COPTER, 0b11, 0b11, 0b00).index(True) == 1


def test_config_overrides_and_errors() -> None:
    fm = FaultMap.from_table({"control": {"PROPULSION": "unstabilizable"}, "sensors": {"GPS": "ignore"}})
    p = COPTER | B["PROPULSION"]
    assert fm.classify_bits(p, p, p & ~B["PROPULSION"]).index(True) == 7
    assert fm.classify_bits(COPTER, COPTER, COPTER & ~B["GPS"]).index(True) == 1
    fm2 = FaultMap.from_table({"replace_defaults": True, "sensors": {"GPS": "undetectable"}})
    assert fm2.classify_bits(COPTER, COPTER, COPTER & ~B["MOTOR_OUTPUTS"]).index(True) == 1
    assert fm2.classify_bits(COPTER, COPTER, COPTER & ~B["GPS"]).index(True) == 5
    fm3 = FaultMap.from_table({"redundant": {"3D_GYRO": {"second": "3D_GYRO2", "one_lost": "observable"}}})
    g2 = COPTER | B["3D_GYRO2"]
    assert fm3.classify_bits(g2, g2, g2 & ~B["3D_GYRO"]).index(True) == 1
    fm4 = FaultMap.from_table({"camera_fail_states": ["CRITICAL", "MAV_STATE_POWEROFF"], "camera_compids": [100, 101]})
    assert fm4.camera_fail_states == (5, 7) and fm4.camera_compids == (100, 101)
    bad = [
        ({"control": {"NOPE": "stabilizable"}}, "control.NOPE"),
        ({"control": {"GPS": "detectable"}}, "control.GPS"),
        ({"sensors": {"GPS": "stabilizable"}}, "sensors.GPS"),
        ({"redundant": {"GPS": {"second": "GPS"}}}, "redundant.GPS.second"),
        ({"redundant": {"GPS": {"second": "3D_GYRO2", "one_lost": "meh"}}}, "redundant.GPS.one_lost"),
        ({"redundant": {"LEAK": {"second": "3D_GYRO2"}}}, "redundant.LEAK"),
        ({"camera_fail_states": ["SLEEPY"]}, "camera_fail_states[0]"),
        ({"camera_compids": []}, "camera_compids"),
        ({"replace_defaults": 1}, "replace_defaults"),
        ({"what": 1}, "what"),
    ]
    for table, field in bad:
        with pytest.raises(FaultConfigError) as exc:
            FaultMap.from_table(table)
        assert exc.value.field == field, (table, exc.value.field)


def test_camera_helpers() -> None:
    assert FM.is_camera(100, mav.MAV_TYPE_CAMERA)
    assert not FM.is_camera(101, mav.MAV_TYPE_CAMERA)
    assert FM.is_camera(None, mav.MAV_TYPE_CAMERA)
    assert FM.camera_failed_state(mav.MAV_STATE_CRITICAL) and FM.camera_failed_state(mav.MAV_STATE_EMERGENCY)
    assert not FM.camera_failed_state(mav.MAV_STATE_ACTIVE) and not FM.camera_failed_state(None)
