"""Signed closed loop on loopback: the station (`run`'s --signing-key/--require-signing path) and the mock fleet in
its own process, both signing. Case 1 completes with an unsigned spoofer claiming UAV 1 on the station's port; a
fleet holding the wrong key is never heard."""

from __future__ import annotations

import argparse
import os
import re
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil

from gcs_assign.commands.run import open_station

pytestmark = [pytest.mark.integration, pytest.mark.timeout(150)]

SPEED = 25.0
STATUS_RE = re.compile(r"signing: in (\d+) rejected unsigned=(\d+) bad_signature=(\d+) replay=(\d+)")
SPOOF_MODE = 17  # BRAKE: a mode the station never commands, so seeing it would mean the spoof got through
SPOOF_REMAINING = 3  # % battery: seeing a SOC this low would mean the spoof got through


@pytest.fixture(scope="module")
def policies_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """One solve of the paper model for the module (through the station's own cache)."""
    cache = tmp_path_factory.mktemp("policy-cache")
    old = os.environ.get("GCS_ASSIGN_CACHE")
    os.environ["GCS_ASSIGN_CACHE"] = str(cache)
    yield str(cache)
    if old is None:
        os.environ.pop("GCS_ASSIGN_CACHE", None)
    else:
        os.environ["GCS_ASSIGN_CACHE"] = old


def _key_file(path: Path, text: str) -> str:
    path.write_text(text + "\n")
    path.chmod(0o600)
    return str(path)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _station_args(key: str) -> argparse.Namespace:
    """What `gcs-assign run --signing-key KEY --require-signing` parses to (no control API, no run log)."""
    return argparse.Namespace(
        mission=None, policies=None, rrd=None, rerun_connect=None, control="off", token=None, journal=None,
        sysid=254, compid=191, signing_key=key, require_signing=True,
    )  # fmt: skip


def _start_mock(port: int, key: str, duration_s: float) -> subprocess.Popen[str]:
    cmd = [
        sys.executable, "-m", "sitl_mock.cli", "--vehicles", "2", "--out", f"udpout:127.0.0.1:{port}",
        "--scenario", "builtin:case1", "--speed", str(SPEED), "--seed", "0", "--duration", str(duration_s),
        "--status", "0.5", "--signing-key", key, "--require-signing",
    ]  # fmt: skip
    return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _stop_mock(proc: subprocess.Popen[str]) -> str:
    if proc.poll() is None:
        proc.terminate()
    try:
        _, err = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return err


def _mock_signing(err: str) -> tuple[int, int, int, int]:
    """(accepted signed, rejected unsigned, bad_signature, replay) from the mock's last --status line."""
    found = STATUS_RE.findall(err)
    assert found, err[-2000:]
    a, u, b, r = (int(x) for x in found[-1])
    return a, u, b, r


class Spoofer:
    """A plain pymavlink udpout connection claiming sysid 1: unsigned HEARTBEAT + SYS_STATUS at 20 Hz."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=1, source_component=1, dialect="ardupilotmega"
        )
        self.sent = 0
        self.address: tuple[str, int] | None = None  # local (host, port), known after the first send
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        m = self.conn.mav
        mav = mavutil.mavlink
        sensors = mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_GPS
        while not self._stop.is_set():
            m.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                             mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, SPOOF_MODE, mav.MAV_STATE_CRITICAL)  # fmt: skip
            m.sys_status_send(sensors, sensors, 0, 500, 13000, 20000, SPOOF_REMAINING, 0, 0, 0, 0, 0, 0)
            self.sent += 2
            if self.address is None:
                self.address = self.conn.port.getsockname()
            self._stop.wait(0.05)

    def start(self) -> Spoofer:
        """Start sending on a thread."""
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop sending and close."""
        self._stop.set()
        self._thread.join(2)
        self.conn.close()


