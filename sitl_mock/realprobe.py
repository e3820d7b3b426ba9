"""Probe the real ArduCopter SITL binary for the behaviours sitl_mock imitates (docs/mock.md cites its output).

`python -m sitl_mock.realprobe --binary ../shared/sitl/arducopter --speedup 3` starts one instance in a fresh
temporary directory, talks to it over loopback UDP with pymavlink only, prints one JSON line per finding and
kills the instance by pid. It is a measuring tool, not a test: nothing in the mock imports it.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

M = mavlink

STREAM_GROUPS = {
    "RAW_SENSORS": M.MAV_DATA_STREAM_RAW_SENSORS,
    "EXTENDED_STATUS": M.MAV_DATA_STREAM_EXTENDED_STATUS,
    "RC_CHANNELS": M.MAV_DATA_STREAM_RC_CHANNELS,
    "POSITION": M.MAV_DATA_STREAM_POSITION,
    "EXTRA1": M.MAV_DATA_STREAM_EXTRA1,
    "EXTRA2": M.MAV_DATA_STREAM_EXTRA2,
    "EXTRA3": M.MAV_DATA_STREAM_EXTRA3,
}


class Probe:
    """A pymavlink connection to one vehicle (sysid 1), and the process behind it when we started it."""

    def __init__(self, conn: Any, proc: subprocess.Popen[bytes] | None = None, workdir: Path | None = None) -> None:
        self.conn = conn
        self.proc = proc
        self.dir = workdir
        self.last: dict[str, Any] = {}
        self.texts: list[tuple[float, str]] = []
        self.boot_ms = 0

    @classmethod
    def start_real(cls, binary: Path, speedup: float, instance: int, port: int) -> Probe:
        """Start the real SITL in a fresh temporary directory, sending to loopback UDP `port`."""
        workdir = Path(tempfile.mkdtemp(prefix="realprobe-"))
        shutil.copy(binary.parent / "quad10ah.json", workdir / "quad10ah.json")
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
        cmd = [
            str(binary.resolve()), "--model", "+:quad10ah.json", "--speedup", str(speedup), "-I", str(instance),
            "--sysid", "1", "--home", "-35.363261,149.165230,584,353",
            "--defaults", str((binary.parent / "copter.parm").resolve()),
            "--serial0", f"udpclient:127.0.0.1:{port}",
        ]  # fmt: skip
        proc = subprocess.Popen(cmd, cwd=workdir, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return cls(conn, proc, workdir)

    def close(self) -> None:
        """Kill the instance we started (by pid), remove its directory, close the connection."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        if self.dir is not None:
            shutil.rmtree(self.dir, ignore_errors=True)
        self.conn.close()

    def say(self, what: str, **data: Any) -> None:
        """One finding as a JSON line, stamped with the vehicle's simulated seconds since boot."""
        print(json.dumps({"sim_s": round(self.boot_ms / 1000, 1), "what": what, **data}), flush=True)

    def pump(self, seconds: float, until: Callable[[Any], bool] | None = None) -> set[str]:
        """Read for up to `seconds` wall; returns the message types seen; stops early when until(msg)."""
        seen: set[str] = set()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            m = self.conn.recv_match(blocking=True, timeout=0.2)
            if m is None or m.get_srcSystem() != 1:
                continue
            t = m.get_type()
            seen.add(t)
            self.last[t] = m
            if hasattr(m, "time_boot_ms"):
                self.boot_ms = m.time_boot_ms
            if t == "STATUSTEXT":
                self.texts.append((self.boot_ms / 1000, m.text))
            if until is not None and until(m):
                break
        return seen

    def command(self, cmd: int, *params: float, wait: float = 3.0) -> int | None:
        """COMMAND_LONG to the autopilot; the COMMAND_ACK result or None."""
        p = (list(params) + [0.0] * 7)[:7]
        self.conn.mav.command_long_send(1, 1, cmd, 0, *p)
        box: dict[str, int] = {}

        def acked(m: Any) -> bool:
            if m.get_type() == "COMMAND_ACK" and m.command == cmd:
                box["r"] = m.result
                return True
            return False

        self.pump(wait, acked)
        return box.get("r")

    def snapshot(self) -> dict[str, Any]:
        """The readiness indicators as last seen."""
        out: dict[str, Any] = {}
        ss = self.last.get("SYS_STATUS")
        if ss is not None:
            bit = M.MAV_SYS_STATUS_PREARM_CHECK
            gps = M.MAV_SYS_STATUS_SENSOR_GPS
            out["prearm"] = [bool(ss.onboard_control_sensors_present & bit),
                             bool(ss.onboard_control_sensors_enabled & bit),
                             bool(ss.onboard_control_sensors_health & bit)]  # fmt: skip
            out["gps_bits"] = [bool(ss.onboard_control_sensors_present & gps),
                               bool(ss.onboard_control_sensors_enabled & gps),
                               bool(ss.onboard_control_sensors_health & gps)]  # fmt: skip
        gps_raw = self.last.get("GPS_RAW_INT")
        if gps_raw is not None:
            out["fix_type"] = gps_raw.fix_type
            out["sats"] = gps_raw.satellites_visible
        ekf = self.last.get("EKF_STATUS_REPORT")
        if ekf is not None:
            out["ekf_flags"] = ekf.flags
        hb = self.last.get("HEARTBEAT")
        if hb is not None:
            out["hb"] = [hb.custom_mode, hb.system_status, hb.base_mode]
        return out


