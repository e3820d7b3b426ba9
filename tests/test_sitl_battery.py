"""Low battery, charge, battery swap on real ArduCopter SITL (issue 12 items 5 and 9).

One copter with a small pack (a frame model file of 2.5 Ah, BATT_CAPACITY to match) on a CMAC layout of 100 m
cells: it sweeps goal 1, has too little range left for goal 2, returns to base to charge and waits for a battery
swap (ArduPilot never recharges). The swap is a power cycle: the instance is restarted in the same working
directory (eeprom.bin keeps its parameters; the pack is full again). The station sees the reboot at base with a
full pack, counts the swap done, and sends the copter back to work on goal 2.
"""

from __future__ import annotations

import time

import pytest
import sitl_harness

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(240)]

PACK_AH = 2.5


def test_low_battery_swap_back_to_work(sitl_fleet, sitl_policy) -> None:
    """Sweep, charge preference, RTL, swap wait, restart = swap, charged, next goal uploaded and flown."""
    mission = sitl_harness.cmac_mission(
        cell_m=100.0, priorities=("high", "high", "none"), vehicle={"capacity_mah": PACK_AH * 1000, "reserve": 0.4}
    )
    port = sitl_harness.free_udp_port()
    # A restarted SITL sends from a new UDP source port: take it over after the heartbeat timeout of silence.
    run = sitl_harness.StationRun(mission, sitl_policy, f"udpin:127.0.0.1:{port}", label="battery swap",
                                  link_kwargs={"repin_after_s": mission.link.heartbeat_timeout_s})  # fmt: skip
    fleet = sitl_fleet(1, speedup=8.0, port=port, max_wall_s=220, model_json=f'{{"battCapacityAh": {PACK_AH}}}',
                       params={"BATT_CAPACITY": PACK_AH * 1000})  # fmt: skip
    inst = fleet[1]
    try:
        run.step_until(lambda: run.station.goals.priorities[0] == 0, 90, "goal 1 achieved")
        soc_after_goal1 = run.station.status()["vehicles"]["1"]["soc"]
        run.step_until(lambda: run.kinds("swap_wait", 1), 90, "uav1 waiting for a battery swap at base")
        v = run.station.status()["vehicles"]["1"]
        assert v["state"] == "waiting for battery swap" and not v["available"], v
        assert run.station.vehicles[1].preference == "charge"
        assert run.station.goals.priorities[1] == 2, "goal 2 must still be wanted"
        assert not [e for e in run.kinds("upload", 1) if e.get("goal") == 2], "goal 2 flown before the swap"
        soc_before_swap = v["soc"]
        print(f"  SOC after goal 1 {soc_after_goal1:.2f}, at the swap {soc_before_swap:.2f}; restarting pid {inst.pid}")
        inst.stop()
        run.run_for(mission.link.heartbeat_timeout_s + 1.0)  # the swap takes a while: the link is lost meanwhile
        inst.start()
        t_restart = time.monotonic()
        run.step_until(lambda: run.kinds("charged", 1), 60, "the swap detected")
        print(f"  swap detected {time.monotonic() - t_restart:.1f} s wall after the restart")
        run.step_until(lambda: [e for e in run.kinds("upload", 1) if e.get("goal") == 2], 90, "goal 2 uploaded")
        run.step_until(lambda: run.station.status()["vehicles"]["1"]["state"] == "flying goal 2", 30,
                       "uav1 flying goal 2 after the swap")  # fmt: skip
        v = run.station.status()["vehicles"]["1"]
        assert v["soc"] is not None and v["soc"] >= 0.9 > soc_before_swap + 0.2, v
        assert inst.starts == 2
        s = run.report()
        assert s["decisions"] <= 25 and s["uploads"] <= 4, s
    finally:
        run.close()
