"""Mission upload/download/clear state machines against a scripted ArduPilot-like fake vehicle (pure, no sockets)."""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_assign.mavlink.link import mavlink
from gcs_assign.mavlink.mission_transfer import (
    MissionClear,
    MissionDownload,
    MissionItem,
    MissionUpload,
    mission_result_name,
    retry_of,
    waypoint_items,
)

GCS = (254, 191)
HOME = (47.397742, 8.545594, 488.0)


def _parser() -> Any:
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    return p


class Wire:
    """Packs a message with one side's identity and decodes it on the other, as a real link would."""

    def __init__(self, sysid: int, compid: int) -> None:
        self.packer = mavlink.MAVLink(None, sysid, compid)
        self.parser = _parser()

    def carry(self, msg: Any) -> Any:
        buf = msg.pack(self.packer)
        self.packer.seq = (self.packer.seq + 1) % 256
        out = self.parser.parse_buffer(buf)
        assert out and len(out) == 1 and out[0].get_type() == msg.get_type(), out
        return out[0]


class FakeVehicle:
    """Mission server modelled on ArduPilot's MissionItemProtocol (re-request after 1 s, 8 s upload timeout)."""

    def __init__(
        self,
        sysid: int = 1,
        compid: int = 1,
        *,
        legacy: bool = False,
        max_items: int = 700,
        rerequest_s: float = 1.0,
        upload_timeout_s: float = 8.0,
        silent: bool = False,
        mission: list[MissionItem] | None = None,
        rerequest_earlier_at: int | None = None,
        request_out_of_range_at: int | None = None,
    ) -> None:
        self.enc = mavlink.MAVLink(None, sysid, compid)
        self.legacy = legacy
        self.max_items = max_items
        self.rerequest_s = rerequest_s
        self.upload_timeout_s = upload_timeout_s
        self.silent = silent
        self.mission: list[MissionItem] = list(mission or [])
        self.rerequest_earlier_at = rerequest_earlier_at
        self.request_out_of_range_at = request_out_of_range_at
        self.receiving = False
        self.count = 0
        self.request_i = 0
        self.buffer: list[MissionItem] = []
        self.last_receive = 0.0
        self.last_request = 0.0
        self.received: list[tuple[str, Any]] = []
        self.acks_from_gcs: list[int] = []
        self.uploads_completed = 0

    def _ack(self, result: int) -> Any:
        return self.enc.mission_ack_encode(*GCS, result, 0)

    def _request(self, seq: int) -> Any:
        if self.legacy:
            return self.enc.mission_request_encode(*GCS, seq, 0)
        return self.enc.mission_request_int_encode(*GCS, seq, 0)

    def _send_request(self, seq: int, now: float) -> list[Any]:
        self.last_request = now
        return [self._request(seq)]

    def handle(self, msg: Any, now: float) -> list[Any]:
        t = msg.get_type()
        self.received.append((t, getattr(msg, "seq", None)))
        if self.silent:
            return []
        if t == "MISSION_COUNT":
            if msg.count > self.max_items:
                return [self._ack(mavlink.MAV_MISSION_NO_SPACE)]
            if msg.count == 0:
                self.mission = []
                return [self._ack(mavlink.MAV_MISSION_ACCEPTED)]
            self.receiving, self.count, self.request_i, self.buffer = True, msg.count, 0, []
            self.last_receive = now
            return self._send_request(0, now)
        if t == "MISSION_ITEM_INT":
            if not self.receiving:
                return [self._ack(mavlink.MAV_MISSION_ERROR)]
            if msg.seq != self.request_i:
                return [self._ack(mavlink.MAV_MISSION_INVALID_SEQUENCE)]
            item = MissionItem.from_msg(msg)
            if msg.seq < len(self.buffer):
                self.buffer[msg.seq] = item
            else:
                self.buffer.append(item)
            self.last_receive = now
            if self.request_out_of_range_at is not None and msg.seq == self.request_out_of_range_at:
                self.request_out_of_range_at = None
                return self._send_request(self.count + 5, now)
            if self.rerequest_earlier_at is not None and msg.seq == self.rerequest_earlier_at:
                self.rerequest_earlier_at = None
                self.request_i = msg.seq - 1
                return self._send_request(self.request_i, now)
            self.request_i += 1
            if self.request_i >= self.count:
                self.mission = list(self.buffer)
                self.receiving = False
                self.uploads_completed += 1
                return [self._ack(mavlink.MAV_MISSION_ACCEPTED)]
            return self._send_request(self.request_i, now)
        if t == "MISSION_REQUEST_LIST":
            if self.receiving:
                return [self._ack(mavlink.MAV_MISSION_DENIED)]
            return [self.enc.mission_count_encode(*GCS, len(self.mission), 0)]
        if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if self.receiving:
                return [self._ack(mavlink.MAV_MISSION_DENIED)]
            if msg.seq >= len(self.mission):
                return [self._ack(mavlink.MAV_MISSION_INVALID_SEQUENCE)]
            it = self.mission[msg.seq]
            if self.legacy:
                return [
                    self.enc.mission_item_encode(
                        *GCS,
                        msg.seq,
                        {5: 0, 6: 3}.get(it.frame, it.frame),
                        it.command,
                        int(msg.seq == 0),
                        it.autocontinue,
                        it.param1,
                        it.param2,
                        it.param3,
                        it.param4,
                        it.x / 1e7,
                        it.y / 1e7,
                        it.z,
                        0,
                    )
                ]
            return [
                self.enc.mission_item_int_encode(
                    *GCS,
                    msg.seq,
                    it.frame,
                    it.command,
                    int(msg.seq == 0),
                    it.autocontinue,
                    it.param1,
                    it.param2,
                    it.param3,
                    it.param4,
                    it.x,
                    it.y,
                    it.z,
                    0,
                )
            ]
        if t == "MISSION_CLEAR_ALL":
            self.mission = []
            return [self._ack(mavlink.MAV_MISSION_ACCEPTED)]
        if t == "MISSION_ACK":
            self.acks_from_gcs.append(msg.type)
            if msg.type == mavlink.MAV_MISSION_OPERATION_CANCELLED:
                self.receiving = False
        return []

    def tick(self, now: float) -> list[Any]:
        if self.silent or not self.receiving:
            return []
        if now - self.last_receive > self.upload_timeout_s:
            self.receiving = False
            return [self._ack(mavlink.MAV_MISSION_OPERATION_CANCELLED)]
        if now - self.last_request > self.rerequest_s:
            return self._send_request(self.request_i, now)
        return []


