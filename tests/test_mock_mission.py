"""Mission server state machine without sockets: uploads, downloads, legacy messages and every error path."""

from __future__ import annotations

from typing import Any

import pytest
from test_mock_support import GCS_COMPID, GCS_SYSID, M, item, offset, plan, wire

from sitl_mock.mission import MissionItem, MissionServer, validate_item

HOME = MissionItem(0, M.MAV_FRAME_GLOBAL, 16, 1, 1, 0, 0, 0, 0, -353632610, 1491652300, 584.0)


class Server:
    """A MissionServer with a fake clock; messages go through the wire first."""

    def __init__(self, capacity: int = 50) -> None:
        self.now = 0.0
        self.changes: list[int] = []
        self.running = False
        self.s = MissionServer(
            1, 1, lambda: HOME, capacity=capacity, on_change=self.changes.append, can_clear=lambda: not self.running
        )

    def send(self, msg: Any, sysid: int = GCS_SYSID, compid: int = GCS_COMPID, link: str = "L1") -> list[Any]:
        out = self.s.handle(wire(msg, sysid, compid), link, self.now)
        for dest, _ in out:
            assert dest == link  # answers go back on the link the request came in on
        return [m for _, m in out]

    def upload(self, items: list[Any], **kw: Any) -> list[Any]:
        replies = self.send(M.MAVLink_mission_count_message(1, 1, len(items), 0), **kw)
        for it in items:
            assert [r.get_type() for r in replies] == ["MISSION_REQUEST_INT"] and replies[0].seq == it.seq
            replies = self.send(it, **kw)
        return replies


def ack_type(replies: list[Any]) -> int:
    acks = [r for r in replies if r.get_type() == "MISSION_ACK"]
    assert len(acks) == 1, replies
    return acks[0].type


def test_upload_and_download_round_trip() -> None:
    srv = Server()
    items = plan((100, 0, 20), (100, 100, 25), land=True)
    replies = srv.upload(items)
    assert ack_type(replies) == M.MAV_MISSION_ACCEPTED
    assert replies[0].target_system == GCS_SYSID and replies[0].target_component == GCS_COMPID
    assert srv.changes == [0]
    assert srv.s.count() == 5
    (count,) = srv.send(M.MAVLink_mission_request_list_message(1, 1, 0))
    assert count.get_type() == "MISSION_COUNT" and count.count == 5
    got = [srv.send(M.MAVLink_mission_request_int_message(1, 1, seq, 0))[0] for seq in range(5)]
    assert got[0].x == HOME.x and got[0].current == 1  # seq 0 is the vehicle's home
    for sent, back in zip(items[1:], got[1:], strict=True):
        for f in ("seq", "frame", "command", "autocontinue", "param1", "x", "y", "z"):
            assert getattr(sent, f) == getattr(back, f), f
        assert back.current == 0
    assert srv.send(M.MAVLink_mission_ack_message(1, 1, 0, 0)) == []  # end of download: nothing


def test_legacy_mission_item_upload_and_request_download() -> None:
    srv = Server()
    lat, lon = offset(50, 50)
    replies = srv.send(M.MAVLink_mission_count_message(1, 1, 2, 0))
    assert replies[0].get_type() == "MISSION_REQUEST_INT"
    replies = srv.send(M.MAVLink_mission_item_message(1, 1, 0, 0, 16, 1, 1, 0, 0, 0, 0, HOME.lat, HOME.lon, 584, 0))
    assert replies[0].get_type() == "MISSION_REQUEST"  # the GCS speaks legacy: so do we
    replies = srv.send(M.MAVLink_mission_item_message(1, 1, 1, 3, 16, 0, 1, 0, 0, 0, 0, lat, lon, 30, 0))
    assert ack_type(replies) == M.MAV_MISSION_ACCEPTED
    stored = srv.s.item(1)
    assert stored.x == pytest.approx(lat * 1e7, abs=50) and stored.z == 30
    (back,) = srv.send(M.MAVLink_mission_request_message(1, 1, 1, 0))
    assert back.get_type() == "MISSION_ITEM"  # ArduPilot answers MISSION_REQUEST with MISSION_ITEM
    assert back.x == pytest.approx(lat, abs=1e-5)


