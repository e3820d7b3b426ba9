"""One vehicle without sockets: flight, energy model, failsafes, maintenance, faults, commands, telemetry."""

from __future__ import annotations

import math

import pytest
from test_mock_support import ORIGIN, Harness, M, item, offset, plan, wire

from sitl_mock.battery import BatteryParams, cell_ocv, load_current
from sitl_mock.faults import Fault, FaultKind
from sitl_mock.mav import CopterMode
from sitl_mock.vehicle import FlightParams, MaintenanceParams, PowerParams, ScheduledFault

ACC, FAILED, DENIED = M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_FAILED, M.MAV_RESULT_DENIED
ARM, TAKEOFF = M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_NAV_TAKEOFF
GUIDED, AUTO, RTL, LAND = CopterMode.GUIDED, CopterMode.AUTO, CopterMode.RTL, CopterMode.LAND


def airborne(h: Harness, alt: float = 20.0) -> None:
    """GUIDED, arm, take off and wait at alt."""
    assert h.set_mode(GUIDED) == ACC
    assert h.command(ARM, 1) == ACC
    assert h.command(TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == ACC
    h.run_until(lambda: h.v.relative_alt >= alt - 1e-9, 60)


def reached(h: Harness, since: int = 0) -> list[int]:
    return [m.seq for m in h.of_type("MISSION_ITEM_REACHED", since)]


# ------------------------------------------------------------------------------------------ flight
def test_guided_takeoff_then_rtl_lands_home_and_disarms() -> None:
    h = Harness()
    assert h.v.msg_heartbeat().system_status == M.MAV_STATE_STANDBY
    airborne(h, 20.0)
    assert h.t == pytest.approx(8.0, abs=0.3)  # 20 m at 2.5 m/s
    hb = h.v.msg_heartbeat()
    assert hb.system_status == M.MAV_STATE_ACTIVE and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert h.v.msg_extended_sys_state().landed_state == M.MAV_LANDED_STATE_IN_AIR
    assert h.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == ACC
    h.run_until(lambda: h.v.landed, 120)
    assert not h.v.armed and h.v.at_home() and "Land complete" in h.texts()
    assert h.v.msg_heartbeat().system_status == M.MAV_STATE_STANDBY


def test_mission_flies_item_by_item_and_lands() -> None:
    h = Harness()
    assert h.upload(plan((100, 0, 20), (100, 100, 20), land=True)) == M.MAV_MISSION_ACCEPTED
    assert h.v.mission_state == M.MISSION_STATE_NOT_STARTED and h.v.mission_seq == 1
    assert h.set_mode(GUIDED) == ACC and h.command(ARM, 1) == ACC
    assert h.command(M.MAV_CMD_MISSION_START) == ACC
    assert h.v.mode == "AUTO"
    h.run_until(lambda: h.v.mission_state == M.MISSION_STATE_COMPLETE, 200)
    assert reached(h) == [1, 2, 3, 4]
    seqs = [m.seq for m in h.of_type("MISSION_CURRENT")]
    assert seqs[-1] == 4 and sorted(set(seqs)) == [1, 2, 3, 4]
    assert h.v.landed and not h.v.armed
    e, n = h.frame.to_local(*h.v.position[:2])
    assert (e, n) == pytest.approx((100, 100), abs=0.01)
    mc = h.v.msg_mission_current()
    assert (mc.seq, mc.total, mc.mission_state, mc.mission_mode) == (4, 4, M.MISSION_STATE_COMPLETE, 1)


def test_after_the_last_waypoint_it_holds_in_auto() -> None:
    h = Harness()
    h.upload(plan((50, 0, 15)))
    h.set_mode(GUIDED)
    h.command(ARM, 1)
    h.command(M.MAV_CMD_MISSION_START)
    h.run_until(lambda: h.v.mission_state == M.MISSION_STATE_COMPLETE, 60)
    pos = h.v.position
    h.run(20)
    assert h.v.mode == "AUTO" and h.v.airborne and h.v.position == pos


def test_auto_refusals_like_ardupilot() -> None:
    h = Harness()
    assert h.set_mode(AUTO) == FAILED  # no mission
    lat, lon = offset(50, 0)
    no_takeoff = [*plan()[:1], item(1, M.MAV_CMD_NAV_WAYPOINT, lat, lon, 20)]
    h.upload(no_takeoff)
    h.set_mode(GUIDED)
    h.command(ARM, 1)
    n = len(h.out)
    assert h.set_mode(AUTO) == FAILED
    assert "Auto: Missing Takeoff Cmd" in h.texts(n)
    assert h.command(M.MAV_CMD_MISSION_START) == FAILED
    h.command(ARM, 0)
    assert h.set_mode(AUTO) == ACC  # disarmed on the ground: allowed, nothing flies
    assert h.command(ARM, 1) == FAILED  # AUTO is not armable (AUTO_OPTIONS = 0)
    assert "Arm: Mode not armable" in h.texts()
    assert h.command(M.MAV_CMD_MISSION_START) == FAILED  # needs armed


def test_new_mission_while_flying_auto_restarts_at_item_1() -> None:
    h = Harness()
    h.upload(plan((300, 0, 20)))
    h.set_mode(GUIDED)
    h.command(ARM, 1)
    h.command(M.MAV_CMD_MISSION_START)
    h.run(15)
    assert h.v.mission_seq == 2
    n = len(h.out)
    h.upload(plan((0, 100, 20), takeoff=10))
    assert h.v.mission_seq in (1, 2) and h.v.mode == "AUTO"
    h.run_until(lambda: h.v.mission_state == M.MISSION_STATE_COMPLETE, 60)
    assert reached(h, n) == [1, 2]  # takeoff below the present altitude completes at once
    assert h.frame.to_local(*h.v.position[:2]) == pytest.approx((0, 100), abs=0.01)


def test_set_current_and_jump() -> None:
    h = Harness()
    h.upload(plan((100, 0, 20), (0, 100, 20), (0, 0, 20)))
    n = len(h.out)
    h.send(M.MAVLink_mission_set_current_message(1, 1, 3))
    assert h.of_type("MISSION_CURRENT", n)[-1].seq == 3
    n = len(h.out)
    h.send(M.MAVLink_mission_set_current_message(1, 1, 9))
    assert any("does not exist" in t for t in h.texts(n))
    assert h.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 9) == DENIED
    assert h.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 1) == ACC
    h.set_mode(GUIDED)
    h.command(ARM, 1)
    h.command(M.MAV_CMD_MISSION_START)
    h.run(10)
    assert h.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 4) == ACC  # jump while flying
    assert h.v.mission_seq == 4


