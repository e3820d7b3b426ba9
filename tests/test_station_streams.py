"""StreamRequester alone: which requests go out, in what order, and when it asks again."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import itertools

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs_assign.mission import StreamConfig
from gcs_assign.streams import StreamRequester

VEH = mavlink.MAVLink(None, 1, 1)


def _ack(command: int, result: int):
    m = VEH.command_ack_encode(command, result, 0, 0, 254, 191)
    m.pack(VEH)  # sets the header (source sysid/compid) as a received frame has it
    return mavlink.MAVLink(None).decode(m.get_msgbuf())


def _req(cfg: StreamConfig | None = None) -> StreamRequester:
    return StreamRequester(1, cfg or StreamConfig(), gcs_sysid=254, gcs_compid=191)


def _interval_of(msg) -> tuple[int, float]:
    assert msg.get_type() == "COMMAND_LONG" and msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    return int(msg.param1), msg.param2


def test_one_request_at_a_time_in_the_configured_order_and_rates() -> None:
    cfg = StreamConfig(rates=(("SYS_STATUS", 2.0), ("GLOBAL_POSITION_INT", 5.0)))
    r = _req(cfg)
    out = r.on_heartbeat(0.0)
    assert [_interval_of(m) for m in out] == [(mavlink.MAVLINK_MSG_ID_SYS_STATUS, 500_000.0)]
    assert r.on_heartbeat(0.5) == []  # a second heartbeat starts nothing new
    out = r.on_message(_ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_ACCEPTED), 0.1)
    assert [_interval_of(m) for m in out] == [(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 200_000.0)]
    out = r.on_message(_ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_ACCEPTED), 0.2)
    assert out == [] and not r.busy and r.data_stream_requests == 0


def test_unsupported_messages_fall_back_to_request_data_stream_by_group() -> None:
    cfg = StreamConfig(rates=(("SYS_STATUS", 2.0), ("BATTERY_STATUS", 1.0), ("EKF_STATUS_REPORT", 3.0)))
    r = _req(cfg)
    r.on_heartbeat(0.0)
    r.on_message(_ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_ACCEPTED), 0.1)
    r.on_message(_ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_UNSUPPORTED), 0.2)
    out = r.on_message(_ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_UNSUPPORTED), 0.3)
    assert [(m.get_type(), m.req_stream_id, m.req_message_rate, m.start_stop) for m in out] == [
        ("REQUEST_DATA_STREAM", mavlink.MAV_DATA_STREAM_EXTRA3, 3, 1)
    ]


def test_no_ack_at_all_falls_back_for_every_message() -> None:
    r = _req()
    out = r.on_heartbeat(0.0)
    t = 0.0
    while r.busy and t < 60:
        t += 0.5
        out += r.tick(t)
    groups = {m.req_stream_id for m in out if m.get_type() == "REQUEST_DATA_STREAM"}
    assert groups == {
        mavlink.MAV_DATA_STREAM_EXTENDED_STATUS,
        mavlink.MAV_DATA_STREAM_POSITION,
        mavlink.MAV_DATA_STREAM_EXTRA3,
    }
    # only the first message was tried with SET_MESSAGE_INTERVAL (1 + 3 retries), not every one
    assert sum(m.get_type() == "COMMAND_LONG" for m in out) == 4


def test_asked_again_when_a_message_stops_with_a_doubling_backoff_and_a_never_sent_one_is_given_up() -> None:
    cfg = StreamConfig(rates=(("SYS_STATUS", 2.0), ("EXTENDED_SYS_STATE", 1.0)), stale_after_s=5.0)
    r = _req(cfg)
    r.on_heartbeat(0.0)
    for t in (0.1, 0.2):
        r.on_message(_ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_ACCEPTED), t)
    rounds_at: list[float] = []
    t = 0.2
    while t < 60.0:
        t = round(t + 0.1, 1)
        r.on_heartbeat(t)
        if t < 20.0:
            r.seen("SYS_STATUS", t)  # SYS_STATUS flows until 20 s; EXTENDED_SYS_STATE never comes
        before = r.rounds
        for m in r.tick(t):
            if m.get_type() == "COMMAND_LONG":
                r.on_message(_ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_ACCEPTED), t)
        if r.rounds > before:
            rounds_at.append(t)
    assert "EXTENDED_SYS_STATE" in r.given_up and "SYS_STATUS" not in r.given_up
    assert rounds_at[0] < 20.0  # the silent EXTENDED_SYS_STATE was asked for again, then given up
    later = [x for x in rounds_at if x > 20.0]
    assert later and later[0] <= 26.0  # SYS_STATUS stopped at 20 s: asked again after 5 s of silence
    gaps = [b - a for a, b in itertools.pairwise(later)]
    assert gaps and all(b > a for a, b in itertools.pairwise(gaps))  # and less and less often


def test_reboot_and_heartbeat_after_link_loss_start_new_rounds_and_request_false_never_asks() -> None:
    r = _req(StreamConfig(rates=(("SYS_STATUS", 2.0),)))
    r.on_heartbeat(0.0)
    r.on_message(_ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_ACCEPTED), 0.1)
    assert r.on_heartbeat(10.0)  # 10 s without heartbeat: link loss, then back
    r.on_message(_ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_ACCEPTED), 10.1)
    assert r.on_reboot(11.0)
    assert r.reasons == ["first heartbeat", "heartbeat back after link loss", "vehicle rebooted"]
    quiet = _req(StreamConfig(request=False))
    assert quiet.on_heartbeat(0.0) == [] and quiet.tick(100.0) == []


def test_awaiting_a_first_message_only_once_accepted_and_until_it_comes_or_the_grace_ends() -> None:
    r = _req(StreamConfig(rates=(("GPS_RAW_INT", 1.0), ("EKF_STATUS_REPORT", 1.0)), stale_after_s=5.0))
    r.on_heartbeat(0.0)
    assert not r.awaiting("GPS_RAW_INT", 0.0)  # asked, not yet accepted: nothing promised
    r.on_message(_ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_ACCEPTED), 0.1)
    r.on_message(_ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_UNSUPPORTED), 0.2)
    assert r.awaiting("GPS_RAW_INT", 0.5) and not r.awaiting("EKF_STATUS_REPORT", 0.5)  # refused: not awaited
    assert not r.awaiting("GPS_RAW_INT", 5.2)  # promised but not sent within the grace
    r.seen("GPS_RAW_INT", 1.0)
    assert not r.awaiting("GPS_RAW_INT", 1.0)
