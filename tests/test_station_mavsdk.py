"""MAVSDK (an independent MAVLink implementation) on a second --out of the mock sees the station's missions."""

from __future__ import annotations

import argparse
import asyncio
import socket
import threading
import time

import pytest

from gcs_assign.commands.demo import execute

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _watch(port: int, stop: threading.Event, seen: dict[int, list[list[tuple]]]) -> None:
    """Download each vehicle's mission whenever it changes, until told to stop."""
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        while not stop.is_set():
            for system in await sdk.get_systems():
                if not await system.has_autopilot():
                    continue
                sysid = await system.get_system_id()
                try:
                    items = await asyncio.wait_for(MissionRawAsync(system).download_mission(), 5)
                except Exception:  # a transfer that collides with the station's upload: try again later
                    continue
                got = [(i.seq, i.frame, i.command, round(i.param1, 3), i.x, i.y, round(i.z, 2)) for i in items]
                # a vehicle with no mission reports only its home (seq 0)
                if len(got) > 1 and (not seen.get(sysid) or seen[sysid][-1] != got):
                    seen.setdefault(sysid, []).append(got)
            await asyncio.sleep(0.3)


def test_mavsdk_sees_the_station_missions(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("GCS_ASSIGN_CACHE", str(tmp_path / "cache"))
    port = _free_port()
    stop = threading.Event()
    seen: dict[int, list[list[tuple]]] = {}
    th = threading.Thread(target=lambda: asyncio.run(_watch(port, stop, seen)), daemon=True)
    th.start()
    args = argparse.Namespace(case=1, speed=10.0, rrd=str(tmp_path / "m.rrd"), json=True, policies=None,
                              max_sim_s=2400.0, max_wall_s=150.0, seed=0, scenario=None, mission=None, mock_arg=[],
                              mock_out=[f"udpout:127.0.0.1:{port}"], journal=None)  # fmt: skip
    try:
        res, st = execute(args)
    finally:
        time.sleep(0.5)
        stop.set()
        th.join(timeout=20)
    assert res["all_goals_achieved"]
    sent = {}
    for sysid, _goal, items in st.mission_log:
        sent.setdefault(sysid, []).append(
            [(n, it.frame, it.command, round(it.param1, 3), it.x, it.y, round(it.z, 2)) for n, it in enumerate(items)]
        )
    assert set(seen) == {1, 2}, seen.keys()
    for sysid, missions in seen.items():
        # every mission MAVSDK read from the vehicle is one the station uploaded (item 0 is the vehicle's home)
        for m in missions:
            assert any(m[1:] == s[1:] for s in sent[sysid]), (sysid, m, sent[sysid])
