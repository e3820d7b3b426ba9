"""Incoming messages of a mock vehicle: routing by target, COMMAND_LONG/COMMAND_INT, SET_MODE, mission.

A component that receives the vehicle core (which it drives), its telemetry (for replies) and its stream
table. Replies go to the link (and address) the request came in on.
"""

from __future__ import annotations

import math
from collections.abc import Hashable
from typing import Any

from sitl_mock.core import VehicleCore
from sitl_mock.mav import ARDUPILOT_FORCE_MAGIC, COMP_AP, COMP_CAMERA, CopterMode, mavlink
from sitl_mock.mission import RELATIVE_FRAMES
from sitl_mock.streams import Streams
from sitl_mock.telemetry import Telemetry

M = mavlink
SEV = mavlink
DUPLICATE_WINDOW_S = 0.5  # an identical command within this many wall seconds gets the cached answer


class Commands:
    """Message dispatch and the command protocol of one vehicle."""

    def __init__(self, core: VehicleCore, telemetry: Telemetry, streams: Streams) -> None:
        self.v = core
        self.tm = telemetry
        self.streams = streams
        self._last_cmd: tuple[Any, float, Any] | None = None

    def handle(self, msg: Any, dest: Hashable) -> None:
        """Handle one decoded message that arrived on dest (the reply address)."""
        if self.v.silent:
            return
        tsys = getattr(msg, "target_system", None)
        if tsys is not None and tsys not in (0, self.v.sysid):
            return  # for another vehicle
        tcomp = getattr(msg, "target_component", None)
        mtype = msg.get_type()
        self.v.counters[mtype] = self.v.counters.get(mtype, 0) + 1
        camera = self.v.ap.camera
        if camera and tcomp == camera:
            if mtype in ("COMMAND_LONG", "COMMAND_INT"):
                self._camera_command(msg, dest)
            return
        if tcomp not in (None, 0, COMP_AP):
            return  # another component
        if mtype.startswith("MISSION_") and mtype != "MISSION_SET_CURRENT":
            for out_dest, out in self.v.mission_server.handle(msg, dest, self.v.wall()):
                self.v.send(out, out_dest)
        elif mtype in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(msg, dest)
        elif mtype == "SET_MODE":
            self._on_set_mode(msg, dest)
        elif mtype == "MISSION_SET_CURRENT":
            if not self.v.set_current(msg.seq):
                self.v.text(SEV.MAV_SEVERITY_WARNING, f"Mission: item {msg.seq} does not exist")
        elif mtype == "SET_POSITION_TARGET_GLOBAL_INT":
            alt = msg.alt if msg.coordinate_frame in RELATIVE_FRAMES else msg.alt - self.v.home_alt_amsl
            self.v.guided_goto(msg.lat_int / 1e7, msg.lon_int / 1e7, alt)
        elif mtype in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            self._on_param(msg, dest)
        elif mtype == "REQUEST_DATA_STREAM":
            self.streams.request_stream(msg.req_stream_id, msg.req_message_rate, bool(msg.start_stop))

    def _on_param(self, msg: Any, dest: Hashable) -> None:
        """A read-only parameter set named like ArduPilot's (PARAM_SET answers the unchanged value)."""
        params = self.v.parameters()
        names = [n for n, _ in params]
        mtype = msg.get_type()
        if mtype == "PARAM_REQUEST_LIST":
            wanted = range(len(params))
        else:
            pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "replace")
            pid = pid.rstrip("\0")
            if mtype == "PARAM_REQUEST_READ" and msg.param_index >= 0:
                wanted = range(msg.param_index, msg.param_index + 1) if msg.param_index < len(params) else range(0)
            elif pid in names:
                wanted = range(names.index(pid), names.index(pid) + 1)
            else:
                return  # unknown name: ArduPilot stays silent
            if mtype == "PARAM_SET":
                self.v.text(SEV.MAV_SEVERITY_WARNING, f"Param {pid} is read-only in sitl_mock")
        for i in wanted:
            name, value = params[i]
            out = M.MAVLink_param_value_message(
                name.encode("ascii"), float(value), M.MAV_PARAM_TYPE_REAL32, len(params), i
            )
            self.v.send(out, dest)

    def poll(self) -> None:
        """Wall-clock housekeeping: mission transfer re-requests and timeouts."""
        if self.v.silent:
            return
        for out_dest, out in self.v.mission_server.poll(self.v.wall()):
            self.v.send(out, out_dest)

    def _ack(self, dest: Hashable, msg: Any, command: int, result: int, comp: int = COMP_AP) -> Any:
        ack = M.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        self.v.send(ack, dest, comp)
        return ack

    def _cam(self) -> int:
        return self.v.ap.camera or COMP_CAMERA

    def _on_set_mode(self, msg: Any, dest: Hashable) -> None:
        # ArduPilot acks the SET_MODE message with a COMMAND_ACK whose command is the message id (11)
        result = self._do_set_mode(msg.base_mode, msg.custom_mode)
        self._ack(dest, msg, M.MAVLINK_MSG_ID_SET_MODE, result)

    def _do_set_mode(self, base_mode: float, custom_mode: float, sub_mode: float | None = None) -> int:
        """SET_MODE (custom_mode packed as the dialect packs it) or DO_SET_MODE (sub_mode = its param3)."""
        if not int(base_mode) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return M.MAV_RESULT_UNSUPPORTED
        d = self.v.dialect
        mode = d.decode(int(custom_mode)) if sub_mode is None else d.decode_command(custom_mode, sub_mode)
        if mode is None:
            shown = int(custom_mode) if sub_mode is None else f"{int(custom_mode)}/{int(sub_mode)}"
            self.v.text(SEV.MAV_SEVERITY_WARNING, f"Flight mode {shown} not supported")
            return M.MAV_RESULT_FAILED
        if mode == "TAKEOFF":
            result, why = self.v.px4_takeoff(0.0)
            if why:
                self.v.text(SEV.MAV_SEVERITY_WARNING, why)
            return result
        ok, why = self.v.set_mode(mode)
        if not ok:
            self.v.text(SEV.MAV_SEVERITY_WARNING, why or "Flight mode change failed")
            return M.MAV_RESULT_FAILED
        return M.MAV_RESULT_ACCEPTED

    def _on_command(self, msg: Any, dest: Hashable) -> None:
        is_int = msg.get_type() == "COMMAND_INT"
        if is_int:
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        else:
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        # NaN / infinity mean "unused" (MAVSDK sends NaN for every unused param): 0 for the commands here
        params = tuple(float(x) if math.isfinite(x) else 0.0 for x in params)
        key = (msg.get_srcSystem(), msg.get_srcComponent(), msg.command, params, is_int)
        now = self.v.wall()
        last = self._last_cmd
        if last is not None and last[0] == key and now - last[1] < DUPLICATE_WINDOW_S:
            for m in last[2]:  # a duplicate (or a retry after a lost ACK): same answer, no re-run
                self.v.send(m, dest)
            return
        result, follow = self._execute(msg.command, params, is_int, getattr(msg, "frame", 0))
        ack = self._ack(dest, msg, msg.command, result)
        self._last_cmd = (key, now, [ack, *follow])
        for m in follow:
            self.v.send(m, dest)
        if self.v.pending_reboot:
            self.v.pending_reboot = False
            self.v.reboot()

    def _execute(self, cmd: int, p: tuple, is_int: bool, frame: int) -> tuple[int, list[Any]]:
        """Run one command: (MAV_RESULT, messages to send after the ACK)."""
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = round(p[1]) == ARDUPILOT_FORCE_MAGIC
            result, why = self.v.arm(force) if p[0] >= 0.5 else self.v.disarm(force)
            if why:
                self.v.text(SEV.MAV_SEVERITY_CRITICAL, why)
            return result, []
        if cmd == M.MAV_CMD_DO_SET_MODE:
            return self._do_set_mode(p[0], p[1], p[2]), []
        if cmd == M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            if round(p[0]) != 1:
                return M.MAV_RESULT_UNSUPPORTED, []  # only "reboot the autopilot"
            if self.v.armed:
                self.v.text(SEV.MAV_SEVERITY_WARNING, "Reboot refused: vehicle is armed")
                return M.MAV_RESULT_FAILED, []
            self.v.pending_reboot = True  # after the ACK goes out, as a real autopilot restarts
            return M.MAV_RESULT_ACCEPTED, []
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            alt = float(p[6])
            result, why = self.v.px4_takeoff(alt) if self.v.ap.autopilot == "px4" else self.v.takeoff(alt)
            if why:
                self.v.text(SEV.MAV_SEVERITY_WARNING, why)
            return result, []
        if cmd == M.MAV_CMD_MISSION_START:
            if self.v.in_maintenance:
                return M.MAV_RESULT_TEMPORARILY_REJECTED, []
            if not self.v.armed:
                return M.MAV_RESULT_FAILED, []
            if self.v.copter_mode is CopterMode.AUTO and self.v.mission_state == M.MISSION_STATE_ACTIVE:
                return M.MAV_RESULT_ACCEPTED, []
            if self.v.copter_mode is CopterMode.AUTO:
                why = self.v.mode_refusal(CopterMode.AUTO)
                if why:
                    self.v.text(SEV.MAV_SEVERITY_WARNING, why)
                    return M.MAV_RESULT_FAILED, []
                self.v.enter_mode(CopterMode.AUTO)
                return M.MAV_RESULT_ACCEPTED, []
            ok, why = self.v.set_mode(CopterMode.AUTO)
            if not ok:
                self.v.text(SEV.MAV_SEVERITY_WARNING, why or "Mission start failed")
            return (M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_FAILED), []
        if cmd in (M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_NAV_LAND):
            mode = CopterMode.RTL if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH else CopterMode.LAND
            ok, why = self.v.set_mode(mode)
            if not ok:
                self.v.text(SEV.MAV_SEVERITY_WARNING, why or "Mode change failed")
            return (M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_FAILED), []
        if cmd == M.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(int(p[0]))
        if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return M.MAV_RESULT_ACCEPTED, [self.tm.msg_autopilot_version()]
        if cmd == M.MAV_CMD_GET_HOME_POSITION:
            return M.MAV_RESULT_ACCEPTED, [self.tm.msg_home_position()]
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(int(p[0]), float(p[1])), []
        if cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0])
            if not self.streams.known(mid):
                return M.MAV_RESULT_UNSUPPORTED, []
            return M.MAV_RESULT_ACCEPTED, [M.MAVLink_message_interval_message(mid, self.streams.interval_us(mid))]
        if cmd == M.MAV_CMD_DO_SET_MISSION_CURRENT:
            if self.v.set_current(int(p[0])):
                return M.MAV_RESULT_ACCEPTED, []
            self.v.text(SEV.MAV_SEVERITY_WARNING, f"Mission: item {int(p[0])} does not exist")
            return M.MAV_RESULT_DENIED, []
        if cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            if p[1] <= 0:
                return M.MAV_RESULT_DENIED, []
            self.v.speed_override = float(p[1])
            return M.MAV_RESULT_ACCEPTED, []
        if cmd == M.MAV_CMD_DO_SET_HOME:
            if p[0] >= 0.5:
                self.v.home_e, self.v.home_n = self.v.x, self.v.y
            else:
                lat, lon = (p[4] / 1e7, p[5] / 1e7) if is_int else (p[4], p[5])
                if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                    return M.MAV_RESULT_DENIED, []
                self.v.home_e, self.v.home_n = self.v.frame.to_local(lat, lon)
            return M.MAV_RESULT_ACCEPTED, [self.tm.msg_home_position()]
        if cmd == M.MAV_CMD_DO_REPOSITION:
            if not is_int:
                return M.MAV_RESULT_UNSUPPORTED, []
            if self.v.copter_mode is not CopterMode.GUIDED and int(p[1]) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
                ok, _ = self.v.set_mode(CopterMode.GUIDED)
                if not ok:
                    return M.MAV_RESULT_FAILED, []
            alt = p[6] if frame in RELATIVE_FRAMES else p[6] - self.v.home_alt_amsl
            ok = self.v.guided_goto(p[4] / 1e7, p[5] / 1e7, alt)
            return (M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_FAILED), []
        return M.MAV_RESULT_UNSUPPORTED, []

    def _request_message(self, mid: int) -> tuple[int, list[Any]]:
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return M.MAV_RESULT_ACCEPTED, [self.tm.msg_autopilot_version()]
        if mid == M.MAVLINK_MSG_ID_HOME_POSITION:
            return M.MAV_RESULT_ACCEPTED, [self.tm.msg_home_position()]
        msg = self.tm.stream_message(mid)
        if msg is None:
            return M.MAV_RESULT_UNSUPPORTED, []
        return M.MAV_RESULT_ACCEPTED, [msg]

    def _set_interval(self, mid: int, interval_us: float) -> int:
        ok = self.streams.set_interval_us(mid, interval_us)
        return M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_UNSUPPORTED

    def _camera_command(self, msg: Any, dest: Hashable) -> None:
        if self.tm.camera_state() == "stop":
            return  # a dead, silent camera answers nothing
        cmd = msg.command
        follow: list[Any] = []
        if cmd == M.MAV_CMD_REQUEST_MESSAGE and int(msg.param1) == M.MAVLINK_MSG_ID_CAMERA_INFORMATION:
            result = M.MAV_RESULT_ACCEPTED
            follow.append(self.tm.msg_camera_information())
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE and int(msg.param1) == M.MAVLINK_MSG_ID_HEARTBEAT:
            result = M.MAV_RESULT_ACCEPTED
            hb = self.tm.msg_camera_heartbeat()
            if hb is not None:
                follow.append(hb)
        elif cmd == M.MAV_CMD_REQUEST_CAMERA_INFORMATION:
            result = M.MAV_RESULT_ACCEPTED
            follow.append(self.tm.msg_camera_information())
        else:
            result = M.MAV_RESULT_UNSUPPORTED
        self._ack(dest, msg, cmd, result, self._cam())
        for m in follow:
            self.v.send(m, dest, self._cam())