Drop = Callable[[Any], bool]


def never(_msg: Any) -> bool:
    return False


def drop_first(mtype: str, n: int) -> Drop:
    """Drop the first n messages of a type."""
    left = [n]

    def f(msg: Any) -> bool:
        if msg.get_type() == mtype and left[0] > 0:
            left[0] -= 1
            return True
        return False

    return f


def run(
    machine: Any,
    vehicle: FakeVehicle,
    *,
    t_end: float = 60.0,
    dt: float = 0.05,
    drop_up: Drop = never,
    drop_down: Drop = never,
    dup_up: Drop = never,
    dup_down: Drop = never,
    on_step: Callable[[float], list[Any]] | None = None,
) -> dict[str, Any]:
    """Zero-latency exchange between a station state machine and the fake vehicle on a simulated clock."""
    up_wire, down_wire = Wire(*GCS), Wire(vehicle.enc.srcSystem, vehicle.enc.srcComponent)
    sent_up: list[Any] = []
    now = 0.0
    up = list(machine.start(now))
    down: list[Any] = []
    while now <= t_end and not machine.finished:
        for _ in range(1000):
            if not up and not down:
                break
            while up:
                m = up.pop(0)
                sent_up.append(m)
                if drop_up(m):
                    continue
                for _copy in range(2 if dup_up(m) else 1):
                    down.extend(vehicle.handle(up_wire.carry(m), now))
            while down:
                m = down.pop(0)
                if drop_down(m):
                    continue
                for _copy in range(2 if dup_down(m) else 1):
                    up.extend(machine.on_message(down_wire.carry(m), now))
        now = round(now + dt, 6)
        up.extend(machine.tick(now))
        down.extend(vehicle.tick(now))
        if on_step is not None:
            up.extend(on_step(now))
    # let the vehicle see whatever the machine sent last (e.g. a cancel)
    for m in up:
        sent_up.append(m)
        if not drop_up(m):
            vehicle.handle(up_wire.carry(m), now)
    return {"now": now, "sent": sent_up, "types": [m.get_type() for m in sent_up]}


def sweep_items(n: int = 6) -> list[MissionItem]:
    wps = [(HOME[0] + 0.0001 * i, HOME[1] + 0.0002 * (i % 2)) for i in range(n)]
    return waypoint_items(HOME, wps, 30.0)


