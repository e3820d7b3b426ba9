"""Start and stop real ArduCopter SITL instances (../shared/sitl/arducopter) for the `sitl` tests.

Each instance runs in its own temporary working directory (eeprom.bin, logs, terrain/ land there, the frame
model file is copied in: the binary only loads it by a relative path), with a distinct `-I`, `--sysid` and
`--serial0 udpclient:127.0.0.1:PORT`. Instances are ended by pid at teardown, on any failure, and by a
watchdog when a bound in wall time passes. Nothing here talks to anything but 127.0.0.1.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink import mavutil

CMAC_HOME = (-35.363261, 149.165230, 584.0, 353.0)  # SITL's default home (lat, lon, alt m, heading deg)
SITL_DIR_ENV = "GCS_SITL_DIR"
BINARY = "arducopter"
FRAME_MODEL = "quad10ah.json"
DEFAULTS = "copter.parm"
TCP_BASE = 5760  # SERIAL0 TCP; SERIAL1 5762, SERIAL2 5763 (+10 per -I)
RCIN_BASE = 5501  # the simulator's RC input UDP port (+10 per -I)


def find_sitl_dir(start: Path | None = None) -> Path | None:
    """The folder holding the SITL binary: $GCS_SITL_DIR, else the first `shared/sitl` beside a parent of the repo."""
    env = os.environ.get(SITL_DIR_ENV)
    if env:
        p = Path(env)
        return p if (p / BINARY).is_file() else None
    here = (start or Path(__file__)).resolve()
    for parent in here.parents:
        cand = parent / "shared" / "sitl"
        if (cand / BINARY).is_file():
            return cand
    return None


def skip_reason(sitl_dir: Path | None) -> str | None:
    """Why the SITL tests cannot run here (None when they can)."""
    if sitl_dir is None:
        return (
            f"ArduCopter SITL binary not found (looked for shared/sitl/{BINARY} beside the repo's parents; "
            f"set {SITL_DIR_ENV})"
        )
    binary = sitl_dir / BINARY
    if not os.access(binary, os.X_OK):
        return f"{binary} is not executable"
    for name in (FRAME_MODEL, DEFAULTS):
        if not (sitl_dir / name).is_file():
            return f"{sitl_dir / name} is missing"
    return None


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """Ask Linux to SIGKILL the child when the thread that started it dies (a killed pytest leaves no SITL)."""
    with contextlib.suppress(Exception):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def free_udp_port() -> int:
    """An ephemeral UDP port on 127.0.0.1 that is free now (the caller binds it next)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _ports_free(instance: int) -> bool:
    """True if the TCP serial ports and the RC-in UDP port of `-I instance` can be bound now."""
    for port in (TCP_BASE + 10 * instance + d for d in (0, 2, 3)):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return False
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("0.0.0.0", RCIN_BASE + 10 * instance))
        except OSError:
            return False
    return True


def pick_instances(n: int, first: int = 0, limit: int = 40) -> list[int]:
    """`n` distinct `-I` numbers from `first` up whose ports are free (another tester may run SITL too)."""
    out = [i for i in range(first, first + limit) if _ports_free(i)][:n]
    if len(out) < n:
        raise RuntimeError(f"no {n} free SITL instance numbers in -I {first}..{first + limit - 1}")
    return out


