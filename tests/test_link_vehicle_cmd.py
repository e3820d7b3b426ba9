"""COMMAND_LONG builders, CommandTracker retries/acks and Sequence ordering (pure, scripted vehicle)."""

from __future__ import annotations

from typing import Any

import pytest

from gcs_assign.mavlink.commands import (
    COPTER_MODES,
    CommandTracker,
    Pause,
    Sequence,
    WaitFor,
    cmd_arm,
    cmd_disarm,
    cmd_land,
    cmd_mission_start,
    cmd_request_message,
    cmd_rtl,
    cmd_set_mode,
    cmd_takeoff,
    command_long,
    launch_sequence,
    mode_number,
    result_name,
)
from gcs_assign.mavlink.link import mavlink
from gcs_assign.mavlink.mission_transfer import MissionUpload, waypoint_items

GCS = (254, 191)


def carry(msg: Any, sysid: int, compid: int) -> Any:
    """Pack with (sysid, compid) and decode, so the header is real."""
    packer = mavlink.MAVLink(None, sysid, compid)
    parser = mavlink.MAVLink(None)
    (out,) = parser.parse_buffer(msg.pack(packer))
    return out


def ack(command: int, result: int, sysid: int = 1, target: tuple[int, int] = GCS, progress: int = 0) -> Any:
    enc = mavlink.MAVLink(None, sysid, 1)
    return carry(enc.command_ack_encode(command, result, progress, 0, *target), sysid, 1)


class AckingVehicle:
    """Answers COMMAND_LONG with a scripted result per command (None = silent), records what it got."""

    def __init__(self, results: dict[int, int | None] | None = None, lose_first: int = 0) -> None:
        self.results = results or {}
        self.lose_first = lose_first
        self.got: list[tuple[int, int, tuple[float, ...]]] = []
        self.custom_mode = 0
        self.armed = False

    def handle(self, msg: Any) -> list[Any]:
        if msg.get_type() == "COMMAND_LONG":
            self.got.append(
                (
                    msg.command,
                    msg.confirmation,
                    (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7),
                )
            )
            if self.lose_first > 0:
                self.lose_first -= 1
                return []
            res = self.results.get(msg.command, mavlink.MAV_RESULT_ACCEPTED)
            if res is None:
                return []
            if res == mavlink.MAV_RESULT_ACCEPTED:
                if msg.command == mavlink.MAV_CMD_DO_SET_MODE:
                    self.custom_mode = int(msg.param2)
                if msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                    self.armed = msg.param1 == 1
            return [ack(msg.command, res)]
        if msg.get_type() == "MISSION_COUNT":
            enc = mavlink.MAVLink(None, 1, 1)
            self._count = msg.count
            return [carry(enc.mission_request_int_encode(*GCS, 0, 0), 1, 1)]
        if msg.get_type() == "MISSION_ITEM_INT":
            enc = mavlink.MAVLink(None, 1, 1)
            if msg.seq + 1 < self._count:
                return [carry(enc.mission_request_int_encode(*GCS, msg.seq + 1, 0), 1, 1)]
            return [carry(enc.mission_ack_encode(*GCS, 0, 0), 1, 1)]
        return []

    def heartbeat(self) -> Any:
        enc = mavlink.MAVLink(None, 1, 1)
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        return carry(
            enc.heartbeat_encode(
                mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.custom_mode, 4
            ),
            1,
            1,
        )


def drive(step: Any, vehicle: AckingVehicle, t_end: float = 30.0, dt: float = 0.05, hb: bool = False) -> float:
    now = 0.0
    out = list(step.start(now))
    while step.state == "running" and now < t_end:
        while out:
            m = carry(out.pop(0), *GCS)
            for reply in vehicle.handle(m):
                out.extend(step.on_message(reply, now))
        now = round(now + dt, 6)
        if hb and round(now * 20) % 20 == 0:
            out.extend(step.on_message(vehicle.heartbeat(), now))
        out.extend(step.tick(now))
    return now


def tracker(cmd: Any, **kw: Any) -> CommandTracker:
    return CommandTracker(1, cmd, 1, gcs_sysid=GCS[0], gcs_compid=GCS[1], **kw)