def upload(items: list[MissionItem], **kw: Any) -> MissionUpload:
    return MissionUpload(1, 1, items, gcs_sysid=GCS[0], gcs_compid=GCS[1], **kw)


# ------------------------------------------------------------------------------------------- upload


def test_upload_success_vehicle_holds_the_items():
    items = sweep_items()
    up, veh = upload(items), FakeVehicle()
    r = run(up, veh)
    assert up.state == "done", up.error
    assert up.result == "MAV_MISSION_ACCEPTED" and up.error is None and up.retries == 0
    assert veh.mission == items
    assert r["types"][0] == "MISSION_COUNT"
    assert r["types"].count("MISSION_ITEM_INT") == len(items)
    assert up.progress == 1.0


def test_upload_answers_legacy_mission_request_with_mission_item_int():
    items = sweep_items(3)
    up, veh = upload(items), FakeVehicle(legacy=True)
    r = run(up, veh)
    assert up.state == "done", up.error
    assert up.legacy_requests == len(items)
    assert "MISSION_ITEM" not in r["types"]  # per spec: answer MISSION_REQUEST with MISSION_ITEM_INT
    assert veh.mission == items


def test_upload_answers_rerequest_of_an_earlier_item():
    items = sweep_items(5)
    up, veh = upload(items), FakeVehicle(rerequest_earlier_at=3)
    r = run(up, veh)
    assert up.state == "done", up.error
    seqs = [m.seq for m in r["sent"] if m.get_type() == "MISSION_ITEM_INT"]
    assert seqs[:6] == [0, 1, 2, 3, 2, 3]
    assert veh.mission == items


def test_upload_lost_count_is_resent_then_succeeds():
    items = sweep_items(4)
    up, veh = upload(items), FakeVehicle()
    r = run(up, veh, drop_up=drop_first("MISSION_COUNT", 2))
    assert up.state == "done", up.error
    assert up.retries == 2
    assert r["types"].count("MISSION_COUNT") == 3
    assert veh.mission == items


def test_upload_lost_requests_are_recovered_by_vehicle_rerequest():
    items = sweep_items(4)
    up, veh = upload(items), FakeVehicle()
    run(up, veh, drop_down=drop_first("MISSION_REQUEST_INT", 3))
    assert up.state == "done", up.error
    assert veh.mission == items


def test_upload_lost_item_is_resent_by_station_when_vehicle_does_not_rerequest():
    items = sweep_items(4)
    up, veh = upload(items), FakeVehicle(rerequest_s=math.inf)
    run(up, veh, drop_up=drop_first("MISSION_ITEM_INT", 1))
    assert up.state == "done", up.error
    assert up.retries == 1
    assert veh.mission == items


def test_upload_lost_final_ack_restarts_the_transaction():
    items = sweep_items(3)
    up, veh = upload(items), FakeVehicle()
    r = run(up, veh, drop_down=drop_first("MISSION_ACK", 1))
    assert up.state == "done", up.error
    assert up.restarts == 1 and up.retries == 1
    assert r["types"].count("MISSION_COUNT") == 2
    assert veh.uploads_completed == 2 and veh.mission == items


def test_upload_error_for_duplicated_last_item_after_lost_ack_restarts():
    items = sweep_items(3)
    up, veh = upload(items), FakeVehicle()
    last = len(items) - 1
    once = [True]

    def dup_last(msg: Any) -> bool:
        if msg.get_type() == "MISSION_ITEM_INT" and msg.seq == last and once[0]:
            once[0] = False
            return True
        return False

    run(up, veh, dup_up=dup_last, drop_down=drop_first("MISSION_ACK", 1))
    assert up.state == "done", up.error
    assert up.restarts == 1 and veh.uploads_completed == 2 and veh.mission == items


def test_upload_ignores_requests_of_an_older_transaction():
    items = sweep_items(3)
    up = upload(items)
    up.start(0.0)
    veh_enc = mavlink.MAVLink(None, 1, 1)
    wire = Wire(1, 1)
    assert up.on_message(wire.carry(veh_enc.mission_request_int_encode(*GCS, 2, 0)), 0.1) == []
    assert up.ignored_requests == 1 and up.requested == set()
    out = up.on_message(wire.carry(veh_enc.mission_request_int_encode(*GCS, 0, 0)), 0.2)
    assert [m.seq for m in out] == [0] and up.requested == {0}


