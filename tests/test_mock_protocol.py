"""The fleet on loopback sockets, driven by an independent pymavlink ground station (tests/test_mock_support.py)."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from test_mock_support import ARDUPILOT_OLD, GCS_COMPID, Gcs, M, free_port, item, plan

from sitl_mock import Fleet

pytestmark = pytest.mark.integration

ACC = M.MAV_RESULT_ACCEPTED


@pytest.fixture
def gcs() -> Iterator[Gcs]:
    g = Gcs()
    yield g
    g.close()


@pytest.fixture
def gcs2() -> Iterator[Gcs]:
    g = Gcs(sysid=250)
    yield g
    g.close()


def test_discovery_components_and_own_ports(gcs: Gcs) -> None:
    with Fleet(n=3, outs=[gcs.url], speed=5.0, **ARDUPILOT_OLD) as fleet:
        gcs.discover([1, 2, 3])
        gcs.pump(0.5)
        comps = {(m.get_srcSystem(), m.get_srcComponent()) for _, m in gcs.of("HEARTBEAT")}
        assert comps == {(s, c) for s in (1, 2, 3) for c in (1, 100)}
        assert len(set(gcs.addr.values())) == 3  # each vehicle sends from its own socket, like SITL instances
        assert gcs.magics == {0xFD}  # MAVLink 2 frames only
        assert fleet.stats()["engine_errors"] == 0


def test_mission_round_trip_int_and_legacy(gcs: Gcs) -> None:
    with Fleet(n=2, outs=[gcs.url], speed=5.0, **ARDUPILOT_OLD):
        gcs.discover([1, 2])
        items = plan((100, 0, 20), (100, 100, 30), land=True)
        assert gcs.upload(1, items) == M.MAV_MISSION_ACCEPTED
        back = gcs.download(1)
        assert len(back) == len(items)
        for a, b in zip(items, back, strict=True):
            assert (a.seq, a.frame, a.command, a.x, a.y, a.z, a.param1) == (
                b.seq,
                b.frame,
                b.command,
                b.x,
                b.y,
                b.z,
                b.param1,
            )
        # vehicle 2 got nothing: the upload was addressed to sysid 1 only
        assert len(gcs.download(2)) == 1
        # legacy MISSION_ITEM upload, legacy MISSION_REQUEST download (float degrees)
        items = plan((100, 0, 20), (100, 100, 30), land=True, target=2)
        assert gcs.upload(2, items, legacy=True) == M.MAV_MISSION_ACCEPTED
        legacy = gcs.download(2, legacy=True)
        assert [m.get_type() for m in legacy] == ["MISSION_ITEM"] * len(items)
        assert legacy[2].x == pytest.approx(items[2].x / 1e7, abs=1e-5)


def test_mission_errors_over_the_wire(gcs: Gcs, gcs2: Gcs) -> None:
    with Fleet(n=1, outs=[gcs.url, gcs2.url], speed=5.0, **ARDUPILOT_OLD):
        gcs.discover([1])
        gcs2.discover([1])
        # NO_SPACE (default capacity 700 items including home)
        gcs.send(1, M.MAVLink_mission_count_message(1, 1, 701, 0))
        assert gcs.expect("MISSION_ACK", 1).type == M.MAV_MISSION_NO_SPACE
        # a second uploader (on the other link) is denied; only it hears the DENIED
        gcs.send(1, M.MAVLink_mission_count_message(1, 1, 3, 0))
        assert gcs.expect("MISSION_REQUEST_INT", 1).seq == 0
        gcs2.send(1, M.MAVLink_mission_count_message(1, 1, 2, 0))
        deny = gcs2.expect("MISSION_ACK", 1)
        assert deny.type == M.MAV_MISSION_DENIED and deny.target_system == 250
        gcs.pump(0.2)
        assert not [m for _, m in gcs.of("MISSION_ACK") if m.type == M.MAV_MISSION_DENIED]
        # INVALID_SEQUENCE for an item out of order, then the expected item is asked for again
        items = plan((10, 0, 10))
        gcs.send(1, items[2])
        assert gcs.expect("MISSION_ACK", 1).type == M.MAV_MISSION_INVALID_SEQUENCE
        # OPERATION_CANCELLED when the uploader aborts with a MISSION_ACK
        gcs.send(1, M.MAVLink_mission_ack_message(1, 1, M.MAV_MISSION_OPERATION_CANCELLED, 0))
        assert gcs.expect("MISSION_ACK", 1).type == M.MAV_MISSION_OPERATION_CANCELLED
        assert len(gcs.download(1)) == 1  # mission unchanged (home only)
        # unsupported item
        gcs.send(1, M.MAVLink_mission_count_message(1, 1, 2, 0))
        gcs.expect("MISSION_REQUEST_INT", 1)
        gcs.send(1, items[0])
        gcs.expect("MISSION_REQUEST_INT", 1, seq=1)
        gcs.send(1, item(1, M.MAV_CMD_NAV_LOITER_TURNS))
        assert gcs.expect("MISSION_ACK", 1).type == M.MAV_MISSION_UNSUPPORTED


def test_rerequest_after_a_lost_item(gcs: Gcs) -> None:
    with Fleet(n=1, outs=[gcs.url], speed=1.0, **ARDUPILOT_OLD):
        gcs.discover([1])
        gcs.send(1, M.MAVLink_mission_count_message(1, 1, 2, 0))
        t0 = time.monotonic()
        gcs.expect("MISSION_REQUEST_INT", 1, seq=0)
        gcs.expect("MISSION_REQUEST_INT", 1, seq=0, timeout=2.5)  # we "lost" it: the vehicle asks again
        assert 0.9 < time.monotonic() - t0 < 2.0  # ArduPilot: 1 s (wall clock, whatever the speed)
        gcs.send(1, plan()[0])
        gcs.send(1, plan()[1])
        assert gcs.expect("MISSION_ACK", 1).type == M.MAV_MISSION_ACCEPTED


def test_commands_flight_and_progress(gcs: Gcs) -> None:
    with Fleet(n=2, outs=[gcs.url], speed=20.0, **ARDUPILOT_OLD) as fleet:
        gcs.discover([1, 2])
        assert gcs.upload(2, plan((60, 0, 15), land=True, target=2)) == M.MAV_MISSION_ACCEPTED
        ack = gcs.command(2, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
        assert ack.result == ACC and ack.target_system == 255 and ack.target_component == GCS_COMPID
        assert gcs.command(2, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ACC
        gcs.expect(
            "HEARTBEAT",
            2,
            base_mode=M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | M.MAV_MODE_FLAG_STABILIZE_ENABLED
            | M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            | M.MAV_MODE_FLAG_GUIDED_ENABLED
            | M.MAV_MODE_FLAG_SAFETY_ARMED,
            custom_mode=4,
        )
        mark = len(gcs.log)
        assert gcs.command(2, M.MAV_CMD_MISSION_START).result == ACC
        gcs.expect("HEARTBEAT", 2, custom_mode=3, system_status=M.MAV_STATE_ACTIVE, since=mark)
        gcs.expect("STATUSTEXT", 2, text="Mission complete", timeout=10, since=mark)
        seen = [m.seq for _, m in gcs.of("MISSION_ITEM_REACHED", 2)]
        assert seen == [1, 2, 3]
        gcs.expect("HEARTBEAT", 2, system_status=M.MAV_STATE_STANDBY, timeout=5)
        assert not fleet.vehicle(2).armed and fleet.vehicle(1).landed
        # requests answered on the link they came in on, after the ACK
        mark = len(gcs.log)
        gcs.command(1, M.MAV_CMD_REQUEST_MESSAGE, 148)
        assert gcs.expect("AUTOPILOT_VERSION", 1, since=mark).uid == 1
        mark = len(gcs.log)
        gcs.command(1, M.MAV_CMD_REQUEST_MESSAGE, 242)
        gcs.expect("HOME_POSITION", 1, since=mark)
        # a command for sysid 2 sent to vehicle 1's socket is ignored by vehicle 1
        mark = len(gcs.log)
        gcs.sock.sendto(M.MAVLink_command_long_message(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(gcs.mav), gcs.addr[1])
        gcs.pump(0.3)
        assert not [m for _, m in gcs.log[mark:] if m.get_type() == "COMMAND_ACK"]
        # the camera answers for itself
        ack = gcs.command(1, M.MAV_CMD_REQUEST_MESSAGE, 259, comp=100)
        assert ack.get_srcComponent() == 100 and ack.result == ACC
        assert fleet.stats()["engine_errors"] == 0


def test_fault_shows_in_statustext_bits_and_camera(gcs: Gcs) -> None:
    with Fleet(n=2, outs=[gcs.url], speed=10.0, **ARDUPILOT_OLD) as fleet:
        gcs.discover([1, 2])
        fleet.inject_fault(2, "compass_failed")
        fleet.inject_fault(2, "gps_lost")
        fleet.inject_fault(2, "camera_dead", camera="critical")
        gcs.expect("STATUSTEXT", 2, text="GPS 1: lost fix")
        ss = gcs.wait(
            lambda m: (
                m.get_type() == "SYS_STATUS"
                and m.get_srcSystem() == 2
                and not m.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_3D_MAG
            )
        )
        assert ss.onboard_control_sensors_present & M.MAV_SYS_STATUS_SENSOR_3D_MAG
        assert ss.onboard_control_sensors_enabled & M.MAV_SYS_STATUS_SENSOR_3D_MAG
        # a lost GPS leaves SYS_STATUS's GPS bits healthy, as real ArduCopter does; GPS_RAW_INT tells
        assert ss.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_GPS
        assert gcs.expect("GPS_RAW_INT", 2).fix_type == M.GPS_FIX_TYPE_NO_FIX
        cam = gcs.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 2 and m.get_srcComponent() == 100)
        assert cam.system_status == M.MAV_STATE_CRITICAL
        ap = gcs.expect("HEARTBEAT", 2, type=M.MAV_TYPE_QUADROTOR)
        assert ap.system_status == M.MAV_STATE_CRITICAL  # a total compass failure counts as flight-critical
        healthy = gcs.expect("SYS_STATUS", 1)
        assert healthy.onboard_control_sensors_health == healthy.onboard_control_sensors_present
        assert gcs.expect("GPS_RAW_INT", 1).fix_type == M.GPS_FIX_TYPE_RTK_FIXED  # SITL's simulated GPS


@pytest.mark.parametrize("kind", ["udpin", "tcpin"])
def test_listening_links_one_port_per_vehicle(kind: str) -> None:
    base = free_port(socket.SOCK_DGRAM if kind == "udpin" else socket.SOCK_STREAM)
    with Fleet(n=2, outs=[f"{kind}:127.0.0.1:{base}"], speed=5.0, **ARDUPILOT_OLD) as fleet:
        assert [a[0][1] for a in (fleet.local_addresses(1), fleet.local_addresses(2))] == [base, base + 1]
        for i, sysid in enumerate((1, 2)):
            mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
            parser = M.MAVLink(None)
            req = M.MAVLink_command_long_message(sysid, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
            if kind == "udpin":
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                s.sendto(req.pack(mav), ("127.0.0.1", base + i))
                recv = s.recv
            else:
                s = socket.create_connection(("127.0.0.1", base + i), timeout=2)
                s.sendall(req.pack(mav))
                recv = s.recv
            s.settimeout(2.0)
            got: set[str] = set()
            end = time.monotonic() + 3
            while not {"COMMAND_ACK", "AUTOPILOT_VERSION", "HEARTBEAT"} <= got and time.monotonic() < end:
                for m in parser.parse_buffer(recv(65535)) or []:
                    assert m.get_srcSystem() == sysid
                    got.add(m.get_type())
            s.close()
            assert {"COMMAND_ACK", "AUTOPILOT_VERSION", "HEARTBEAT"} <= got


def test_tcp_client_link_connects_and_reconnects() -> None:
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    srv.settimeout(3)
    port = srv.getsockname()[1]
    with Fleet(n=1, outs=[f"tcp:127.0.0.1:{port}"], speed=5.0, **ARDUPILOT_OLD):
        for _ in range(2):  # second round: after we drop the connection the vehicle dials again
            conn, _ = srv.accept()
            conn.settimeout(2)
            parser = M.MAVLink(None)
            types: set[str] = set()
            while "HEARTBEAT" not in types:
                types |= {m.get_type() for m in parser.parse_buffer(conn.recv(65535)) or []}
            conn.sendall(
                M.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0).pack(M.MAVLink(None, 255, 190))
            )
            while "AUTOPILOT_VERSION" not in types:
                types |= {m.get_type() for m in parser.parse_buffer(conn.recv(65535)) or []}
            conn.close()
    srv.close()


def test_impairment_loss_and_corruption(gcs: Gcs, tmp_path: Path) -> None:
    sc = tmp_path / "lossy.toml"
    sc.write_text("[[vehicle]]\nsysid = 2\n[vehicle.impairment.down]\nloss_pct = 50\ncorrupt_pct = 20\n")
    with Fleet(n=2, outs=[gcs.url], scenario=sc, speed=20.0, **ARDUPILOT_OLD) as fleet:
        gcs.discover([1, 2])
        gcs.pump(2.0)
        n1 = len(gcs.of("GLOBAL_POSITION_INT", 1))
        n2 = len(gcs.of("GLOBAL_POSITION_INT", 2))
        assert 0.25 * n1 < n2 < 0.55 * n1  # half lost, a fifth of the rest corrupted (dropped by CRC)
        links = fleet.links[2][0]
        assert links.down.dropped > 0 and links.down.corrupted > 0
        assert fleet.links[1][0].down.dropped == 0