@dataclass
class SitlInstance:
    """One running ArduCopter SITL process: its `-I`, sysid, working directory and the UDP port it sends to."""

    instance: int
    sysid: int
    workdir: Path
    serial0: str
    speedup: float
    sitl_dir: Path
    home: tuple[float, float, float, float] = CMAC_HOME
    extra_args: list[str] = field(default_factory=list)
    model_json: str | None = None  # frame model file text instead of quad10ah.json's (e.g. a smaller pack)
    params: dict[str, float] = field(default_factory=dict)  # extra defaults, in a params file after copter.parm
    proc: subprocess.Popen[bytes] | None = None
    starts: int = 0
    started_at: float = 0.0

    @property
    def pid(self) -> int | None:
        """The process id while it runs."""
        return None if self.proc is None else self.proc.pid

    @property
    def alive(self) -> bool:
        """True while the process runs."""
        return self.proc is not None and self.proc.poll() is None

    def tcp_port(self, serial: int) -> int:
        """The TCP port of SERIAL0 (when not redirected), SERIAL1 or SERIAL2 of this instance."""
        return TCP_BASE + 10 * self.instance + {0: 0, 1: 2, 2: 3}[serial]

    def command(self) -> list[str]:
        """The exact command line (run in `workdir`)."""
        lat, lon, alt, hdg = self.home
        defaults = str(self.sitl_dir / DEFAULTS) + (",extra.parm" if self.params else "")
        return [
            str(self.sitl_dir / BINARY),
            "--model", f"+:{FRAME_MODEL}",
            "--speedup", f"{self.speedup:g}",
            "-I", str(self.instance),
            "--sysid", str(self.sysid),
            "--home", f"{lat},{lon},{alt:g},{hdg:g}",
            "--defaults", defaults,
            "--serial0", self.serial0,
            *self.extra_args,
        ]  # fmt: skip

    def start(self) -> None:
        """Start the process in its working directory (a restart keeps eeprom.bin: parameters survive)."""
        if self.alive:
            raise RuntimeError(f"SITL -I {self.instance} already running (pid {self.pid})")
        self.workdir.mkdir(parents=True, exist_ok=True)
        if self.model_json is not None:
            (self.workdir / FRAME_MODEL).write_text(self.model_json)
        else:
            shutil.copyfile(self.sitl_dir / FRAME_MODEL, self.workdir / FRAME_MODEL)
        if self.params:
            (self.workdir / "extra.parm").write_text("".join(f"{k} {v:g}\n" for k, v in self.params.items()))
        self.starts += 1
        out = open(self.workdir / f"sitl-{self.starts}.log", "wb")  # noqa: SIM115 - the child owns it
        try:
            self.proc = subprocess.Popen(
                self.command(), cwd=self.workdir, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                start_new_session=True, preexec_fn=_die_with_parent,
            )  # fmt: skip
        finally:
            out.close()
        self.started_at = time.monotonic()
        time.sleep(0.2)
        if self.proc.poll() is not None:
            raise RuntimeError(f"SITL -I {self.instance} exited at once ({self.proc.returncode}): {self.log_tail()}")

    def stop(self, timeout: float = 5.0) -> None:
        """End this process by its pid: SIGTERM, then SIGKILL after `timeout`. Safe to call twice."""
        p = self.proc
        if p is None or p.poll() is not None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.kill(p.pid, signal.SIGTERM)
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.kill(p.pid, signal.SIGKILL)
            p.wait(timeout)

    def kill(self) -> None:
        """SIGKILL by pid, as a crash or a pulled battery would (no clean shutdown)."""
        p = self.proc
        if p is None or p.poll() is not None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.kill(p.pid, signal.SIGKILL)
        p.wait(5.0)

    def restart(self) -> None:
        """Power cycle: end the process and start it again in the same working directory (a battery swap)."""
        self.stop()
        self.start()

    def log_tail(self, n: int = 400) -> str:
        """The end of the latest console log (for failure messages)."""
        path = self.workdir / f"sitl-{self.starts}.log"
        try:
            return path.read_bytes()[-n:].decode(errors="replace")
        except OSError:
            return ""


