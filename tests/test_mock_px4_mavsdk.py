"""MAVSDK (its PX4 code paths) as an independent ground station for the mock's PX4 personality.

MAVSDK decodes HEARTBEAT.custom_mode with PX4's main/sub layout and sends PX4's mode commands: if the mock's
layout or mission numbering were wrong, MAVSDK would report other flight modes, upload a mission the vehicle
flies differently, or see its mode requests refused.
"""

from __future__ import annotations

import asyncio
import time

import pytest
from test_mock_support import free_port, offset

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync  # noqa: E402

from sitl_mock import Fleet  # noqa: E402

pytestmark = pytest.mark.integration


def px4_mission() -> list[MissionItem]:
    """Takeoff at seq 0 (PX4 has no home placeholder), two waypoints."""
    (la, lo), (lb, lb2) = offset(0, 40), offset(40, 40)
    return [
        MissionItem(0, 6, 22, 1, 1, 0.0, 0.0, 0.0, 0.0, 0, 0, 10.0, 0),
        MissionItem(1, 6, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, round(la * 1e7), round(lo * 1e7), 10.0, 0),
        MissionItem(2, 6, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, round(lb * 1e7), round(lb2 * 1e7), 12.0, 0),
    ]


async def first(aiter, pred, timeout: float):
    """The first item of an async iterator for which pred holds, within timeout seconds."""

    async def scan():
        async for x in aiter:
            if pred(x):
                return x
        return None

    return await asyncio.wait_for(scan(), timeout)


async def ground_station(port: int) -> dict:
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    out: dict = {}
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        end = time.monotonic() + 10
        systems = []
        while time.monotonic() < end and not systems:
            systems = [s for s in await sdk.get_systems() if await s.has_autopilot()]
            await asyncio.sleep(0.1)
        target = systems[0]
        tel = TelemetryAsync(target)
        out["mode_at_boot"] = await first(tel.subscribe_flight_mode(), lambda m: True, 5)
        mr = MissionRawAsync(target)
        await mr.upload_mission(px4_mission())
        out["downloaded"] = [(i.seq, i.command) for i in await mr.download_mission()]
        await ActionAsync(target).arm()
        await mr.start_mission()
        out["mode_in_mission"] = await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.MISSION, 5)
        done = await first(mr.subscribe_mission_progress(), lambda p: p.total > 0 and p.current == p.total, 30)
        out["progress"] = (done.current, done.total)
        await ActionAsync(target).return_to_launch()
        out["mode_rtl"] = await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.RETURN_TO_LAUNCH, 5)
    return out


def test_mavsdk_flies_the_px4_personality() -> None:
    port = free_port()
    with Fleet(n=1, outs=[f"udpout:127.0.0.1:{port}"], speed=10.0, autopilot="px4", camera="none", ready_s=0.0):
        res = asyncio.run(asyncio.wait_for(ground_station(port), 60))
    assert res["mode_at_boot"] == FlightMode.MANUAL
    assert res["downloaded"] == [(0, 22), (1, 16), (2, 16)]  # no home item: the takeoff stays at seq 0
    assert res["mode_in_mission"] == FlightMode.MISSION
    assert res["progress"] == (3, 3)
    assert res["mode_rtl"] == FlightMode.RETURN_TO_LAUNCH
