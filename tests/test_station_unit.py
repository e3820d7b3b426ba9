"""The station's loop without sockets: frames in through a MemoryTransport, decisions and missions out."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from collections.abc import Sequence

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs_assign.mavlink.link import Link, MemoryTransport
from gcs_assign.mission import default_mission
from gcs_assign.station import Station

HEALTHY = 0x532EFC2F
ORIGIN = (-35.363261, 149.165230)


class GoalPerUav:
    """UAV i (0-based) is given goal i + 1 whenever it is available; records the central calls."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def uav_values(self, fault, range_flags, goals, location, commitment) -> np.ndarray:
        return np.zeros(len(goals) + 3)

    def preference(self, values, commitment, goals=None) -> int:
        return 0

    def central_assignment(
        self, goals, assignment, faults, preferences, available: Sequence[bool], range_flags=None
    ) -> tuple:
        self.calls.append((tuple(goals), tuple(faults), tuple(available)))
        return tuple(i + 1 if a else 0 for i, a in enumerate(available))


class FakeVehicle:
    """Encodes one vehicle's telemetry from its own source address."""

    def __init__(self, sysid: int, port: int) -> None:
        self.ap = mavlink.MAVLink(None, sysid, 1)
        self.cam = mavlink.MAVLink(None, sysid, 100)
        self.addr = ("127.0.0.1", port)
        self.boot_ms = 1000

    def frames(self, health: int = HEALTHY, soc: int = 95) -> list[tuple[bytes, tuple[str, int]]]:
        lat, lon = int(ORIGIN[0] * 1e7), int(ORIGIN[1] * 1e7)
        ap = [
            self.ap.heartbeat_encode(2, 3, 0x59, 0, 3),
            self.ap.sys_status_encode(HEALTHY, HEALTHY, health, 0, 16400, 0, soc, 0, 0, 0, 0, 0, 0),
            self.ap.battery_status_encode(0, 1, 3, 3000, [4100] * 4 + [65535] * 6, 0, 100, -1, soc),
            self.ap.global_position_int_encode(self.boot_ms, lat + 100, lon + 100, 584000, 0, 0, 0, 0, 0),
        ]
        out = [(m.pack(self.ap), self.addr) for m in ap]
        out.append((self.cam.heartbeat_encode(30, 8, 0, 0, 4).pack(self.cam), self.addr))
        return out


def _station(policy):
    transport = MemoryTransport()
    link = Link(transport=transport)
    clock = [0.0]
    st = Station(default_mission(), policy, link, clock=lambda: clock[0])
    return st, transport, clock


def _feed(st, transport, clock, vehicles, dt: float = 0.5, **kw) -> None:
    for v in vehicles:
        for data, addr in v.frames(**kw):
            transport.inject(data, addr)
        v.boot_ms += int(dt * 1000)
    clock[0] += dt
    st.step()


def _sent(transport, sysid: int, kind: str) -> list:
    parser = mavlink.MAVLink(None)
    out = []
    for data, _addr in transport.sent:
        for m in parser.parse_buffer(data) or []:
            if m.get_type() == kind and getattr(m, "target_system", None) == sysid:
                out.append(m)
    return out


def test_first_decision_sends_each_uav_its_own_mission_only() -> None:
    pol = GoalPerUav()
    st, tr, clock = _station(pol)
    v1, v2 = FakeVehicle(1, 5001), FakeVehicle(2, 5002)
    for _ in range(3):
        _feed(st, tr, clock, [v1, v2])
    assert st.decisions and st.assignment == (1, 2)
    assert pol.calls[0][1] == (1, 1) and pol.calls[0][2] == (True, True)
    counts = {a: 0 for a in (v1.addr, v2.addr)}
    parser = mavlink.MAVLink(None)
    for data, addr in tr.sent:
        for m in parser.parse_buffer(data) or []:
            if m.get_type() == "MISSION_COUNT":
                assert (m.target_system, addr) in ((1, v1.addr), (2, v2.addr))  # unicast to the pinned address
                counts[addr] += 1
    assert counts[v1.addr] >= 1 and counts[v2.addr] >= 1