def test_signed_case1_with_unsigned_spoofer(tmp_path: Path, policies_cache: str) -> None:
    key = _key_file(tmp_path / "fleet.key", "correct-horse-battery-staple")
    port = _free_udp_port()
    with open_station(_station_args(key), f"udpin:127.0.0.1:{port}") as r:
        st, link = r.station, r.link
        spoofer = Spoofer(port).start()
        for _ in range(50):  # the spoofer speaks first (0.5 s): under require it must pin nothing
            st.step()
            time.sleep(0.01)
        assert not link.pin_stats()["pinned"] and link.stats()["rejected"]["unsigned"] > 0
        mock = _start_mock(port, key, duration_s=120 * SPEED)  # simulated s
        samples: list[tuple[float | None, int | None]] = []
        finished: list[int] = []
        try:
            st.started = st.clock()
            last_sample = [0.0]

            def done() -> bool:
                now = time.monotonic()
                if now - last_sample[0] > 0.1:
                    last_sample[0] = now
                    slot = st.vehicles[1]
                    samples.append((st.status()["vehicles"]["1"]["soc"], slot.est.custom_mode))
                if mock.poll() is not None:
                    return True
                if st.all_goals_achieved() and not finished:
                    finished.append(st.epoch)
                return bool(finished) and (st.epoch > finished[0] or all(a == 0 for a in st.assignment))

            st.run(until=done, max_wall_s=90)
        finally:
            spoofer.stop()
            err = _stop_mock(mock)
        for _ in range(30):  # drain what the spoofer sent last
            st.step()
            time.sleep(0.01)
        stats = link.stats()
        pins = link.pin_stats()

    assert st.all_goals_achieved(), (st.assignment_sequence(), err[-1500:])
    assert sorted(a["goal"] for a in st.achievements if a["goal"]) == [1, 2, 3]
    rej = stats["rejected"]
    assert rej["bad_signature"] == 0 and rej["replay"] == 0, rej
    # every spoofed frame, and nothing else, was rejected as unsigned (the mock signs everything)
    assert spoofer.sent > 50
    assert rej["unsigned"] == spoofer.sent, (rej, spoofer.sent)
    assert stats["signing"]["signed"] > 1000 and stats["signing"]["bad_signature"] == 0
    # UAV 1 is pinned to the mock, not the spoofer, and its state never showed the spoofed values
    assert spoofer.address is not None
    host, sport = spoofer.address
    assert pins["pinned"]["1"] != f"{host}:{sport}" and pins["pinned"]["1"].startswith("127.0.0.1:")
    assert not pins["alarm"]
    assert samples and all(mode != SPOOF_MODE for _, mode in samples)
    socs = [soc for soc, _ in samples if soc is not None]
    assert socs and min(socs) > 0.2, min(socs)
    assert any(d.assignment[0] > 0 and d.uavs[0].available for d in st.decisions)  # UAV 1 flew goals
    # the mock accepted the station's signed commands and rejected nothing
    accepted, unsigned, bad, replay = _mock_signing(err)
    assert accepted > 10 and (unsigned, bad, replay) == (0, 0, 0), err[-500:]


def test_wrong_key_fleet_is_never_heard(tmp_path: Path, policies_cache: str) -> None:
    key = _key_file(tmp_path / "station.key", "the-station-key")
    wrong = _key_file(tmp_path / "wrong.key", "another-key")
    port = _free_udp_port()
    with open_station(_station_args(key), f"udpin:127.0.0.1:{port}") as r:
        st, link = r.station, r.link
        mock = _start_mock(port, wrong, duration_s=30 * SPEED)
        try:
            st.started = st.clock()
            t_end = time.monotonic() + 4.0  # 100 simulated s of telemetry at speed 25

            def until() -> bool:
                return mock.poll() is not None or time.monotonic() > t_end

            st.run(until=until, max_wall_s=10)
            alive = mock.poll() is None
        finally:
            _stop_mock(mock)
        stats = link.stats()
        status = st.status()
        events = link.events

    assert alive, "the mock fleet exited early"
    rej = stats["rejected"]
    assert rej["bad_signature"] > 50, rej
    assert stats["received"] == 0 and rej["unsigned"] == 0 and rej["replay"] == 0, stats
    assert stats["signing"]["signed"] == 0
    assert not link.pin_stats()["pinned"]
    # nothing is known about either vehicle, so nothing is decided or uploaded for them
    for v in status["vehicles"].values():
        assert v["soc"] is None and v["available"] is False and v["task"] is None, v
    assert all(not u.available for d in st.decisions for u in d.uavs)
    assert st.uploads["ok"] == 0
    assert any(e.kind == "signing_rejected" and "another key" in e.detail for e in events)
