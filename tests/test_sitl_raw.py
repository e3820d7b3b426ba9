"""Real ArduCopter SITL with pymavlink only: telemetry streams are off until a GCS asks (issue 12 item 1, 9)."""

from __future__ import annotations

import itertools
import time
from collections import Counter

import pytest
from pymavlink import mavutil

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(120)]

STREAMED = ("SYS_STATUS", "GLOBAL_POSITION_INT", "BATTERY_STATUS", "GPS_RAW_INT", "EKF_STATUS_REPORT", "ATTITUDE")
M = mavutil.mavlink


def _collect(conn: mavutil.mavfile, sysid: int, wall_s: float) -> tuple[Counter[str], list[object]]:
    """Message types from `sysid` for `wall_s` wall seconds, and the messages themselves."""
    counts: Counter[str] = Counter()
    msgs: list[object] = []
    deadline = time.monotonic() + wall_s
    while time.monotonic() < deadline:
        msg = conn.recv_match(blocking=True, timeout=0.2)
        if msg is None or msg.get_srcSystem() != sysid or msg.get_type() == "BAD_DATA":
            continue
        counts[msg.get_type()] += 1
        msgs.append(msg)
    return counts, msgs


def test_streams_off_until_set_message_interval(sitl_fleet) -> None:
    """Only HEARTBEAT (and a few one-shot messages) until MAV_CMD_SET_MESSAGE_INTERVAL; then each asked message
    arrives at the asked rate in simulated time, and interval -1 stops it again."""
    t0 = time.monotonic()
    fleet = sitl_fleet(1, speedup=5, max_wall_s=100)
    conn = mavutil.mavlink_connection(fleet.connect, source_system=254, source_component=191)
    try:
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=30)
        assert hb is not None, f"no HEARTBEAT within 30 s: {fleet[1].log_tail()}"
        assert hb.get_srcSystem() == 1 and hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
        before, _ = _collect(conn, 1, 3.0)
        print(f"before any request (3 s wall): {dict(before)}")
        assert before["HEARTBEAT"] >= 3
        assert not any(before[t] for t in STREAMED), f"streams arrived unasked: {dict(before)}"

        asked = {"GLOBAL_POSITION_INT": 33, "SYS_STATUS": 1}
        for msg_id in asked.values():
            conn.mav.command_long_send(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 500_000, 0, 0, 0, 0, 0)
        after, msgs = _collect(conn, 1, 3.0)
        print(f"after SET_MESSAGE_INTERVAL 2 Hz (3 s wall): {dict(after)}")
        acks = [m for m in msgs if m.get_type() == "COMMAND_ACK" and m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL]
        assert len(acks) == 2 and all(a.result == M.MAV_RESULT_ACCEPTED for a in acks), acks
        for name in asked:
            assert after[name] >= 5, f"{name} not streamed after the request: {dict(after)}"
        # 2 Hz in simulated time: GLOBAL_POSITION_INT.time_boot_ms steps by about 500 ms.
        boots = [m.time_boot_ms for m in msgs if m.get_type() == "GLOBAL_POSITION_INT"]
        steps = sorted(b - a for a, b in itertools.pairwise(boots))
        median = steps[len(steps) // 2]
        print(f"GLOBAL_POSITION_INT median step {median} ms simulated over {len(boots)} messages")
        assert 400 <= median <= 600, steps
        assert not after["BATTERY_STATUS"], "a message never asked for arrived"

        conn.mav.command_long_send(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 33, -1, 0, 0, 0, 0, 0)
        _collect(conn, 1, 1.0)  # let the change take effect
        stopped, _ = _collect(conn, 1, 2.0)
        print(f"after interval -1 for GLOBAL_POSITION_INT (2 s wall): {dict(stopped)}")
        assert stopped["GLOBAL_POSITION_INT"] == 0 and stopped["SYS_STATUS"] >= 3
        sim_s = max(boots) / 1000.0
        print(f"raw stream check: {sim_s:.1f} s simulated, {time.monotonic() - t0:.1f} s wall")
    finally:
        conn.close()
