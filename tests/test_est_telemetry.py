"""Telemetry parsers: sentinels, unit conversion, rejections as issues, and never raising (hypothesis)."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs_assign import telemetry as tm

U16 = 0xFFFF


def roundtrip(msg: Any, sysid: int = 3, compid: int = 1) -> Any:
    link = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return link.decode(bytearray(msg.pack(link)))


def battery(**kw: Any) -> Any:
    args = dict(
        id=0,
        battery_function=0,
        type=1,
        temperature=2512,
        voltages=[3950, 3940, 3960, 3950] + [U16] * 6,
        current_battery=1234,
        current_consumed=820,
        energy_consumed=4321,
        battery_remaining=83,
        time_remaining=600,
        charge_state=mav.MAV_BATTERY_CHARGE_STATE_OK,
        voltages_ext=[0, 0, 0, 0],
        mode=0,
        fault_bitmask=0,
    )
    args.update(kw)
    return mav.MAVLink_battery_status_message(**args)


def test_heartbeat_autopilot_and_camera() -> None:
    hb = mav.MAVLink_heartbeat_message(
        mav.MAV_TYPE_QUADROTOR,
        mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
        mav.MAV_MODE_FLAG_SAFETY_ARMED | mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        mav.COPTER_MODE_RTL,
        mav.MAV_STATE_ACTIVE,
        3,
    )
    r = tm.parse(roundtrip(hb))
    assert isinstance(r, tm.Heartbeat)
    assert (r.sysid, r.compid, r.kind, r.armed, r.mode, r.system_status) == (3, 1, "autopilot", True, "RTL", 4)
    assert r.issues == ()
    cam = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_CAMERA, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_CRITICAL, 3)
    c = tm.parse(roundtrip(cam, compid=mav.MAV_COMP_ID_CAMERA))
    assert (c.kind, c.compid, c.system_status, c.mode) == ("camera", 100, mav.MAV_STATE_CRITICAL, None)
    gcs = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    assert tm.parse(roundtrip(gcs, sysid=255, compid=190)).kind == "gcs"
    hb.base_mode = 0
    assert tm.parse_heartbeat(hb).armed is False
    assert tm.COPTER_MODES[mav.COPTER_MODE_AUTO] == "AUTO" and tm.COPTER_MODE_NUMBERS["LAND"] == 9


def test_sys_status_sentinels_and_units() -> None:
    s = mav.MAVLink_sys_status_message(0x3F, 0x3F, 0x1F, 250, 16240, 1520, 77, 0, 0, 0, 0, 0, 0, 1, 1, 0)
    r = tm.parse(roundtrip(s))
    assert isinstance(r, tm.SysStatus) and r.masks_valid
    assert (r.present, r.enabled, r.health) == (0x3F, 0x3F, 0x1F)
    assert (r.present_ext, r.enabled_ext, r.health_ext) == (1, 1, 0)
    assert r.voltage_v == pytest.approx(16.24) and r.current_a == pytest.approx(15.2) and r.remaining == 0.77
    unknown = mav.MAVLink_sys_status_message(1, 1, 1, 0, U16, -1, -1, 0, 0, 0, 0, 0, 0)
    u = tm.parse(roundtrip(unknown))
    assert (u.voltage_v, u.current_a, u.remaining) == (None, None, None) and u.issues == ()


def test_sys_status_without_extension_fields() -> None:
    obj = SimpleNamespace(
        onboard_control_sensors_present=1,
        onboard_control_sensors_enabled=1,
        onboard_control_sensors_health=1,
        voltage_battery=15000,
        current_battery=-250,  # charging
        battery_remaining=40,
    )
    r = tm.parse_sys_status(obj)
    assert r.present_ext == 0 and r.issues == () and r.current_a == -2.5 and r.sysid is None


def test_battery_status_cells_and_sentinels() -> None:
    r = tm.parse(roundtrip(battery()))
    assert isinstance(r, tm.BatteryStatus) and r.issues == ()
    assert r.voltage_v == pytest.approx(15.8) and len(r.cell_voltages_v) == 4
    assert r.current_a == pytest.approx(12.34) and r.consumed_mah == 820.0 and r.energy_j == 432100.0
    assert r.remaining == 0.83 and r.temperature_c == pytest.approx(25.12) and r.time_remaining_s == 600.0
    assert not r.charging
    # cells 11..14 in voltages_ext (0 = not present), total voltage in cell 0 when cells are unknown
    ext = tm.parse(roundtrip(battery(voltages=[4000] * 10, voltages_ext=[4000, 4000, 0, 0])))
    assert ext.voltage_v == pytest.approx(48.0) and len(ext.cell_voltages_v) == 12
    total = tm.parse(roundtrip(battery(voltages=[15800] + [U16] * 9)))
    assert total.voltage_v == pytest.approx(15.8)
    big = tm.parse(roundtrip(battery(voltages=[U16 - 1, 5000] + [U16] * 8)))
    assert big.voltage_v == pytest.approx(70.534)
    none = tm.parse(
        roundtrip(
            battery(
                voltages=[U16] * 10,
                current_battery=-1,
                current_consumed=-1,
                energy_consumed=-1,
                battery_remaining=-1,
                temperature=32767,
                time_remaining=0,
                charge_state=0,
            )
        )
    )
    assert none.issues == ()
    for f in ("voltage_v", "current_a", "consumed_mah", "energy_j", "remaining", "temperature_c", "time_remaining_s"):
        assert getattr(none, f) is None, f
    assert none.charge_state is None
    charging = tm.parse(roundtrip(battery(current_battery=-800, charge_state=mav.MAV_BATTERY_CHARGE_STATE_CHARGING)))
    assert charging.charging and charging.current_a == pytest.approx(-8.0)


def test_battery_status_rejections_are_issues() -> None:
    r = tm.parse(roundtrip(battery(battery_remaining=120, current_consumed=-50)))
    assert r.remaining is None and r.consumed_mah is None
    assert any(i.startswith("battery_remaining: out of range 0..100") for i in r.issues)
    assert any(i.startswith("current_consumed: negative") for i in r.issues)
    r2 = tm.parse_battery_status(SimpleNamespace(**{**vars(battery()), "battery_remaining": -7}))
    assert r2.remaining is None and len(r2.issues) == 1


def test_duck_typed_garbage() -> None:
    obj = SimpleNamespace(
        id=0,
        temperature=float("inf"),
        voltages=[3900.0, float("nan"), "x", U16],
        current_battery=float("nan"),
        current_consumed=1.5,
        energy_consumed=None,
        battery_remaining="50",
    )
    r = tm.parse_battery_status(obj)
    assert r.voltage_v == pytest.approx(3.9)
    assert r.current_a is None and r.consumed_mah is None and r.remaining is None and r.temperature_c is None
    assert len(r.issues) >= 6
    assert tm.parse_battery_status(SimpleNamespace(voltages=7)).voltage_v is None
    assert tm.parse(object()) is None
    assert tm.parse(SimpleNamespace(), "NOT_A_MESSAGE") is None


def test_global_position() -> None:
    gp = mav.MAVLink_global_position_int_message(123456, -353632610, 1491652300, 584000, 30500, 150, -70, 20, 9000)
    r = tm.parse(roundtrip(gp))
    assert isinstance(r, tm.GlobalPosition) and r.issues == ()
    assert (r.lat, r.lon) == (pytest.approx(-35.363261), pytest.approx(149.16523))
    assert (r.time_boot_s, r.alt_msl_m, r.relative_alt_m) == (123.456, 584.0, 30.5)
    assert (r.vn_mps, r.ve_mps, r.vd_mps, r.heading_deg) == (1.5, -0.7, 0.2, 90.0)
    nofix = tm.parse(roundtrip(mav.MAVLink_global_position_int_message(5, 0, 0, 0, 0, 0, 0, 0, U16)))
    assert (nofix.lat, nofix.lon, nofix.heading_deg) == (None, None, None) and nofix.issues == ()
    bad = tm.parse(roundtrip(mav.MAVLink_global_position_int_message(5, 950000000, 10, 0, 0, 0, 0, 0, 36000)))
    assert bad.lat is None and bad.lon is None and bad.heading_deg is None and len(bad.issues) == 2
    equator = tm.parse(roundtrip(mav.MAVLink_global_position_int_message(5, 0, 100000000, 0, 0, 0, 0, 0, 0)))
    assert (equator.lat, equator.lon) == (0.0, 10.0)


def test_extended_sys_state() -> None:
    r = tm.parse(roundtrip(mav.MAVLink_extended_sys_state_message(0, mav.MAV_LANDED_STATE_ON_GROUND)))
    assert r.on_ground is True
    r = tm.parse(roundtrip(mav.MAVLink_extended_sys_state_message(0, mav.MAV_LANDED_STATE_IN_AIR)))
    assert r.on_ground is False
    r = tm.parse(roundtrip(mav.MAVLink_extended_sys_state_message(0, mav.MAV_LANDED_STATE_UNDEFINED)))
    assert r.on_ground is None


# ----------------------------------------------------------------------------- properties

FIELDS = {
    "HEARTBEAT": ["type", "autopilot", "base_mode", "custom_mode", "system_status", "mavlink_version"],
    "SYS_STATUS": list(mav.MAVLink_sys_status_message.fieldnames),
    "BATTERY_STATUS": list(mav.MAVLink_battery_status_message.fieldnames),
    "GLOBAL_POSITION_INT": list(mav.MAVLink_global_position_int_message.fieldnames),
    "EXTENDED_SYS_STATE": ["vtol_state", "landed_state"],
}

scalar = st.one_of(
    st.integers(min_value=-(2**70), max_value=2**70),
    st.integers(min_value=-2, max_value=70000),
    st.sampled_from([-1, 0, 100, 101, -129, 0xFFFF, 0xFFFFFFFF, 2**31, 32767]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.none(),
    st.booleans(),
    st.text(max_size=3),
)
value = st.one_of(scalar, st.lists(scalar, max_size=14))


class Exploding:
    def __getattr__(self, name: str) -> Any:
        raise RuntimeError("boom")


def _check_reading(r: Any, name: str) -> None:
    assert (
        r is not None
        and type(r).__name__
        == {
            "HEARTBEAT": "Heartbeat",
            "SYS_STATUS": "SysStatus",
            "BATTERY_STATUS": "BatteryStatus",
            "GLOBAL_POSITION_INT": "GlobalPosition",
            "EXTENDED_SYS_STATE": "ExtendedSysState",
        }[name]
    )
    for f in dataclasses.fields(r):
        v = getattr(r, f.name)
        items = v if isinstance(v, tuple) and f.name != "issues" else (v,)
        for x in items:
            if isinstance(x, float):
                assert math.isfinite(x), (f.name, v)
    assert all(isinstance(i, str) for i in r.issues)
    rem = getattr(r, "remaining", None)
    assert rem is None or 0.0 <= rem <= 1.0
    lat = getattr(r, "lat", None)
    assert lat is None or -90.0 <= lat <= 90.0
    for mask in ("present", "enabled", "health", "present_ext", "enabled_ext", "health_ext"):
        m = getattr(r, mask, None)
        assert m is None or (isinstance(m, int) and 0 <= m <= 0xFFFFFFFF)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(sorted(FIELDS)), data=st.data())
def test_parsers_never_raise_and_never_return_nan(name: str, data: st.DataObject) -> None:
    fields = FIELDS[name]
    present = data.draw(st.lists(st.sampled_from(fields), unique=True, max_size=len(fields)))
    obj = SimpleNamespace(**{f: data.draw(value, label=f) for f in present})
    r = tm.parse(obj, name)
    _check_reading(r, name)


@settings(max_examples=60, deadline=None)
@given(
    remaining=st.integers(-128, 127),
    current=st.integers(-32768, 32767),
    consumed=st.integers(-(2**31), 2**31 - 1),
    cells=st.lists(st.integers(0, 0xFFFF), min_size=10, max_size=10),
    ext=st.lists(st.integers(0, 0xFFFF), min_size=4, max_size=4),
    charge=st.integers(0, 255),
)
def test_packed_battery_status_any_wire_value(
    remaining: int, current: int, consumed: int, cells: list[int], ext: list[int], charge: int
) -> None:
    msg = roundtrip(
        battery(
            battery_remaining=remaining,
            current_battery=current,
            current_consumed=consumed,
            voltages=cells,
            voltages_ext=ext,
            charge_state=charge,
        )
    )
    r = tm.parse(msg)
    _check_reading(r, "BATTERY_STATUS")
    if 0 <= remaining <= 100:
        assert r.remaining == remaining / 100
    elif remaining != -1:
        assert r.remaining is None and any(i.startswith("battery_remaining") for i in r.issues)
    if current == -1:
        assert r.current_a is None
    else:
        assert r.current_a == pytest.approx(current / 100)


@pytest.mark.parametrize("name", sorted(FIELDS))
def test_parsers_survive_exploding_objects(name: str) -> None:
    r = tm.parse(Exploding(), name)
    _check_reading(r, name)
    assert r.issues