def test_auto_disarm_on_the_ground() -> None:
    h = Harness()
    h.set_mode(GUIDED)
    h.command(ARM, 1)
    h.run(9.5)
    assert h.v.armed
    h.run(1.0)
    assert not h.v.armed and "Disarming motors" in h.texts()


def test_guided_goto_and_reposition() -> None:
    h = Harness()
    airborne(h, 10)
    lat, lon = offset(40, 30)
    h.send(
        M.MAVLink_set_position_target_global_int_message(
            0,
            1,
            1,
            M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            0,
            round(lat * 1e7),
            round(lon * 1e7),
            15,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        )
    )
    h.run(10)
    assert h.frame.to_local(*h.v.position[:2]) == pytest.approx((40, 30), abs=0.01)
    assert h.v.relative_alt == pytest.approx(15)
    lat, lon = offset(0, 0)
    replies = h.send(
        M.MAVLink_command_int_message(
            1,
            1,
            M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            M.MAV_CMD_DO_REPOSITION,
            0,
            0,
            -1,
            0,
            0,
            0,
            round(lat * 1e7),
            round(lon * 1e7),
            12,
        )
    )
    assert replies[0].get_type() == "COMMAND_ACK" and replies[0].result == ACC
    h.run(10)
    assert h.frame.to_local(*h.v.position[:2]) == pytest.approx((0, 0), abs=0.01)