def test_upload_silent_vehicle_fails_after_five_retries():
    up, veh = upload(sweep_items(3)), FakeVehicle(silent=True)
    r = run(up, veh)
    assert up.state == "failed"
    assert up.result == "TIMEOUT"
    assert up.retries == 5
    # the abandoned upload ends with MISSION_ACK(OPERATION_CANCELLED): the vehicle leaves its receive state at once
    assert r["types"] == ["MISSION_COUNT"] * 6 + ["MISSION_ACK"]
    assert r["sent"][-1].type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert "MISSION_REQUEST" in up.error and "5 retries" in up.error
    assert up.finished_at == pytest.approx(6 * 1.5, abs=0.06)


def test_upload_error_ack_fails_with_the_result_name():
    up, veh = upload(sweep_items(5)), FakeVehicle(max_items=3)
    run(up, veh)
    assert up.state == "failed"
    assert up.result == "MAV_MISSION_NO_SPACE"
    assert up.error.startswith("MAV_MISSION_NO_SPACE")
    assert up.retries == 0


def test_upload_vehicle_cancel_after_its_timeout_is_reported():
    items = sweep_items(4)
    up, veh = upload(items), FakeVehicle()
    items_seen = [0]

    def drop_items_after_first(msg: Any) -> bool:
        if msg.get_type() == "MISSION_ITEM_INT":
            items_seen[0] += 1
            return items_seen[0] > 1
        return False

    run(up, veh, drop_up=drop_items_after_first)
    assert up.state == "failed"
    assert up.result in ("MAV_MISSION_OPERATION_CANCELLED", "PROTOCOL", "TIMEOUT")
    assert up.error


def test_upload_cancel_by_station_tells_the_vehicle():
    items = sweep_items(6)
    up, veh = upload(items), FakeVehicle()
    up_wire, down_wire = Wire(*GCS), Wire(1, 1)
    out = up.start(0.0)
    for _ in range(3):  # three request/item round trips, then the station cancels
        (req,) = veh.handle(up_wire.carry(out[0]), 0.0)
        out = up.on_message(down_wire.carry(req), 0.0)
        assert [m.get_type() for m in out] == ["MISSION_ITEM_INT"]
    cancel = up.cancel(0.1)
    assert up.state == "failed" and up.result == "CANCELLED" and "cancel" in up.error
    assert [m.get_type() for m in cancel] == ["MISSION_ACK"]
    veh.handle(up_wire.carry(cancel[0]), 0.1)
    assert veh.acks_from_gcs == [mavlink.MAV_MISSION_OPERATION_CANCELLED] and not veh.receiving
    late = down_wire.carry(veh.enc.mission_request_int_encode(*GCS, 3, 0))
    assert up.on_message(late, 1.0) == [] and up.tick(100.0) == [] and up.cancel(100.0) == []


def test_upload_out_of_range_request_cancels():
    items = sweep_items(3)
    up, veh = upload(items), FakeVehicle(request_out_of_range_at=1)
    run(up, veh)
    assert up.state == "failed" and up.result == "PROTOCOL"
    assert "requested item" in up.error
    assert mavlink.MAV_MISSION_OPERATION_CANCELLED in veh.acks_from_gcs


def test_upload_ignores_other_vehicles_other_gcs_and_invalid_sequence():
    items = sweep_items(2)
    up = upload(items)
    up.start(0.0)
    other_vehicle = Wire(2, 1).carry(mavlink.MAVLink(None, 2, 1).mission_request_int_encode(*GCS, 0, 0))
    assert up.on_message(other_vehicle, 0.1) == []
    for_qgc = Wire(1, 1).carry(mavlink.MAVLink(None, 1, 1).mission_request_int_encode(255, 190, 0, 0))
    assert up.on_message(for_qgc, 0.1) == []
    fence = Wire(1, 1).carry(mavlink.MAVLink(None, 1, 1).mission_request_int_encode(*GCS, 0, 1))
    assert up.on_message(fence, 0.1) == []
    bogus = Wire(1, 1).carry(mavlink.MAVLink(None, 1, 1).mission_ack_encode(*GCS, 13, 0))
    assert up.on_message(bogus, 0.1) == [] and up.state == "running"
    stale_ok = Wire(1, 1).carry(mavlink.MAVLink(None, 1, 1).mission_ack_encode(*GCS, 0, 0))
    assert up.on_message(stale_ok, 0.1) == [] and up.state == "running"  # nothing requested yet: stale
    assert up.requested == set()