def test_unknown_sysid_is_counted_and_ignored() -> None:
    st, tr, clock = _station(GoalPerUav())
    intruder = FakeVehicle(77, 5077)
    _feed(st, tr, clock, [intruder])
    assert st.link.stats()["rejected"]["unknown_sysid"] == 5
    assert 77 not in st.vehicles and not st.decisions


def test_a_faulty_unavailable_uav_gets_no_task_and_reboot_reuploads() -> None:
    pol = GoalPerUav()
    st, tr, clock = _station(pol)
    v1, v2 = FakeVehicle(1, 5001), FakeVehicle(2, 5002)
    for _ in range(3):
        _feed(st, tr, clock, [v1, v2])
    n_missions = len(st.mission_log)
    # UAV 2's GPS fails: fault index changes -> a new epoch, the fault reaches the policy
    no_gps = HEALTHY & ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
    for _ in range(2):
        for data, addr in v2.frames(health=no_gps):
            tr.inject(data, addr)
        _feed(st, tr, clock, [v1])
    assert pol.calls[-1][1][1] > 1
    assert "uav2:fault" in st.decisions[-1].trigger
    # UAV 1 reboots: time_boot_ms goes back, its goal mission is uploaded again
    v1.boot_ms += 20_000
    _feed(st, tr, clock, [v1, v2])
    v1.boot_ms = 500
    _feed(st, tr, clock, [v1, v2])
    assert any("rebooted" in e["text"] for e in st.events)
    assert len(st.mission_log) > n_missions and st.mission_log[-1][0] == 1
    # UAV 2 goes silent past the 3.5 s timeout: unavailable, the policy sees it, and it is given no task
    for _ in range(10):
        _feed(st, tr, clock, [v1])
    assert pol.calls[-1][2] == (True, False)
    assert st.assignment[1] == 0


class AllIdle(GoalPerUav):
    """Assigns nothing: every UAV should come home."""

    def central_assignment(
        self, goals, assignment, faults, preferences, available: Sequence[bool], range_flags=None
    ) -> tuple:
        self.calls.append((tuple(goals), tuple(faults), tuple(available)))
        return (0,) * len(available)


class FlyingVehicle(FakeVehicle):
    """Armed and airborne (base_mode with SAFETY_ARMED, custom mode AUTO)."""

    def frames(self, health: int = HEALTHY, soc: int = 95) -> list[tuple[bytes, tuple[str, int]]]:
        out = super().frames(health, soc)
        hb = self.ap.heartbeat_encode(2, 3, 0x59 | mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 3, 4)
        return [(hb.pack(self.ap), self.addr), *out[1:]]


def test_refused_rtl_becomes_land_without_a_decision_storm() -> None:
    pol = AllIdle()
    st, tr, clock = _station(pol)
    v1, v2 = FlyingVehicle(1, 5001), FlyingVehicle(2, 5002)
    for _ in range(3):
        _feed(st, tr, clock, [v1, v2])
    rtl = [m for m in _sent(tr, 1, "COMMAND_LONG") if m.command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH]
    assert rtl, "a flying UAV with no task is sent home"
    n_decisions = len(st.decisions)
    ack = v1.ap.command_ack_encode(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_RESULT_DENIED, 0, 0, 254, 191)
    tr.inject(ack.pack(v1.ap), v1.addr)
    for _ in range(20):
        _feed(st, tr, clock, [v1, v2])
    land = [m for m in _sent(tr, 1, "COMMAND_LONG") if m.command == mavlink.MAV_CMD_NAV_LAND]
    assert land, "a refused RTL falls back to LAND"
    assert len(st.decisions) - n_decisions <= 2  # the failure itself is no MDP event
    # one RTL attempt is the command and 3 retries; after LAND the next attempt waits for the 3 s backoff
    assert sum(m.command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH for m in _sent(tr, 1, "COMMAND_LONG")) <= 8
