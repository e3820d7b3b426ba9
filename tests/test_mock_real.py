"""What sitl_mock learned from the real ArduCopter SITL (docs/mock.md): streams on request, boot readiness,
no camera unless configured, no EXTENDED_SYS_STATE, failsafes as measured, battery swap by reboot, a refusing
vehicle and a PX4 personality. One vehicle without sockets, except the wire tests at the end."""

from __future__ import annotations

import pytest
from test_mock_support import Gcs, Harness, M, item, offset, plan

from sitl_mock import Fleet
from sitl_mock.dialect import Px4Auto, Px4Main, px4_custom_mode
from sitl_mock.faults import Fault, FaultKind
from sitl_mock.mav import CopterMode
from sitl_mock.params import AutopilotParams, MaintenanceParams, ScheduledFault
from sitl_mock.streams import STREAM_GROUPS

ACC, FAILED = M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_FAILED
ARM, TAKEOFF = M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_NAV_TAKEOFF
SYS_STATUS, GPS_RAW, MISSION_CURRENT = 1, 24, 42
GPI, BATTERY, EKF, ESS, HB = 33, 147, 193, 245, 0
REBOOT = M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN


def on(h: Harness) -> set[int]:
    """Message ids the vehicle streams now."""
    return {mid for mid, iv in h.v.intervals.items() if iv is not None}


def request_stream(h: Harness, stream: int, rate: int, start: int = 1) -> None:
    assert h.send(M.MAVLink_request_data_stream_message(1, 1, stream, rate, start)) == []  # no ACK, as ArduPilot


def fly(h: Harness, alt: float = 20.0) -> None:
    assert h.set_mode(CopterMode.GUIDED) == ACC
    assert h.command(ARM, 1) == ACC
    assert h.command(TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == ACC
    h.run_until(lambda: h.v.relative_alt >= alt - 1e-9, 60)


# ------------------------------------------------------------------------------------------ streams
def test_only_heartbeat_until_asked_then_per_message_intervals() -> None:
    h = Harness(autopilot=AutopilotParams(ready_s=0.0))
    assert on(h) == {HB}
    assert h.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, SYS_STATUS, 200000) == ACC
    assert on(h) == {HB, SYS_STATUS} and h.v.intervals[SYS_STATUS] == pytest.approx(0.2)
    assert h.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, GPI, 0) == ACC  # 0 = the default rate
    assert h.v.intervals[GPI] == pytest.approx(0.25)
    h.clock.t += 1  # not a duplicate of the command before
    assert h.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, SYS_STATUS, -1) == ACC
    assert on(h) == {HB, GPI}


def test_request_data_stream_groups_as_ardupilot() -> None:
    h = Harness(autopilot=AutopilotParams(ready_s=0.0))
    request_stream(h, M.MAV_DATA_STREAM_EXTENDED_STATUS, 2)
    assert on(h) == {HB, SYS_STATUS, GPS_RAW, MISSION_CURRENT}
    assert h.v.intervals[SYS_STATUS] == pytest.approx(0.5)
    request_stream(h, M.MAV_DATA_STREAM_POSITION, 4)
    request_stream(h, M.MAV_DATA_STREAM_EXTRA3, 1)
    assert on(h) == {HB, SYS_STATUS, GPS_RAW, MISSION_CURRENT, GPI, BATTERY, EKF}
    request_stream(h, M.MAV_DATA_STREAM_EXTENDED_STATUS, 2, start=0)  # stop
    assert on(h) == {HB, GPI, BATTERY, EKF}
    request_stream(h, M.MAV_DATA_STREAM_ALL, 0)  # rate 0 = off
    assert on(h) == {HB}
    request_stream(h, M.MAV_DATA_STREAM_ALL, 1)
    assert ESS not in on(h)  # EXTENDED_SYS_STATE belongs to no group (real ArduCopter)
    assert all(ESS not in g and HB not in g for g in STREAM_GROUPS.values())


def test_request_message_once_and_reboot_turns_streams_off() -> None:
    h = Harness(autopilot=AutopilotParams(ready_s=0.0))
    replies = h.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, EKF, 0, 0, 0, 0, 0, 0))
    assert [r.get_type() for r in replies] == ["COMMAND_ACK", "EKF_STATUS_REPORT"]
    assert on(h) == {HB}  # one message, no stream
    request_stream(h, M.MAV_DATA_STREAM_ALL, 2)
    h.run(5)
    assert h.v.time_boot_ms() == 5000
    assert h.command(REBOOT, 1) == ACC
    assert on(h) == {HB} and h.v.time_boot_ms() == 0 and h.v.boots == 2
    h.run(1)
    assert h.v.time_boot_ms() == 1000


