"""Abandoned mission transfers tell the vehicle (MISSION_ACK OPERATION_CANCELLED); same_mission compares read-backs."""

from __future__ import annotations

import struct
from dataclasses import replace
from typing import Any

from gcs_assign.mavlink.link import mavlink
from gcs_assign.mavlink.mission_transfer import (
    MissionDownload,
    MissionItem,
    MissionUpload,
    same_mission,
    waypoint_items,
)

HOME = (-35.363261, 149.165230, 584.0)
VEH = mavlink.MAVLink(None, 1, 1)


def from_vehicle(msg: Any) -> Any:
    """msg as the station receives it: packed by vehicle 1 and parsed (so its header names the sender)."""
    return mavlink.MAVLink(None).parse_buffer(msg.pack(VEH))[0]


def _f32(v: float) -> float:
    return struct.unpack("<f", struct.pack("<f", v))[0]


def _drive_to_end(machine: Any, now: float, t_end: float = 60.0) -> list[Any]:
    out: list[Any] = []
    while not machine.finished and now < t_end:
        now += 0.05
        out += machine.tick(now)
    return out


def test_upload_abandoned_mid_transfer_cancels_on_the_vehicle() -> None:
    up = MissionUpload(1, 1, waypoint_items(HOME, [(HOME[0] + 1e-4, HOME[1])], 30.0))
    up.start(0.0)
    first = up.on_message(from_vehicle(VEH.mission_request_int_encode(254, 191, 0, 0)), 0.1)
    assert [m.get_type() for m in first] == ["MISSION_ITEM_INT"]
    out = _drive_to_end(up, 0.1)  # the vehicle goes silent after item 0
    assert up.result == "TIMEOUT"
    assert out[-1].get_type() == "MISSION_ACK" and out[-1].type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert (out[-1].target_system, out[-1].target_component) == (1, 1)
    assert [m.get_type() for m in out[:-1]] == ["MISSION_ITEM_INT"] * 5  # the resends before giving up


def test_upload_cancelled_by_the_station_tells_the_vehicle_once() -> None:
    up = MissionUpload(1, 1, waypoint_items(HOME, [(HOME[0] + 1e-4, HOME[1])], 30.0))
    up.start(0.0)
    msgs = up.cancel(0.5, "superseded by decision 4")
    assert [(m.get_type(), m.type) for m in msgs] == [("MISSION_ACK", mavlink.MAV_MISSION_OPERATION_CANCELLED)]
    assert up.result == "CANCELLED" and "decision 4" in (up.error or "")
    assert up.cancel(0.6) == [] and up.tick(99.0) == []


def test_download_cancels_only_once_the_vehicle_is_sending() -> None:
    silent = MissionDownload(1, 1)
    silent.start(0.0)
    assert _drive_to_end(silent, 0.0)[-1].get_type() == "MISSION_REQUEST_LIST"  # it never started: nothing to cancel
    dl = MissionDownload(1, 1)
    dl.start(0.0)
    dl.on_message(from_vehicle(VEH.mission_count_encode(254, 191, 3, 0)), 0.1)
    out = _drive_to_end(dl, 0.1)
    assert dl.result == "TIMEOUT" and out[-1].type == mavlink.MAV_MISSION_OPERATION_CANCELLED


def _read_back(items: list[MissionItem], vehicle_home: tuple[float, float, float]) -> list[MissionItem]:
    """What ArduPilot returns: item 0 its own home, floats through float32, altitudes in whole cm."""
    out = [replace(items[0], x=round(vehicle_home[0] * 1e7), y=round(vehicle_home[1] * 1e7), z=vehicle_home[2])]
    for it in items[1:]:
        out.append(replace(it, z=round(_f32(it.z) * 100) / 100, param1=_f32(it.param1), current=0))
    return out


def test_same_mission_ignores_the_home_item_and_float_rounding() -> None:
    wps = [(HOME[0] + 1e-4 * i, HOME[1] + 2e-4 * i, 30.123) for i in range(1, 5)]
    planned = waypoint_items(HOME, wps, 30.0, hold_s=0.1)
    back = _read_back(planned, (-35.3632, 149.1652, 590.0))
    assert same_mission(back, planned) and same_mission(planned, back)
    assert not same_mission(back, planned, home_item=False)  # PX4 has no home placeholder: item 0 counts
    moved = list(back)
    moved[3] = replace(moved[3], x=moved[3].x + 50)  # 5 m off
    assert not same_mission(moved, planned)
    higher = list(back)
    higher[2] = replace(higher[2], z=higher[2].z + 1.0)
    assert not same_mission(higher, planned)
    assert not same_mission(back[:-1], planned)
    other_cmd = list(back)
    other_cmd[1] = replace(other_cmd[1], command=mavlink.MAV_CMD_NAV_WAYPOINT)  # takeoff replaced
    assert not same_mission(other_cmd, planned)


def test_same_mission_frames_and_nan_params() -> None:
    a = [
        MissionItem(mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, param4=float("nan"), z=20),
        MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, x=10, y=20, z=20),
    ]
    b = [replace(a[0], frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT), a[1]]  # legacy float frame, same meaning
    assert same_mission(a, b, home_item=False)
    c = [replace(a[0], param4=0.0), a[1]]
    assert not same_mission(a, c, home_item=False)
    d = [a[0], replace(a[1], frame=mavlink.MAV_FRAME_GLOBAL_INT)]  # absolute altitude is another mission
    assert not same_mission(a, d, home_item=False)
    assert same_mission([], [])