# ------------------------------------------------------------------------------------------ energy
def test_soc_after_a_known_flight_matches_the_energy_model() -> None:
    bp, pp = BatteryParams(), PowerParams()
    h = Harness(battery=bp, power=pp)
    lat, lon = offset(200, 0)
    mission = [
        *plan()[:1],
        item(1, TAKEOFF, alt=20),
        item(2, M.MAV_CMD_NAV_WAYPOINT, lat, lon, 20, p1=10.0),
        item(3, M.MAV_CMD_NAV_RETURN_TO_LAUNCH),
    ]
    h.upload(mission)
    h.set_mode(GUIDED)
    h.command(ARM, 1)
    h.command(M.MAV_CMD_MISSION_START)
    h.run_until(lambda: h.v.landed and not h.v.armed, 300, step=0.05)
    # phases (s, W): climb 20 m, cruise 200 m, hover 10 s, RTL climb to 30 m, cruise home, descend 20 m + 10 m
    extra = pp.payload_w + pp.electronics_w
    phases = [
        (8.0, pp.climb_w),
        (20.0, pp.cruise_w),
        (10.0, pp.hover_w),
        (4.0, pp.climb_w),
        (20.0, pp.cruise_w),
        (20 / 1.5, pp.descent_w),
        (10 / 0.5, pp.descent_w),
    ]
    energy = sum(t * (p + extra) for t, p in phases)
    assert h.v.battery.energy_j == pytest.approx(energy, abs=0.05 * 11 * 2)  # within one ground tick
    # independent fine-step integration of the coulomb model
    soc, cap, volts = 1.0, bp.capacity_as, []
    for t, p in phases:
        steps = round(t / 0.005)
        for _ in range(steps):
            ocv = bp.cells * cell_ocv(bp.ocv_curve, soc)
            i = load_current(ocv, bp.r_internal_ohm, p + extra)
            volts.append(ocv - i * bp.r_internal_ohm)
            soc -= i * (t / steps) / cap
    assert h.v.soc == pytest.approx(soc, abs=2e-5)
    # energy = SOC drop * capacity * (mean terminal voltage), paper eq. 5 with v = the discharge voltage
    drop = 1.0 - h.v.soc
    v_eff = h.v.battery.energy_j / (drop * cap)
    assert min(volts) <= v_eff <= max(volts)
    assert reached(h) == [1, 2, 3]


def test_motor_degraded_costs_power_and_speed() -> None:
    h = Harness()
    airborne(h, 10)
    h.v.inject_fault(Fault(FaultKind.MOTOR_DEGRADED))
    assert h.v.speed() == pytest.approx(8.0)
    e0 = h.v.battery.energy_j
    h.run(10)
    pp = PowerParams()
    assert h.v.battery.energy_j - e0 == pytest.approx(10 * (pp.hover_w * 1.3 + pp.payload_w + pp.electronics_w))


# ------------------------------------------------------------------------------------------ failsafes
def test_battery_failsafes_rtl_then_land_then_lost() -> None:
    h = Harness(initial_soc=0.205)
    airborne(h, 10)
    lat, lon = offset(300, 0)
    h.send(
        M.MAVLink_set_position_target_global_int_message(
            0,
            1,
            1,
            M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            0,
            round(lat * 1e7),
            round(lon * 1e7),
            10,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        )
    )
    h.run_until(lambda: h.v.mode == "RTL", 300, step=0.5)  # crossing low_soc (20 %) while flying: RTL
    assert h.v.soc <= 0.20 and any(t.startswith("Battery 1 is low") for t in h.texts())
    assert h.v.msg_heartbeat().system_status == M.MAV_STATE_CRITICAL
    assert h.v.msg_battery_status().charge_state == M.MAV_BATTERY_CHARGE_STATE_LOW
    assert not h.v.msg_sys_status().onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_BATTERY
    h.run(5)
    assert h.v.airborne
    h.v.battery.soc = 0.1005  # skip ahead: crossing critical_soc (10 %) while flying: LAND
    h.run_until(lambda: h.v.mode == "LAND", 30, step=0.1)
    assert any("critical" in t for t in h.texts())
    assert h.v.msg_battery_status().charge_state == M.MAV_BATTERY_CHARGE_STATE_CRITICAL
    h.v.battery.soc = 0.0005  # and empty while still in the air: falls, lost, silent
    h.run_until(lambda: h.v.lost, 30, step=0.1)
    assert h.v.soc == 0.0 and "vehicle lost" in h.texts()[-1]
    n = len(h.out)
    assert h.send(M.MAVLink_command_long_message(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)) == []
    h.run_until(lambda: h.v.crashed, 30)
    assert h.v.relative_alt == 0.0 and len(h.out) == n


def test_arming_refused_with_low_battery() -> None:
    h = Harness(initial_soc=0.15)
    h.run(1)
    h.set_mode(GUIDED)
    assert h.command(ARM, 1) == FAILED
    assert h.command(ARM, 1, 21196) == ACC  # forced