def test_streams_always_keeps_the_old_set() -> None:
    h = Harness(autopilot=AutopilotParams(ready_s=0.0, streams="always"))
    assert on(h) == {HB, SYS_STATUS, GPS_RAW, MISSION_CURRENT, GPI, BATTERY, ESS}


def test_reboot_refused_when_armed() -> None:
    h = Harness()
    fly(h, 10)
    assert h.command(REBOOT, 1) == FAILED and h.v.boots == 1


# ------------------------------------------------------------------------------------------ readiness
def test_arming_refused_until_ready_then_accepted_and_again_after_reboot() -> None:
    h = Harness(autopilot=AutopilotParams(ready_s=10.0))
    h.set_mode(CopterMode.GUIDED)
    n = len(h.out)
    assert h.command(ARM, 1) == FAILED
    assert "Arm: Need Position Estimate" in h.texts(n)
    ss = h.v.msg_sys_status()
    assert ss.onboard_control_sensors_present & M.MAV_SYS_STATUS_PREARM_CHECK
    assert not ss.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    assert h.v.msg_ekf_status_report().flags == 167  # as measured before the EKF is ready
    assert h.v.msg_gps_raw_int().fix_type == M.GPS_FIX_TYPE_RTK_FIXED  # the SITL GPS has its fix already
    h.run(9.5)
    assert h.command(ARM, 1) == FAILED
    h.run(0.5)
    assert h.v.msg_sys_status().onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    assert h.v.msg_ekf_status_report().flags == 831
    assert h.command(ARM, 1) == ACC
    h.clock.t += 1
    assert h.command(ARM, 0) == ACC
    assert h.command(REBOOT, 1) == ACC
    h.set_mode(CopterMode.GUIDED)
    h.clock.t += 1
    assert h.command(ARM, 1) == FAILED  # the wait starts again at boot
    h.run(10)
    h.clock.t += 1
    assert h.command(ARM, 1) == ACC


def test_prearm_failure_repeated_every_30_s_while_disarmed() -> None:
    h = Harness(autopilot=AutopilotParams(ready_s=100.0))
    h.set_mode(CopterMode.GUIDED)
    h.run(65)
    assert h.texts().count("PreArm: Need Position Estimate") == 3  # at 0, 30 and 60 s
    h.set_mode(CopterMode.STABILIZE)
    h.run(30)
    assert "PreArm: AHRS: waiting for home" in h.texts()


# ------------------------------------------------------------------------------------------ camera
def test_no_camera_component_when_configured_away() -> None:
    h = Harness(autopilot=AutopilotParams(ready_s=0.0, camera=0))
    assert h.v.msg_camera_heartbeat() is None
    cmd = M.MAVLink_command_long_message(1, 100, M.MAV_CMD_REQUEST_MESSAGE, 0, 259, 0, 0, 0, 0, 0, 0)
    assert h.send(cmd) == []  # nobody at compid 100
    assert Harness().v.msg_camera_heartbeat() is not None  # the default keeps the paper demo's camera


# ------------------------------------------------------------------------------------------ failsafes
def test_no_extended_sys_state_unless_asked() -> None:
    h = Harness(autopilot=AutopilotParams(ready_s=0.0))
    assert ESS not in on(h)
    assert h.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, ESS, 1000000) == ACC  # real ArduCopter sends it when asked
    assert ESS in on(h)


def test_gps_lost_in_flight_as_real_ardupilot() -> None:
    h = Harness(faults=[ScheduledFault(20.0, Fault(FaultKind.GPS_LOST), duration=120.0)])
    h.upload(plan((300, 0, 20)))
    h.set_mode(CopterMode.GUIDED)
    h.command(ARM, 1)
    h.command(M.MAV_CMD_MISSION_START)
    h.run(21)
    assert h.v.mode == "AUTO" and h.v.msg_gps_raw_int().fix_type == M.GPS_FIX_TYPE_NO_FIX  # fix lost at once
    assert h.v.msg_heartbeat().system_status == M.MAV_STATE_ACTIVE
    h.run(7)
    assert h.v.mode == "LAND" and "EKF variance" in h.texts()  # the EKF failsafe some seconds later
    assert h.v.msg_heartbeat().system_status == M.MAV_STATE_CRITICAL
    assert h.v.msg_gps_raw_int().fix_type == M.GPS_FIX_TYPE_NO_FIX
    ss = h.v.msg_sys_status()
    for field in ("present", "enabled", "health"):
        assert getattr(ss, f"onboard_control_sensors_{field}") & M.MAV_SYS_STATUS_SENSOR_GPS
    h.run_until(lambda: h.v.landed and not h.v.armed, 60)
    assert h.v.msg_heartbeat().system_status == M.MAV_STATE_CRITICAL  # latched on the ground
    h.set_mode(CopterMode.STABILIZE)  # LAND refuses no GPS mode change away from it on the ground
    assert h.set_mode(CopterMode.GUIDED) == FAILED
    h.run_until(lambda: h.v.msg_gps_raw_int().fix_type != M.GPS_FIX_TYPE_NO_FIX, 200)
    assert h.v.msg_heartbeat().system_status == M.MAV_STATE_STANDBY


