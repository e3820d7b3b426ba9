"""The station against what real ArduCopter does (issue 12), with scripted MAVLink vehicles and no sockets.

`Copter` answers the station the way ../shared/sitl/README.md says the real firmware does: only HEARTBEAT until
streams are asked for, arming refused with a "PreArm:" text until ready, failsafe modes it picks itself, a
mission that survives reboots. Each test scripts one behaviour and checks what the station sends and shows.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import importlib.resources
from collections.abc import Sequence

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M  # noqa: N812 (MAVLink's constants read best short)

from gcs_assign.mavlink.link import Link, MemoryTransport
from gcs_assign.mission import Mission, parse_mission
from gcs_assign.station import Station

HEALTHY = 0x532EFC2F  # SYS_STATUS sensors present/enabled/healthy, PREARM_CHECK (bit 28) included
ORIGIN = (-35.363261, 149.165230)
EKF_GOOD = M.EKF_ATTITUDE | M.EKF_VELOCITY_HORIZ | M.EKF_VELOCITY_VERT | M.EKF_POS_HORIZ_REL | M.EKF_POS_HORIZ_ABS
EKF_GOOD |= M.EKF_POS_VERT_ABS | M.EKF_PRED_POS_HORIZ_REL | M.EKF_PRED_POS_HORIZ_ABS
GUIDED, AUTO, RTL, LAND = 4, 3, 6, 9


def mission_text(extra_defaults: str = "", extra: str = "") -> Mission:
    """The packaged paper mission with lines added to [vehicle_defaults] (and whole tables at the end)."""
    text = importlib.resources.files("gcs_assign").joinpath("missions/paper.toml").read_text()
    text = text.replace("[vehicle_defaults]\n", "[vehicle_defaults]\n" + extra_defaults + "\n")
    return parse_mission(text + "\n" + extra, "real.toml")


class Greedy:
    """A fake policy: open goals in order to the available UAVs in order; "charge" when no goal is in range."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []
        self._flags: list[tuple[int, ...]] = []

    def uav_values(self, fault, range_flags, goals, location, commitment) -> np.ndarray:
        self._flags.append(tuple(range_flags))
        return np.zeros(len(goals) + 3)

    def preference(self, values, commitment, goals=None) -> int:
        flags = self._flags.pop(0)
        return len(flags) + 1 if not any(flags) else 0  # charge, or goal 1

    def central_assignment(
        self, goals, assignment, faults, preferences, available: Sequence[bool], range_flags=None
    ) -> tuple:
        self.calls.append((tuple(goals), tuple(faults), tuple(available)))
        open_goals = [j + 1 for j, p in enumerate(goals) if p > 0]
        out = []
        for a, pref in zip(available, preferences, strict=True):
            out.append(open_goals.pop(0) if a and open_goals and pref != len(goals) + 1 else 0)
        return tuple(out)