# ------------------------------------------------------------------------------------------ maintenance
def test_charge_and_service_at_home() -> None:
    h = Harness(initial_soc=0.5, maintenance=MaintenanceParams(charge="home", charge_s=30, service_s=60))
    h.v.inject_fault(Fault(FaultKind.CAMERA_DEAD))
    assert h.v.msg_camera_heartbeat().system_status == M.MAV_STATE_CRITICAL
    assert h.set_mode(RTL) == ACC  # landed at home: RTL starts charge + service
    assert h.v.in_maintenance and h.v.state == "charging"
    assert h.v.msg_heartbeat().system_status == M.MAV_STATE_CALIBRATING
    assert h.v.msg_battery_status().charge_state == M.MAV_BATTERY_CHARGE_STATE_CHARGING
    h.set_mode(GUIDED)
    assert h.command(ARM, 1) == M.MAV_RESULT_TEMPORARILY_REJECTED
    h.run(15)
    assert h.v.soc == pytest.approx(0.75, abs=0.01)  # linear over charge_s
    h.run(15.5)
    assert h.v.soc == 1.0 and h.v.battery.consumed_mah == 0.0 and h.v.state == "service"
    assert h.v.msg_battery_status().charge_state == M.MAV_BATTERY_CHARGE_STATE_OK
    assert h.v.msg_heartbeat().system_status == M.MAV_STATE_CALIBRATING
    h.run(30)
    assert not h.v.in_maintenance and len(h.v.faults) == 0
    assert h.v.msg_camera_heartbeat().system_status == M.MAV_STATE_ACTIVE
    assert h.v.msg_heartbeat().system_status == M.MAV_STATE_STANDBY
    assert [t for t in h.texts() if "omplete" in t or "started" in t] == [
        "Charging started (30 s)",
        "Service started (60 s)",
        "Charging complete",
        "Service complete",
        "Maintenance complete: ready",
    ]
    assert h.command(ARM, 1) == ACC


def test_landing_at_home_after_a_flight_starts_charging() -> None:
    h = Harness(maintenance=MaintenanceParams(charge="home", charge_below_soc=0.999, charge_s=10))
    airborne(h, 10)
    h.set_mode(RTL)
    h.run_until(lambda: h.v.landed, 60)
    assert h.v.state == "charging"
    h.run(11)
    assert h.v.soc > 0.999 and h.v.state == "landed"


def test_no_maintenance_away_from_home_unless_retrieved() -> None:
    h = Harness(maintenance=MaintenanceParams(retrieve_s=20, service_s=5))
    airborne(h, 10)
    lat, lon = offset(100, 0)
    h.send(
        M.MAVLink_set_position_target_global_int_message(
            0,
            1,
            1,
            M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            0,
            round(lat * 1e7),
            round(lon * 1e7),
            10,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        )
    )
    h.run(12)
    h.v.inject_fault(Fault(FaultKind.MOTOR_FAILED))
    assert h.v.mode == "LAND"
    h.run_until(lambda: h.v.landed, 60)
    assert not h.v.at_home() and not h.v.in_maintenance
    h.set_mode(CopterMode.STABILIZE)
    assert h.command(ARM, 1) == FAILED  # grounded, and not at home: no service
    h.run(21)
    assert h.v.at_home() and "Vehicle retrieved to home" in h.texts()
    h.run(6)
    assert len(h.v.faults) == 0


# ------------------------------------------------------------------------------------------ faults
def test_motor_failed_in_flight_lands_and_grounds() -> None:
    h = Harness()
    airborne(h, 10)
    h.goto(60, 0, 10)  # away from home, where landing would start a service
    h.run(8)
    h.v.inject_fault(Fault(FaultKind.MOTOR_FAILED))
    assert h.v.mode == "LAND" and "Motor failure: landing" in h.texts()
    assert h.v.msg_heartbeat().system_status == M.MAV_STATE_CRITICAL
    assert h.set_mode(GUIDED) == FAILED  # no way out of the failsafe landing
    h.run_until(lambda: h.v.landed, 60)
    assert not h.v.armed
    h.set_mode(CopterMode.STABILIZE)
    assert h.command(ARM, 1) == FAILED and "PreArm: Motor failure detected" in h.texts()


