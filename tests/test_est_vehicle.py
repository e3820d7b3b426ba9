"""VehicleEstimate: fusion of parsed telemetry into soc, flags, fault index, region, availability, events."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs_assign import telemetry as tm
from gcs_assign.estimation.faults import SENSOR_BITS
from gcs_assign.estimation.range import range_m
from gcs_assign.estimation.soc import ocv_cell_v
from gcs_assign.estimation.vehicle import VehicleEstimate
from gcs_assign.mission import default_mission

M = default_mission()
B = {name: 1 << bit for name, bit in SENSOR_BITS.items() if bit < 32}
HEALTHY = (
    B["3D_GYRO"]
    | B["3D_ACCEL"]
    | B["3D_MAG"]
    | B["ABSOLUTE_PRESSURE"]
    | B["GPS"]
    | B["AHRS"]
    | B["MOTOR_OUTPUTS"]
    | B["ANGULAR_RATE_CONTROL"]
    | B["ATTITUDE_STABILIZATION"]
)


def _rt(msg: Any, sysid: int = 1, compid: int = 1) -> Any:
    link = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return tm.parse(link.decode(bytearray(msg.pack(link))))


def hb(status: int = mav.MAV_STATE_STANDBY, armed: bool = False, sysid: int = 1) -> tm.Heartbeat:
    base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    m = mav.MAVLink_heartbeat_message(
        mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base, mav.COPTER_MODE_LOITER, status, 3
    )
    return _rt(m, sysid)


def cam(status: int = mav.MAV_STATE_ACTIVE) -> tm.Heartbeat:
    m = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_CAMERA, mav.MAV_AUTOPILOT_INVALID, 0, 0, status, 3)
    return _rt(m, 1, mav.MAV_COMP_ID_CAMERA)


def sys_status(*unhealthy: str) -> tm.SysStatus:
    health = HEALTHY
    for n in unhealthy:
        health &= ~B[n]
    return _rt(mav.MAVLink_sys_status_message(HEALTHY, HEALTHY, health, 200, 0xFFFF, -1, -1, 0, 0, 0, 0, 0, 0))


def batt(remaining: int = 100, charge_state: int = mav.MAV_BATTERY_CHARGE_STATE_OK, consumed: int = 0) -> Any:
    cell_mv = round(1000 * (ocv_cell_v(remaining / 100) - 2.0 * 0.02 / 4))  # consistent with 2 A of sag
    m = mav.MAVLink_battery_status_message(
        0, 0, 1, 2500, [cell_mv] * 4 + [0xFFFF] * 6, 200, consumed, -1, remaining, 0, charge_state, [0] * 4, 0, 0
    )
    return _rt(m)


def pos(east: float, north: float, t_boot_s: float = 1.0, alt: float = 0.0) -> tm.GlobalPosition:
    lat, lon = M.frame.to_latlon(east, north)
    m = mav.MAVLink_global_position_int_message(
        int(t_boot_s * 1000), round(lat * 1e7), round(lon * 1e7), 600000, int(alt * 1000), 0, 0, 0, 0xFFFF
    )
    return _rt(m)


def fed(t: float = 0.0) -> VehicleEstimate:
    v = VehicleEstimate(M, 1)
    for r in (hb(), cam(), sys_status(), batt(), pos(0.0, 0.0)):
        v.ingest(r, t)
    return v


class StubSoc:
    """Stands in for SocFilter so a test can set the SOC directly."""

    def __init__(self, soc: float | None) -> None:
        self.soc = soc
        self.battery_id = None
        self.resets = 0

    def update_battery_status(self, b: Any, t: float) -> None:
        pass

    def update_sys_status(self, s: Any, t: float) -> None:
        pass

    def reset(self) -> None:
        self.resets += 1

    def rebase_time(self) -> None:
        pass


def test_nothing_known_yet() -> None:
    v = VehicleEstimate(M, 2)
    s = v.snapshot(0.0)
    assert (s.available, s.unavailable_reason, s.fault_index, s.region, s.soc) == (
        False,
        "no heartbeat",
        None,
        None,
        None,
    )
    assert s.range_flags == (0, 0, 0) and not s.ready and s.index == 1 and s.heartbeat_age_s is None


def test_fully_fed_vehicle_at_base() -> None:
    s = fed().snapshot(0.5)
    assert s.ready and s.available and s.unavailable_reason is None
    assert s.fault_index == 1 and s.camera_ok
    assert s.region == 1 and s.region_inside
    assert s.soc == pytest.approx(1.0, abs=0.01)
    assert s.range_flags == (1, 1, 1)
    assert (s.mode, s.armed, s.landed) == ("LOITER", False, True)
    assert s.heartbeat_age_s == pytest.approx(0.5)
    assert s.position_en == pytest.approx((0.0, 0.0), abs=0.01)


def test_link_loss_after_heartbeat_timeout_wall_time() -> None:
    v = fed(0.0)
    assert v.available(3.5) and not v.available(3.51)
    assert v.unavailable_reason(4.0) == "link lost" and v.link_lost(4.0)
    v.ingest(hb(), 4.0)
    assert v.available(4.0)
    # vehicle time does not keep a silent link alive
    v.ingest(pos(0.0, 0.0, t_boot_s=100.0), 9.0)
    assert not v.available(9.0)


def test_camera_missing_failed_or_stale() -> None:
    v = VehicleEstimate(M, 1)
    for r in (hb(), sys_status(), batt(), pos(0.0, 0.0)):
        v.ingest(r, 0.0)
    assert v.fault_index(4.9) == 1
    v.ingest(hb(), 5.0)
    # not declared and never heard: a camera it never had does not fail (issue 12), but it is flagged
    assert v.fault_index(5.1) == 1 and v.camera_never_heard(5.1) and not v.camera_never_heard(4.9)
    v.ingest(cam(), 6.0)
    assert not v.camera_never_heard(6.0)
    assert v.fault_index(6.0) == 1
    v.ingest(cam(mav.MAV_STATE_CRITICAL), 7.0)
    assert v.fault_index(7.0) == 10
    v.ingest(cam(mav.MAV_STATE_EMERGENCY), 7.5)
    assert v.fault_index(7.5) == 10
    v.ingest(cam(mav.MAV_STATE_ACTIVE), 8.0)
    assert v.fault_index(8.0) == 1
    assert v.fault_index(13.1) == 10  # camera silent for > 5 s


def test_a_declared_camera_never_heard_fails_and_camera_none_never_does() -> None:
    import importlib.resources

    from gcs_assign.mission import parse_mission

    base = importlib.resources.files("gcs_assign").joinpath("missions/paper.toml").read_text()
    for decl, at_6s in (("camera = 100", 10), ('camera = "none"', 1)):
        m = parse_mission(base.replace("[vehicle_defaults]\n", f"[vehicle_defaults]\n{decl}\n"), "c.toml")
        v = VehicleEstimate(m, 1)
        for r in (hb(), sys_status(), batt(), pos(0.0, 0.0)):
            v.ingest(r, 0.0)
        assert v.fault_index(4.9) == 1  # grace period after the first heartbeat
        assert v.fault_index(6.0) == at_6s, decl
        v.ingest(cam(mav.MAV_STATE_CRITICAL), 6.5)
        assert v.fault_index(6.5) == (10 if decl == "camera = 100" else 1)  # a camera it does not have: ignored


def test_sensor_faults_flow_into_the_index() -> None:
    v = fed()
    v.ingest(sys_status("GPS"), 1.0)
    assert v.fault_index(1.0) == 2
    v.ingest(sys_status("MOTOR_OUTPUTS", "3D_GYRO"), 2.0)
    assert v.fault_index(2.0) == 9
    v.ingest(cam(mav.MAV_STATE_CRITICAL), 2.0)
    assert v.fault_index(2.0) == 18
    bad = tm.parse_sys_status(object())  # malformed masks: keep the last classification
    v.ingest(bad, 3.0)
    assert v.fault_index(3.0) == 18 and v.issues > 0


def test_charging_and_service_states_make_it_unavailable() -> None:
    v = fed()
    v.ingest(batt(40, mav.MAV_BATTERY_CHARGE_STATE_CHARGING), 1.0)
    assert not v.available(1.0) and v.unavailable_reason(1.0) == "charging"
    v.ingest(batt(45, mav.MAV_BATTERY_CHARGE_STATE_OK), 2.0)
    assert v.available(2.0)
    v.ingest(hb(mav.MAV_STATE_CALIBRATING), 3.0)
    assert v.unavailable_reason(3.0) == f"system_status {mav.MAV_STATE_CALIBRATING}"
    v.ingest(hb(mav.MAV_STATE_ACTIVE, armed=True), 4.0)
    assert v.available(4.0)
    v.ingest(hb(mav.MAV_STATE_FLIGHT_TERMINATION, armed=True), 5.0)
    assert not v.available(5.0)


def test_changed_detects_events() -> None:
    v = fed()
    assert v.changed(0.0)
    assert not v.changed(0.1)
    v.ingest(pos(300.0, 100.0), 0.2)
    assert v.changed(0.2) and v.region == 2
    assert not v.changed(0.3)
    v.ingest(sys_status("PROPULSION"), 0.4)  # PROPULSION is not present in HEALTHY: no change
    assert not v.changed(0.4)
    v.ingest(sys_status("GPS"), 0.5)
    assert v.changed(0.5)
    v.ingest(hb(), 0.6)
    assert not v.changed(3.0)
    assert v.changed(4.2)  # link lost: availability event without any message


def test_region_hysteresis_and_outside() -> None:
    v = fed()
    v.ingest(pos(249.0, 100.0), 0.0)
    assert v.region == 1
    v.ingest(pos(252.0, 100.0), 0.0)
    assert v.region == 1  # within 5 m of region 1
    v.ingest(pos(256.0, 100.0), 0.0)
    assert v.region == 2
    v.ingest(pos(247.0, 100.0), 0.0)
    assert v.region == 2
    v.ingest(pos(240.0, 100.0), 0.0)
    assert v.region == 1
    v.ingest(pos(-100.0, 400.0), 0.0)
    s = v.snapshot(0.0)
    assert s.region == 5 and not s.region_inside


def test_range_flag_hysteresis() -> None:
    stub = StubSoc(1.0)
    v = VehicleEstimate(M, 1, soc_filter=stub)  # type: ignore[arg-type]
    for r in (hb(), cam(), sys_status(), pos(0.0, 0.0)):
        v.ingest(r, 0.0)
    d1 = v._range.goal_distance_m(1, (0.0, 0.0))
    per_soc = range_m(1.0, v.vehicle) / 0.8
    edge = 0.2 + d1 / per_soc
    stub.soc = edge + 1e-6
    assert v.range_flags()[0] == 1
    stub.soc = edge - 1e-3
    assert v.range_flags()[0] == 0
    stub.soc = edge + 10.0 / per_soc  # 10 m above the need: inside the 25 m band, stays 0
    assert v.range_flags()[0] == 0
    stub.soc = edge + 30.0 / per_soc
    assert v.range_flags()[0] == 1


def test_airborne_changes_the_distance() -> None:
    stub = StubSoc(None)
    v = VehicleEstimate(M, 1, soc_filter=stub)  # type: ignore[arg-type]
    for r in (hb(), cam(), sys_status(), pos(0.0, 0.0)):
        v.ingest(r, 0.0)
    d_ground = v._range.goal_distance_m(3, (0.0, 0.0), airborne=False)
    stub.soc = 0.2 + (d_ground - 60.0) / (range_m(1.0, v.vehicle) / 0.8)  # 60 m short on the ground
    assert v.range_flags()[2] == 0
    v.ingest(hb(mav.MAV_STATE_ACTIVE, armed=True), 0.1)
    v.ingest(_rt(mav.MAVLink_extended_sys_state_message(0, mav.MAV_LANDED_STATE_IN_AIR)), 0.1)
    assert v.landed is False
    assert v.range_flags()[2] == 1  # no climb needed in the air (120 m less)


def test_reboot_resets_soc_and_foreign_sysid_is_ignored() -> None:
    v = fed()
    v.ingest(pos(0.0, 0.0, t_boot_s=500.0), 1.0)
    before = v.soc_filter.resets
    v.ingest(pos(0.0, 0.0, t_boot_s=2.0), 2.0)
    assert v.soc_filter.resets == before + 1 and v.soc is None
    v.ingest(batt(60), 2.1)
    assert v.soc == pytest.approx(0.6, abs=0.01)
    v.ingest(hb(sysid=9), 50.0)
    assert v.foreign == 1 and not v.available(50.0)
    v.ingest(None, 50.0)  # telemetry.parse() of an unsupported message
    assert v.readings == 8


def test_soc_uses_vehicle_time_for_current_integration() -> None:
    v = VehicleEstimate(M, 1)
    cap_as = v.vehicle.capacity_mah * 3.6
    v.ingest(pos(0.0, 0.0, t_boot_s=10.0), 0.0)
    v.ingest(tm.parse_sys_status(_sys(current_ca=1000, remaining=80)), 0.0)
    v.ingest(pos(0.0, 0.0, t_boot_s=20.0), 0.5)  # 10 s of vehicle time in 0.5 s of wall time
    v.ingest(tm.parse_sys_status(_sys(current_ca=1000, remaining=-1)), 0.5)
    assert v.soc == pytest.approx(0.8 - 10.0 * 10.0 / cap_as, abs=1e-6)


def _sys(current_ca: int, remaining: int) -> Any:
    return mav.MAVLink_sys_status_message(HEALTHY, HEALTHY, HEALTHY, 0, 0xFFFF, current_ca, remaining, 0, 0, 0, 0, 0, 0)


def test_estimate_survives_arbitrary_parsed_readings() -> None:
    from hypothesis import given, settings
    from hypothesis import strategies as st

    fields_of = {
        "HEARTBEAT": list(mav.MAVLink_heartbeat_message.fieldnames),
        "SYS_STATUS": list(mav.MAVLink_sys_status_message.fieldnames),
        "BATTERY_STATUS": list(mav.MAVLink_battery_status_message.fieldnames),
        "GLOBAL_POSITION_INT": list(mav.MAVLink_global_position_int_message.fieldnames),
        "EXTENDED_SYS_STATE": ["vtol_state", "landed_state"],
    }
    scalar = st.one_of(
        st.integers(-(2**40), 2**40),
        st.integers(-2, 1000),
        st.floats(allow_nan=True, allow_infinity=True),
        st.none(),
        st.text(max_size=2),
    )
    value = st.one_of(scalar, st.lists(scalar, max_size=12))

    @settings(max_examples=80, deadline=None)
    @given(st.data())
    def run(data: st.DataObject) -> None:
        v = fed()
        t = 0.0
        for _ in range(data.draw(st.integers(1, 12))):
            name = data.draw(st.sampled_from(sorted(fields_of)))
            fields = data.draw(st.lists(st.sampled_from(fields_of[name]), unique=True))
            obj = SimpleNamespace(**{f: data.draw(value) for f in fields})
            t += data.draw(st.floats(0.0, 5.0))
            vs = data.draw(st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True)))
            v.ingest(tm.parse(obj, name), t, vs)
            s = v.snapshot(t)
            assert s.soc is None or 0.0 <= s.soc <= 1.0
            assert s.fault_index is None or 1 <= s.fault_index <= 18
            assert s.region is None or 1 <= s.region <= M.q
            assert len(s.range_flags) == M.k and set(s.range_flags) <= {0, 1}

    run()
