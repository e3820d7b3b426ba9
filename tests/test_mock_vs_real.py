"""The mock against the real ArduCopter SITL: the same client survey, the same answers (docs/mock.md).

One real instance (own temporary directory, speedup 5, killed by pid) and one mock vehicle, each asked the
same questions over loopback UDP by sitl_mock.realprobe's pymavlink client: what streams before any request,
what one REQUEST_DATA_STREAM group brings, whether arming right after boot is refused and why, and whether a
disarmed copter takes RTL. Skipped when the binary is absent.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pytest
from test_mock_support import M, free_port

from sitl_mock import Fleet
from sitl_mock.params import REAL_READY_S
from sitl_mock.realprobe import Probe, mavutil

pytestmark = [pytest.mark.sitl, pytest.mark.integration]
REPO = Path(__file__).resolve().parents[1]
CANDIDATES = [REPO.parent / "shared/sitl/arducopter", REPO.parent.parent / "shared/sitl/arducopter"]
IGNORED = {"HEARTBEAT", "STATUSTEXT", "TIMESYNC", "PARAM_VALUE", "COMMAND_ACK", "GPS_GLOBAL_ORIGIN", "HOME_POSITION"}


def arducopter() -> Path | None:
    """The real binary: $SITL_ARDUCOPTER, else ../shared/sitl/arducopter beside the checkout (or its parent)."""
    env = os.environ.get("SITL_ARDUCOPTER")
    paths = [Path(env)] if env else CANDIDATES
    return next((p for p in paths if p.is_file() and os.access(p, os.X_OK)), None)


def survey(p: Probe) -> dict[str, Any]:
    """Ask one vehicle the questions; every wait is bounded in wall time."""
    out: dict[str, Any] = {}
    p.pump(30.0, lambda m: m.get_type() == "HEARTBEAT")  # the real binary needs a moment to start
    out["unrequested"] = p.pump(2.0)
    p.conn.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_EXTENDED_STATUS, 4, 1)
    out["extended_status"] = p.pump(2.5) - IGNORED
    p.conn.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_EXTENDED_STATUS, 0, 0)
    out["guided"] = p.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
    p.texts.clear()
    out["arm"] = p.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    p.pump(0.5)
    out["arm_texts"] = [t for _, t in p.texts]
    out["rtl"] = p.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6)
    p.pump(2.0, lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == 6)
    out["mode_after_rtl"] = p.last["HEARTBEAT"].custom_mode
    return out


@pytest.fixture(scope="module")
def answers() -> dict[str, dict[str, Any]]:
    binary = arducopter()
    if binary is None:
        pytest.skip("no real ArduCopter SITL binary (../shared/sitl/arducopter or $SITL_ARDUCOPTER)")
    real = Probe.start_real(binary, speedup=5.0, instance=8, port=free_port())
    try:
        got = {"real": survey(real)}
    finally:
        real.close()
    port = free_port()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    # the mock with the real boot delay, so that an early arming attempt meets the same state in both
    with Fleet(n=1, outs=[f"udpout:127.0.0.1:{port}"], speed=5.0, camera="none", ready_s=REAL_READY_S):
        mock = Probe(conn)
        try:
            got["mock"] = survey(mock)
        finally:
            mock.close()
    return got


def test_only_heartbeat_before_any_request(answers: dict[str, dict[str, Any]]) -> None:
    assert "HEARTBEAT" in answers["real"]["unrequested"] <= {"HEARTBEAT", "TIMESYNC"}
    assert answers["mock"]["unrequested"] == {"HEARTBEAT"}


def test_extended_status_group_brings_the_same_messages(answers: dict[str, dict[str, Any]]) -> None:
    real, mock = answers["real"]["extended_status"], answers["mock"]["extended_status"]
    assert mock == {"SYS_STATUS", "GPS_RAW_INT", "MISSION_CURRENT"}
    assert mock <= real  # the real group holds more (POWER_STATUS, MEMINFO, ...) that the mock does not build
    assert not {"BATTERY_STATUS", "GLOBAL_POSITION_INT", "EXTENDED_SYS_STATE"} & (real | mock)


def test_arming_right_after_boot_is_refused_for_the_same_reason(answers: dict[str, dict[str, Any]]) -> None:
    for who in ("real", "mock"):
        a = answers[who]
        assert a["guided"] == M.MAV_RESULT_ACCEPTED, who
        assert a["arm"] == M.MAV_RESULT_FAILED, who
        assert "Arm: Need Position Estimate" in a["arm_texts"], (who, a["arm_texts"])


def test_a_disarmed_copter_accepts_rtl_and_sits_in_it(answers: dict[str, dict[str, Any]]) -> None:
    for who in ("real", "mock"):
        assert answers[who]["rtl"] == M.MAV_RESULT_ACCEPTED, who
        assert answers[who]["mode_after_rtl"] == 6, who