def request_intervals(p: Probe) -> None:
    """SET_MESSAGE_INTERVAL (0.5 s) for the readiness and position messages; reports each ACK."""
    for mid in (M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_GPS_RAW_INT, M.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
                M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_BATTERY_STATUS,
                M.MAVLINK_MSG_ID_MISSION_CURRENT):  # fmt: skip
        r = p.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 500000)
        p.say("set_interval", msg=mid, result=r)


def arm_until_ready(p: Probe, args: argparse.Namespace) -> float | None:
    """Arm in GUIDED every few seconds until accepted; reports each answer; the sim time of the first accept."""
    r = p.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
    p.say("guided", result=r)
    deadline = time.monotonic() + args.ready_wall_s
    while time.monotonic() < deadline:
        p.texts.clear()
        r = p.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, wait=2.0)
        p.pump(0.5)
        p.say("arm", result=r, texts=[t for _, t in p.texts][:4], **p.snapshot())
        if r == M.MAV_RESULT_ACCEPTED:
            return p.boot_ms / 1000
        p.pump(args.arm_every_s)
    return None


def run(args: argparse.Namespace) -> int:
    """The probe sequence: streams off, groups, readiness over time, RTL on the ground, GPS loss, reboot."""
    p = Probe.start_real(Path(args.binary), args.speedup, args.instance, args.port)
    try:
        seen = p.pump(args.quiet_s)
        p.say("unrequested", types=sorted(seen))
        for name, sid in STREAM_GROUPS.items() if args.groups else ():
            p.conn.mav.request_data_stream_send(1, 1, sid, 4, 1)
            seen = p.pump(2.5 / 1)
            p.conn.mav.request_data_stream_send(1, 1, sid, 0, 0)
            p.pump(1.5)
            p.say("group", group=name, types=sorted(seen - {"HEARTBEAT", "STATUSTEXT", "TIMESYNC"}))
        seen = p.pump(2.0)
        p.say("after_groups_off", types=sorted(seen))
        request_intervals(p)
        r = p.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 500000)
        seen = p.pump(2.0)
        p.say("extended_sys_state", result=r, seen="EXTENDED_SYS_STATE" in seen)
        r = p.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
        p.say("request_home", result=r)
        ready_at = arm_until_ready(p, args)
        p.say("ready", arm_accepted_at_sim_s=ready_at)
        if ready_at is None:
            return 1
        r = p.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 15)
        p.say("takeoff", result=r)
        p.pump(args.fly_wall_s)
        p.say("airborne", alt=getattr(p.last.get("GLOBAL_POSITION_INT"), "relative_alt", None), **p.snapshot())
        p.conn.mav.param_set_send(1, 1, b"SIM_GPS1_ENABLE", 0, M.MAV_PARAM_TYPE_REAL32)
        p.texts.clear()
        for _ in range(args.gps_samples):
            p.pump(1.0)
            p.say("gps_off", texts=[t for _, t in p.texts][-3:], **p.snapshot())
        p.pump(args.fly_wall_s * 3, lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & 128)
        p.say("landed_after_gps_loss", **p.snapshot())
        p.pump(args.fly_wall_s)
        p.say("disarmed_without_gps", **p.snapshot())
        p.conn.mav.param_set_send(1, 1, b"SIM_GPS1_ENABLE", 1, M.MAV_PARAM_TYPE_REAL32)
        p.pump(3.0)
        r = p.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6)
        p.pump(1.0)
        p.say("rtl_on_ground_disarmed", result=r, **p.snapshot())
        r = p.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)
        before = p.boot_ms
        p.say("reboot", result=r)
        p.pump(args.quiet_s)
        seen = p.pump(3.0)
        p.say("after_reboot", boot_ms_before=before, types=sorted(seen))
        request_intervals(p)
        p.pump(1.0)
        p.say("after_reboot_streams", **p.snapshot())
        p.say("ready_after_reboot", arm_accepted_at_sim_s=arm_until_ready(p, args))
        return 0
    finally:
        p.close()


def main(argv: Sequence[str] | None = None) -> int:
    """Parse arguments and run the probe once."""
    ap = argparse.ArgumentParser(prog="python -m sitl_mock.realprobe", description=__doc__.splitlines()[0])
    ap.add_argument("--binary", default="../shared/sitl/arducopter", help="the real arducopter SITL binary")
    ap.add_argument("--speedup", type=float, default=3.0, help="SITL --speedup (default 3)")
    ap.add_argument("--instance", type=int, default=7, help="SITL -I instance number (default 7)")
    ap.add_argument("--port", type=int, default=14790, help="loopback UDP port the instance sends to")
    ap.add_argument("--quiet-s", type=float, default=4.0, help="wall seconds listened to before any request")
    ap.add_argument("--ready-wall-s", type=float, default=60.0, help="wall seconds of arming attempts at most")
    ap.add_argument("--arm-every-s", type=float, default=1.5, help="wall seconds between arming attempts")
    ap.add_argument("--fly-wall-s", type=float, default=6.0, help="wall seconds of climb before GPS is cut")
    ap.add_argument("--no-groups", dest="groups", action="store_false", help="skip the REQUEST_DATA_STREAM survey")
    ap.add_argument("--gps-samples", type=int, default=6, help="one-second samples after GPS is cut")
    args = ap.parse_args(argv)
    if not Path(args.binary).is_file():
        print(f"realprobe: error: no binary at {args.binary}", file=sys.stderr)
        return 2
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
