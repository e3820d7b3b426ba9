"""Autopilot dialects: chosen from HEARTBEAT.autopilot; PX4 main/sub modes; launch/RTL sequences and their fallbacks."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import pytest

from gcs_assign.autopilot import for_heartbeat
from gcs_assign.autopilot.modes import px4_mode_name, px4_mode_number, px4_pack, px4_split
from gcs_assign.mavlink.commands import COPTER_MODES, Fallback, Pause, SetCurrentMessage, cmd_set_mode, mode_name
from gcs_assign.mavlink.link import mavlink

HOME = (47.397742, 8.545594, 488.0)
WPS = [(47.3980, 8.5460, 20.0), (47.3985, 8.5465, 20.0)]
M = mavlink
VEH = M.MAVLink(None, 1, 1)

Reply = Callable[[Any], list[Any]]


def from_vehicle(msg: Any) -> Any:
    return M.MAVLink(None).parse_buffer(msg.pack(VEH))[0]


def ack(cmd: int, result: int) -> Any:
    return from_vehicle(VEH.command_ack_encode(cmd, result, 0, 0, 254, 191))


def drive(step: Any, vehicle: Reply, t_end: float = 30.0) -> list[Any]:
    """Run a step against a scripted vehicle on a simulated clock; returns every message the station sent."""
    sent: list[Any] = []
    now = 0.0
    out = list(step.start(now))
    while now < t_end and step.state == "running":
        while out:
            m = out.pop(0)
            sent.append(m)
            for reply in vehicle(m):
                out += step.on_message(reply, now)
        now = round(now + 0.05, 6)
        out += step.tick(now)
    sent += out
    return sent


def commands(sent: list[Any]) -> list[tuple[int, float, float, float]]:
    """(command, param1..3) of each distinct command sent (retransmissions collapsed)."""
    out: list[tuple[int, float, float, float]] = []
    for m in sent:
        if m.get_type() == "COMMAND_LONG" and m.confirmation == 0:
            out.append((m.command, m.param1, m.param2, m.param3))
    return out


class Px4Like:
    """A scripted PX4: accepts arm and DO_SET_MODE to known main/sub modes; MISSION_START and RTL as configured."""

    def __init__(self, *, mission_start: int | None, rtl: int | None, modes: set[str] | None = None) -> None:
        self.mission_start, self.rtl = mission_start, rtl
        self.modes = modes
        self.custom_mode = px4_pack(4, 3)  # AUTO.LOITER
        self.armed = False

    def __call__(self, m: Any) -> list[Any]:
        if m.get_type() != "COMMAND_LONG":
            return []
        if m.command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = True
            return [ack(m.command, M.MAV_RESULT_ACCEPTED)]
        if m.command == M.MAV_CMD_DO_SET_MODE:
            name = px4_mode_name(px4_pack(int(m.param2), int(m.param3)))
            ok = int(m.param1) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and (self.modes is None or name in self.modes)
            if ok:
                self.custom_mode = px4_pack(int(m.param2), int(m.param3))
            return [ack(m.command, M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_TEMPORARILY_REJECTED)]
        if m.command == M.MAV_CMD_MISSION_START and self.mission_start is not None:
            if self.mission_start == M.MAV_RESULT_ACCEPTED:
                self.custom_mode = px4_pack(4, 4)
            return [ack(m.command, self.mission_start)]
        if m.command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH and self.rtl is not None:
            if self.rtl == M.MAV_RESULT_ACCEPTED:
                self.custom_mode = px4_pack(4, 5)
            return [ack(m.command, self.rtl)]
        return []  # unanswered, as MAVSDK's server leaves MISSION_START and RTL


def done() -> Pause:
    """A finished stand-in for the upload step."""
    return Pause(0.0, "upload")


# ------------------------------------------------------------------------------------------- choice and modes


def test_dialect_is_chosen_from_heartbeat_autopilot() -> None:
    assert for_heartbeat(M.MAV_AUTOPILOT_ARDUPILOTMEGA).name == "ardupilot"
    assert for_heartbeat(None).name == "ardupilot"  # before any heartbeat: today's behaviour
    assert for_heartbeat(M.MAV_AUTOPILOT_PX4).name == "px4"
    assert for_heartbeat(M.MAV_AUTOPILOT_GENERIC).name == "generic"
    assert for_heartbeat(M.MAV_AUTOPILOT_PX4).home_item is False and for_heartbeat(3).home_item is True
    px4 = for_heartbeat(M.MAV_AUTOPILOT_PX4)
    # the names the station compares modes with come from the dialect that decoded them
    assert px4.mode_name(2, 157, 0x04040000) in px4.mission_modes
    assert px4.mode_name(2, 157, 0x05040000) in px4.returning_modes
    assert "RTL" not in px4.returning_modes and "RTL" in for_heartbeat(3).returning_modes


def test_px4_custom_mode_bytes_decode_to_names() -> None:
    px4 = for_heartbeat(M.MAV_AUTOPILOT_PX4)
    # HEARTBEAT.custom_mode values a PX4 SITL reports (main mode in byte 2, sub mode in byte 3)
    assert px4.mode_name(2, 157, 0x04040000) == "AUTO.MISSION"
    assert px4.mode_name(2, 157, 0x05040000) == "AUTO.RTL"
    assert px4.mode_name(2, 157, 0x06040000) == "AUTO.LAND"
    assert px4.mode_name(2, 157, 0x03040000) == "AUTO.LOITER"
    assert px4.mode_name(2, 157, 0x02040000) == "AUTO.TAKEOFF"
    assert px4.mode_name(2, 157, 0x00030000) == "POSCTL"
    assert px4.mode_name(2, 157, 0x01030000) == "POSCTL.ORBIT"
    assert px4.mode_name(2, 157, 0x00010000) == "MANUAL"
    assert px4.mode_name(2, 157, 0x00060000) == "OFFBOARD"
    assert px4.mode_name(2, 157, 6) is None  # an ArduCopter number is no PX4 mode
    assert px4.mode_name(2, 157, 0x63040000) is None and px4.mode_name(2, 157, None) is None
    for name in ("AUTO.MISSION", "AUTO.RTL", "POSCTL", "POSCTL.ORBIT", "MANUAL", "AUTO.PRECLAND"):
        assert px4_mode_name(px4_pack(*px4_mode_number(name))) == name
    assert px4_split(px4_pack(4, 6)) == (4, 6)
    with pytest.raises(ValueError, match="unknown PX4 mode"):
        px4_mode_number("GUIDED")


def test_px4_set_mode_is_do_set_mode_with_main_and_sub() -> None:
    c = for_heartbeat(M.MAV_AUTOPILOT_PX4).set_mode("auto.mission")
    assert c.command == M.MAV_CMD_DO_SET_MODE
    assert c.params[:3] == (float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), 4.0, 4.0)
    assert for_heartbeat(M.MAV_AUTOPILOT_PX4).set_mode("POSCTL").params[:3] == (1.0, 3.0, 0.0)


def test_ardupilot_modes_moved_into_the_dialect_and_still_importable() -> None:
    ap = for_heartbeat(M.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert ap.mode_name(M.MAV_TYPE_QUADROTOR, 217, 6) == "RTL" and ap.mode_name(M.MAV_TYPE_QUADROTOR, 217, 3) == "AUTO"
    assert ap.mode_name(M.MAV_TYPE_FIXED_WING, 217, 6) is None  # ArduPlane numbers differ
    assert COPTER_MODES["GUIDED"] == 4 and mode_name(9) == "LAND"
    assert ap.set_mode("GUIDED") == cmd_set_mode("GUIDED") and ap.set_mode("GUIDED").params[1] == 4.0


def test_generic_modes_from_base_mode_flags() -> None:
    g = for_heartbeat(M.MAV_AUTOPILOT_GENERIC)
    assert g.mode_name(2, M.MAV_MODE_AUTO_ARMED, 0) == "AUTO"
    assert g.mode_name(2, M.MAV_MODE_GUIDED_ARMED, 0) == "GUIDED"
    assert g.mode_name(2, M.MAV_MODE_MANUAL_ARMED, 0) == "MANUAL"
    assert g.mode_name(2, 0, 0) is None
    assert g.set_mode("SAFE_RECOVERY").command == M.MAV_CMD_DO_SET_STANDARD_MODE
    assert g.set_mode("SAFE_RECOVERY").params[0] == float(M.MAV_STANDARD_MODE_SAFE_RECOVERY)


# ------------------------------------------------------------------------------------------- missions


def test_px4_mission_has_takeoff_first_and_no_home_placeholder() -> None:
    px4, ap = for_heartbeat(M.MAV_AUTOPILOT_PX4), for_heartbeat(M.MAV_AUTOPILOT_ARDUPILOTMEGA)
    items = px4.mission_items(HOME, WPS, 20.0, takeoff=True)
    assert [it.command for it in items] == [M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_WAYPOINT]
    assert items[0].frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT and items[0].z == 20.0
    assert (items[0].x, items[0].y) == (round(HOME[0] * 1e7), round(HOME[1] * 1e7)) and math.isnan(items[0].param4)
    assert (items[-1].x, items[-1].y) == (round(WPS[-1][0] * 1e7), round(WPS[-1][1] * 1e7))
    assert [it.command for it in px4.mission_items(HOME, WPS, 20.0, takeoff=False)] == [M.MAV_CMD_NAV_WAYPOINT] * 2
    ap_items = ap.mission_items(HOME, WPS, 20.0, takeoff=True)
    assert len(ap_items) == 4 and ap_items[0].frame == M.MAV_FRAME_GLOBAL_INT  # item 0: ArduPilot's home
    assert px4.same_mission(items, items) and not px4.same_mission(items[1:] + items[:1], items)
    assert ap.same_mission(ap_items, ap_items)


# ------------------------------------------------------------------------------------------- sequences


def test_px4_launch_arms_then_mission_start() -> None:
    veh = Px4Like(mission_start=M.MAV_RESULT_ACCEPTED, rtl=M.MAV_RESULT_ACCEPTED)
    seq = for_heartbeat(M.MAV_AUTOPILOT_PX4).launch_sequence(done(), 1, 20.0, airborne=False)
    sent = drive(seq, veh)
    assert seq.state == "done", seq.error
    assert commands(sent) == [(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0, 0.0), (M.MAV_CMD_MISSION_START, 0.0, 0.0, 0.0)]
    assert not any(c[0] == M.MAV_CMD_NAV_TAKEOFF for c in commands(sent))  # takeoff is a mission item on PX4
    assert px4_mode_name(veh.custom_mode) == "AUTO.MISSION"


def test_px4_launch_falls_back_to_auto_mission_when_mission_start_is_unanswered() -> None:
    veh = Px4Like(mission_start=None, rtl=None)
    seq = for_heartbeat(M.MAV_AUTOPILOT_PX4).launch_sequence(done(), 1, 20.0, airborne=False)
    sent = drive(seq, veh)
    assert seq.state == "done", seq.error
    assert [c[0] for c in commands(sent)] == [
        M.MAV_CMD_COMPONENT_ARM_DISARM,
        M.MAV_CMD_MISSION_START,
        M.MAV_CMD_DO_SET_MODE,
    ]
    assert px4_mode_name(veh.custom_mode) == "AUTO.MISSION"
    # never ArduCopter's GUIDED number (4 in param2 with sub mode 0 would be PX4 AUTO without a sub mode)
    assert all(not (c[0] == M.MAV_CMD_DO_SET_MODE and c[3] == 0.0) for c in commands(sent))


def test_px4_rtl_command_then_mode_fallback_and_both_refused() -> None:
    px4 = for_heartbeat(M.MAV_AUTOPILOT_PX4)
    veh = Px4Like(mission_start=None, rtl=M.MAV_RESULT_UNSUPPORTED)
    seq = px4.rtl_sequence(1)
    sent = drive(seq, veh)
    assert seq.state == "done" and px4_mode_name(veh.custom_mode) == "AUTO.RTL"
    assert [c[0] for c in commands(sent)] == [M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_DO_SET_MODE]
    stubborn = Px4Like(mission_start=None, rtl=M.MAV_RESULT_DENIED, modes={"AUTO.MISSION"})
    seq = px4.rtl_sequence(1)
    drive(seq, stubborn)
    assert seq.state == "failed" and seq.result == "MAV_RESULT_TEMPORARILY_REJECTED"
    assert "MAV_RESULT_DENIED" in (seq.error or "") and "set mode AUTO.RTL" in (seq.error or "")


def test_px4_retask_in_the_air_restarts_at_item_0_without_arming() -> None:
    veh = Px4Like(mission_start=M.MAV_RESULT_ACCEPTED, rtl=None)

    def vehicle(m: Any) -> list[Any]:
        if m.get_type() == "COMMAND_LONG" and m.command == M.MAV_CMD_DO_SET_MISSION_CURRENT:
            return []  # an older PX4: only the MISSION_SET_CURRENT message
        if m.get_type() == "MISSION_SET_CURRENT":
            return [from_vehicle(VEH.mission_current_encode(m.seq))]
        return veh(m)

    seq = for_heartbeat(M.MAV_AUTOPILOT_PX4).launch_sequence(done(), 1, 20.0, airborne=True)
    sent = drive(seq, vehicle)
    assert seq.state == "done", seq.error
    assert [c[0] for c in commands(sent)] == [M.MAV_CMD_DO_SET_MISSION_CURRENT, M.MAV_CMD_MISSION_START]
    assert [m.seq for m in sent if m.get_type() == "MISSION_SET_CURRENT"] == [0]
    # neither way answered (a station that does not route MISSION_CURRENT): best effort, the mission still starts
    deaf = for_heartbeat(M.MAV_AUTOPILOT_PX4).launch_sequence(done(), 1, 20.0, airborne=True)
    sent = drive(deaf, lambda m: veh(m) if m.get_type() == "COMMAND_LONG" and m.command != 224 else [])
    assert deaf.state == "done" and deaf.steps[1].result == "SKIPPED" and "every way failed" in deaf.steps[1].error
    assert commands(sent)[-1][0] == M.MAV_CMD_MISSION_START
    on_ground = for_heartbeat(M.MAV_AUTOPILOT_PX4).launch_sequence(done(), 1, 20.0, airborne=False)
    drive(on_ground, lambda m: [ack(m.command, M.MAV_RESULT_DENIED)] if m.get_type() == "COMMAND_LONG" else [])
    assert on_ground.state == "failed" and on_ground.failed_step_name == "arm"  # a required step still fails


def test_generic_rtl_falls_back_to_the_standard_mode() -> None:
    def vehicle(m: Any) -> list[Any]:
        if m.command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return [ack(m.command, M.MAV_RESULT_UNSUPPORTED)]
        if m.command == M.MAV_CMD_DO_SET_STANDARD_MODE and m.param1 == M.MAV_STANDARD_MODE_SAFE_RECOVERY:
            return [ack(m.command, M.MAV_RESULT_ACCEPTED)]
        return [ack(m.command, M.MAV_RESULT_UNSUPPORTED)]

    seq = for_heartbeat(M.MAV_AUTOPILOT_GENERIC).rtl_sequence(1)
    assert drive(seq, vehicle) and seq.state == "done"
    launch = for_heartbeat(M.MAV_AUTOPILOT_GENERIC).launch_sequence(done(), 1, 20.0, airborne=False)
    drive(launch, vehicle)
    assert launch.state == "failed" and launch.failed_step_name == "arm"


def test_fallback_cancel_and_set_current_message_timeout() -> None:
    fb = Fallback([lambda: SetCurrentMessage(1, 3)], name="x")
    assert [m.get_type() for m in fb.start(0.0)] == ["MISSION_SET_CURRENT"]
    assert fb.cancel(0.1) == [] and fb.state == "failed" and fb.result == "CANCELLED"
    sc = SetCurrentMessage(1, 3, max_retries=2)
    sent = drive(sc, lambda m: [from_vehicle(VEH.mission_current_encode(2))])  # it never reaches 3
    assert sc.state == "failed" and sc.result == "TIMEOUT" and len(sent) == 3
    with pytest.raises(ValueError):
        Fallback([])
