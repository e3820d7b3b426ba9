"""Scenario TOML: built-ins (paper layout, Table 3 cases), overrides, extends and error messages."""

from __future__ import annotations

from pathlib import Path

import pytest

from sitl_mock.faults import Fault, FaultKind
from sitl_mock.scenario import CMAC, ScenarioError, builtin_names, load_scenario


def test_builtins_exist() -> None:
    assert {"paper", "case1", "case2", "case3"} <= set(builtin_names())


def test_paper_layout_and_case1() -> None:
    for name in ("paper", "case1"):
        sc = load_scenario(f"builtin:{name}")
        assert sc.origin == CMAC
        assert sc.vehicles == 2
        specs = sc.vehicle_specs()
        assert [s.sysid for s in specs] == [1, 2]
        assert specs[0].home_en == (0.0, 0.0) and specs[1].home_en == (3.0, 0.0)  # a few metres apart
        assert all(s.initial_soc == 1.0 and not s.faults for s in specs)
        assert sc.layout["regions"] == 8 and sc.layout["cell_m"] == 250.0


def test_case2_severe_fault_on_uav2() -> None:
    specs = load_scenario("builtin:case2").vehicle_specs()
    assert not specs[0].faults
    kinds = {f.fault for f in specs[1].faults}
    assert kinds == {Fault(FaultKind.MOTOR_DEGRADED), Fault(FaultKind.CAMERA_DEAD, camera="critical")}
    assert all(f.t == 0.0 for f in specs[1].faults)


def test_case3_low_battery_on_uav1() -> None:
    specs = load_scenario("builtin:case3").vehicle_specs()
    assert specs[0].initial_soc == 0.25 and specs[1].initial_soc == 1.0
    assert specs[0].battery.low_soc < 0.25  # low, but not yet in failsafe


def test_default_scenario() -> None:
    sc = load_scenario(None)
    assert sc.origin == CMAC
    assert len(sc.vehicle_specs(12)) == 12
    assert sc.home_of(11) == (3.0, 3.0)  # rows of ten, 3 m apart


def test_file_with_overrides(tmp_path: Path) -> None:
    p = tmp_path / "s.toml"
    p.write_text(
        """
extends = "paper"
[flight]
cruise_speed = 12
[battery]
capacity_mah = 8000
ocv_curve = [[0.0, 3.0], [1.0, 4.35]]
[impairment.down]
loss_pct = 5
[[vehicle]]
sysid = 2
initial_soc = 0.5
home_offset_m = [10, 20]
[vehicle.flight]
cruise_speed = 8
[vehicle.impairment.up]
latency_ms = 100
[[fault]]
t = 30
vehicle = 1
kind = "gyro_failed"
redundant = true
duration = 60
[random_faults]
rates_per_hour = { gps_lost = 0.5 }
"""
    )
    sc = load_scenario(p)
    a, b = sc.vehicle_specs()
    assert a.flight.cruise_speed == 12.0 and b.flight.cruise_speed == 8.0
    assert a.battery.capacity_mah == 8000.0 and a.battery.ocv_curve == ((0.0, 3.0), (1.0, 4.35))
    assert b.initial_soc == 0.5 and b.home_en == (10.0, 20.0)
    assert sc.impairment_for(1).down.loss_pct == 5.0
    assert sc.impairment_for(2).up.latency_ms == 100.0
    (f,) = a.faults
    assert (f.t, f.duration, f.fault) == (30.0, 60.0, Fault(FaultKind.GYRO_FAILED, redundant=True))
    assert a.random_faults is not None and a.random_faults.rates_per_hour[FaultKind.GPS_LOST] == 0.5
    assert sc.maintenance.charge_s == 30.0  # inherited from paper


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("bogus = 1", "unknown top-level"),
        ("[flight]\ncruise_sped = 3", "cruise_sped"),
        ("[flight]\ncruise_speed = 'fast'", "expected a number"),
        ("[flight]\ncruise_speed = -1", "cruise_speed"),
        ("[flight]\ninitial_mode = 'HOVER'", "mode"),
        ("[[fault]]\nvehicle = 1\nkind = 'wings_fell_off'", "unknown kind"),
        ("[[fault]]\nkind = 'gps_lost'", "vehicle"),
        ("[[vehicle]]\ninitial_soc = 0.5", "sysid"),
        ("[[vehicle]]\nsysid = 1\ninitial_soc = 1.5", "0..1"),
        ("[impairment.up]\nloss = 3", "unknown"),
        ("extends = 'nope'", "no such built-in"),
        ("[fleet]\nvehicles = 0", "vehicles"),
        ("x = [", "invalid TOML"),
    ],
)
def test_errors_are_one_line(tmp_path: Path, text: str, match: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ScenarioError, match=match) as exc:
        load_scenario(p)
    assert "\n" not in str(exc.value)


def test_missing_file_and_builtin() -> None:
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario("/nonexistent/x.toml")
    with pytest.raises(ScenarioError, match="have: case1"):
        load_scenario("builtin:zzz")


def test_autopilot_table_camera_none_and_per_vehicle_personality(tmp_path: Path) -> None:
    p = tmp_path / "px4.toml"
    p.write_text(
        '[autopilot]\ncamera = "none"\nready_s = 3.0\n\n[maintenance]\ncharge = "swap"\n\n'
        '[[vehicle]]\nsysid = 2\nautopilot = { autopilot = "px4", camera = 100, deny_missions = true }\n'
    )
    a, b = load_scenario(p).vehicle_specs(2)
    assert (a.autopilot.autopilot, a.autopilot.camera, a.autopilot.ready_s) == ("ardupilot", 0, 3.0)
    assert (b.autopilot.autopilot, b.autopilot.camera, b.autopilot.deny_missions) == ("px4", 100, True)
    assert a.autopilot.stream_mode == "request" and b.autopilot.stream_mode == "always"
    assert a.maintenance.charge == b.maintenance.charge == "swap"


def test_paper_scenarios_charge_at_home_and_defaults_never_charge() -> None:
    assert load_scenario("builtin:case1").maintenance.charge == "home"
    assert load_scenario(None).maintenance.charge == "none"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[autopilot]\ncamera = "yes"\n', "camera must be"),
        ('[autopilot]\nautopilot = "inav"\n', "autopilot must be"),
        ('[autopilot]\nstreams = "sometimes"\n', "streams must be"),
        ('[maintenance]\ncharge = "solar"\n', "charge must be"),
        ("[autopilot]\nbatt_fs_low_act = 5\n", "batt_fs_low_act"),
    ],
)
def test_autopilot_option_errors(tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ScenarioError, match=message):
        load_scenario(p)


def test_real_builtin_is_real_ardupilot_out_of_the_box() -> None:
    sc = load_scenario("builtin:real")
    ap = sc.autopilot
    assert (ap.camera, ap.ready_s, ap.batt_fs_low_act, ap.batt_fs_crt_act, ap.stream_mode) == (0, 45.0, 0, 0, "request")
    assert sc.maintenance.charge == "none" and sc.layout["regions"] == 8  # the paper's layout