def test_empty_upload_is_a_clear():
    up, veh = upload([]), FakeVehicle(mission=sweep_items(2))
    run(up, veh)
    assert up.state == "done" and veh.mission == []


def test_retry_of_makes_a_fresh_upload():
    up, veh = upload(sweep_items(2)), FakeVehicle(silent=True)
    run(up, veh)
    assert up.state == "failed"
    again = retry_of(up)
    assert again.state == "idle" and again.items == up.items and again.retries == 0
    run(again, FakeVehicle())
    assert again.state == "done"


def test_started_twice_raises():
    up = upload(sweep_items(1))
    up.start(0.0)
    with pytest.raises(RuntimeError):
        up.start(0.1)


def _lossy(rng: random.Random, p: float) -> Drop:
    return lambda _m: rng.random() < p


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    loss=st.floats(0.0, 0.5),
    dup=st.floats(0.0, 0.1),
    n=st.integers(0, 12),
    legacy=st.booleans(),
)
def test_upload_under_loss_is_never_half_done(seed: int, loss: float, dup: float, n: int, legacy: bool):
    rng = random.Random(seed)
    items = sweep_items(n)
    up, veh = upload(items), FakeVehicle(legacy=legacy)
    run(
        up,
        veh,
        t_end=600.0,
        drop_up=_lossy(rng, loss),
        drop_down=_lossy(rng, loss),
        dup_up=_lossy(rng, dup),
        dup_down=_lossy(rng, dup),
    )
    assert up.state in ("done", "failed"), "upload still running after 600 s"
    if up.state == "done":
        assert veh.mission == items
    else:
        assert up.error and up.result


def test_upload_twenty_percent_loss_mostly_succeeds():
    done = 0
    for seed in range(20):
        rng = random.Random(seed)
        items = sweep_items(10)
        up, veh = upload(items), FakeVehicle()
        run(
            up,
            veh,
            t_end=600.0,
            drop_up=_lossy(rng, 0.2),
            drop_down=_lossy(rng, 0.2),
            dup_up=_lossy(rng, 0.05),
            dup_down=_lossy(rng, 0.05),
        )
        assert up.finished
        if up.state == "done":
            assert veh.mission == items
            done += 1
    assert done >= 19, done


# ------------------------------------------------------------------------------------------- download


def download(**kw: Any) -> MissionDownload:
    return MissionDownload(1, 1, gcs_sysid=GCS[0], gcs_compid=GCS[1], **kw)


def test_download_success_and_ack():
    items = sweep_items(5)
    dl, veh = download(), FakeVehicle(mission=items)
    r = run(dl, veh)
    assert dl.state == "done", dl.error
    assert dl.items == items
    assert r["types"][0] == "MISSION_REQUEST_LIST" and r["types"][-1] == "MISSION_ACK"
    assert veh.acks_from_gcs == [mavlink.MAV_MISSION_ACCEPTED]


def test_download_legacy_mission_item_is_converted():
    items = sweep_items(3)
    dl, veh = download(), FakeVehicle(mission=items, legacy=True)
    run(dl, veh)
    assert dl.state == "done", dl.error
    assert dl.legacy_items == len(items)
    for got, want in zip(dl.items, items, strict=True):
        assert got.frame == want.frame and got.command == want.command
        assert abs(got.x - want.x) <= 20 and abs(got.y - want.y) <= 20  # float32 degrees lose ~1e-6 deg
        assert got.z == pytest.approx(want.z)


def test_download_lost_requests_are_retried():
    items = sweep_items(4)
    dl, veh = download(), FakeVehicle(mission=items)
    r = run(dl, veh, drop_up=drop_first("MISSION_REQUEST_INT", 3), drop_down=drop_first("MISSION_COUNT", 1))
    assert dl.state == "done", dl.error
    assert dl.retries == 4
    assert len(dl.items) == len(items)
    assert r["types"].count("MISSION_REQUEST_LIST") == 2


def test_download_silent_vehicle_fails_after_five_retries():
    dl, veh = download(), FakeVehicle(silent=True)
    r = run(dl, veh)
    assert dl.state == "failed" and dl.result == "TIMEOUT" and dl.retries == 5
    assert r["types"] == ["MISSION_REQUEST_LIST"] * 6
    assert "MISSION_COUNT" in dl.error