def test_builders():
    arm = command_long(1, 1, cmd_arm())
    assert arm.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM and arm.param1 == 1 and arm.param2 == 0
    assert command_long(1, 1, cmd_disarm(force=True)).param2 == 21196
    to = command_long(3, 1, cmd_takeoff(25.0))
    assert to.command == mavlink.MAV_CMD_NAV_TAKEOFF and to.param7 == 25.0 and to.target_system == 3
    mode = command_long(1, 1, cmd_set_mode("guided"))
    assert mode.command == mavlink.MAV_CMD_DO_SET_MODE
    assert mode.param1 == mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and mode.param2 == 4
    assert COPTER_MODES["AUTO"] == 3 and COPTER_MODES["LOITER"] == 5 and COPTER_MODES["RTL"] == 6
    assert COPTER_MODES["LAND"] == 9 and mode_number("STABILIZE") == 0
    assert command_long(1, 1, cmd_mission_start()).command == mavlink.MAV_CMD_MISSION_START
    assert command_long(1, 1, cmd_rtl()).command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH
    assert command_long(1, 1, cmd_land()).command == mavlink.MAV_CMD_NAV_LAND
    rq = command_long(1, 1, cmd_request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION))
    assert rq.command == mavlink.MAV_CMD_REQUEST_MESSAGE and rq.param1 == 242
    with pytest.raises(ValueError):
        cmd_set_mode("WARP")
    with pytest.raises(ValueError):
        cmd_takeoff(0.0)
    assert result_name(mavlink.MAV_RESULT_DENIED) == "MAV_RESULT_DENIED"


def test_tracker_accepted_first_try():
    t, veh = tracker(cmd_arm()), AckingVehicle()
    drive(t, veh)
    assert t.state == "done" and t.result == "MAV_RESULT_ACCEPTED" and t.retries == 0
    assert [g[1] for g in veh.got] == [0]


def test_tracker_retries_with_confirmation_then_succeeds():
    t, veh = tracker(cmd_set_mode("AUTO")), AckingVehicle(lose_first=2)
    drive(t, veh)
    assert t.state == "done" and t.retries == 2
    assert [g[1] for g in veh.got] == [0, 1, 2]


def test_tracker_no_ack_fails_after_three_retries():
    t, veh = tracker(cmd_takeoff(10.0)), AckingVehicle({mavlink.MAV_CMD_NAV_TAKEOFF: None})
    drive(t, veh)
    assert t.state == "failed" and t.result == "TIMEOUT" and t.retries == 3
    assert [g[1] for g in veh.got] == [0, 1, 2, 3]
    assert "MAV_CMD_NAV_TAKEOFF" in t.error and "3 retries" in t.error
    assert t.finished_at == pytest.approx(4.0, abs=0.06)


@pytest.mark.parametrize(
    "result", [mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_FAILED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED]
)
def test_tracker_refusal_fails_with_result_name(result):
    t = tracker(cmd_arm())
    drive(t, AckingVehicle({mavlink.MAV_CMD_COMPONENT_ARM_DISARM: result}))
    assert t.state == "failed" and t.result == result_name(result) and t.retries == 0
    assert t.error.startswith(result_name(result))


def test_tracker_in_progress_waits_without_resending():
    t = tracker(cmd_takeoff(10.0), in_progress_timeout_s=3.0)
    out = t.start(0.0)
    assert len(out) == 1
    assert t.on_message(ack(mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_RESULT_IN_PROGRESS, progress=40), 0.2) == []
    assert t.tick(1.5) == [] and t.state == "running" and t.progress == 40
    t.on_message(ack(mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_RESULT_ACCEPTED), 2.0)
    assert t.state == "done" and t.retries == 0
    t2 = tracker(cmd_takeoff(10.0), in_progress_timeout_s=3.0)
    t2.start(0.0)
    t2.on_message(ack(mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_RESULT_IN_PROGRESS), 0.2)
    assert t2.tick(3.3) == [] and t2.state == "failed" and t2.result == "TIMEOUT"