def test_count_zero_clears_and_home_only_is_empty() -> None:
    srv = Server()
    srv.upload(plan((10, 0, 10)))
    assert ack_type(srv.send(M.MAVLink_mission_count_message(1, 1, 0, 0))) == M.MAV_MISSION_ACCEPTED
    assert srv.s.count() == 1  # home only
    assert ack_type(srv.upload(plan()[:1])) == M.MAV_MISSION_ACCEPTED
    assert srv.s.count() == 1


def test_no_space() -> None:
    srv = Server(capacity=3)
    assert ack_type(srv.send(M.MAVLink_mission_count_message(1, 1, 4, 0))) == M.MAV_MISSION_NO_SPACE
    assert srv.s.upload is None


def test_second_uploader_denied_first_may_restart() -> None:
    srv = Server()
    srv.send(M.MAVLink_mission_count_message(1, 1, 3, 0))
    other = srv.send(M.MAVLink_mission_count_message(1, 1, 2, 0), sysid=254, link="L2")
    assert ack_type(other) == M.MAV_MISSION_DENIED
    assert ack_type(srv.send(M.MAVLink_mission_request_list_message(1, 1, 0), sysid=254)) == M.MAV_MISSION_DENIED
    # an item from a third party during the upload is denied too
    assert ack_type(srv.send(plan()[0], sysid=253)) == M.MAV_MISSION_DENIED
    # the first uploader restarts with a new count
    (req,) = srv.send(M.MAVLink_mission_count_message(1, 1, 2, 0))
    assert req.seq == 0
    assert ack_type(srv.upload(plan())) == M.MAV_MISSION_ACCEPTED


def test_out_of_sequence_items() -> None:
    srv = Server()
    items = plan((10, 0, 10), (20, 0, 10))
    srv.send(M.MAVLink_mission_count_message(1, 1, len(items), 0))
    srv.send(items[0])
    replies = srv.send(items[2])  # skipped seq 1
    assert ack_type(replies) == M.MAV_MISSION_INVALID_SEQUENCE
    assert any(r.get_type() == "MISSION_REQUEST_INT" and r.seq == 1 for r in replies)  # re-requested
    assert srv.send(items[0]) == []  # a duplicate of a stored item is dropped silently
    srv.send(items[1])
    srv.send(items[2])
    assert ack_type(srv.send(items[3])) == M.MAV_MISSION_ACCEPTED  # the transfer survived


def test_gcs_cancel_mid_upload_leaves_mission_unchanged() -> None:
    srv = Server()
    srv.upload(plan((10, 0, 10)))
    before = srv.s.items()
    srv.send(M.MAVLink_mission_count_message(1, 1, 4, 0))
    srv.send(plan()[0])
    replies = srv.send(M.MAVLink_mission_ack_message(1, 1, M.MAV_MISSION_OPERATION_CANCELLED, 0))
    assert ack_type(replies) == M.MAV_MISSION_OPERATION_CANCELLED
    assert srv.s.upload is None and srv.s.items() == before


def test_rerequest_then_timeout_cancels() -> None:
    srv = Server()
    srv.send(M.MAVLink_mission_count_message(1, 1, 3, 0))
    srv.now += 0.5
    assert srv.s.poll(srv.now) == []
    srv.now += 0.6
    ((dest, req),) = srv.s.poll(srv.now)
    assert dest == "L1" and req.get_type() == "MISSION_REQUEST_INT" and req.seq == 0
    srv.now += MissionServer.timeout_s
    ((_, ack),) = srv.s.poll(srv.now)
    assert ack.get_type() == "MISSION_ACK" and ack.type == M.MAV_MISSION_OPERATION_CANCELLED
    assert srv.s.upload is None


def test_lost_final_ack_is_repeated() -> None:
    srv = Server()
    items = plan((10, 0, 10))
    srv.upload(items)
    assert ack_type(srv.send(items[-1])) == M.MAV_MISSION_ACCEPTED  # GCS re-sent its last item
    assert srv.send(items[0]) == []  # any other stray item is ignored