class SitlFleet:
    """N SITL instances sending to one UDP port (a shared telemetry link); a watchdog ends them after max_wall_s."""

    def __init__(
        self,
        n: int,
        *,
        sitl_dir: Path,
        speedup: float,
        port: int | None = None,
        max_wall_s: float = 600.0,
        first_instance: int = 0,
        extra_args: list[str] | None = None,
        model_json: str | None = None,
        params: dict[str, float] | None = None,
        root: Path | None = None,
        keep: bool = False,
    ) -> None:
        if n < 1:
            raise ValueError("a fleet needs at least one instance")
        self.sitl_dir = sitl_dir
        self.port = port if port is not None else free_udp_port()
        self.root = Path(tempfile.mkdtemp(prefix="gcs-sitl-", dir=root))
        numbers = pick_instances(n, first_instance)
        self.instances = [
            SitlInstance(
                instance=num, sysid=i + 1, workdir=self.root / f"I{num}", serial0=f"udpclient:127.0.0.1:{self.port}",
                speedup=speedup, sitl_dir=sitl_dir, extra_args=list(extra_args or []), model_json=model_json,
                params=dict(params or {}),
            )
            for i, num in enumerate(numbers)
        ]  # fmt: skip
        self.max_wall_s = max_wall_s
        self.keep = keep
        self.expired = False
        self._watchdog: threading.Timer | None = None
        self.t0 = 0.0

    def __getitem__(self, sysid: int) -> SitlInstance:
        """The instance with this sysid."""
        for inst in self.instances:
            if inst.sysid == sysid:
                return inst
        raise KeyError(sysid)

    @property
    def connect(self) -> str:
        """The station's --connect URL for this fleet."""
        return f"udpin:127.0.0.1:{self.port}"

    def start(self) -> SitlFleet:
        """Start every instance and arm the watchdog; on any failure end those already started."""
        self.t0 = time.monotonic()
        self._watchdog = threading.Timer(self.max_wall_s, self._expire)
        self._watchdog.daemon = True
        self._watchdog.start()
        try:
            for inst in self.instances:
                inst.start()
        except BaseException:
            self.stop()
            raise
        return self

    def _expire(self) -> None:
        self.expired = True
        for inst in self.instances:
            inst.kill()

    def stop(self) -> None:
        """End every instance by its pid and cancel the watchdog; the working directories are removed unless kept."""
        if self._watchdog is not None:
            self._watchdog.cancel()
        for inst in self.instances:
            inst.stop()
        if not self.keep:
            shutil.rmtree(self.root, ignore_errors=True)

    def __enter__(self) -> SitlFleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


@contextlib.contextmanager
def fleet(n: int, **kwargs: Any) -> Iterator[SitlFleet]:
    """Context manager form of SitlFleet (started, always stopped)."""
    f = SitlFleet(n, **kwargs)
    with f:
        yield f


# ---------------------------------------------------------------------------- side channel (fault injection)


class SideChannel:
    """A pymavlink connection to an instance's TCP SERIAL2 for test instrumentation (PARAM_SET); sends no
    HEARTBEAT, so the vehicle does not take it for a GCS."""

    def __init__(self, inst: SitlInstance, serial: int = 2, sysid: int = 250, timeout_s: float = 10.0) -> None:
        self.inst = inst
        deadline = time.monotonic() + timeout_s
        last: Exception | None = None
        while time.monotonic() < deadline:
            try:
                self.conn = mavutil.mavlink_connection(
                    f"tcp:127.0.0.1:{inst.tcp_port(serial)}", source_system=sysid, source_component=190,
                    autoreconnect=False, retries=0,
                )  # fmt: skip
                return
            except OSError as exc:  # the TCP server comes up a moment after the process
                last = exc
                time.sleep(0.3)
        raise RuntimeError(f"SERIAL{serial} of SITL -I {inst.instance} did not accept a connection: {last}")

    def set_param(self, name: str, value: float, timeout_s: float = 10.0) -> float:
        """PARAM_SET and wait for the PARAM_VALUE echo; returns the value the vehicle reports."""
        deadline = time.monotonic() + timeout_s
        next_send = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() >= next_send:
                self.conn.mav.param_set_send(
                    self.inst.sysid, 1, name.encode(), float(value), mavutil.mavlink.MAV_PARAM_TYPE_REAL32
                )
                next_send = time.monotonic() + 1.0
            msg = self.conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
            if msg is not None and msg.param_id == name:
                return float(msg.param_value)
        raise TimeoutError(f"no PARAM_VALUE for {name} from sysid {self.inst.sysid}")

    def close(self) -> None:
        """Close the TCP connection."""
        self.conn.close()


