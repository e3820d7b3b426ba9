"""Issue 12 "Done when": `gcs-assign run` against two real ArduCopter SITL instances flies paper case 1 at CMAC.

`gcs-assign run --connect udpin:127.0.0.1:PORT --mission cmac.toml` with two instances (sysid 1 and 2,
`--model +:quad10ah.json`, speedup 5) sending to PORT and nothing else on the link: all three goals achieved
within 7 minutes wall, at most 40 decisions and 12 uploads, and `gcs-assign status --json`, polled during
the run, shows every vehicle's SOC, fault index and assignment throughout.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import sitl_harness

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(560)]

REPO = Path(__file__).resolve().parents[1]
CMAC = REPO / "gcs_assign" / "missions" / "cmac.toml"
WALL_LIMIT_S = 420.0  # 7 minutes (the bound)
POLL_S = 5.0
FIRST_DECISION_S = 90.0  # wall: the first decision needs both vehicles' telemetry (about 40 simulated s to boot)
MAX_DECISIONS = 40
MAX_UPLOADS = 12


def _cli(*args: str, env: dict[str, str], timeout: float = 30.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "gcs_assign", *args], env=env, capture_output=True, text=True, timeout=timeout
    )


def _status(env: dict[str, str], state_dir: Path) -> dict | None:
    """One `gcs-assign status --json` poll (None while the control API is not up yet)."""
    r = _cli("status", "--json", "--state-dir", str(state_dir), env=env)
    if r.returncode != 0:
        return None
    return json.loads(r.stdout)


def test_case1_cli_all_goals(sitl_fleet, sitl_policies: Path, tmp_path: Path) -> None:
    """Paper case 1 at CMAC on the real firmware through the CLI: all goals, bounded decisions and uploads."""
    state_dir = tmp_path / "state"
    env = {**os.environ, "GCS_ASSIGN_CACHE": str(sitl_policies), "GCS_ASSIGN_STATE_DIR": str(state_dir),
           "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}  # fmt: skip
    port = sitl_harness.free_udp_port()
    err_path = tmp_path / "station.err"
    t0 = time.monotonic()
    with open(err_path, "w") as err:
        station = subprocess.Popen(
            [sys.executable, "-m", "gcs_assign", "run", "--connect", f"udpin:127.0.0.1:{port}", "--mission",
             str(CMAC), "--duration", str(WALL_LIMIT_S + 30)],
            env=env, stdout=subprocess.DEVNULL, stderr=err, stdin=subprocess.DEVNULL,
        )  # fmt: skip
    polls: list[tuple[float, dict]] = []
    try:
        fleet = sitl_fleet(2, speedup=5, port=port, max_wall_s=WALL_LIMIT_S + 60)
        done = False
        while time.monotonic() - t0 < WALL_LIMIT_S and station.poll() is None:
            time.sleep(POLL_S)
            st = _status(env, state_dir)
            if st is None:
                continue
            polls.append((time.monotonic() - t0, st))
            if all(g["value"] == 0 for g in st["goals"]):
                done = True
                break
            if st["epoch"] == 0 and time.monotonic() - t0 > FIRST_DECISION_S:
                break  # stalled before the first decision: no point in waiting the full 7 minutes
        wall = time.monotonic() - t0
    finally:
        if station.poll() is None:
            os.kill(station.pid, signal.SIGTERM)
        try:
            station.wait(20)
        except subprocess.TimeoutExpired:
            os.kill(station.pid, signal.SIGKILL)
            station.wait(5)
    err_text = err_path.read_text()
    assert polls, f"status never answered; station stderr:\n{err_text[-3000:]}"
    last = polls[-1][1]
    decisions = int(last["epoch"])
    uploads = int(last["uploads"]["ok"])
    refused = [ln for ln in err_text.splitlines() if re.search(r"mission failed|refused|RTL failed|LAND failed", ln)]
    print(
        f"\ncase 1 at CMAC (CLI): {last['sim_time']:.0f} s simulated, {wall:.0f} s wall, {decisions} decisions, "
        f"{uploads} uploads ({last['uploads']}), {len(refused)} refused commands; goals {last['goals']}"
    )
    for line in refused[:10]:
        print("  refused:", line)
    for t, st in polls[:: max(1, len(polls) // 12)]:
        vs = {k: (v["soc"] and round(v["soc"], 3), v["fault_index"], v["assignment"], v.get("state"))
              for k, v in st["vehicles"].items()}  # fmt: skip
        print(f"  t={t:5.0f} s sim={st['sim_time']:6.0f} epoch={st['epoch']:2d} vehicles {vs}")
    assert not fleet.expired, "the SITL watchdog ended the instances"
    assert done, f"goals not all achieved in {WALL_LIMIT_S:.0f} s wall: {last['goals']}\n{err_text[-3000:]}"
    assert decisions <= MAX_DECISIONS, f"{decisions} decisions"
    assert uploads <= MAX_UPLOADS, f"{uploads} uploads"
    # Throughout: once a vehicle reported its SOC it never goes back to null, and every poll has each vehicle's
    # fault index and assignment; the first poll with both SOCs comes within 60 s wall of the start.
    seen_soc: set[str] = set()
    first_full = None
    for t, st in polls:
        assert set(st["vehicles"]) == {"1", "2"}, st["vehicles"].keys()
        for k, v in st["vehicles"].items():
            assert "assignment" in v and "fault_index" in v and "soc" in v, v
            if v["soc"] is not None:
                assert 0.0 <= v["soc"] <= 1.0
                assert isinstance(v["fault_index"], int), (t, k, v)
                seen_soc.add(k)
            else:
                assert k not in seen_soc, f"vehicle {k} SOC went back to null at {t:.0f} s: {v}"
        if first_full is None and len(seen_soc) == 2:
            first_full = t
    assert first_full is not None and first_full <= 60.0, f"SOC of both vehicles first shown at {first_full}"
    assignments = {tuple(st["assignment"]) for _, st in polls}
    assert any(any(a > 0 for a in asg) for asg in assignments), assignments