def test_gps_lost_lands_and_blocks_position_modes() -> None:
    h = Harness()
    h.upload(plan((300, 0, 20)))
    h.set_mode(GUIDED)
    h.command(ARM, 1)
    h.command(M.MAV_CMD_MISSION_START)
    h.run(12)
    h.v.inject_fault(Fault(FaultKind.GPS_LOST))
    assert h.v.mode == "AUTO"  # the EKF dead-reckons for ekf_failsafe_s (7 s, as measured) ...
    h.run(6.5)
    assert h.v.mode == "AUTO" and h.v.msg_ekf_status_report().flags == 831
    h.run(1.0)
    assert h.v.mode == "LAND" and "EKF Failsafe: changed to LAND Mode" in h.texts()  # ... then fails safe
    assert h.v.msg_ekf_status_report().flags == 167
    raw = h.v.msg_gps_raw_int()
    assert raw.fix_type == M.GPS_FIX_TYPE_NO_FIX and raw.satellites_visible == 3  # as real SITL reports it
    h.run_until(lambda: h.v.landed, 60)
    for mode in (GUIDED, AUTO, RTL, CopterMode.LOITER):
        assert h.set_mode(mode) == FAILED
    assert h.set_mode(CopterMode.STABILIZE) == ACC


def test_gps_lost_hold_option() -> None:
    h = Harness(flight=FlightParams(gps_lost_action="hold", ekf_failsafe_s=0.0))
    airborne(h, 10)
    h.v.inject_fault(Fault(FaultKind.GPS_LOST))
    assert h.v.mode == "ALT_HOLD" and h.v.airborne  # ekf_failsafe_s 0: at once


def test_redundant_gyro_flies_on_but_cannot_rearm() -> None:
    h = Harness()
    airborne(h, 10)
    h.goto(60, 0, 10)
    h.run(8)
    h.v.inject_fault(Fault(FaultKind.GYRO_FAILED, redundant=True))
    assert h.v.mode == "GUIDED" and "Gyro 1 failed, using Gyro 2" in h.texts()
    assert h.v.msg_heartbeat().system_status == M.MAV_STATE_ACTIVE
    health = h.v.msg_sys_status().onboard_control_sensors_health
    assert not health & M.MAV_SYS_STATUS_SENSOR_3D_GYRO and health & M.MAV_SYS_STATUS_SENSOR_3D_GYRO2
    h.set_mode(LAND)
    h.run_until(lambda: h.v.landed, 60)
    h.set_mode(GUIDED)
    assert h.command(ARM, 1) == FAILED


def test_non_redundant_imu_failure_lands() -> None:
    h = Harness()
    airborne(h, 10)
    h.v.inject_fault(Fault(FaultKind.ACCEL_FAILED))
    assert h.v.mode == "LAND"
    sys_status = h.v.msg_sys_status()
    assert not sys_status.onboard_control_sensors_health & M.MAV_SYS_STATUS_AHRS
    # pre-arm checks run only disarmed: in flight the bit keeps the result it armed with (real ArduCopter)
    assert sys_status.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    h.run_until(lambda: h.v.landed and not h.v.armed, 60)
    assert not h.v.msg_sys_status().onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK


def test_silent_dead_camera() -> None:
    h = Harness()
    h.v.inject_fault(Fault(FaultKind.CAMERA_DEAD, camera="stop"))
    assert h.v.msg_camera_heartbeat() is None
    assert h.send(M.MAVLink_command_long_message(1, 100, M.MAV_CMD_REQUEST_MESSAGE, 0, 259, 0, 0, 0, 0, 0, 0)) == []


def test_scheduled_fault_with_duration() -> None:
    h = Harness(faults=[ScheduledFault(5.0, Fault(FaultKind.GPS_LOST), duration=10.0)])
    h.run(4.9)
    assert FaultKind.GPS_LOST not in h.v.faults
    h.run(0.2)
    assert FaultKind.GPS_LOST in h.v.faults and "GPS 1: lost fix" in h.texts()
    h.run(10)
    assert FaultKind.GPS_LOST not in h.v.faults and "gps_lost recovered" in h.texts()


# ------------------------------------------------------------------------------------------ commands
def test_command_acks_and_refusals() -> None:
    h = Harness()
    assert h.command(31999) == M.MAV_RESULT_UNSUPPORTED
    assert h.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == FAILED  # not GUIDED/armed
    assert h.command(M.MAV_CMD_DO_SET_MODE, 0, 4) == M.MAV_RESULT_UNSUPPORTED  # no custom-mode flag
    assert h.set_mode(99) == FAILED
    airborne(h, 10)
    assert h.command(ARM, 0) == FAILED  # no disarm in flight
    h.run(1)
    assert h.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == FAILED  # already flying
    assert h.command(M.MAV_CMD_DO_CHANGE_SPEED, 0, 5) == ACC and h.v.speed() == 5.0
    assert h.command(ARM, 0, 21196) == ACC  # forced disarm in flight: it falls
    assert h.v.lost


