"""Soak (slow, opt-in with -m slow): 10 vehicles on a lossy link, every one uploaded, armed and flown."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from test_mock_support import ARDUPILOT_OLD, Gcs, M, plan

from sitl_mock import Fleet

pytestmark = [pytest.mark.slow, pytest.mark.integration]
N = 10


def retry(fn: Callable[[], Any], attempts: int = 8) -> Any:
    """Call fn until it stops failing an assertion (a lossy link loses some transactions)."""
    for i in range(attempts):
        try:
            return fn()
        except AssertionError:
            if i == attempts - 1:
                raise
    return None


def test_soak_upload_and_fly_every_vehicle(tmp_path: Path) -> None:
    sc = tmp_path / "lossy.toml"
    # retries on a lossy link at speed 10 can outlast DISARM_DELAY (10 s simulated = 1 s wall): switch it off
    sc.write_text(
        "[flight]\ndisarm_delay = 0\n"
        "[impairment.up]\nloss_pct = 10\nduplicate_pct = 5\njitter_ms = 5\n"
        "[impairment.down]\nloss_pct = 10\nduplicate_pct = 5\nreorder_pct = 5\njitter_ms = 5\n"
    )
    gcs = Gcs()
    try:
        with Fleet(n=N, outs=[gcs.url], scenario=sc, speed=10.0, seed=5, **ARDUPILOT_OLD) as fleet:
            gcs.discover(list(range(1, N + 1)), timeout=15)
            mode = (M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
            for sysid in range(1, N + 1):
                items = plan((30.0, 10.0 * (sysid % 5), 10.0), takeoff=10, land=True, target=sysid)
                assert retry(lambda s=sysid, it=items: gcs.upload(s, it, timeout=3)) == M.MAV_MISSION_ACCEPTED
                assert retry(lambda s=sysid: gcs.command(s, *mode, timeout=1)).result == M.MAV_RESULT_ACCEPTED
                assert retry(lambda s=sysid: gcs.command(s, 400, 1, timeout=1)).result == M.MAV_RESULT_ACCEPTED
                assert retry(lambda s=sysid: gcs.command(s, 300, timeout=1)).result == M.MAV_RESULT_ACCEPTED
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and not all(
                v.mission_state == M.MISSION_STATE_COMPLETE for v in fleet.vehicles
            ):
                gcs.pump(0.2)
            assert all(v.mission_state == M.MISSION_STATE_COMPLETE and v.landed for v in fleet.vehicles)
            assert fleet.stats()["engine_errors"] == 0
    finally:
        gcs.close()