class CameraStandIn:
    """A MAVLink camera component (compid 100 of the vehicle's sysid) on the instance's TCP SERIAL1: heartbeats
    MAV_TYPE_CAMERA once a wall second with `system_status` (set it to MAV_STATE_CRITICAL to fail it);
    ArduPilot routes them to the station's link."""

    def __init__(self, inst: SitlInstance, compid: int = 100, serial: int = 1, timeout_s: float = 10.0) -> None:
        self.inst = inst
        self.system_status = mavutil.mavlink.MAV_STATE_ACTIVE
        self.sent = 0
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.conn = mavutil.mavlink_connection(
                    f"tcp:127.0.0.1:{inst.tcp_port(serial)}", source_system=inst.sysid, source_component=compid,
                    autoreconnect=False, retries=0,
                )  # fmt: skip
                break
            except OSError:
                if time.monotonic() >= deadline:
                    raise
                time.sleep(0.3)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="camera-stand-in", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            with contextlib.suppress(OSError):
                self.conn.mav.heartbeat_send(
                    mavutil.mavlink.MAV_TYPE_CAMERA, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, self.system_status
                )
                self.sent += 1
            with contextlib.suppress(Exception):
                while self.conn.recv_msg() is not None:  # drain what the autopilot routes to us
                    pass
            self._stop.wait(1.0)

    def close(self) -> None:
        """Stop heartbeating and close the connection."""
        self._stop.set()
        self._thread.join(5.0)
        self.conn.close()


def wait_for(cond: Callable[[], Any], timeout_s: float, step: Callable[[], None] | None = None,
             period_s: float = 0.05) -> Any:  # fmt: skip
    """Call `step` (if given) until `cond()` is truthy or `timeout_s` wall seconds pass; returns cond's last value."""
    deadline = time.monotonic() + timeout_s
    while True:
        if step is not None:
            step()
        v = cond()
        if v or time.monotonic() >= deadline:
            return v
        time.sleep(period_s)


# ---------------------------------------------------------------------------- the station in-process