def test_duplicate_command_answered_from_cache() -> None:
    h = Harness()
    h.set_mode(GUIDED)
    h.command(ARM, 1)
    assert h.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == ACC
    h.run(0.25)
    assert h.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == ACC  # same command within 0.5 s: cached, not re-run
    h.run(1)
    assert h.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == FAILED  # now it runs again: already flying


def test_set_mode_message_acked_with_its_message_id() -> None:
    h = Harness()
    replies = h.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4))
    (ack,) = [r for r in replies if r.get_type() == "COMMAND_ACK"]
    assert ack.command == M.MAVLINK_MSG_ID_SET_MODE and ack.result == ACC and h.v.mode == "GUIDED"
    assert ack.target_system == 255 and ack.target_component == 190


def test_request_message_and_intervals() -> None:
    h = Harness()
    replies = h.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0))
    assert [r.get_type() for r in replies] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    av = replies[1]
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av.flight_sw_version >> 24 == 4 and av.uid == 1
    replies = h.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 242, 0, 0, 0, 0, 0, 0))
    hp = replies[1]
    assert hp.get_type() == "HOME_POSITION" and hp.latitude == round(ORIGIN[0] * 1e7)
    assert hp.altitude == round(ORIGIN[2] * 1000)
    assert h.command(M.MAV_CMD_REQUEST_MESSAGE, 33) == ACC
    assert h.command(M.MAV_CMD_REQUEST_MESSAGE, 12345) == M.MAV_RESULT_UNSUPPORTED
    assert h.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 100000) == ACC and h.v.intervals[33] == 0.1
    replies = h.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 33, 0, 0, 0, 0, 0, 0))
    assert replies[1].get_type() == "MESSAGE_INTERVAL" and replies[1].interval_us == 100000
    assert h.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 33, -1) == ACC and h.v.intervals[33] is None
    h.clock.t += 1
    assert h.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 0) == ACC and h.v.intervals[33] == 0.25
    assert h.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 77, 1e6) == M.MAV_RESULT_UNSUPPORTED


def test_targeting_rules() -> None:
    h = Harness(sysid=1)
    cl = M.MAVLink_command_long_message
    assert h.send(cl(2, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)) == []  # another vehicle
    assert h.send(cl(1, 50, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)) == []  # another component
    assert h.send(cl(0, 0, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)) != []  # broadcast
    assert h.send(M.MAVLink_mission_request_list_message(3, 1, 0)) == []
    h.out.clear()
    h.v.handle(wire(cl(1, 100, M.MAV_CMD_REQUEST_MESSAGE, 0, 259, 0, 0, 0, 0, 0, 0)), "L")
    comps = [(c, m.get_type()) for c, m, _ in h.out]
    assert comps == [(100, "COMMAND_ACK"), (100, "CAMERA_INFORMATION")]
    assert all(d == "L" for _, _, d in h.out)  # replies go where the request came from


# ------------------------------------------------------------------------------------------ telemetry
def test_telemetry_fields() -> None:
    h = Harness()
    h.run(2)
    hb = h.v.msg_heartbeat()
    assert (hb.type, hb.autopilot, hb.custom_mode) == (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0)
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    cam = h.v.msg_camera_heartbeat()
    assert (cam.type, cam.autopilot, cam.system_status) == (
        M.MAV_TYPE_CAMERA,
        M.MAV_AUTOPILOT_INVALID,
        M.MAV_STATE_ACTIVE,
    )
    bs = h.v.msg_battery_status()
    assert list(bs.voltages[4:]) == [65535] * 6 and all(3000 < v < 4300 for v in bs.voltages[:4])
    assert list(bs.voltages_ext) == [0, 0, 0, 0]
    assert bs.battery_remaining == 100 and bs.charge_state == M.MAV_BATTERY_CHARGE_STATE_OK
    assert bs.current_battery == round(h.v.battery.current_a * 100) > 0
    ss = h.v.msg_sys_status()
    assert ss.voltage_battery == pytest.approx(sum(bs.voltages[:4]), abs=4)
    assert ss.battery_remaining == 100
    gp = h.v.msg_global_position_int()
    assert gp.time_boot_ms == 2000 and gp.alt == 584000 and gp.relative_alt == 0
    mc = h.v.msg_mission_current()
    assert mc.total == 65535 and mc.mission_state == M.MISSION_STATE_NO_MISSION
    assert h.v.msg_extended_sys_state().landed_state == M.MAV_LANDED_STATE_ON_GROUND
    airborne(h, 10)
    gp = h.v.msg_global_position_int()
    assert gp.relative_alt == 10000 and gp.alt == 594000
    assert not math.isnan(h.v.msg_battery_status().time_remaining)


