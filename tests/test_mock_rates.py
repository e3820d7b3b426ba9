"""Telemetry rates on the wire within 10 % of nominal x speed, and time_boot_ms on simulated time."""

from __future__ import annotations

import pytest
from test_mock_support import ARDUPILOT_OLD, Gcs

from sitl_mock import Fleet

pytestmark = pytest.mark.integration

STREAMS = [  # (type, component, Hz at speed 1)
    ("HEARTBEAT", 1, 1.0),
    ("HEARTBEAT", 100, 1.0),
    ("SYS_STATUS", 1, 1.0),
    ("BATTERY_STATUS", 1, 1.0),
    ("GLOBAL_POSITION_INT", 1, 4.0),
    ("GPS_RAW_INT", 1, 1.0),
    ("MISSION_CURRENT", 1, 1.0),
    ("EXTENDED_SYS_STATE", 1, 1.0),
]


@pytest.mark.parametrize(("speed", "window"), [(1.0, 4.2), (20.0, 1.2)])
def test_stream_rates(speed: float, window: float) -> None:
    gcs = Gcs()
    try:
        with Fleet(n=2, outs=[gcs.url], speed=speed, **ARDUPILOT_OLD):
            gcs.discover([1, 2])
            mark = len(gcs.log)
            gcs.pump(window)
        log = gcs.log[mark:]
        for sysid in (1, 2):
            for mtype, comp, hz in STREAMS:
                times = [
                    t
                    for t, m in log
                    if m.get_type() == mtype and m.get_srcSystem() == sysid and m.get_srcComponent() == comp
                ]
                assert len(times) >= 4, (mtype, comp, len(times))
                rate = (len(times) - 1) / (times[-1] - times[0])
                assert rate == pytest.approx(hz * speed, rel=0.10), (sysid, mtype, comp, rate)
            gpi = [
                (t, m.time_boot_ms)
                for t, m in log
                if m.get_type() == "GLOBAL_POSITION_INT" and m.get_srcSystem() == sysid
            ]
            sim_per_wall = (gpi[-1][1] - gpi[0][1]) / 1000.0 / (gpi[-1][0] - gpi[0][0])
            assert sim_per_wall == pytest.approx(speed, rel=0.10)
    finally:
        gcs.close()
