"""Telemetry builders of a mock vehicle: HEARTBEAT, SYS_STATUS, BATTERY_STATUS, positions, mission state.

A component that receives the vehicle core and only reads it; every builder reflects the core's last `advance`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from sitl_mock.core import VehicleCore
from sitl_mock.mav import GUIDED_FLAG_MODES, INT16_MAX, UINT16_MAX, CopterMode, mavlink

M = mavlink


class Telemetry:
    """Message builders (pymavlink message objects, not yet packed) over one vehicle core."""

    def __init__(self, core: VehicleCore) -> None:
        self.v = core

    def time_boot_ms(self) -> int:
        """Milliseconds since the last boot on simulated time (restarts at a reboot)."""
        return int((self.v.t - self.v.boot_t) * 1000.0) & 0xFFFFFFFF

    def system_status(self) -> int:
        """HEARTBEAT.system_status: CALIBRATING in maintenance, CRITICAL on failsafe, STANDBY landed, ACTIVE."""
        if self.v.in_maintenance:
            return M.MAV_STATE_CALIBRATING
        if self.v.failsafe_active():
            return M.MAV_STATE_CRITICAL
        return M.MAV_STATE_STANDBY if self.v.landed else M.MAV_STATE_ACTIVE

    def base_mode(self) -> int:
        """HEARTBEAT.base_mode as ArduCopter computes it."""
        bm = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        bm |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.v.copter_mode in GUIDED_FLAG_MODES:
            bm |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.v.armed:
            bm |= M.MAV_MODE_FLAG_SAFETY_ARMED
        return bm

    def msg_heartbeat(self) -> Any:
        """Autopilot HEARTBEAT."""
        v = self.v
        taking_off = v.phase == "takeoff"
        return M.MAVLink_heartbeat_message(
            M.MAV_TYPE_QUADROTOR,
            v.dialect.autopilot_type,
            self.base_mode(),
            v.dialect.custom_mode(v.copter_mode, taking_off),
            self.system_status(),
            3,
        )

    def camera_state(self) -> str:
        """ok, critical, stop (a dead camera, no heartbeat) or none (no camera configured)."""
        if not self.v.ap.camera:
            return "none"
        return self.v.faults.effects().camera

    def msg_camera_heartbeat(self) -> Any | None:
        """Camera HEARTBEAT, or None when the dead camera is silent."""
        cam = self.camera_state()
        if cam in ("stop", "none"):
            return None
        status = M.MAV_STATE_CRITICAL if cam == "critical" else M.MAV_STATE_ACTIVE
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_CAMERA, M.MAV_AUTOPILOT_INVALID, 0, 0, status, 3)

    def msg_sys_status(self) -> Any:
        """SYS_STATUS with sensor bits from the faults and the battery fields."""
        present, enabled, health = self.v.faults.sensor_bits(
            armed=self.v.armed, battery_failsafe=self.v.batt_failsafe > 0, prearm_ok=self.v.prearm_healthy()
        )
        b = self.v.battery
        return M.MAVLink_sys_status_message(
            present,
            enabled,
            health,
            250,
            round(b.voltage_v * 1000),
            round(b.current_a * 100),
            round(b.soc * 100),
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def charge_state(self) -> int:
        """MAV_BATTERY_CHARGE_STATE_* now."""
        if self.v.battery.charging:
            return M.MAV_BATTERY_CHARGE_STATE_CHARGING
        level = self.v.battery.level()
        if level == 2:
            return M.MAV_BATTERY_CHARGE_STATE_CRITICAL
        if level == 1:
            return M.MAV_BATTERY_CHARGE_STATE_LOW
        return M.MAV_BATTERY_CHARGE_STATE_OK

    def msg_battery_status(self) -> Any:
        """BATTERY_STATUS: per-cell voltages with UINT16_MAX for absent cells."""
        b = self.v.battery
        cells = b.cell_voltages_mv()
        volts = (cells + [UINT16_MAX] * 10)[:10]
        ext = ([*cells[10:], 0, 0, 0, 0])[:4]
        return M.MAVLink_battery_status_message(
            0,
            M.MAV_BATTERY_FUNCTION_ALL,
            M.MAV_BATTERY_TYPE_LIPO,
            INT16_MAX,
            volts,
            round(b.current_a * 100),
            int(b.consumed_mah),
            int(b.energy_j / 100.0),
            round(b.soc * 100),
            b.time_remaining_s(),
            self.charge_state(),
            ext,
            0,
            0,
        )

    def msg_global_position_int(self) -> Any:
        """GLOBAL_POSITION_INT (alt AMSL mm, relative_alt mm, velocities cm/s NED, heading cdeg)."""
        lat, lon, alt = self.v.position
        return M.MAVLink_global_position_int_message(
            self.time_boot_ms(),
            round(lat * 1e7),
            round(lon * 1e7),
            round(alt * 1000),
            round(self.v.alt * 1000),
            round(self.v.vy * 100),
            round(self.v.vx * 100),
            round(-self.v.vz * 100),
            round(self.v.heading_deg * 100) % 36000,
        )

    def fix_type(self) -> int:
        """GPS_RAW_INT.fix_type: ArduPilot SITL's simulated GPS reports 6 (RTK fixed) and 1 without GPS
        (measured); PX4 is given an ordinary 3D fix."""
        if not self.v.faults.effects().gps_ok:
            return M.GPS_FIX_TYPE_NO_FIX
        return M.GPS_FIX_TYPE_3D_FIX if self.v.ap.autopilot == "px4" else M.GPS_FIX_TYPE_RTK_FIXED

    def msg_gps_raw_int(self) -> Any:
        """GPS_RAW_INT: a fix with 10 satellites, or fix_type 1 with 3 satellites and no position when lost."""
        lat, lon, alt = self.v.position
        ok = self.v.faults.effects().gps_ok
        fix = self.fix_type()
        gs = math.hypot(self.v.vx, self.v.vy)
        return M.MAVLink_gps_raw_int_message(
            int(self.v.t * 1e6),
            fix,
            round(lat * 1e7) if ok else 0,
            round(lon * 1e7) if ok else 0,
            round(alt * 1000) if ok else 0,
            121 if ok else UINT16_MAX,
            200 if ok else UINT16_MAX,
            round(gs * 100),
            round(self.v.heading_deg * 100) % 36000,
            10 if ok else 3,
        )

    def ekf_flags(self) -> int:
        """EKF_STATUS_REPORT.flags as ArduCopter SITL reports them (measured, docs/mock.md): 831 = attitude,
        velocities, horizontal positions (relative, absolute, predicted) and vertical position once the EKF is
        ready; 167 = attitude, velocities, vertical position and CONST_POS_MODE before that or without GPS."""
        ready = (
            M.EKF_ATTITUDE | M.EKF_VELOCITY_HORIZ | M.EKF_VELOCITY_VERT | M.EKF_POS_HORIZ_REL
            | M.EKF_POS_HORIZ_ABS | M.EKF_POS_VERT_ABS | M.EKF_PRED_POS_HORIZ_REL | M.EKF_PRED_POS_HORIZ_ABS
        )  # fmt: skip
        waiting = M.EKF_ATTITUDE | M.EKF_VELOCITY_HORIZ | M.EKF_VELOCITY_VERT | M.EKF_POS_VERT_ABS
        waiting |= M.EKF_CONST_POS_MODE
        v = self.v
        if v.ready and (v.faults.effects().gps_ok or (v.airborne and v.gps_lost_t is not None and not v.gps_failsafe)):
            return ready  # the EKF trusts its dead reckoning until its failsafe (flags 831 then, measured)
        return waiting

    def msg_ekf_status_report(self) -> Any:
        """EKF_STATUS_REPORT: flags, and variances that grow past 1 without a position fix."""
        good = self.ekf_flags() & M.EKF_POS_HORIZ_ABS
        pos_var = 0.02 if good else 1.2
        return M.MAVLink_ekf_status_report_message(self.ekf_flags(), 0.02, pos_var, 0.02, 0.01, 0.0, 0.0)

    def msg_mission_current(self) -> Any:
        """MISSION_CURRENT: seq, total (items excluding home), mission_state, mission_mode (1 in AUTO)."""
        n = self.v.mission_server.count() - self.v.mission_server.first_seq
        total = n if n > 0 else UINT16_MAX
        return M.MAVLink_mission_current_message(
            self.v.mission_seq,
            total,
            self.v.mission_state,
            1 if self.v.copter_mode is CopterMode.AUTO else 0,
        )

    def msg_extended_sys_state(self) -> Any:
        """EXTENDED_SYS_STATE with the landed state."""
        if self.v.landed:
            ls = M.MAV_LANDED_STATE_ON_GROUND
        elif self.v.landing():
            ls = M.MAV_LANDED_STATE_LANDING
        elif self.v.phase == "takeoff":
            ls = M.MAV_LANDED_STATE_TAKEOFF
        else:
            ls = M.MAV_LANDED_STATE_IN_AIR
        return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, ls)

    def msg_home_position(self) -> Any:
        """HOME_POSITION (AMSL mm)."""
        lat, lon, alt = self.v.home
        return M.MAVLink_home_position_message(
            round(lat * 1e7),
            round(lon * 1e7),
            round(alt * 1000),
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            int(self.v.t * 1e6),
        )

    def msg_autopilot_version(self) -> Any:
        """AUTOPILOT_VERSION of an ArduCopter 4.5.7 (official) with MAVLink 2 and mission int support."""
        caps = (
            M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
            | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
            | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
            | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
        )
        version = (4 << 24) | (5 << 16) | (7 << 8) | M.FIRMWARE_VERSION_TYPE_OFFICIAL
        custom = list(b"sitlmock")
        return M.MAVLink_autopilot_version_message(
            caps,
            version,
            0,
            0,
            0,
            custom,
            [0] * 8,
            [0] * 8,
            0,
            0,
            self.v.sysid,
        )

    def msg_camera_information(self) -> Any:
        """A minimal CAMERA_INFORMATION for the camera component."""
        vendor = list(b"sitl_mock".ljust(32, b"\0"))
        model = list(b"search-cam".ljust(32, b"\0"))
        return M.MAVLink_camera_information_message(
            self.time_boot_ms(),
            vendor,
            model,
            1,
            4.5,
            6.2,
            4.6,
            1920,
            1080,
            0,
            M.CAMERA_CAP_FLAGS_CAPTURE_IMAGE,
            0,
            b"",
        )

    def stream_message(self, msg_id: int) -> Any | None:
        """Build the streamed message with this id (None for unknown / silent)."""
        builder = STREAM_BUILDERS.get(msg_id)
        return builder(self) if builder else None


#: Builders of the messages the vehicle can stream, by message id.
STREAM_BUILDERS: dict[int, Callable[[Telemetry], Any]] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: Telemetry.msg_heartbeat,
    M.MAVLINK_MSG_ID_SYS_STATUS: Telemetry.msg_sys_status,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: Telemetry.msg_battery_status,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: Telemetry.msg_global_position_int,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: Telemetry.msg_gps_raw_int,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: Telemetry.msg_mission_current,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: Telemetry.msg_extended_sys_state,
    M.MAVLINK_MSG_ID_EKF_STATUS_REPORT: Telemetry.msg_ekf_status_report,
}