@pytest.mark.parametrize(
    ("it", "result"),
    [
        (item(1, 9999), M.MAV_MISSION_UNSUPPORTED),
        (item(1, M.MAV_CMD_NAV_LOITER_TURNS), M.MAV_MISSION_UNSUPPORTED),
        (item(1, 16, 10, 10, 10, frame=M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT), M.MAV_MISSION_UNSUPPORTED_FRAME),
        (item(1, 16, 10, 10, 10, frame=M.MAV_FRAME_LOCAL_NED), M.MAV_MISSION_UNSUPPORTED_FRAME),
        (item(1, 16, 95.0, 10, 10), M.MAV_MISSION_INVALID_PARAM5_X),
        (item(1, 16, 10, 190.0, 10), M.MAV_MISSION_INVALID_PARAM6_Y),
        (item(1, 16, 10, 10, float("nan")), M.MAV_MISSION_INVALID_PARAM7),
        (item(1, M.MAV_CMD_DO_CHANGE_SPEED, frame=M.MAV_FRAME_MISSION), M.MAV_MISSION_ACCEPTED),
    ],
)
def test_item_validation_errors_abort(it: Any, result: int) -> None:
    assert validate_item(MissionItem.from_msg(wire(it))) == result
    if result == M.MAV_MISSION_ACCEPTED:
        return
    srv = Server()
    srv.send(M.MAVLink_mission_count_message(1, 1, 2, 0))
    srv.send(plan()[0])
    assert ack_type(srv.send(it)) == result
    assert srv.s.upload is None and srv.s.count() == 1  # aborted, mission unchanged


def test_fence_and_rally_are_stored_separately() -> None:
    srv = Server()
    srv.upload(plan((10, 0, 10)))
    fence = [
        item(i, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, *offset(i * 10, 0), p1=3, mission_type=1)
        for i in range(3)
    ]
    replies = srv.send(M.MAVLink_mission_count_message(1, 1, 3, 1))
    for f in fence:
        assert replies[0].mission_type == 1
        replies = srv.send(f)
    assert ack_type(replies) == M.MAV_MISSION_ACCEPTED and replies[0].mission_type == 1
    assert srv.s.count(1) == 3 and srv.s.count(0) == 3
    (cnt,) = srv.send(M.MAVLink_mission_request_list_message(1, 1, 2))
    assert cnt.count == 0 and cnt.mission_type == 2
    # a waypoint is not a fence item
    srv.send(M.MAVLink_mission_count_message(1, 1, 1, 1))
    assert ack_type(srv.send(item(0, 16, 1, 1, 1, mission_type=1))) == M.MAV_MISSION_UNSUPPORTED
    # unknown mission type
    assert ack_type(srv.send(M.MAVLink_mission_request_list_message(1, 1, 7))) == M.MAV_MISSION_UNSUPPORTED
    # clear all types at once
    assert ack_type(srv.send(M.MAVLink_mission_clear_all_message(1, 1, 255))) == M.MAV_MISSION_ACCEPTED
    assert srv.s.count(0) == 1 and srv.s.count(1) == 0


def test_clear_refused_while_running_and_during_upload() -> None:
    srv = Server()
    srv.upload(plan((10, 0, 10)))
    srv.running = True
    assert ack_type(srv.send(M.MAVLink_mission_clear_all_message(1, 1, 0))) == M.MAV_MISSION_ERROR
    srv.running = False
    srv.send(M.MAVLink_mission_count_message(1, 1, 2, 0))
    assert ack_type(srv.send(M.MAVLink_mission_clear_all_message(1, 1, 0))) == M.MAV_MISSION_ERROR
    srv.send(M.MAVLink_mission_ack_message(1, 1, M.MAV_MISSION_OPERATION_CANCELLED, 0))
    assert ack_type(srv.send(M.MAVLink_mission_clear_all_message(1, 1, 0))) == M.MAV_MISSION_ACCEPTED


def test_request_out_of_range_and_during_upload() -> None:
    srv = Server()
    srv.upload(plan((10, 0, 10)))
    assert ack_type(srv.send(M.MAVLink_mission_request_int_message(1, 1, 9, 0))) == M.MAV_MISSION_INVALID_SEQUENCE
    srv.send(M.MAVLink_mission_count_message(1, 1, 2, 0))
    assert ack_type(srv.send(M.MAVLink_mission_request_int_message(1, 1, 0, 0))) == M.MAV_MISSION_DENIED