class StationRun:
    """A Station on `connect` in this process, with its events printed (sim and wall seconds) and kept, and the
    figures every scenario reports: simulated and wall seconds, decisions, uploads and refused commands."""

    def __init__(
        self,
        mission: Any,
        policy: Any,
        connect: str,
        *,
        verbose: bool = True,
        label: str = "",
        link_kwargs: dict[str, Any] | None = None,
    ) -> None:
        from gcs_assign.mavlink.link import Link
        from gcs_assign.station import Station

        self.link = Link(connect, sysid=254, compid=191, **(link_kwargs or {}))
        self.station = Station(mission, policy, self.link)
        self.t0 = time.monotonic()
        self.verbose = verbose
        self.label = label
        self.station.listeners.append(self._print)

    def _print(self, ev: dict[str, Any]) -> None:
        if self.verbose:
            print(f"  [{time.monotonic() - self.t0:6.1f} s wall {ev['sim']:7.1f} s sim] {ev['kind']:<12} {ev['text']}")

    @property
    def wall_s(self) -> float:
        """Wall seconds since the station started."""
        return time.monotonic() - self.t0

    def step_until(self, cond: Callable[[], Any], timeout_s: float, what: str) -> Any:
        """Step the station until `cond()` is truthy; fails with the status and the last events after `timeout_s`."""
        deadline = time.monotonic() + timeout_s
        while True:
            self.station.step()
            v = cond()
            if v:
                return v
            if time.monotonic() >= deadline:
                tail = "\n".join(f"    {e['sim']:.0f} {e['kind']} {e['text']}" for e in self.station.events[-25:])
                raise AssertionError(f"{self.label}: not within {timeout_s:.0f} s wall: {what}\n"
                                     f"  vehicles {self.vehicles()}\n  last events:\n{tail}")  # fmt: skip
            time.sleep(0.01)

    def run_for(self, wall_s: float) -> None:
        """Step the station for `wall_s` wall seconds."""
        deadline = time.monotonic() + wall_s
        while time.monotonic() < deadline:
            self.station.step()
            time.sleep(0.01)

    def vehicles(self) -> dict[str, Any]:
        """Per vehicle: soc, fault index, assignment, available, state (from Station.status())."""
        st = self.station.status()
        return {k: {"soc": None if v["soc"] is None else round(v["soc"], 3), "fault": v["fault_index"],
                    "assignment": v["assignment"], "available": v["available"], "state": v.get("state"),
                    "mode": v.get("mode"), "range": v.get("range_flags"), "preference": v.get("preference")}
                for k, v in st["vehicles"].items()}  # fmt: skip

    def kinds(self, kind: str, sysid: int | None = None) -> list[dict[str, Any]]:
        """The station's events of one kind (and one vehicle)."""
        return [e for e in self.station.events if e["kind"] == kind and (sysid is None or e.get("sysid") == sysid)]

    def summary(self) -> dict[str, Any]:
        """Simulated and wall seconds, decisions, uploads, refused commands, goals."""
        st = self.station
        return {
            "sim_s": round(st.sim_time, 1),
            "wall_s": round(self.wall_s, 1),
            "decisions": len(st.decisions),
            "uploads": st.uploads.get("ok", 0),
            "upload_counts": dict(st.uploads),
            "refused": getattr(st, "refused_commands", None),
            "refused_events": len(self.kinds("refused")) + len(self.kinds("upload_failed")),
            "goals": list(st.goals.priorities),
            "achieved": list(st.goals.achieved_count),
        }

    def report(self) -> dict[str, Any]:
        """Print the summary line (pytest -s shows it) and return it."""
        s = self.summary()
        print(f"{self.label}: {s['sim_s']:.0f} s simulated, {s['wall_s']:.0f} s wall, {s['decisions']} decisions, "
              f"{s['uploads']} uploads {s['upload_counts']}, refused commands {s['refused']} "
              f"({s['refused_events']} refusal events); goals {s['goals']} achieved {s['achieved']}")  # fmt: skip
        return s

    def close(self) -> None:
        """Close the link."""
        self.link.close()


# ---------------------------------------------------------------------------- mission variants

CMAC_TOML = Path(__file__).resolve().parents[1] / "gcs_assign" / "missions" / "cmac.toml"


def cmac_text(
    *,
    cell_m: float | None = None,
    priorities: tuple[str, str, str] | None = None,
    camera: str | int | None = None,
    vehicle: dict[str, float] | None = None,
) -> str:
    """gcs_assign/missions/cmac.toml with a few keys changed for a scenario (same paper model, so same policy)."""
    import re

    text = CMAC_TOML.read_text()

    def sub(pattern: str, repl: str) -> None:
        nonlocal text
        text, n = re.subn(pattern, repl, text, count=1, flags=re.MULTILINE)
        if n != 1:
            raise ValueError(f"cmac.toml has no {pattern!r}")

    if cell_m is not None:
        sub(r"^cell_m = .*$", f"cell_m = {float(cell_m)}")
    if priorities is not None:
        parts = text.split("[[goals]]")
        for j, p in enumerate(priorities, start=1):
            parts[j] = re.sub(r'priority = "\w+"', f'priority = "{p}"', parts[j], count=1)
        text = "[[goals]]".join(parts)
    if camera is not None:
        sub(r'^camera = "none"$', f"camera = {camera if isinstance(camera, int) else repr(camera)}")
    for key, value in (vehicle or {}).items():
        sub(rf"^{key} = .*$", f"{key} = {float(value)}")
    return text


def cmac_mission(**changes: Any) -> Any:
    """The parsed mission of `cmac_text(**changes)`."""
    from gcs_assign.mission import parse_mission

    return parse_mission(cmac_text(**changes), file="cmac-variant.toml")
