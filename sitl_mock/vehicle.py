"""One mock ArduCopter assembled from its parts: the core (state and physics) plus the components that
receive it: telemetry (message builders), streams (interval table) and commands (incoming messages).

Imports flow one way (params, flight -> core -> telemetry -> commands -> vehicle); no module imports one that
imports it. A Vehicle is driven by `advance(t_sim)` and `handle(msg, dest)`; it owns no sockets or threads.
"""

from __future__ import annotations

from collections.abc import Hashable
from typing import Any

from sitl_mock.commands import Commands
from sitl_mock.core import Emit, VehicleCore
from sitl_mock.params import FlightParams, MaintenanceParams, PowerParams, ScheduledFault, VehicleSpec
from sitl_mock.streams import Streams
from sitl_mock.telemetry import Telemetry

__all__ = ["Emit", "FlightParams", "MaintenanceParams", "PowerParams", "ScheduledFault", "Vehicle", "VehicleSpec"]


class Vehicle(VehicleCore):
    """A mock copter (autopilot compid 1, a camera unless configured away) with battery, faults and missions."""

    def __init__(self, sysid: int, **kw: Any) -> None:
        super().__init__(sysid, **kw)
        self.telemetry = Telemetry(self)
        self.streams = Streams(self.ap.stream_mode)
        self.commands = Commands(self, self.telemetry, self.streams)
        self.on_mission_current = lambda: self.send(self.telemetry.msg_mission_current())
        self.on_reboot = self.streams.reset

    # ----- incoming
    def handle(self, msg: Any, dest: Hashable) -> None:
        """Handle one decoded message that arrived on dest (the reply address)."""
        self.commands.handle(msg, dest)

    def poll(self) -> None:
        """Wall-clock housekeeping: mission transfer re-requests and timeouts."""
        self.commands.poll()

    # ----- streams
    @property
    def intervals(self) -> dict[int, float | None]:
        """Streamed message id -> interval in simulated seconds (None = off)."""
        return self.streams.intervals

    @property
    def intervals_version(self) -> int:
        """Grows whenever the interval table changes (the fleet reschedules)."""
        return self.streams.version

    def stream_message(self, msg_id: int) -> Any | None:
        """The streamed message with this id, built now (None for unknown / silent)."""
        return self.telemetry.stream_message(msg_id)

    # ----- telemetry, as the fleet and tests read it
    def time_boot_ms(self) -> int:
        """Milliseconds since boot on simulated time."""
        return self.telemetry.time_boot_ms()

    def camera_state(self) -> str:
        """ok, critical or stop (no heartbeat)."""
        return self.telemetry.camera_state()

    def msg_heartbeat(self) -> Any:
        """Autopilot HEARTBEAT."""
        return self.telemetry.msg_heartbeat()

    def msg_camera_heartbeat(self) -> Any | None:
        """Camera HEARTBEAT, or None when there is no (live) camera."""
        return self.telemetry.msg_camera_heartbeat()

    def msg_sys_status(self) -> Any:
        """SYS_STATUS."""
        return self.telemetry.msg_sys_status()

    def msg_battery_status(self) -> Any:
        """BATTERY_STATUS."""
        return self.telemetry.msg_battery_status()

    def msg_global_position_int(self) -> Any:
        """GLOBAL_POSITION_INT."""
        return self.telemetry.msg_global_position_int()

    def msg_gps_raw_int(self) -> Any:
        """GPS_RAW_INT."""
        return self.telemetry.msg_gps_raw_int()

    def msg_mission_current(self) -> Any:
        """MISSION_CURRENT."""
        return self.telemetry.msg_mission_current()

    def msg_extended_sys_state(self) -> Any:
        """EXTENDED_SYS_STATE."""
        return self.telemetry.msg_extended_sys_state()

    def msg_home_position(self) -> Any:
        """HOME_POSITION."""
        return self.telemetry.msg_home_position()

    def msg_ekf_status_report(self) -> Any:
        """EKF_STATUS_REPORT."""
        return self.telemetry.msg_ekf_status_report()