def test_gps_lost_on_the_ground_is_not_critical() -> None:
    h = Harness()
    h.v.inject_fault(Fault(FaultKind.GPS_LOST))
    assert h.v.msg_heartbeat().system_status == M.MAV_STATE_STANDBY
    h.set_mode(CopterMode.LAND)
    assert h.v.msg_sys_status().onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK  # LAND needs no GPS
    h.set_mode(CopterMode.STABILIZE)
    assert h.set_mode(CopterMode.GUIDED) == FAILED


@pytest.mark.parametrize(("act", "mode"), [(2, "RTL"), (1, "LAND"), (0, "GUIDED")])
def test_battery_low_failsafe_follows_batt_fs_low_act(act: int, mode: str) -> None:
    h = Harness(initial_soc=0.205, autopilot=AutopilotParams(ready_s=0.0, batt_fs_low_act=act))
    fly(h, 10)
    h.goto(2000, 0, 10)
    h.run_until(lambda: h.v.batt_failsafe >= 1, 120)
    assert h.v.mode == mode
    assert h.v.msg_heartbeat().system_status == M.MAV_STATE_CRITICAL


def test_disarmed_copter_accepts_rtl_and_sits_in_it_without_charging() -> None:
    h = Harness(initial_soc=0.5, maintenance=MaintenanceParams())
    assert h.set_mode(CopterMode.RTL) == ACC
    h.run(120)
    assert h.v.mode == "RTL" and h.v.landed and not h.v.armed and h.v.state == "landed"
    assert h.v.soc < 0.5  # the pack never recharges by itself


def test_battery_swap_by_reboot() -> None:
    maint = MaintenanceParams(charge="swap", charge_s=20.0, charge_below_soc=0.9)
    h = Harness(initial_soc=0.5, maintenance=maint)
    h.run(3)
    assert h.set_mode(CopterMode.RTL) == ACC  # landed at home below 90 %: the operator swaps the pack
    assert h.v.in_maintenance and h.v.state == "swapping" and h.v.silent
    n, soc = len(h.out), h.v.soc
    assert h.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 1, 0, 0, 0, 0, 0, 0)) == []
    h.run(19)
    assert h.out[n:] == [] and h.v.soc == soc  # powered off: silent, no draw
    h.run(2)
    assert not h.v.silent and not h.v.in_maintenance and h.v.boots == 2
    assert h.v.soc == pytest.approx(1.0, abs=1e-4) and h.v.battery.consumed_mah < 1.0  # a full pack, 1 s drawn
    assert h.v.time_boot_ms() < 2000  # time_boot_ms restarted at the swap
    assert h.v.mode == "STABILIZE" and h.v.intervals[SYS_STATUS] is None
    assert "Battery swapped: booted on a full pack" in h.texts()


# ------------------------------------------------------------------------------------------ refusals
def test_deny_missions_answers_every_count_with_denied() -> None:
    h = Harness(autopilot=AutopilotParams(ready_s=0.0, deny_missions=True))
    for _ in range(3):
        replies = h.send(M.MAVLink_mission_count_message(1, 1, 3, 0))
        assert [(r.get_type(), r.type) for r in replies] == [("MISSION_ACK", M.MAV_MISSION_DENIED)]
    assert h.v.mission_server.uploads_denied == 3 and h.v.mission_server.count() == 1


# ------------------------------------------------------------------------------------------ PX4
def px4_mode(h: Harness, main: int, sub: int = 0) -> int:
    return h.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)


def px4_plan() -> list:
    """PX4 missions have no home placeholder: seq 0 is the takeoff."""
    lat, lon = offset(200, 0)
    return [
        item(0, M.MAV_CMD_NAV_TAKEOFF, alt=20.0),
        item(1, M.MAV_CMD_NAV_WAYPOINT, lat, lon, 20.0),
        item(2, M.MAV_CMD_NAV_WAYPOINT, *offset(200, 100), 20.0),
    ]


