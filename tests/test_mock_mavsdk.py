"""MAVSDK 4.x (native binding, mavsdk.asyncio) as an independent ground station on a second --out.

Proof that the mock is a MAVLink vehicle and not a mirror of our own station: MAVSDK discovers every
system, reads battery telemetry, uploads a raw mission, downloads it back identical, starts it and sees
its progress to the end, while a pymavlink station on the first --out watches the same fleet.
"""

from __future__ import annotations

import asyncio
import math
import time

import pytest
from test_mock_support import Gcs, free_port, offset

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402

from sitl_mock import Fleet  # noqa: E402

pytestmark = pytest.mark.integration
N = 3


def raw_mission(home: tuple[float, float, float]) -> list[MissionItem]:
    lat0, lon0 = round(home[0] * 1e7), round(home[1] * 1e7)
    (la, lo), (lb, lb2) = offset(0, 30), offset(30, 30)
    # seq 0 is home (ArduPilot): we send what the vehicle reports so the download can be identical
    return [
        MissionItem(0, 0, 16, 1, 1, 0.0, 0.0, 0.0, 0.0, lat0, lon0, home[2], 0),
        MissionItem(1, 3, 22, 0, 1, 0.0, 0.0, 0.0, 0.0, 0, 0, 10.0, 0),
        MissionItem(2, 3, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, round(la * 1e7), round(lo * 1e7), 10.0, 0),
        MissionItem(3, 3, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, round(lb * 1e7), round(lb2 * 1e7), 12.0, 0),
    ]


def fields(it: MissionItem) -> tuple:
    return (
        it.seq,
        it.frame,
        it.command,
        it.current,
        it.autocontinue,
        it.param1,
        it.param2,
        it.param3,
        it.param4,
        it.x,
        it.y,
        it.z,
        it.mission_type,
    )


async def ground_station(port: int, fleet: Fleet) -> dict:
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    out: dict = {}
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        end = time.monotonic() + 10
        systems = []
        while time.monotonic() < end:
            systems = await sdk.get_systems()
            if len(systems) >= N and all([await s.has_autopilot() for s in systems]):
                break
            await asyncio.sleep(0.1)
        by_id = {await s.get_system_id(): s for s in systems}
        out["sysids"] = sorted(by_id)
        out["has_camera"] = [await by_id[i].has_camera() for i in sorted(by_id)]
        target = by_id[2]
        tel = TelemetryAsync(target)
        batteries = []
        async for b in tel.subscribe_battery():
            batteries.append(b)
            if len(batteries) >= 8 or (math.isfinite(b.current_battery_a) and math.isfinite(b.voltage_v)):
                break
        out["battery"] = batteries[-1]
        mr = MissionRawAsync(target)
        items = raw_mission(fleet.vehicle(2).home)
        await mr.upload_mission(items)
        out["uploaded"] = [fields(i) for i in items]
        out["downloaded"] = [fields(i) for i in await mr.download_mission()]
        await ActionAsync(target).arm()
        progress: list[tuple[int, int]] = []

        async def watch() -> None:
            async for p in mr.subscribe_mission_progress():
                progress.append((p.current, p.total))
                if p.total > 0 and p.current == p.total:
                    return

        watcher = asyncio.create_task(watch())
        await asyncio.sleep(0.1)
        await mr.start_mission()
        await asyncio.wait_for(watcher, 20)
        out["progress"] = progress
        out["finished"] = await mr.is_mission_finished()
    return out


def test_mavsdk_peer_on_second_out() -> None:
    gcs = Gcs()
    port = free_port()
    try:
        with Fleet(n=N, outs=[gcs.url, f"udpout:127.0.0.1:{port}"], speed=10.0,
                   streams="always", ready_s=0.0) as fleet, gcs.background():
            res = asyncio.run(asyncio.wait_for(ground_station(port, fleet), 60))
            time.sleep(0.3)
            v2 = fleet.vehicle(2)
            assert v2.mode == "AUTO" and v2.airborne
            assert fleet.stats()["engine_errors"] == 0
    finally:
        gcs.close()
    assert res["sysids"] == [1, 2, 3]
    assert all(res["has_camera"])
    b = res["battery"]
    assert 14.0 < b.voltage_v < 16.9 and 90 <= b.remaining_percent <= 100
    assert res["downloaded"] == res["uploaded"]
    assert res["progress"][-1] == (4, 4)
    assert [c for c, _ in res["progress"]] == sorted(c for c, _ in res["progress"])
    # the pymavlink station on the first --out saw the same progress (broadcast), but not MAVSDK's transfer
    assert [m.seq for _, m in gcs.of("MISSION_ITEM_REACHED", 2)] == [1, 2, 3]
    assert not gcs.of("MISSION_REQUEST_INT")
    assert {m.get_srcSystem() for _, m in gcs.of("HEARTBEAT")} == {1, 2, 3}