class Copter:
    """A scripted ArduCopter: telemetry when asked for, acks and mission transfers by the spec."""

    def __init__(self, sysid: int, port: int, streams_on: bool = False) -> None:
        self.sysid = sysid
        self.ap = M.MAVLink(None, sysid, 1)
        self.cam = M.MAVLink(None, sysid, 100)
        self.addr = ("127.0.0.1", port)
        self.boot_ms = 1000
        self.streams_on = streams_on
        self.supports_interval = True
        self.armed = False
        self.custom_mode = 0  # STABILIZE
        self.system_status = M.MAV_STATE_STANDBY
        self.fix_type = 3
        self.ekf_flags = EKF_GOOD
        self.prearm_ok = True
        self.send_ekf = True
        self.soc = 95
        self.north_m = 0.5
        self.mission: list = []
        self.incoming: list = []
        self.count_in = 0
        self.results: dict[int, int] = {}  # MAV_CMD -> MAV_RESULT to answer (default ACCEPTED)
        self.mission_result = M.MAV_MISSION_ACCEPTED
        self.texts: list[str] = []
        self.received: list = []  # every message the station sent to this vehicle
        self.uploads = 0

    # --------------------------------------------------------------- telemetry

    def telemetry(self) -> list[bytes]:
        ap = self.ap
        base_mode = 0x59 | (M.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        out = [ap.heartbeat_encode(2, 3, base_mode, self.custom_mode, self.system_status)]
        if self.streams_on:
            enabled = HEALTHY & ~(M.MAV_SYS_STATUS_PREARM_CHECK if self.armed else 0)
            health = HEALTHY & ~(0 if self.prearm_ok else M.MAV_SYS_STATUS_PREARM_CHECK)
            lat = int(ORIGIN[0] * 1e7 + self.north_m / 111_320 * 1e7)
            lon = int(ORIGIN[1] * 1e7) + 5
            out += [
                ap.sys_status_encode(HEALTHY, enabled, health, 0, 16400, 0, self.soc, 0, 0, 0, 0, 0, 0),
                ap.battery_status_encode(0, 1, 3, 3000, [4100] * 4 + [65535] * 6, 0, -1, -1, self.soc),
                ap.global_position_int_encode(self.boot_ms, lat, lon, 584000, 30000 if self.armed else 0, 0, 0, 0, 0),
                ap.gps_raw_int_encode(self.boot_ms * 1000, self.fix_type, lat, lon, 584000, 120, 200, 0, 0, 10),
            ]
            if self.send_ekf:
                out.append(ap.ekf_status_report_encode(self.ekf_flags, 0.1, 0.1, 0.1, 0.1, 0))
        frames = [m.pack(ap) for m in out]
        for t in self.texts:
            frames.append(ap.statustext_encode(M.MAV_SEVERITY_CRITICAL, t.encode()).pack(ap))
        self.texts = []
        return frames

    # --------------------------------------------------------------- answers

    def answer(self, m) -> list[bytes]:
        ap, t = self.ap, m.get_type()
        self.received.append(m)
        out = []
        if t == "COMMAND_LONG":
            cmd = int(m.command)
            res = self.results.get(cmd, M.MAV_RESULT_ACCEPTED)
            if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
                res = res if self.supports_interval else M.MAV_RESULT_UNSUPPORTED
                if res == M.MAV_RESULT_ACCEPTED:
                    self.streams_on = True
            elif res == M.MAV_RESULT_ACCEPTED:
                if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
                    self.armed = m.param1 > 0.5
                elif cmd == M.MAV_CMD_DO_SET_MODE:
                    self.custom_mode = int(m.param2)
                elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                    self.custom_mode = RTL
                elif cmd == M.MAV_CMD_NAV_LAND:
                    self.custom_mode = LAND
            elif cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
                self.texts.append("Arm: Need Position Estimate")
            out.append(ap.command_ack_encode(cmd, res, 0, 0, 254, 191))
        elif t == "REQUEST_DATA_STREAM":
            self.streams_on = True
        elif t == "MISSION_COUNT":
            if self.mission_result != M.MAV_MISSION_ACCEPTED:
                out.append(ap.mission_ack_encode(254, 191, self.mission_result, 0))
            else:
                self.count_in, self.incoming = int(m.count), []
                out.append(ap.mission_request_int_encode(254, 191, 0, 0))
        elif t == "MISSION_ITEM_INT" and self.count_in:
            if int(m.seq) == len(self.incoming):
                self.incoming.append(m)
            if len(self.incoming) == self.count_in:
                self.mission, self.count_in = self.incoming, 0
                self.uploads += 1
                out.append(ap.mission_ack_encode(254, 191, M.MAV_MISSION_ACCEPTED, 0))
            else:
                out.append(ap.mission_request_int_encode(254, 191, len(self.incoming), 0))
        elif t == "MISSION_REQUEST_LIST":
            out.append(ap.mission_count_encode(254, 191, len(self.mission), 0))
        elif t == "MISSION_REQUEST_INT" and int(m.seq) < len(self.mission):
            it = self.mission[int(m.seq)]
            x, y = (int(ORIGIN[0] * 1e7) + 3, int(ORIGIN[1] * 1e7) + 3) if it.seq == 0 else (it.x, it.y)  # home
            p = (it.param1, it.param2, it.param3, it.param4)
            out.append(ap.mission_item_int_encode(254, 191, it.seq, it.frame, it.command, 0, it.autocontinue, *p,
                                                  x, y, it.z, 0))  # fmt: skip
        return [x.pack(ap) for x in out]

    def sent_of(self, kind: str, command: int | None = None) -> list:
        return [m for m in self.received if m.get_type() == kind and (command is None or int(m.command) == command)]


class Rig:
    """A station on a MemoryTransport, a fake clock, and scripted copters."""

    def __init__(self, mission: Mission, copters: list[Copter], policy=None) -> None:
        self.transport = MemoryTransport()
        self.link = Link(transport=self.transport)
        self.clock = [0.0]
        self.policy = policy or Greedy()
        self.st = Station(mission, self.policy, self.link, clock=lambda: self.clock[0])
        self.copters = {c.sysid: c for c in copters}
        self.silent: set[int] = set()
        self._read = 0
        self._parser = M.MAVLink(None)

    def run(self, seconds: float, dt: float = 0.1) -> None:
        for _ in range(round(seconds / dt)):
            for c in self.copters.values():
                if c.sysid in self.silent:
                    continue
                for data in c.telemetry():
                    self.transport.inject(data, c.addr)
                c.boot_ms += int(dt * 1000)
            self.clock[0] += dt
            self.st.step()
            sent, self._read = self.transport.sent[self._read :], len(self.transport.sent)
            for data, addr in sent:
                for m in self._parser.parse_buffer(data) or []:
                    c = self.copters.get(getattr(m, "target_system", -1))
                    if c is not None and addr == c.addr and c.sysid not in self.silent:
                        for reply in c.answer(m):
                            self.transport.inject(reply, c.addr)

    def vehicle(self, sysid: int) -> dict:
        return self.st.status()["vehicles"][str(sysid)]


# ----------------------------------------------------------------------------- 1. streams


def test_streams_are_requested_from_a_vehicle_that_sends_only_heartbeats() -> None:
    c1, c2 = Copter(1, 5001), Copter(2, 5002)
    rig = Rig(mission_text('camera = "none"'), [c1, c2])
    rig.run(3.0)
    asked = {int(m.param1): m.param2 for m in c1.sent_of("COMMAND_LONG", M.MAV_CMD_SET_MESSAGE_INTERVAL)}
    assert asked[M.MAVLINK_MSG_ID_SYS_STATUS] == pytest.approx(1e6 / 2.0)
    assert asked[M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT] == pytest.approx(1e6 / 4.0)
    assert {M.MAVLINK_MSG_ID_BATTERY_STATUS, M.MAVLINK_MSG_ID_GPS_RAW_INT, M.MAVLINK_MSG_ID_EKF_STATUS_REPORT} <= set(
        asked
    )
    assert rig.vehicle(1)["soc"] is not None and rig.st.decisions  # telemetry flowed, so the station decided


def test_streams_fall_back_to_request_data_stream_and_are_asked_again_after_a_reboot() -> None:
    c1, c2 = Copter(1, 5001), Copter(2, 5002)
    c1.supports_interval = False  # COMMAND_ACK UNSUPPORTED
    rig = Rig(mission_text('camera = "none"'), [c1, c2])
    rig.run(3.0)
    assert c1.sent_of("REQUEST_DATA_STREAM") and rig.vehicle(1)["soc"] is not None
    assert not c2.sent_of("REQUEST_DATA_STREAM")
    n = len(c2.sent_of("COMMAND_LONG", M.MAV_CMD_SET_MESSAGE_INTERVAL))
    # uav2 reboots: its streams are off again; time_boot_ms goes back in the first message after the reboot
    c2.streams_on, c2.boot_ms = False, 200
    rig.silent.add(2)
    rig.run(1.0)
    rig.silent.discard(2)
    c2.streams_on = True  # one last message with the new boot time (ArduPilot sends some before it forgets)
    rig.run(0.1)
    c2.streams_on = False
    rig.run(2.0)
    assert len(c2.sent_of("COMMAND_LONG", M.MAV_CMD_SET_MESSAGE_INTERVAL)) > n
    assert c2.streams_on


def test_streams_are_asked_again_when_messages_stop_while_heartbeats_go_on() -> None:
    c1, c2 = Copter(1, 5001), Copter(2, 5002)
    rig = Rig(mission_text('camera = "none"'), [c1, c2])
    rig.run(2.0)
    n = len(c1.sent_of("COMMAND_LONG", M.MAV_CMD_SET_MESSAGE_INTERVAL))
    c1.streams_on = False
    rig.run(8.0)
    assert len(c1.sent_of("COMMAND_LONG", M.MAV_CMD_SET_MESSAGE_INTERVAL)) > n and c1.streams_on


# ----------------------------------------------------------------------------- 2. payload


def test_a_vehicle_declared_without_camera_is_not_sent_to_service() -> None:
    c1, c2 = Copter(1, 5001, streams_on=True), Copter(2, 5002, streams_on=True)
    rig = Rig(mission_text('camera = "none"'), [c1, c2])
    rig.run(12.0)  # past the 5 s camera timeout
    assert rig.vehicle(1)["fault_index"] == 1 and rig.vehicle(2)["fault_index"] == 1
    assert rig.st.assignment == (1, 2)
    # not declared at all: a camera never heard is no failure either, but the operator is told
    rig2 = Rig(mission_text(), [Copter(1, 5001, streams_on=True), Copter(2, 5002, streams_on=True)])
    rig2.run(7.0)
    assert rig2.vehicle(1)["fault_index"] == 1
    assert any("no camera heard" in e["text"] for e in rig2.st.events)
    # declared (camera = 100) and silent: the camera failed (index + 9), the vehicle is not sent out
    rig3 = Rig(mission_text("camera = 100"), [Copter(1, 5001, streams_on=True), Copter(2, 5002, streams_on=True)])
    rig3.run(7.0)
    assert rig3.vehicle(1)["fault_index"] == 10


def test_a_camera_on_its_own_address_is_the_vehicles_camera_not_an_impostor() -> None:
    c1, c2 = Copter(1, 5001, streams_on=True), Copter(2, 5002, streams_on=True)
    rig = Rig(mission_text("camera = 100"), [c1, c2])
    cam_addr = ("127.0.0.1", 6001)
    for _ in range(80):
        rig.transport.inject(c1.cam.heartbeat_encode(30, 8, 0, 0, M.MAV_STATE_ACTIVE).pack(c1.cam), cam_addr)
        rig.transport.inject(c2.cam.heartbeat_encode(30, 8, 0, 0, M.MAV_STATE_ACTIVE).pack(c2.cam), c2.addr)
        rig.run(0.1)
    assert rig.vehicle(1)["fault_index"] == 1 and rig.vehicle(2)["fault_index"] == 1
    assert rig.link.address_of(1) == c1.addr  # the autopilot stays pinned
    assert not rig.link.pin_stats()["conflicts"]
    # it goes CRITICAL: the camera failed (index + 9)
    for _ in range(10):
        rig.transport.inject(c1.cam.heartbeat_encode(30, 8, 0, 0, M.MAV_STATE_CRITICAL).pack(c1.cam), cam_addr)
        rig.run(0.1)
    assert rig.vehicle(1)["fault_index"] == 10


# ----------------------------------------------------------------------------- 3. readiness


def test_no_launch_before_the_vehicle_is_ready_to_arm() -> None:
    c1, c2 = Copter(1, 5001), Copter(2, 5002)
    c1.prearm_ok, c1.fix_type = False, 1
    c1.ekf_flags = M.EKF_ATTITUDE
    c1.texts.append("PreArm: Need Position Estimate")
    rig = Rig(mission_text('camera = "none"'), [c1, c2])
    rig.run(6.0)
    assert rig.st.epoch == 0  # the first decision waits for every vehicle to be armable, up to READY_GRACE_S
    rig.run(5.0)
    v1 = rig.vehicle(1)
    assert v1["state"] == "not ready: PreArm: Need Position Estimate" and v1["ready"] is False
    assert rig.vehicle(2)["ready"] is True
    assert not c1.sent_of("COMMAND_LONG", M.MAV_CMD_COMPONENT_ARM_DISARM) and not c1.sent_of("MISSION_COUNT")
    assert rig.st.assignment == (0, 1)  # after the grace the ready UAV took the first goal
    c1.prearm_ok, c1.fix_type, c1.ekf_flags = True, 3, EKF_GOOD
    rig.run(4.0)
    assert rig.vehicle(1)["ready"] is True and c1.sent_of("COMMAND_LONG", M.MAV_CMD_COMPONENT_ARM_DISARM)
    assert rig.st.assignment[0] > 0


def test_a_vehicle_is_not_judged_ready_before_its_ekf_report_arrives() -> None:
    c1, c2 = Copter(1, 5001), Copter(2, 5002)
    c1.send_ekf = False  # real ArduCopter: the EKF report comes a moment after the first streams
    rig = Rig(mission_text('camera = "none"'), [c1, c2])
    rig.run(3.0)
    assert rig.vehicle(1)["state"] == "not ready: waiting for EKF_STATUS_REPORT"
    assert not c1.sent_of("COMMAND_LONG", M.MAV_CMD_COMPONENT_ARM_DISARM) and rig.st.assignment[0] == 0
    c1.send_ekf = True
    rig.run(3.0)
    assert rig.vehicle(1)["ready"] is True and c1.sent_of("COMMAND_LONG", M.MAV_CMD_COMPONENT_ARM_DISARM)


def test_a_refused_arm_keeps_the_mission_and_is_retried_without_uploading_again() -> None:
    c1, c2 = Copter(1, 5001), Copter(2, 5002)
    c1.results[M.MAV_CMD_COMPONENT_ARM_DISARM] = M.MAV_RESULT_FAILED
    rig = Rig(mission_text('camera = "none"'), [c1, c2])
    rig.run(12.0)
    arms = c1.sent_of("COMMAND_LONG", M.MAV_CMD_COMPONENT_ARM_DISARM)
    assert len(arms) >= 2  # retried
    assert c1.uploads == 1 and len(c1.sent_of("MISSION_COUNT")) == 1  # uploaded once, read back since
    assert c1.sent_of("MISSION_REQUEST_LIST")
    assert rig.st.uploads["failed"] == 0 and rig.st.uploads["held"] >= 1
    c1.results.clear()
    rig.run(30.0)  # the refusal back-off ends, the arm goes through with the mission already on board
    assert c1.armed and c1.uploads == 1


# ----------------------------------------------------------------------------- 4. health


def test_gps_loss_failsafe_land_reassigns_the_goal_and_never_relaunches() -> None:
    c1, c2 = Copter(1, 5001), Copter(2, 5002)
    rig = Rig(mission_text('camera = "none"'), [c1, c2], Greedy())
    rig.run(6.0)
    assert c1.armed and rig.st.assignment == (1, 2)
    # ArduCopter's EKF failsafe: LAND by itself, CRITICAL, fix_type 1; SYS_STATUS still healthy
    c1.custom_mode, c1.system_status, c1.fix_type = LAND, M.MAV_STATE_CRITICAL, 1
    rig.run(2.0)
    v1 = rig.vehicle(1)
    assert v1["fault_index"] == 4  # stabilizable (CRITICAL, own failsafe) and detectable (no GPS fix)
    assert v1["available"] is True and "failsafe" in v1["state"]
    assert rig.st.assignment[0] == 0 and rig.st.assignment[1] == 1  # the goal went to the other UAV
    # it lands 300 m from base and disarms; GPS comes back
    c1.north_m, c1.armed = 300.0, False
    rig.run(2.0)
    c1.system_status, c1.fix_type = M.MAV_STATE_STANDBY, 3
    arms = len(c1.sent_of("COMMAND_LONG", M.MAV_CMD_COMPONENT_ARM_DISARM))
    rig.run(10.0)
    assert rig.vehicle(1)["state"] == "landed away from base after failsafe LAND"
    assert len(c1.sent_of("COMMAND_LONG", M.MAV_CMD_COMPONENT_ARM_DISARM)) == arms  # never re-armed
    assert not c1.sent_of("COMMAND_LONG", M.MAV_CMD_NAV_RETURN_TO_LAUNCH)  # nor flown home from the field
    assert rig.st.assignment[0] == 0
    # the operator fetched it: marked charged, it is available again
    assert rig.st.mark_charged(1)["state"] != "landed away from base after failsafe LAND"
    rig.run(3.0)
    assert rig.st.assignment[0] > 0


# ----------------------------------------------------------------------------- 5. battery swap


def test_a_copter_without_charger_waits_for_a_battery_swap_and_a_reboot_with_a_full_pack_ends_it() -> None:
    c1, c2 = Copter(1, 5001), Copter(2, 5002)
    c1.soc = 22  # no goal in range: the fake policy prefers "charge"
    rig = Rig(mission_text('camera = "none"'), [c1, c2])
    rig.run(10.0)
    v1 = rig.vehicle(1)
    assert v1["preference"] == "charge" and v1["state"] == "waiting for battery swap"
    assert rig.st.assignment[0] == 0
    # the swap: power off, a full pack, power on (time_boot_ms starts again)
    rig.silent.add(1)
    rig.run(5.0)
    rig.silent.discard(1)
    c1.soc, c1.boot_ms, c1.streams_on = 100, 300, True
    rig.run(5.0)
    assert rig.vehicle(1)["state"] != "waiting for battery swap"
    assert any(e["kind"] == "charged" for e in rig.st.events)
    assert rig.st.assignment[0] > 0


def test_mark_charged_ends_the_wait_and_rejects_an_unknown_sysid() -> None:
    c1, c2 = Copter(1, 5001), Copter(2, 5002)
    c1.soc = 22
    rig = Rig(mission_text('camera = "none"'), [c1, c2])
    rig.run(10.0)
    assert rig.vehicle(1)["state"] == "waiting for battery swap"
    c1.soc = 100
    out = rig.st.mark_charged(1)
    assert out["state"] != "waiting for battery swap"
    with pytest.raises(KeyError):
        rig.st.mark_charged(9)
    rig.run(3.0)
    assert rig.st.assignment[0] > 0


# ----------------------------------------------------------------------------- 7. refusals


def test_a_vehicle_that_denies_every_mission_is_marked_refused_and_its_goal_goes_elsewhere() -> None:
    c1, c2 = Copter(1, 5001), Copter(2, 5002)
    c1.mission_result = M.MAV_MISSION_DENIED
    rig = Rig(mission_text('camera = "none"'), [c1, c2])
    rig.run(15.0)
    v1 = rig.vehicle(1)
    assert v1["state"].startswith("refused: MISSION_DENIED (retry in ")
    assert rig.st.assignment[0] == 0 and rig.st.assignment[1] == 1  # the healthy UAV took goal 1
    assert len(c1.sent_of("MISSION_COUNT")) == 3
    rig.run(120.0)  # back-offs of 20 s, then 40 s, then 80 s: a few more attempts, not one every 3 s
    n = len(c1.sent_of("MISSION_COUNT"))
    assert 4 <= n <= 6, n
    assert rig.st.refused_commands == n


# ----------------------------------------------------------------------------- 5. no decision storm


def test_a_flapping_input_cannot_cause_a_decision_storm() -> None:
    c1, c2 = Copter(1, 5001), Copter(2, 5002)
    rig = Rig(mission_text('camera = "none"'), [c1, c2])
    rig.run(6.0)
    assert c1.armed
    n0 = len(rig.st.decisions)
    for i in range(120):  # GPS fix flapping every 0.5 s for 60 s: fault index 1 <-> 2
        c1.fix_type = 1 if i % 2 else 3
        rig.run(0.5)
    caused = [d for d in rig.st.decisions[n0:] if "uav1:fault" in d.trigger]
    assert 3 <= len(caused) <= 7, len(caused)  # 6 per 60 s (+1 as the window slides)
    assert any(e["kind"] == "warning" and e.get("cause") == "uav1:fault" for e in rig.st.events)