def test_tracker_ignores_other_commands_vehicles_and_gcs():
    t = tracker(cmd_arm())
    t.start(0.0)
    assert t.on_message(ack(mavlink.MAV_CMD_NAV_TAKEOFF, 0), 0.1) == []
    assert t.on_message(ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, sysid=2), 0.1) == []
    assert t.on_message(ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, target=(255, 190)), 0.1) == []
    assert t.state == "running"
    t.on_message(ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, target=(0, 0)), 0.1)  # broadcast ack counts
    assert t.state == "done"


def test_tracker_confirm_predicate():
    t = tracker(cmd_set_mode("GUIDED"), confirm=lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == 4)
    veh = AckingVehicle({mavlink.MAV_CMD_DO_SET_MODE: None})
    t.start(0.0)
    veh.custom_mode = 4
    t.on_message(veh.heartbeat(), 0.5)
    assert t.state == "done" and t.result == "CONFIRMED"


def test_sequence_runs_in_order():
    items = waypoint_items((47.0, 8.0), [(47.001, 8.001)], 20.0)
    up = MissionUpload(1, 1, items, gcs_sysid=GCS[0], gcs_compid=GCS[1])
    seq = launch_sequence(up, 1, 20.0, gcs_sysid=GCS[0], gcs_compid=GCS[1])
    veh = AckingVehicle()
    drive(seq, veh)
    assert seq.state == "done", seq.error
    assert [g[0] for g in veh.got] == [
        mavlink.MAV_CMD_DO_SET_MODE,
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
        mavlink.MAV_CMD_NAV_TAKEOFF,
        mavlink.MAV_CMD_DO_SET_MODE,
        mavlink.MAV_CMD_MISSION_START,
    ]
    assert [g[2][1] for g in veh.got if g[0] == mavlink.MAV_CMD_DO_SET_MODE] == [4.0, 3.0]
    assert up.state == "done" and veh.armed


def test_sequence_reports_the_failed_step():
    veh = AckingVehicle({mavlink.MAV_CMD_COMPONENT_ARM_DISARM: mavlink.MAV_RESULT_DENIED})
    seq = Sequence([tracker(cmd_set_mode("GUIDED")), tracker(cmd_arm()), tracker(cmd_takeoff(10.0))], name="go")
    drive(seq, veh)
    assert seq.state == "failed"
    assert seq.failed_step == 1 and seq.failed_step_name == "arm"
    assert "step 2/3 (arm)" in seq.error and "MAV_RESULT_DENIED" in seq.error
    assert seq.result == "MAV_RESULT_DENIED"
    assert [g[0] for g in veh.got] == [mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_COMPONENT_ARM_DISARM]


def test_sequence_waitfor_pause_and_factories():
    veh = AckingVehicle()
    armed = WaitFor(
        "armed heartbeat",
        lambda m: m.get_type() == "HEARTBEAT" and bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
        timeout_s=3.0,
    )
    seq = Sequence([lambda: tracker(cmd_arm()), armed, Pause(0.5), lambda: tracker(cmd_takeoff(5.0))])
    drive(seq, veh, hb=True)
    assert seq.state == "done", seq.error
    assert armed.state == "done"
    never = Sequence([WaitFor("never", lambda m: False, timeout_s=1.0)])
    drive(never, veh)
    assert never.state == "failed" and "never" in never.error and never.result == "TIMEOUT"


def test_sequence_cancel_cancels_running_upload():
    up = MissionUpload(1, 1, waypoint_items((47.0, 8.0), [], 10.0))
    seq = Sequence([up])
    assert [m.get_type() for m in seq.start(0.0)] == ["MISSION_COUNT"]
    out = seq.cancel(0.5)
    assert [m.get_type() for m in out] == ["MISSION_ACK"]
    assert out[0].type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert seq.state == "failed" and seq.failed_step == 0 and up.result == "CANCELLED"


def test_airborne_retask_sequence():
    up = MissionUpload(1, 1, waypoint_items((47.0, 8.0), [(47.001, 8.0)], 10.0, takeoff=False))
    seq = launch_sequence(up, 1, 10.0, airborne=True)
    veh = AckingVehicle()
    drive(seq, veh)
    assert seq.state == "done", seq.error
    # MISSION_START last: ArduCopter leaves a completed mission stopped (real SITL hovered in AUTO without it)
    assert [g[0] for g in veh.got] == [
        mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_MISSION_START
    ]  # fmt: skip