def test_px4_heartbeat_and_mode_layout() -> None:
    h = Harness(autopilot=AutopilotParams(autopilot="px4", ready_s=0.0))
    hb = h.v.msg_heartbeat()
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4 and hb.custom_mode == Px4Main.MANUAL << 16
    assert on(h) >= {HB, SYS_STATUS, GPI, ESS}  # PX4 streams from boot
    assert px4_mode(h, Px4Main.AUTO, Px4Auto.LOITER) == ACC
    assert h.v.msg_heartbeat().custom_mode == (4 << 16) | (3 << 24)
    assert h.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4) == FAILED  # ArduCopter GUIDED
    assert h.v.mode == "LOITER"
    replies = h.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4))  # GUIDED as SET_MODE
    assert [r.result for r in replies if r.get_type() == "COMMAND_ACK"] == [FAILED]
    replies = h.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4_custom_mode(4, 6)))
    assert [r.result for r in replies if r.get_type() == "COMMAND_ACK"] == [ACC] and h.v.mode == "LAND"


def test_px4_mission_has_no_home_item_and_flies_with_mission_start_and_rtl() -> None:
    h = Harness(autopilot=AutopilotParams(autopilot="px4", ready_s=0.0))
    items = px4_plan()
    assert h.upload(items) == M.MAV_MISSION_ACCEPTED
    stored = h.v.mission
    assert len(stored) == 3 and stored[0].command == M.MAV_CMD_NAV_TAKEOFF and stored[0].seq == 0
    assert h.v.msg_mission_current().total == 3
    assert h.command(ARM, 1) == ACC
    assert h.command(M.MAV_CMD_MISSION_START) == ACC
    assert h.v.msg_heartbeat().custom_mode == px4_custom_mode(Px4Main.AUTO, Px4Auto.MISSION)
    h.run_until(lambda: h.v.mission_seq == 2, 120)
    reached = [m.seq for m in h.of_type("MISSION_ITEM_REACHED")]
    assert reached[:2] == [0, 1]
    assert h.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == ACC
    assert h.v.msg_heartbeat().custom_mode == px4_custom_mode(Px4Main.AUTO, Px4Auto.RTL)
    h.run_until(lambda: h.v.landed, 200)
    assert h.v.at_home()


def test_px4_takeoff_mode_climbs_then_holds() -> None:
    h = Harness(autopilot=AutopilotParams(autopilot="px4", ready_s=0.0))
    assert px4_mode(h, Px4Main.AUTO, Px4Auto.TAKEOFF) == M.MAV_RESULT_DENIED  # disarmed
    assert h.command(ARM, 1) == ACC
    assert h.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 15.0) == ACC
    h.run(1)
    assert h.v.msg_heartbeat().custom_mode == px4_custom_mode(Px4Main.AUTO, Px4Auto.TAKEOFF)
    h.run_until(lambda: h.v.relative_alt >= 15.0 - 1e-9, 30)
    h.run(1)
    assert h.v.msg_heartbeat().custom_mode == px4_custom_mode(Px4Main.AUTO, Px4Auto.LOITER)


# ------------------------------------------------------------------------------------------ over the wire
@pytest.mark.integration
def test_fleet_default_is_heartbeat_only_until_asked_and_after_reboot() -> None:
    gcs = Gcs()
    try:
        with Fleet(n=1, outs=[gcs.url], speed=10.0, camera="none", ready_s=0.0) as fleet:
            gcs.discover([1])
            gcs.pump(1.0)  # 10 simulated seconds
            assert {m.get_type() for _, m in gcs.log} == {"HEARTBEAT"}
            assert {m.get_srcComponent() for _, m in gcs.log} == {1}  # no camera component
            assert gcs.command(1, M.MAV_CMD_SET_MESSAGE_INTERVAL, SYS_STATUS, 100000).result == ACC
            gcs.expect("SYS_STATUS", 1)
            assert gcs.command(1, REBOOT, 1).result == ACC
            gcs.pump(0.3)
            mark = len(gcs.log)
            gcs.pump(1.0)
            assert {m.get_type() for _, m in gcs.log[mark:]} == {"HEARTBEAT"}
            assert fleet.reboot(1, full_pack=True) and fleet.vehicle(1).boots == 3
    finally:
        gcs.close()


def test_nan_params_mean_unused() -> None:
    h = Harness()
    h.set_mode(CopterMode.GUIDED)
    nan = float("nan")
    assert h.command(ARM, 1, nan, nan, nan, nan, nan, nan) == ACC  # as MAVSDK sends an arm