def test_read_only_parameters() -> None:
    h = Harness(battery=BatteryParams(capacity_mah=6000))
    values = h.send(M.MAVLink_param_request_list_message(1, 1))
    assert values and all(v.get_type() == "PARAM_VALUE" and v.param_count == len(values) for v in values)
    by_name = {v.param_id: v.param_value for v in values}
    assert by_name["BATT_CAPACITY"] == 6000 and by_name["SYSID_THISMAV"] == 1 and by_name["WPNAV_SPEED"] == 1000
    (one,) = h.send(M.MAVLink_param_request_read_message(1, 1, b"RTL_ALT", -1))
    assert one.param_value == 3000
    (idx,) = h.send(M.MAVLink_param_request_read_message(1, 1, b"", 0))
    assert idx.param_id == "SYSID_THISMAV"
    replies = h.send(M.MAVLink_param_set_message(1, 1, b"BATT_CAPACITY", 1.0, M.MAV_PARAM_TYPE_REAL32))
    assert [r.param_value for r in replies if r.get_type() == "PARAM_VALUE"] == [6000]
    assert h.send(M.MAVLink_param_request_read_message(1, 1, b"NOPE", -1)) == []


def test_mid_mission_landing_continues_with_the_next_takeoff() -> None:
    h = Harness()
    items = [*plan((40, 0, 10), takeoff=10)]
    items += [
        item(3, M.MAV_CMD_NAV_LAND),
        item(4, TAKEOFF, alt=10),
        item(5, M.MAV_CMD_NAV_WAYPOINT, *offset(0, 0), 10),
        item(6, M.MAV_CMD_NAV_LAND),
    ]
    h.upload(items)
    h.set_mode(GUIDED)
    h.command(ARM, 1)
    h.command(M.MAV_CMD_MISSION_START)
    h.run_until(lambda: h.v.mission_state == M.MISSION_STATE_COMPLETE, 300)
    assert reached(h) == [1, 2, 3, 4, 5, 6]
    assert h.v.landed and not h.v.armed and h.v.at_home()


def test_pause_resume_and_clear_refused_while_running() -> None:
    h = Harness()
    h.upload(plan((200, 0, 20), (200, 200, 20)))
    h.set_mode(GUIDED)
    h.command(ARM, 1)
    h.command(M.MAV_CMD_MISSION_START)
    h.run(12)
    assert h.v.mission_seq == 2
    replies = h.send(M.MAVLink_mission_clear_all_message(1, 1, 0))
    assert replies[-1].get_type() == "MISSION_ACK" and replies[-1].type == M.MAV_MISSION_ERROR
    assert h.set_mode(CopterMode.LOITER) == ACC
    assert h.v.mission_state == M.MISSION_STATE_PAUSED
    pos = h.v.position
    h.run(5)
    assert h.v.position == pos  # holds
    assert h.set_mode(AUTO) == ACC
    assert h.v.mission_seq == 2 and h.v.mission_state == M.MISSION_STATE_ACTIVE  # resumed, not restarted
    h.run_until(lambda: h.v.mission_state == M.MISSION_STATE_COMPLETE, 120)
    assert reached(h) == [1, 2, 3]


def test_random_faults_reproducible_per_seed() -> None:
    import random as _random

    from sitl_mock.faults import RandomFaultRates

    rates = RandomFaultRates({FaultKind.GPS_LOST: 60.0, FaultKind.CAMERA_DEAD: 30.0}, airborne_only=False)

    def history(seed: str) -> list[str]:
        h = Harness(random_faults=rates, rng=_random.Random(seed))
        h.run(600, step=1.0)
        return [t for t in h.texts() if "GPS" in t or "Camera" in t]

    first = history("a")
    assert first and history("a") == first  # the same seed replays the same faults