def test_download_items_stop_coming_fails_with_250ms_retries():
    dl, veh = download(), FakeVehicle(mission=sweep_items(3))
    r = run(dl, veh, drop_down=lambda m: m.get_type() == "MISSION_ITEM_INT")
    assert dl.state == "failed" and dl.result == "TIMEOUT"
    assert r["types"].count("MISSION_REQUEST_INT") == 6
    assert dl.finished_at - dl.started_at == pytest.approx(6 * 0.25, abs=0.1)


def test_download_error_ack_fails_with_name():
    veh = FakeVehicle(mission=sweep_items(2))
    veh.receiving = True  # an upload from someone else is in progress: ArduPilot answers DENIED
    veh.last_receive = veh.last_request = 1e9
    dl = download()
    run(dl, veh)
    assert dl.state == "failed" and dl.result == "MAV_MISSION_DENIED"


def test_download_empty_mission():
    dl, veh = download(), FakeVehicle(mission=[])
    run(dl, veh)
    assert dl.state == "done" and dl.items == [] and dl.count == 0
    assert veh.acks_from_gcs == [mavlink.MAV_MISSION_ACCEPTED]


def test_download_repeats_final_ack_when_last_item_comes_again():
    items = sweep_items(1)
    dl, veh = download(), FakeVehicle(mission=items)
    run(dl, veh)
    assert dl.state == "done"
    last = len(items) - 1
    again = Wire(1, 1).carry(veh.handle(Wire(*GCS).carry(dl.enc.mission_request_int_encode(1, 1, last, 0)), 0)[0])
    out = dl.on_message(again, 10.0)
    assert [m.get_type() for m in out] == ["MISSION_ACK"]


def test_upload_then_download_round_trip():
    items = sweep_items(8)
    veh = FakeVehicle()
    up = upload(items)
    run(up, veh)
    dl = download()
    run(dl, veh)
    assert [it.as_dict() | {"current": 0} for it in dl.items] == [it.as_dict() | {"current": 0} for it in items]


# ------------------------------------------------------------------------------------------- clear


def test_clear_success_and_silent():
    veh = FakeVehicle(mission=sweep_items(2))
    clr = MissionClear(1, 1, gcs_sysid=GCS[0], gcs_compid=GCS[1])
    run(clr, veh)
    assert clr.state == "done" and veh.mission == []
    clr2 = MissionClear(1, 1)
    r = run(clr2, FakeVehicle(silent=True))
    assert clr2.state == "failed" and clr2.retries == 5 and r["types"] == ["MISSION_CLEAR_ALL"] * 6


# ------------------------------------------------------------------------------------------- items


def test_waypoint_items_layout():
    wps = [(47.4, 8.5), (47.401, 8.501, 45.0)]
    items = waypoint_items(HOME, wps, 30.0)
    assert [it.command for it in items] == [
        mavlink.MAV_CMD_NAV_WAYPOINT,
        mavlink.MAV_CMD_NAV_TAKEOFF,
        mavlink.MAV_CMD_NAV_WAYPOINT,
        mavlink.MAV_CMD_NAV_WAYPOINT,
    ]
    home = items[0]
    assert home.frame == mavlink.MAV_FRAME_GLOBAL_INT and home.z == 488.0 and home.current == 1
    assert (home.x, home.y) == (473977420, 85455940)
    assert items[1].z == 30.0 and items[1].frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert (items[2].x, items[2].y, items[2].z) == (474000000, 85000000, 30.0)
    assert items[3].z == 45.0
    no_to = waypoint_items(HOME[:2], wps, 30.0, takeoff=False, rtl_at_end=True)
    assert [it.command for it in no_to] == [16, 16, 16, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH]
    assert no_to[0].z == 0.0


@pytest.mark.parametrize("bad", [(91.0, 0.0), (0.0, 181.0), (math.nan, 0.0)])
def test_waypoint_items_rejects_bad_coordinates(bad):
    with pytest.raises(ValueError):
        waypoint_items(HOME, [bad], 30.0)
    with pytest.raises(ValueError):
        waypoint_items(bad, [], 30.0)


def test_items_accept_dicts_and_result_names():
    up = MissionUpload(1, 1, [{"command": 16, "x": 1, "y": 2, "z": 3.0, "seq": 0, "target_system": 9}])
    assert up.items == [MissionItem(command=16, x=1, y=2, z=3.0)]
    assert mission_result_name(4) == "MAV_MISSION_NO_SPACE"
    assert mission_result_name(250) == "MAV_MISSION_RESULT_250"
