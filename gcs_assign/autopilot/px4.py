"""PX4 dialect: main/sub custom modes set by MAV_CMD_DO_SET_MODE, takeoff as a mission item, MAV_CMD_MISSION_START.

Checked against PX4's px4_custom_mode.h (custom_mode bytes 2 and 3 are main and sub mode) and MAVSDK's
autopilot-side ActionServer (DO_SET_MODE param1 = base mode with CUSTOM_MODE_ENABLED, param2 main, param3 sub).
PX4 keeps no home placeholder: item 0 is the first real item. QGC starts a PX4 mission the same way: arm, then
MAV_CMD_MISSION_START; the AUTO.MISSION mode is the fallback for autopilots (MAVSDK's server) that do not answer it.
"""

from __future__ import annotations

from typing import Any

from gcs_assign.autopilot.generic import Generic
from gcs_assign.autopilot.modes import px4_mode_name, px4_mode_number
from gcs_assign.mavlink.commands import (
    Command,
    Fallback,
    Sequence,
    SetCurrentMessage,
    Step,
    cmd_arm,
    cmd_land,
    cmd_mission_start,
    cmd_rtl,
    cmd_set_mission_current,
    cmd_set_mode_raw,
)
from gcs_assign.mavlink.link import mavlink

MAV_COMP_ID_AUTOPILOT1 = mavlink.MAV_COMP_ID_AUTOPILOT1


class Px4(Generic):
    """PX4 as the station drives it (docs/link.md, "Autopilot dialects")."""

    name = "px4"
    # modes PX4 chooses by itself on a failsafe (NAV_RCL_ACT, COM_LOW_BAT_ACT, GF_ACTION...); AUTO.LOITER is left
    # out: PX4 also holds there at the end of every mission
    failsafe_modes = frozenset({"AUTO.RTL", "AUTO.LAND", "AUTO.PRECLAND", "TERMINATION"})
    home_item = False
    mission_modes = frozenset({"AUTO.MISSION"})
    returning_modes = frozenset({"AUTO.RTL", "AUTO.LAND", "AUTO.PRECLAND"})

    def mode_name(self, mav_type: int | None, base_mode: int | None, custom_mode: int | None) -> str | None:
        """AUTO.MISSION, AUTO.RTL, AUTO.LAND, AUTO.LOITER, POSCTL, ... from custom_mode's main and sub mode bytes."""
        return px4_mode_name(custom_mode)

    def set_mode(self, mode: str) -> Command:
        """MAV_CMD_DO_SET_MODE: base mode CUSTOM_MODE_ENABLED, param2 main mode, param3 sub mode."""
        main, sub = px4_mode_number(mode)
        return cmd_set_mode_raw(mode.strip().upper(), mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)

    def _start(self, target_sysid: int, **kw: Any) -> Fallback:
        return Fallback(
            [
                lambda: self._tracker(target_sysid, cmd_mission_start(), **kw),
                lambda: self._tracker(target_sysid, self.set_mode("AUTO.MISSION"), **kw),
            ],
            name="start mission",
        )

    def launch_sequence(
        self, upload: Step, target_sysid: int, takeoff_alt_m: float, *, airborne: bool, **tracker_kw: Any
    ) -> Sequence:
        """On the ground: upload (takeoff is item 0), arm, MISSION_START (else AUTO.MISSION). Airborne: upload,
        continue at item 0 (the command, else the MISSION_SET_CURRENT message; best effort, as the upload already
        marks item 0 current), then start the mission."""
        steps: list[Any] = [upload]
        if airborne:
            steps.append(
                Fallback(
                    [
                        lambda: self._tracker(target_sysid, cmd_set_mission_current(0), **tracker_kw),
                        lambda: SetCurrentMessage(target_sysid, 0, **tracker_kw),
                    ],
                    name="mission current 0",
                    required=False,  # best effort: the upload marks item 0 current (PX4 and MAVSDK start there)
                )
            )
        else:
            steps.append(self._tracker(target_sysid, cmd_arm(), **tracker_kw))
        steps.append(self._start(target_sysid, **tracker_kw))
        return Sequence(steps, name="retask" if airborne else "launch")

    def rtl_sequence(self, target_sysid: int, **tracker_kw: Any) -> Sequence:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH, else the AUTO.RTL mode (PX4 lands at home by default, RTL_LAND_DELAY 0)."""
        return Sequence(
            [
                Fallback(
                    [
                        lambda: self._tracker(target_sysid, cmd_rtl(), **tracker_kw),
                        lambda: self._tracker(target_sysid, self.set_mode("AUTO.RTL"), **tracker_kw),
                    ],
                    name="rtl",
                )
            ],
            name="rtl",
        )

    def land_sequence(self, target_sysid: int, **tracker_kw: Any) -> Sequence:
        """MAV_CMD_NAV_LAND where it is, else the AUTO.LAND mode."""
        return Sequence(
            [
                Fallback(
                    [
                        lambda: self._tracker(target_sysid, cmd_land(), **tracker_kw),
                        lambda: self._tracker(target_sysid, self.set_mode("AUTO.LAND"), **tracker_kw),
                    ],
                    name="land",
                )
            ],
            name="land",
        )


PX4 = Px4()
