"""A vehicle silent past the link-loss timeout becomes unavailable, loses its goal, and comes back cleanly."""

from __future__ import annotations

import argparse
import selectors
import socket
import threading
import time

import pytest

from gcs_assign.commands.demo import start_mock
from gcs_assign.commands.run import open_station

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]


class Relay:
    """A UDP relay between the mock fleet and the station with one upstream socket per vehicle address, so the
    station still sees one source address per vehicle; `blackhole(addr)` drops both directions for it."""

    def __init__(self, station_port: int) -> None:
        self.station = ("127.0.0.1", station_port)
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.port = self.front.getsockname()[1]
        self.up: dict[tuple[str, int], socket.socket] = {}
        self.down: dict[socket.socket, tuple[str, int]] = {}
        self.dropped: set[tuple[str, int]] = set()
        self.sel = selectors.DefaultSelector()
        self.sel.register(self.front, selectors.EVENT_READ)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            for key, _ in self.sel.select(0.05):
                sock = key.fileobj
                try:
                    data, addr = sock.recvfrom(65535)  # type: ignore[union-attr]
                except OSError:
                    continue
                if sock is self.front:
                    s = self.up.get(addr)
                    if s is None:
                        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                        s.bind(("127.0.0.1", 0))
                        self.up[addr], self.down[s] = s, addr
                        self.sel.register(s, selectors.EVENT_READ)
                    if addr not in self.dropped:
                        s.sendto(data, self.station)
                else:
                    dest = self.down[sock]  # type: ignore[index]
                    if dest not in self.dropped:
                        self.front.sendto(data, dest)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)
        for s in [self.front, *self.up.values()]:
            s.close()


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_link_loss_reassigns_and_recovers(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("GCS_ASSIGN_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("GCS_ASSIGN_STATE_DIR", str(tmp_path / "state"))
    port = _free_port()
    relay = Relay(port)
    args = argparse.Namespace(mission=None, policies=None, rrd=str(tmp_path / "l.rrd"), rerun_connect=None,
                              control="off", token=None, journal=None, sysid=254, compid=191, signing_key=None,
                              require_signing=False)  # fmt: skip
    mock = None
    try:
        with open_station(args, f"udpin:127.0.0.1:{port}") as r:
            st = r.station
            mock = start_mock(1, relay.port, 10.0, 0, None, [], duration_s=2000)  # simulated s: 200 wall s
            st.started = st.clock()

            def run_until(pred, timeout_s: float) -> bool:
                t_end = time.monotonic() + timeout_s
                while time.monotonic() < t_end:
                    st.step()
                    if pred():
                        return True
                    time.sleep(0.01)
                return False

            # both UAVs flying their first goals
            assert run_until(lambda: all(s.task is not None and s.task.seq.state == "done"
                                         for s in st.vehicles.values()), 60)  # fmt: skip
            uav2_addr = next(a for a, s in relay.up.items() if st.link.address_of(2) == s.getsockname())
            n_before = len(st.decisions)
            relay.dropped.add(uav2_addr)
            t_cut = time.monotonic()
            assert run_until(lambda: not st.vehicles[2].last_snapshot.available, 10)
            silent_s = time.monotonic() - t_cut
            # the 3.5 s link-loss timeout, wall time, counted from the last frame heard: with the streams the station
            # now asks for, that frame may precede the cut by up to one heartbeat period (1 s)
            assert 2.5 <= silent_s < 6.0
            lost = st.decisions[-1]
            assert len(st.decisions) > n_before and not lost.uavs[1].available
            assert st.assignment[1] == 0
            assert run_until(lambda: False, 3.0) is False  # keep it silent a while longer
            relay.dropped.discard(uav2_addr)
            assert run_until(lambda: st.vehicles[2].last_snapshot.available, 10)
            back = st.decisions[-1]
            assert back.uavs[1].available and "uav2:available" in back.trigger
            assert run_until(st.all_goals_achieved, 150), st.goals.priorities
            # the same address is pinned again: no conflict, nothing rejected for it
            assert st.link.stats()["rejected"]["address_conflict"] == 0
    finally:
        if mock is not None:
            mock.terminate()
            mock.wait(timeout=10)
        relay.close()
