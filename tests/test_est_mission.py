"""Mission TOML: the built-in paper layout, region numbering, and field-naming validation errors."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from gcs_assign.geo import polygon_area
from gcs_assign.mission import MissionError, default_mission, load_mission, parse_mission

BASE = """
name = "t"
[area]
origin_lat = -35.363261
origin_lon = 149.165230
[area.grid]
rows = 2
cols = 4
cell_m = 250.0
[base]
east_m = 0.0
north_m = 0.0
region = 1
[[goals]]
id = 1
region = 2
priority = "high"
[[goals]]
id = 2
region = 5
priority = "low"
[model]
preset = "paper"
[vehicle_defaults]
capacity_mah = 5000.0
voltage_nominal = 14.8
cells = 4
internal_resistance_ohm = 0.02
p_m_w = 280.0
p_p_w = 8.0
p_e_w = 7.0
cruise_speed_mps = 10.0
reserve = 0.2
altitude_m = 30.0
spacing_m = 50.0
[[vehicles]]
sysid = 1
[[vehicles]]
sysid = 7
"""


def _err(text: str) -> str:
    with pytest.raises(MissionError) as exc:
        parse_mission(text, "m.toml")
    msg = str(exc.value)
    assert "\n" not in msg
    return msg


def test_default_mission_is_the_paper_layout() -> None:
    m = default_mission()
    assert (m.k, m.q, m.z) == (3, 8, 2)
    assert (m.area.origin_lat, m.area.origin_lon) == (-35.363261, 149.165230)
    assert [g.region for g in m.goals] == [2, 5, 6]
    assert m.initial_priorities == (2, 2, 1)
    assert m.sysids == (1, 2)
    assert m.base.region == 1 and m.base.en == (0.0, 0.0)
    v = m.vehicle(2)
    assert v.index == 1
    assert (v.capacity_mah, v.voltage_nominal, v.cells, v.internal_resistance_ohm) == (5000.0, 14.8, 4, 0.02)
    assert (v.p_m_w, v.p_p_w, v.p_e_w, v.cruise_speed_mps, v.reserve) == (280.0, 8.0, 7.0, 10.0, 0.2)
    assert (v.altitude_m, v.spacing_m) == (30.0, 50.0)
    assert v.p_uav_w == 295.0 and v.capacity_as == 18000.0
    assert m.model.preset == "paper" and m.model.model_file is None
    assert m.link.heartbeat_timeout_s == 3.5
    assert m.faults.camera_compids == (100,)


def test_grid_numbering_row_major_from_south_west() -> None:
    m = default_mission()
    # region r -> row (r-1)//cols, col (r-1)%cols; east [col*250, (col+1)*250], north [row*250, ...]
    assert m.region(1).bbox == (0.0, 0.0, 250.0, 250.0)
    assert m.region(4).bbox == (750.0, 0.0, 1000.0, 250.0)
    assert m.region(5).bbox == (0.0, 250.0, 250.0, 500.0)
    assert m.region(6).bbox == (250.0, 250.0, 500.0, 500.0)
    assert m.region(8).bbox == (750.0, 250.0, 1000.0, 500.0)
    assert m.region_of(125.0, 125.0) == (1, True)
    assert m.region_of(260.0, 10.0) == (2, True)
    assert m.region_of(300.0, 300.0) == (6, True)
    assert m.region_of(999.0, 499.0) == (8, True)
    assert m.region_of(1000.0, 500.0) == (8, True)  # outer corner belongs to the last cell
    assert m.region_of(-50.0, 400.0) == (5, False)  # outside: nearest region
    assert m.region_of(2000.0, -300.0) == (4, False)


def test_explicit_polygons_in_metres_and_latlon() -> None:
    m0 = default_mission()
    lat1, lon1 = m0.frame.to_latlon(500.0, 0.0)
    lat2, lon2 = m0.frame.to_latlon(500.0, 300.0)
    lat3, lon3 = m0.frame.to_latlon(250.0, 300.0)
    text = BASE.replace(
        "[area.grid]\nrows = 2\ncols = 4\ncell_m = 250.0\n",
        "[[area.regions]]\nid = 2\n"
        f"latlon = [[{m0.frame.to_latlon(250.0, 0.0)[0]}, {m0.frame.to_latlon(250.0, 0.0)[1]}], "
        f"[{lat1}, {lon1}], [{lat2}, {lon2}], [{lat3}, {lon3}]]\n"
        "[[area.regions]]\nid = 1\npolygon = [[0, 0], [0, 250], [250, 250], [250, 0]]\n"
        "[[area.regions]]\nid = 3\npolygon = [[0, 250], [250, 250], [250, 500], [0, 500]]\n"
        "[[area.regions]]\nid = 4\npolygon = [[0, 500], [250, 500], [0, 700]]\n"
        "[[area.regions]]\nid = 5\npolygon = [[300, 400], [400, 400], [400, 500], [300, 500]]\n",
    )
    m = parse_mission(text, "poly.toml")
    assert m.area.grid is None and m.q == 5
    assert [r.id for r in m.area.regions] == [1, 2, 3, 4, 5]
    # clockwise input is stored counter-clockwise
    assert polygon_area(m.region(1).polygon) == pytest.approx(62500.0)
    assert set(m.region(1).polygon) == {(0.0, 0.0), (0.0, 250.0), (250.0, 250.0), (250.0, 0.0)}
    bb = m.region(2).bbox
    assert bb == pytest.approx((250.0, 0.0, 500.0, 300.0), abs=1e-6)
    assert m.region_of(300.0, 100.0) == (2, True)
    assert m.region_of(50.0, 600.0) == (4, True)
    assert m.region_of(350.0, 600.0) == (5, False)


def test_load_mission_file_and_relative_model_file(tmp_path: Path) -> None:
    text = BASE.replace('preset = "paper"', 'model_file = "models/m.toml"')
    p = tmp_path / "mission.toml"
    p.write_text(text)
    m = load_mission(p)
    assert m.model.model_file == tmp_path / "models" / "m.toml"
    assert m.source == str(p)
    assert m.vehicle(7).index == 1 and m.vehicle(7).name == "uav7"


def test_missing_file_and_bad_syntax(tmp_path: Path) -> None:
    with pytest.raises(MissionError, match=r"nope\.toml: cannot read"):
        load_mission(tmp_path / "nope.toml")
    with pytest.raises(MissionError, match=r"m\.toml: TOML syntax error"):
        parse_mission("[area\n", "m.toml")


@pytest.mark.parametrize(
    ("old", "new", "field", "why"),
    [
        ('priority = "high"', 'priority = "urgent"', "goals[0].priority", "must be one of none, low, high"),
        ("region = 2\n", "region = 9\n", "goals[0].region", "no such region"),
        ("id = 2\nregion = 5", "id = 3\nregion = 5", "goals", "goal ids must be exactly 1..k"),
        ("id = 2\nregion = 5", "id = 1\nregion = 5", "goals[1].id", "duplicate goal id"),
        ("sysid = 7", "sysid = 1", "vehicles[1].sysid", "duplicate sysid"),
        ("sysid = 7", "sysid = 256", "vehicles[1].sysid", "must be in 1..255"),
        ("sysid = 7", "sysid = 0", "vehicles[1].sysid", "must be in 1..255"),
        ("sysid = 7", 'sysid = "7"', "vehicles[1].sysid", "must be an integer"),
        ("capacity_mah = 5000.0", "capacity_mah = -1.0", "vehicle_defaults.capacity_mah", "must be > 0"),
        ("capacity_mah = 5000.0", "capacity_mah = 0", "vehicle_defaults.capacity_mah", "must be > 0"),
        ("capacity_mah = 5000.0", "capacity_mah = nan", "vehicle_defaults.capacity_mah", "must be finite"),
        ("reserve = 0.2", "reserve = 1.5", "vehicle_defaults.reserve", "must be <= 0.95"),
        ("cells = 4", "cells = 4.0", "vehicle_defaults.cells", "must be an integer"),
        ("cells = 4", "cells = 1", "vehicles[0].voltage_nominal", "not a lithium cell"),
        ("sysid = 7", "sysid = 7\ncolour = 3", "vehicles[1].colour", "unknown key"),
        ("sysid = 7", "sysid = 7\nspacing_m = true", "vehicles[1].spacing_m", "must be a number"),
        ("cell_m = 250.0", "cell_m = 0.0", "area.grid.cell_m", "must be > 0"),
        ("rows = 2", "rows = 0", "area.grid.rows", "must be in 1..100"),
        ("origin_lat = -35.363261", "origin_lat = -95.0", "area.origin_lat", "must be >= -89"),
        ("origin_lat = -35.363261\n", "", "area.origin_lat", "missing"),
        ("region = 1\n[[goals]]", "region = 3\n[[goals]]", "base.region", "lies in region 1"),
        ("east_m = 0.0\n", "east_m = 0.0\nlat = 1.0\n", "base", "give either east_m and north_m"),
        ('[model]\npreset = "paper"', "[model]", "model", "give exactly one of"),
        ('preset = "paper"', 'preset = "../x"', "model.preset", "must be a simple name"),
        ("[[vehicles]]\nsysid = 1\n[[vehicles]]\nsysid = 7\n", "", "vehicles", "missing"),
        ('name = "t"', 'name = "t"\nextra = 1', "extra", "unknown key"),
        ("[model]", "[link]\nheartbeat_timeout_s = 0\n[model]", "link.heartbeat_timeout_s", "must be > 0"),
        ("[model]", '[link]\nunavailable_states = ["NAPPING"]\n[model]', "link.unavailable_states[0]", "unknown"),
        ("[model]", '[faults]\ncontrol = { FOO = "stabilizable" }\n[model]', "faults.control.FOO", "unknown"),
        ("[model]", '[faults]\nsensors = { GPS = "broken" }\n[model]', "faults.sensors.GPS", "must be one of"),
        ("[model]", "[faults]\ncamera_compids = [0]\n[model]", "faults.camera_compids[0]", "1..255"),
        ("[model]", "[faults]\nmystery = 1\n[model]", "faults.mystery", "unknown key"),
        ('priority = "low"', 'priority = "low"\nrecur_after_s = 5.0', "goals[1].recur_after_s", "only allowed"),
    ],
)
def test_validation_errors_name_the_field(old: str, new: str, field: str, why: str) -> None:
    assert old in BASE, old
    msg = _err(BASE.replace(old, new, 1))
    assert msg.startswith(f"m.toml: {field}: "), msg
    assert why in msg, msg


def test_error_shows_the_value() -> None:
    msg = _err(BASE.replace("region = 2\n", "region = 42\n", 1))
    assert re.fullmatch(r"m\.toml: goals\[0\]\.region: no such region \(.*1\.\.8\) \(42\)", msg), msg


def test_polygon_errors() -> None:
    grid = "[area.grid]\nrows = 2\ncols = 4\ncell_m = 250.0\n"
    bowtie = "[[area.regions]]\nid = 1\npolygon = [[0, 0], [100, 100], [100, 0], [0, 100]]\n"
    msg = _err(BASE.replace(grid, bowtie).replace("region = 2\n", "region = 1\n").replace("region = 5", "region = 1"))
    assert "area.regions[0].polygon: polygon edges cross" in msg
    flat = "[[area.regions]]\nid = 1\npolygon = [[0, 0], [100, 0], [200, 0]]\n"
    msg = _err(BASE.replace(grid, flat))
    assert "area.regions[0].polygon: polygon has (nearly) zero area" in msg
    both = grid + "[[area.regions]]\nid = 1\npolygon = [[0, 0], [100, 0], [0, 100]]\n"
    assert "m.toml: area: give exactly one of" in _err(BASE.replace(grid, both))
    gap = "[[area.regions]]\nid = 2\npolygon = [[0, 0], [100, 0], [0, 100]]\n"
    assert "area.regions: region ids must be exactly 1..q" in _err(BASE.replace(grid, gap))


def test_recurring_goal_defaults() -> None:
    m = parse_mission(BASE.replace('priority = "low"', 'priority = "low"\nrecurring = true\nrecur_after_s = 60'))
    g = m.goal(2)
    assert g.recurring and g.recur_after_s == 60.0 and g.recur_priority == "low"
    assert not m.goal(1).recurring and m.goal(1).recur_after_s is None


def test_per_vehicle_override_and_faults_table() -> None:
    text = BASE.replace("sysid = 7", "sysid = 7\nreserve = 0.3\naltitude_m = 40")
    faults = '[faults]\ncontrol = { PROPULSION = "unstabilizable", YAW_POSITION = "ignore" }\n'
    text = text.replace("[model]", faults + "[model]")
    m = parse_mission(text)
    assert m.vehicle(7).reserve == 0.3 and m.vehicle(7).altitude_m == 40.0 and m.vehicle(1).reserve == 0.2
    ctl = dict(m.faults.control)
    assert ctl["PROPULSION"] == "unstabilizable" and "YAW_POSITION" not in ctl
    assert ctl["MOTOR_OUTPUTS"] == "unstabilizable"


def test_camera_declared_per_vehicle_and_streams_table() -> None:
    m = parse_mission(BASE, "m.toml")
    assert all(v.camera == 100 and not v.camera_declared for v in m.vehicles)  # today's files: unchanged
    assert dict(m.streams.rates)["GLOBAL_POSITION_INT"] == 4.0 and m.streams.request
    text = BASE.replace("[[vehicles]]\nsysid = 1\n", '[[vehicles]]\nsysid = 1\ncamera = "none"\n', 1)
    text = text.replace("[[vehicles]]\nsysid = 7\n", "[[vehicles]]\nsysid = 7\ncamera = 101\n", 1)
    text += "\n[streams]\nSYS_STATUS = 5.0\nEXTENDED_SYS_STATE = 0\nstale_after_s = 8.0\n"
    m2 = parse_mission(text, "m.toml")
    assert (m2.vehicles[0].camera, m2.vehicles[0].camera_declared) == (None, True)
    assert (m2.vehicles[1].camera, m2.vehicles[1].camera_declared) == (101, True)
    rates = dict(m2.streams.rates)
    assert rates["SYS_STATUS"] == 5.0 and "EXTENDED_SYS_STATE" not in rates and m2.streams.stale_after_s == 8.0


@pytest.mark.parametrize(
    ("add", "field", "why"),
    [
        ('camera = "nothing"', "vehicles[0].camera", 'must be "none" or a MAVLink camera compid'),
        ("camera = 0", "vehicles[0].camera", "compid 1..255"),
        ("[streams]\nFOO_BAR = 1.0", "streams.FOO_BAR", "unknown key"),
        ("[streams]\nSYS_STATUS = -1", "streams.SYS_STATUS", "must be >= 0"),
        ("[streams]\nstale_after_s = 0", "streams.stale_after_s", "must be > 0"),
    ],
)
def test_camera_and_streams_errors_name_the_field(add: str, field: str, why: str) -> None:
    if add.startswith("[streams]"):
        text = BASE + "\n" + add + "\n"
    else:
        text = BASE.replace("[[vehicles]]\nsysid = 1\n", f"[[vehicles]]\nsysid = 1\n{add}\n", 1)
    msg = _err(text)
    assert msg.startswith(f"m.toml: {field}: "), msg
    assert why in msg, msg
