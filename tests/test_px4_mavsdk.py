"""PX4 dialect against MAVSDK 4.1 as the vehicle: an independent MAVLink implementation built from MAVSDK's
autopilot-side plugins (MissionRawServer, ActionServer, TelemetryServer) on loopback.

The station side is the real Link on UDP with the dialect that `for_heartbeat` picks, driving the same state
machines the Station drives (MissionUpload, the dialect's launch and RTL sequences). MAVSDK's own heartbeat says
MAV_AUTOPILOT_GENERIC; the byte bridge between MAVSDK and the socket rewrites only that HEARTBEAT (autopilot PX4,
type quadrotor, base mode with CUSTOM_MODE_ENABLED, as PX4 sends it). Every other frame is MAVSDK's own.

A vehicle in Mission mode completes one item every 0.3 s (its position jumps there) and holds after the last;
a newly uploaded mission waits for its start. The dialect runs against two vehicles: MAVSDK as it comes
(MISSION_START and RTL go unanswered, so the mission starts by the AUTO.MISSION mode and RTL by the AUTO.RTL
mode, the dialect's fallbacks), and one that answers MISSION_START and NAV_RETURN_TO_LAUNCH as PX4 does,
through MAVSDK's MavlinkDirectServer. Then the real Station flies the paper case with two such vehicles (each
with MAVSDK's camera component) to every goal achieved and RTL.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import socket
import threading
import time
from typing import Any

import pytest

os.environ.setdefault("MAVLINK20", "1")

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio", reason="MAVSDK Python (cmavsdk) is not installed")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action_server import ActionServerAsync  # noqa: E402
from mavsdk.asyncio.plugins.mavlink_direct_server import MavlinkDirectServerAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw_server import MissionRawServerAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry_server import TelemetryServerAsync  # noqa: E402
from mavsdk.plugins.action_server import AllowableFlightModes, FlightMode  # noqa: E402
from mavsdk.plugins.mavlink_direct_server import MavlinkMessage  # noqa: E402
from mavsdk.plugins.telemetry_server import (  # noqa: E402
    Battery,
    Heading,
    LandedState,
    Position,
    VelocityNed,
    VtolState,
)

from gcs_assign.autopilot import for_heartbeat  # noqa: E402
from gcs_assign.mavlink.link import Link, mavlink  # noqa: E402
from gcs_assign.mavlink.mission_transfer import MissionDownload, MissionUpload  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

HOME = (47.397742, 8.545594, 488.0)
WPS = [(47.39800, 8.54600, 20.0), (47.39830, 8.54640, 20.0), (47.39860, 8.54600, 20.0)]
M = mavlink


class MavsdkPx4:
    """A vehicle run by MAVSDK in its own thread and event loop, bridged to a UDP socket (see the module doc)."""

    def __init__(
        self,
        station_port: int,
        *,
        answer_commands: bool,
        sysid: int = 1,
        camera: bool = False,
        home: tuple[float, float, float] = HOME,
    ) -> None:
        self.station = ("127.0.0.1", station_port)
        self.answer_commands = answer_commands
        self.sysid, self.camera, self.home = sysid, camera, home
        self.position = (home[0], home[1], 0.0)  # lat, lon, altitude above home
        self.armed = False
        self._current = 0  # the item being flown
        self.flying = False
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.stop = threading.Event()
        self.ready = threading.Event()
        self.error: BaseException | None = None
        self.modes: list[str] = []  # flight modes MAVSDK reported switching to
        self.missions: list[list[Any]] = []  # missions MAVSDK received (its own items)
        self.commands: list[int] = []  # commands answered through MavlinkDirectServer
        self._parser = M.MAVLink(None)
        self._parser.robust_parsing = True
        self._hb_enc = M.MAVLink(None, sysid, 1)
        self.thread = threading.Thread(target=self._main, daemon=True)

    def __enter__(self) -> MavsdkPx4:
        self.thread.start()
        if not self.ready.wait(20):
            raise RuntimeError(f"MAVSDK vehicle did not start: {self.error}")
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(20)
        self.sock.close()

    # --------------------------------------------------------------- the byte bridge

    def _out(self, data: bytes) -> None:
        """MAVSDK -> station: forward every frame, with HEARTBEAT rewritten to say PX4."""
        for m in self._parser.parse_buffer(data) or []:
            if m.get_type() == "BAD_DATA":
                continue
            raw = bytes(m.get_msgbuf())
            if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                self._hb_enc.seq = m.get_seq()
                hb = self._hb_enc.heartbeat_encode(
                    m.type or M.MAV_TYPE_QUADROTOR,
                    M.MAV_AUTOPILOT_PX4,
                    m.base_mode | M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                    m.custom_mode,
                    m.system_status or M.MAV_STATE_STANDBY,
                )
                raw = hb.pack(self._hb_enc)
            with contextlib.suppress(OSError):
                self.sock.sendto(raw, self.station)

    # --------------------------------------------------------------- the vehicle

    def _main(self) -> None:
        try:
            asyncio.run(self._run())
        except BaseException as exc:  # reported to the test through .error
            self.error = exc
            self.ready.set()

    async def _run(self) -> None:
        cfg = Configuration.create_with_component_type(ComponentType.AUTOPILOT)
        cfg.system_id = self.sysid
        async with Mavsdk(cfg) as sdk:
            await sdk.add_any_connection("raw://")
            sdk._mavsdk.subscribe_raw_bytes_to_be_sent(self._out)
            sc = sdk._mavsdk.server_component(0)
            if self.camera:  # MAVSDK's camera server component: compid 100, its own HEARTBEAT
                sdk._mavsdk.server_component_by_type(ComponentType.CAMERA)
            action, mission = ActionServerAsync(sc), MissionRawServerAsync(sc)
            telemetry, direct = TelemetryServerAsync(sc), MavlinkDirectServerAsync(sc)
            await action.set_armable(True, True)
            await action.set_disarmable(True, True)
            await action.set_allow_takeoff(True)
            await action.set_allowable_flight_modes(
                AllowableFlightModes(
                    can_auto_mode=True,
                    can_guided_mode=True,
                    can_stabilize_mode=True,
                    can_auto_rtl_mode=True,
                    can_auto_takeoff_mode=True,
                    can_auto_land_mode=True,
                    can_auto_loiter_mode=True,
                )
            )
            tasks = [
                asyncio.create_task(self._pump(sdk)),
                asyncio.create_task(self._telemetry(telemetry)),
                asyncio.create_task(self._incoming(mission)),
                asyncio.create_task(self._fly(action, mission)),
                asyncio.create_task(self._arming(action)),
            ]
            if self.answer_commands:
                tasks += [
                    asyncio.create_task(self._answer(direct, action, M.MAV_CMD_MISSION_START, FlightMode.MISSION)),
                    asyncio.create_task(
                        self._answer(direct, action, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, FlightMode.RETURN_TO_LAUNCH)
                    ),
                ]
            self.ready.set()
            while not self.stop.is_set():
                await asyncio.sleep(0.05)
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)

    async def _pump(self, sdk: Mavsdk) -> None:
        """station -> MAVSDK."""
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except BlockingIOError:
                await asyncio.sleep(0.005)
                continue
            sdk._mavsdk.pass_received_raw_bytes(data)

    async def _telemetry(self, telemetry: TelemetryServerAsync) -> None:
        while True:
            lat, lon, up = self.position
            pos = Position(lat, lon, self.home[2] + up, up)
            await telemetry.publish_position(pos, VelocityNed(0.0, 0.0, 0.0), Heading(0.0))
            battery = Battery(15.8, 0.93)  # MAVSDK takes the fraction and sends percent
            await telemetry.publish_battery(battery)
            await telemetry.publish_sys_status(battery, True, True, True, True, True)
            landed = LandedState.IN_AIR if up > 1.0 else LandedState.ON_GROUND
            await telemetry.publish_extended_sys_state(VtolState.UNDEFINED, landed)
            await asyncio.sleep(0.25)

    async def _arming(self, action: ActionServerAsync) -> None:
        async for _result, arm in action.subscribe_arm_disarm():
            self.armed = bool(arm.arm)

    async def _incoming(self, mission: MissionRawServerAsync) -> None:
        async for _result, plan in mission.subscribe_incoming_mission():
            self.missions.append(list(plan.mission_items))
            self._current = 0
            self.flying = False  # a new mission waits for its start (MISSION_START or the AUTO.MISSION mode)

    async def _fly(self, action: ActionServerAsync, mission: MissionRawServerAsync) -> None:
        """In Mission mode, complete one item every 0.3 s (MAVSDK sends MISSION_ITEM_REACHED and MISSION_CURRENT)."""
        queue: asyncio.Queue[Any] = asyncio.Queue()

        async def modes() -> None:
            async for _result, mode in action.subscribe_flight_mode_change():
                await queue.put(mode)

        watcher = asyncio.create_task(modes())
        try:
            while True:
                try:
                    mode = await asyncio.wait_for(queue.get(), 0.3)
                    self.modes.append(FlightMode(mode).name)
                    self.flying = mode == FlightMode.MISSION
                    if mode == FlightMode.RETURN_TO_LAUNCH:  # home and landed a moment later
                        await asyncio.sleep(1.0)
                        self.position = (self.home[0], self.home[1], 0.0)
                except TimeoutError:
                    pass
                if self.flying and self.missions:
                    self.flying = await self._complete_item(mission)  # at the end it holds there
        finally:
            watcher.cancel()

    async def _complete_item(self, mission: MissionRawServerAsync) -> bool:
        """Arrive at the current item (the position jumps there, 30 m up) and report it reached; False once the
        last one is reached (a new upload waits for the next start, MISSION_START or the AUTO.MISSION mode)."""
        items = self.missions[-1]
        if self._current >= len(items):
            return False
        if self._current < len(items):
            it = items[self._current]
            if it.command == M.MAV_CMD_NAV_WAYPOINT:
                self.position = (it.x / 1e7, it.y / 1e7, 30.0)
            elif it.command == M.MAV_CMD_NAV_TAKEOFF:
                self.position = (self.position[0], self.position[1], 30.0)
            self._current += 1
        await mission.set_current_item_complete()
        return self._current < len(items)

    async def _answer(self, direct: MavlinkDirectServerAsync, action: ActionServerAsync, cmd: int, mode: Any) -> None:
        """Answer a command MAVSDK's ActionServer leaves alone, as PX4's commander does: switch mode, ACCEPTED."""
        async for msg in direct.subscribe_command(cmd):
            self.commands.append(cmd)
            await action.set_flight_mode(mode)
            fields = {
                "command": cmd,
                "result": M.MAV_RESULT_ACCEPTED,
                "progress": 0,
                "result_param2": 0,
                "target_system": msg.system_id,
                "target_component": msg.component_id,
            }
            await direct.send_message(
                MavlinkMessage("COMMAND_ACK", 1, 1, msg.system_id, msg.component_id, json.dumps(fields))
            )


class MiniStation:
    """The station's side of one vehicle: a real Link, the dialect from the vehicle's HEARTBEAT, and one step at a
    time driven like Station._advance_tasks does (poll, on_message, tick, send to the vehicle's pinned address)."""

    def __init__(self) -> None:
        self.link = Link("udpin:127.0.0.1:0")
        self.port = self.link.transport.local_address[1]  # type: ignore[attr-defined]
        self.seen: dict[str, list[Any]] = {}
        self.modes: list[str] = []
        self.autopilot: int | None = None

    def pump(self, step: Any | None, seconds: float, until: Any = None) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            now = time.monotonic()
            for rec in self.link.poll():
                if rec.sysid != 1:
                    continue
                t = rec.msg.get_type()
                self.seen.setdefault(t, []).append(rec.msg)
                if t == "HEARTBEAT" and rec.compid == 1:
                    self.autopilot = rec.msg.autopilot
                    name = for_heartbeat(rec.msg.autopilot).mode_name(
                        rec.msg.type, rec.msg.base_mode, rec.msg.custom_mode
                    )
                    if name and (not self.modes or self.modes[-1] != name):
                        self.modes.append(name)
                if step is not None:
                    self.link.send_many(1, step.on_message(rec.msg, now))
            if step is not None:
                self.link.send_many(1, step.tick(now))
            self.link.tick(now)
            if (step is not None and step.finished) or (until is not None and until()):
                return
            time.sleep(0.01)

    def run(self, step: Any, seconds: float) -> Any:
        self.link.send_many(1, step.start(time.monotonic()))
        self.pump(step, seconds)
        return step


@pytest.fixture
def station() -> Any:
    st = MiniStation()
    yield st
    st.link.close()


@pytest.mark.parametrize("answer_commands", [False, True], ids=["mavsdk-as-is", "px4-answers-commands"])
def test_px4_mission_accepted_started_progress_and_rtl(station: MiniStation, answer_commands: bool) -> None:
    try:
        vehicle = MavsdkPx4(station.port, answer_commands=answer_commands).__enter__()
    except Exception as exc:  # the native library could not start here
        pytest.skip(f"MAVSDK vehicle cannot start: {exc}")
    try:
        station.pump(None, 10.0, until=lambda: station.autopilot is not None and "GLOBAL_POSITION_INT" in station.seen)
        assert station.autopilot == M.MAV_AUTOPILOT_PX4
        dialect = for_heartbeat(station.autopilot)
        assert dialect.name == "px4"
        kw = {"gcs_sysid": station.link.sysid, "gcs_compid": station.link.compid}
        items = dialect.mission_items(HOME, WPS, 20.0, takeoff=True)
        upload = MissionUpload(1, 1, items, **kw)
        seq = station.run(dialect.launch_sequence(upload, 1, 20.0, airborne=False, **kw), 30.0)
        assert upload.state == "done" and upload.result == "MAV_MISSION_ACCEPTED", upload.error
        assert seq.state == "done", seq.error
        # MAVSDK holds exactly our items: takeoff first, no home placeholder
        assert len(vehicle.missions) == 1 and [i.command for i in vehicle.missions[0]] == [22, 16, 16, 16]
        assert vehicle.missions[0][0].z == pytest.approx(20.0)
        start = seq.steps[-1]
        if answer_commands:
            assert start.index == 0 and M.MAV_CMD_MISSION_START in vehicle.commands
        else:  # MAVSDK leaves MISSION_START unanswered: the mission was started by the AUTO.MISSION mode
            assert start.index == 1 and "TIMEOUT" in start.errors[0]
        # progress: every item reached, MISSION_CURRENT moving on, the heartbeat in AUTO.MISSION (PX4 decoding)
        station.pump(None, 15.0, until=lambda: len(station.seen.get("MISSION_ITEM_REACHED", [])) >= len(items))
        reached = [m.seq for m in station.seen.get("MISSION_ITEM_REACHED", [])]
        assert reached[: len(items)] == list(range(len(items)))
        assert {m.seq for m in station.seen["MISSION_CURRENT"]} >= {1, 2, 3}
        if answer_commands:  # MISSION_START switched it to Mission mode; a 1 Hz heartbeat may miss the short mission
            assert "MISSION" in vehicle.modes
        else:  # started by the AUTO.MISSION mode: the heartbeat says so (PX4 decoding); the short mission may end
            # before MAVSDK's 1 Hz heartbeat, and the vehicle holds in the mode after it: wait up to three beats
            station.pump(None, 3.0, until=lambda: "AUTO.MISSION" in station.modes)
            assert "AUTO.MISSION" in station.modes
        assert "BATTERY_STATUS" in station.seen or "SYS_STATUS" in station.seen
        # the read-back is the mission we planned (every item counts on PX4), so it would not be uploaded again
        down = station.run(MissionDownload(1, 1, **kw), 10.0)
        assert down.state == "done" and dialect.same_mission(down.items, items)
        # RTL: sent and acknowledged (the command on a PX4, the AUTO.RTL mode on MAVSDK as it is)
        rtl = station.run(dialect.rtl_sequence(1, **kw), 20.0)
        assert rtl.state == "done", rtl.error
        assert rtl.steps[0].index == (0 if answer_commands else 1)
        station.pump(None, 3.0, until=lambda: station.modes[-1] == "AUTO.RTL")
        assert station.modes[-1] == "AUTO.RTL" and vehicle.modes[-1] == "RETURN_TO_LAUNCH"
        assert station.link.counters["rejected"]["address_conflict"] == 0
        assert vehicle.error is None
        print(
            f"{'px4-like' if answer_commands else 'mavsdk'}: station saw modes {station.modes}, vehicle modes "
            f"{vehicle.modes}, reached {reached}, start via {start.step.name!r}, rtl via {rtl.steps[0].step.name!r}"
        )
    finally:
        vehicle.__exit__()


@pytest.mark.timeout(240)
def test_station_flies_the_paper_case_with_two_mavsdk_px4_vehicles() -> None:
    """The real Station on a real Link with two MAVSDK PX4 vehicles (each with MAVSDK's camera component): it picks
    the PX4 dialect from their heartbeats, uploads PX4 missions (takeoff first), starts them, follows their
    progress to every goal achieved, and sends them home (RTL acked by the AUTO.RTL mode)."""
    from gcs_assign.mission import default_mission
    from gcs_assign.provision import obtain_policies
    from gcs_assign.station import Station

    mission = default_mission()
    policy = obtain_policies(mission, None, progress=None, say=lambda _s: None)
    base = (mission.base.lat, mission.base.lon, 584.0)
    link = Link("udpin:127.0.0.1:0")
    port = link.transport.local_address[1]  # type: ignore[attr-defined]
    st = Station(mission, policy, link)
    heard: list[tuple[float, int, str, int]] = []
    station_accept = link.accept

    def watch(info: Any) -> Any:
        if info.msg.get_type() in ("MISSION_ITEM_REACHED", "MISSION_CURRENT"):
            heard.append((time.monotonic(), info.sysid, info.msg.get_type(), int(info.msg.seq)))
        return station_accept(info) if station_accept is not None else True

    link.accept = watch
    vehicles = []
    try:
        for sysid in (1, 2):
            try:
                vehicles.append(MavsdkPx4(port, answer_commands=False, sysid=sysid, camera=True, home=base).__enter__())
            except Exception as exc:
                pytest.skip(f"MAVSDK vehicle cannot start: {exc}")
        t0 = time.monotonic()
        end = t0 + 150
        while time.monotonic() < end:
            st.step()
            if all(g == 0 for g in st.goals.priorities) and all("RETURN_TO_LAUNCH" in v.modes for v in vehicles):
                break
            time.sleep(0.01)
        text = [e["text"] for e in st.events]
        assert {s.autopilot.name for s in st.vehicles.values()} == {"px4"}, text
        assert st.uploads["ok"] >= 2, text
        for v in vehicles:
            assert v.missions, text
            for items in v.missions:  # PX4 layout: no home placeholder; takeoff only from the ground
                assert items[0].command in (M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_WAYPOINT)
                assert all(i.command != M.MAV_CMD_NAV_TAKEOFF for i in items[1:])
            assert v.missions[0][0].command == M.MAV_CMD_NAV_TAKEOFF
            assert "MISSION" in v.modes
        assert len(st.achievements) >= 3 and all(g == 0 for g in st.goals.priorities), text
        assert all("RETURN_TO_LAUNCH" in v.modes for v in vehicles), text
        assert {sysid for _t, sysid, kind, _seq in heard if kind == "MISSION_ITEM_REACHED"} == {1, 2}
        assert st.link.counters["rejected"]["address_conflict"] == 0
        wall = time.monotonic() - t0
        print(f"station: {wall:.0f} s wall, {len(st.decisions)} decisions, uploads {st.uploads}, {st.achievements}")
    finally:
        for v in vehicles:
            v.__exit__()
        link.close()
