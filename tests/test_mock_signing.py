"""MAVLink 2 signing on the mock vehicles: keys, signed output of both components, timestamps near real time,
require / bad signature / replay rejection with counters, the far-future forgery guard, CLI and scenario.

The other side of every wire check is independent of sitl_mock: plain pymavlink (its own signing), and the
station's verifier (gcs_assign.mavlink.signing) for interoperability.
"""

from __future__ import annotations

import hashlib
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from test_mock_support import ARDUPILOT_OLD, Gcs

from gcs_assign.mavlink import signing as station_signing
from sitl_mock import Fleet
from sitl_mock.cli import _status_line, main
from sitl_mock.scenario import ScenarioError, load_scenario
from sitl_mock.signing import (
    EPOCH_2015_UNIX_S,
    TICKS_PER_S,
    LinkSigning,
    SigningClock,
    SigningKeyError,
    VehicleSigning,
    key_file_warnings,
    key_id,
    load_key,
    mavlink_timestamp,
    passphrase_key,
)

M = mavlink
KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM


def now_ts() -> int:
    """The signing timestamp of the real clock now."""
    return int((time.time() - EPOCH_2015_UNIX_S) * TICKS_PER_S)


# ------------------------------------------------------------------------------------------------ keys


def test_raw_key_and_passphrase_files(tmp_path: Path) -> None:
    raw = tmp_path / "raw.key"
    raw.write_bytes(bytes(range(100, 132)))
    assert load_key(raw) == bytes(range(100, 132))
    phrase = tmp_path / "phrase.key"
    phrase.write_text("  correct-horse \n")
    assert load_key(phrase) == hashlib.sha256(b"correct-horse").digest() == passphrase_key("correct-horse")
    # the same key as MAVProxy's `signing setup correct-horse` and as the station reads from the same files
    assert load_key(phrase) == station_signing.load_key(phrase)
    assert load_key(raw) == station_signing.load_key(raw)
    assert key_id(KEY) == station_signing.key_fingerprint(KEY)  # operators compare the same id on both sides


@pytest.mark.parametrize(
    ("content", "message"),
    [(b"", "empty"), (b" \n\t\n", "empty"), (b"\xff\xfe\x00" * 5, "neither 32 raw bytes nor")],
)
def test_bad_key_files(tmp_path: Path, content: bytes, message: str) -> None:
    p = tmp_path / "bad.key"
    p.write_bytes(content)
    with pytest.raises(SigningKeyError, match=message) as e:
        load_key(p)
    assert str(p) in str(e.value) and "\n" not in str(e.value)


def test_missing_key_file_and_directory(tmp_path: Path) -> None:
    with pytest.raises(SigningKeyError, match="cannot read signing key"):
        load_key(tmp_path / "nope.key")
    with pytest.raises(SigningKeyError, match="cannot read"):
        load_key(tmp_path)
    with pytest.raises(SigningKeyError, match="no file"):
        load_key("")


def test_key_file_warnings(tmp_path: Path) -> None:
    p = tmp_path / "k"
    p.write_bytes(b"A" * 32)
    p.chmod(0o644)
    w = key_file_warnings(p)
    assert any("chmod 600" in x for x in w) and any("raw key" in x for x in w)
    p.write_text("passphrase\n")
    p.chmod(0o600)
    assert key_file_warnings(p) == []


# ------------------------------------------------------------------------------------------------ clock


class FakeWall:
    """time.time() stand-in."""

    def __init__(self, t: float = 1.7e9) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def test_timestamp_units() -> None:
    assert mavlink_timestamp(EPOCH_2015_UNIX_S) == 0
    assert mavlink_timestamp(EPOCH_2015_UNIX_S + 1.5) == 150_000
    assert mavlink_timestamp(0) == 0
    assert mavlink_timestamp(1e12) == (1 << 48) - 1


def test_clock_follows_real_time_and_never_goes_back() -> None:
    wall = FakeWall()
    c = SigningClock(wall)
    t0 = mavlink_timestamp(wall.t)
    stamps = [c.next() for _ in range(1000)]  # 1000 frames within one clock instant
    assert stamps == list(range(t0, t0 + 1000))
    wall.t += 5.0  # five seconds later: back on the real clock, not 1000 ticks after start (pymavlink's way)
    assert c.next() == mavlink_timestamp(wall.t)
    wall.t -= 3600.0  # the wall clock steps back an hour: still strictly increasing
    before = c.last
    assert c.next() == before + 1 and c.now() == before + 1
    c.observe(before + 10 * TICKS_PER_S)  # an accepted incoming frame from a clock 10 s ahead
    assert c.next() == before + 10 * TICKS_PER_S + 1
    c.observe(5)  # older: ignored
    assert c.next() == before + 10 * TICKS_PER_S + 2


# ------------------------------------------------------------------------------------------------ verification


def frame(
    msg: Any,
    key: bytes | None = KEY,
    ts: int | None = None,
    link_id: int = 0,
    sysid: int = 255,
    compid: int = 190,
    mavlink1: bool = False,
) -> bytes:
    """Bytes of msg from (sysid, compid), signed by pymavlink itself with key/ts/link_id (unsigned if key None)."""
    enc = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        enc.signing.secret_key = key
        enc.signing.sign_outgoing = True
        enc.signing.link_id = link_id
        enc.signing.timestamp = now_ts() if ts is None else ts
    return msg.pack(enc, force_mavlink1=mavlink1)


def decode(data: bytes) -> Any:
    """One decoded message as the mock's parser sees it (no key set on the parser)."""
    parser = M.MAVLink(None)
    out = parser.parse_buffer(data)
    assert out and len(out) == 1 and out[0].get_type() != "BAD_DATA", out
    return out[0]


def heartbeat() -> Any:
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)


def link_signing(require: bool = True, wall: FakeWall | None = None) -> LinkSigning:
    return VehicleSigning(KEY, require, clock=wall or time.time).link(0)


def test_signed_accepted_then_replays_rejected() -> None:
    ls = link_signing()
    ts = now_ts()
    good = frame(heartbeat(), ts=ts)
    assert ls.check(decode(good)) is None
    assert ls.check(decode(good)) == "replay"  # the same frame again
    assert ls.check(decode(frame(heartbeat(), ts=ts - 1))) == "replay"  # older on the same stream
    assert ls.check(decode(frame(heartbeat(), ts=ts + 1))) is None
    assert ls.counts["accepted_signed"] == 2 and ls.counts["replay"] == 2 and ls.counts["replay_old"] == 2


def test_streams_are_per_sysid_compid_link_id() -> None:
    ls = link_signing()
    ts = now_ts()
    assert ls.check(decode(frame(heartbeat(), ts=ts))) is None
    assert ls.check(decode(frame(heartbeat(), ts=ts - 100, link_id=1))) is None  # another link of the GCS
    assert ls.check(decode(frame(heartbeat(), ts=ts - 100, compid=191))) is None  # another component
    assert ls.check(decode(frame(heartbeat(), ts=ts - 100, sysid=254))) is None  # another system
    assert len(ls.streams) == 4


def test_bad_signatures_rejected_without_touching_state() -> None:
    ls = link_signing()
    assert ls.check(decode(frame(heartbeat(), key=OTHER_KEY))) == "bad_signature"
    data = bytearray(frame(heartbeat()))
    data[-1] ^= 0x01
    assert ls.check(decode(bytes(data))) == "bad_signature"
    data = bytearray(frame(heartbeat()))
    data[-8] ^= 0x01  # the timestamp changed after signing
    assert ls.check(decode(bytes(data))) == "bad_signature"
    assert not ls.streams and ls.counts["bad_signature"] == 3 and ls.counts["accepted_signed"] == 0


def test_far_future_forgery_does_not_lock_out_the_stream() -> None:
    year_2100 = mavlink_timestamp(4102444800.0)
    forged = frame(heartbeat(), key=OTHER_KEY, ts=year_2100)  # no key needed to make this
    genuine = frame(heartbeat(), ts=now_ts())
    ls = link_signing()
    assert ls.check(decode(forged)) == "bad_signature"
    assert ls.check(decode(genuine)) is None  # the vehicle still hears its GCS
    assert ls.clock.now() < year_2100  # and did not adopt the forged time
    # plain pymavlink, used the usual way, is locked out by the same forgery (docs/security.md)
    p = M.MAVLink(None)
    p.signing.secret_key = KEY
    p.signing.timestamp = now_ts()
    p.robust_parsing = True
    assert p.parse_buffer(forged)[0].get_type() == "BAD_DATA"
    assert p.parse_buffer(genuine)[0].get_type() == "BAD_DATA"


def test_new_stream_must_be_near_our_clock() -> None:
    wall = FakeWall(time.time())
    ls = link_signing(wall=wall)
    t = mavlink_timestamp(wall.t)
    assert ls.check(decode(frame(heartbeat(), ts=t - 61 * TICKS_PER_S))) == "replay"
    assert ls.check(decode(frame(heartbeat(), ts=t + 61 * TICKS_PER_S, compid=191))) == "replay"
    assert ls.counts["replay_new_stream_behind"] == 1 and ls.counts["replay_new_stream_ahead"] == 1
    assert not ls.streams
    assert ls.check(decode(frame(heartbeat(), ts=t - 59 * TICKS_PER_S))) is None
    assert ls.check(decode(frame(heartbeat(), ts=t + 59 * TICKS_PER_S, compid=191))) is None
    # once a stream exists it may run ahead without bound (only a key holder can do that)
    assert ls.check(decode(frame(heartbeat(), ts=t + 3600 * TICKS_PER_S, compid=191))) is None
    assert ls.clock.next() > t + 3600 * TICKS_PER_S  # adopted: our next frame is after it


def test_unsigned_frames_under_require_and_not() -> None:
    radio = M.MAVLink_radio_status_message(200, 190, 80, 10, 0, 0, 0)
    cmd = M.MAVLink_command_long_message(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
    req = link_signing(require=True)
    assert req.check(decode(frame(cmd, key=None))) == "unsigned"
    assert req.check(decode(frame(cmd, key=None, mavlink1=True))) == "unsigned"
    assert req.check(decode(frame(radio, key=None, sysid=51, compid=68))) is None  # SiK radio: as ArduPilot
    assert req.counts["unsigned"] == 2 and req.counts["accepted_unsigned"] == 1
    opt = link_signing(require=False)
    assert opt.check(decode(frame(cmd, key=None))) is None
    assert opt.check(decode(frame(cmd, key=None, mavlink1=True))) is None
    assert opt.check(decode(frame(cmd, key=OTHER_KEY))) == "bad_signature"  # signed wrongly: never accepted
    assert opt.check(decode(frame(cmd))) is None


def test_stream_table_is_bounded() -> None:
    ls = VehicleSigning(KEY, True).link(0)
    ls.max_streams = 8
    ts = now_ts()
    for sysid in range(1, 21):
        assert ls.check(decode(frame(heartbeat(), ts=ts, sysid=sysid))) is None
    assert len(ls.streams) == 8 and (20, 190, 0) in ls.streams and (1, 190, 0) not in ls.streams


def test_reprs_hide_the_key() -> None:
    vs = VehicleSigning(KEY, True)
    ls = vs.link(3)
    for text in (repr(vs), repr(ls)):
        assert KEY.hex() not in text and str(KEY) not in text and key_id(KEY) in text


# ------------------------------------------------------------------------------------------------ a fleet on loopback


class SignedGcs(Gcs):
    """The test ground station, signing with pymavlink's own support (key None: unsigned)."""

    def __init__(self, key: bytes | None = KEY, link_id: int = 7) -> None:
        super().__init__()
        self.sign_with(key, link_id)

    def sign_with(self, key: bytes | None, link_id: int = 7) -> None:
        """Sign from now on with key (None: stop signing); the timestamp is the real clock."""
        s = self.mav.signing
        s.secret_key = key
        s.sign_outgoing = key is not None
        s.link_id = link_id
        s.timestamp = max(s.timestamp, now_ts())

    def send_raw(self, sysid: int, data: bytes) -> None:
        """Send bytes as they are (a replay)."""
        self.sock.sendto(data, self.addr[sysid])

    def packed(self, msg: Any) -> bytes:
        """msg packed (and signed) as send() would."""
        return msg.pack(self.mav)


@pytest.fixture
def gcs() -> Iterator[SignedGcs]:
    g = SignedGcs()
    yield g
    g.close()


def _arm_cmd(arm: int) -> Any:
    return M.MAVLink_command_long_message(1, 1, ARM, 0, arm, 0, 0, 0, 0, 0, 0)


def _acks_since(g: Gcs, mark: int, cmd: int) -> list[Any]:
    return [m for _, m in g.log[mark:] if m.get_type() == "COMMAND_ACK" and m.command == cmd]


@pytest.mark.integration
def test_fleet_signs_every_frame_of_both_components_on_every_link() -> None:
    a, b = Gcs(), Gcs()
    verifier = station_signing.Verifier(station_signing.SigningConfig(KEY, require=True))
    try:
        with Fleet(
            n=2, outs=[a.url, b.url], scenario="builtin:case1", speed=50.0, signing_key=KEY, **ARDUPILOT_OLD
        ) as fleet:
            a.discover([1, 2])
            b.discover([1, 2])
            a.pump(2.0)
            b.pump(0.2)
            t_end = now_ts()
            stats = fleet.stats()
        for link_id, g in enumerate((a, b)):
            last: dict[tuple[int, int], int] = {}
            comps = set()
            for _, m in g.log:
                buf = bytes(m.get_msgbuf())
                assert buf[0] == 0xFD and buf[2] & 0x01, m  # MAVLink 2, signed flag
                assert buf[-13] == link_id  # link id = the output's index
                assert hashlib.sha256(KEY + buf[:-6]).digest()[:6] == buf[-6:]
                assert verifier.check(buf).verdict == "signed"  # the station accepts it (also: no replays)
                ts = int.from_bytes(buf[-12:-6], "little")
                key = (m.get_srcSystem(), m.get_srcComponent())
                assert ts > last.get(key, -1)
                last[key] = ts
                comps.add(m.get_srcComponent())
            assert comps == {1, 100}  # autopilot and camera
            # after thousands of frames at speed 50 the timestamps are still on the real clock, not behind it
            assert len(g.log) > 500 or g is b
            assert abs(max(last.values()) - t_end) < 1 * TICKS_PER_S
        assert stats["signing"]["signed_out"] == stats["tx_packets"]
        assert stats["signing"]["key_id"] == key_id(KEY) and stats["signing"]["require"] is False
    finally:
        a.close()
        b.close()


@pytest.mark.integration
def test_pymavlink_with_the_key_accepts_the_mock(tmp_path: Path) -> None:
    port = Gcs().port  # a free port: Gcs binds and we close it at once
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=250, dialect="ardupilotmega")
    try:
        conn.setup_signing(KEY, sign_outgoing=True, allow_unsigned_callback=lambda *_: False)
        with Fleet(
            n=1, outs=[f"udpout:127.0.0.1:{port}"], signing_key=KEY, require_signing=True, **ARDUPILOT_OLD
        ) as fleet:
            hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
            assert hb is not None and hb._signed and hb.get_srcSystem() == 1
            conn.target_system, conn.target_component = 1, 1
            conn.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
            ver = conn.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=5)
            assert ver is not None and ver._signed
            assert conn.mav.signing.badsig_count == 0 and conn.mav.signing.reject_count == 0
            assert fleet.vehicle(1).signing_rejected == {"unsigned": 0, "bad_signature": 0, "replay": 0}
    finally:
        conn.close()


@pytest.mark.integration
def test_require_rejects_unsigned_bad_and_replayed_commands(gcs: SignedGcs) -> None:
    with Fleet(n=1, outs=[gcs.url], signing_key=KEY, require_signing=True, **ARDUPILOT_OLD) as fleet:
        v = fleet.vehicle(1)
        gcs.discover([1])
        # signed: obeyed, and the answer is signed
        arm_bytes = gcs.packed(_arm_cmd(1))
        mark = len(gcs.log)
        gcs.send_raw(1, arm_bytes)
        ack = gcs.expect("COMMAND_ACK", 1, since=mark, command=ARM)
        assert ack.result == M.MAV_RESULT_ACCEPTED and ack.get_msgbuf()[2] & 1 and v.armed
        assert gcs.command(1, ARM, 0).result == M.MAV_RESULT_ACCEPTED and not v.armed
        # the captured ARM frame replayed: refused, still disarmed
        mark = len(gcs.log)
        gcs.send_raw(1, arm_bytes)
        gcs.pump(0.4)
        assert not _acks_since(gcs, mark, ARM) and not v.armed
        # unsigned: refused
        gcs.sign_with(None)
        gcs.send(1, _arm_cmd(1))
        # signed with another key: refused
        gcs.sign_with(OTHER_KEY)
        gcs.send(1, _arm_cmd(1))
        gcs.pump(0.4)
        assert not _acks_since(gcs, mark, ARM) and not v.armed
        # an unsigned RADIO_STATUS (a SiK radio) is let through, as ArduPilot does
        gcs.sign_with(None)
        gcs.send(1, M.MAVLink_radio_status_message(200, 190, 80, 10, 0, 0, 0))
        gcs.pump(0.2)
        assert v.counters.get("RADIO_STATUS") == 1
        # the right key again: obeyed
        gcs.sign_with(KEY)
        assert gcs.command(1, ARM, 1).result == M.MAV_RESULT_ACCEPTED and v.armed
        assert v.signing_rejected == {"unsigned": 1, "bad_signature": 1, "replay": 1}
        sig = fleet.stats()["signing"]
        assert sig["rejected"] == {"unsigned": 1, "bad_signature": 1, "replay": 1}
        assert sig["per_vehicle"][1] == v.signing_rejected and sig["accepted_signed"] == 3
        assert fleet.stats()["rx_rejected"] == 3
        line = _status_line(fleet)
        assert "signing: in 3 rejected unsigned=1 bad_signature=1 replay=1" in line


@pytest.mark.integration
def test_without_require_unsigned_is_obeyed_but_bad_signatures_are_not(gcs: SignedGcs) -> None:
    with Fleet(n=1, outs=[gcs.url], signing_key=KEY, **ARDUPILOT_OLD) as fleet:
        v = fleet.vehicle(1)
        gcs.discover([1])
        gcs.sign_with(None)
        assert gcs.command(1, ARM, 1).result == M.MAV_RESULT_ACCEPTED and v.armed
        gcs.sign_with(OTHER_KEY)
        mark = len(gcs.log)
        gcs.send(1, _arm_cmd(0))
        gcs.pump(0.4)
        assert not _acks_since(gcs, mark, ARM) and v.armed
        assert v.signing_rejected["bad_signature"] == 1
        hb = gcs.expect("HEARTBEAT", 1)
        assert hb.get_msgbuf()[2] & 1  # still signs its own frames


@pytest.mark.integration
def test_vehicle_adopts_a_gcs_timestamp_ahead_of_its_clock(gcs: SignedGcs) -> None:
    with Fleet(n=1, outs=[gcs.url], signing_key=KEY, require_signing=True, **ARDUPILOT_OLD):
        gcs.discover([1])
        ahead = now_ts() + 30 * TICKS_PER_S  # a GCS clock 30 s fast: within the new-stream tolerance
        gcs.mav.signing.timestamp = ahead
        assert gcs.command(1, M.MAV_CMD_REQUEST_MESSAGE, 148).result == M.MAV_RESULT_ACCEPTED
        hb = gcs.expect("HEARTBEAT", 1)
        assert int.from_bytes(bytes(hb.get_msgbuf()[-12:-6]), "little") > ahead


def test_unsigned_fleet_unchanged() -> None:
    fleet = Fleet(n=1)
    assert fleet.signing_key_id is None and fleet.vehicle(1).signing is None
    assert fleet.vehicle(1).signing_rejected == {"unsigned": 0, "bad_signature": 0, "replay": 0}
    assert fleet.stats()["signing"]["enabled"] is False and "signing" not in _status_line(fleet)
    assert all(link.signing is None for link in fleet.links[1])


def test_fleet_signing_arguments() -> None:
    with pytest.raises(ValueError, match="32 bytes"):
        Fleet(n=1, signing_key=b"short")
    with pytest.raises(ValueError, match="needs a signing key"):
        Fleet(n=1, require_signing=True)
    f = Fleet(n=2, outs=["udpout:127.0.0.1:14550", "udpout:127.0.0.1:14560"], signing_key=KEY, **ARDUPILOT_OLD)
    assert [ls.signing.link_id for ls in f.links[2]] == [0, 1]
    assert f.vehicle(1).signing is not f.vehicle(2).signing
    assert f.links[1][0].signing.clock is f.links[1][1].signing.clock  # one clock per vehicle


# ------------------------------------------------------------------------------------------------ scenario and CLI


def test_scenario_signing_table(tmp_path: Path) -> None:
    (tmp_path / "keys").mkdir()
    (tmp_path / "keys" / "fleet.key").write_text("scenario-pass\n")
    p = tmp_path / "s.toml"
    p.write_text('extends = "case1"\n[signing]\nkey_file = "keys/fleet.key"\nrequire = true\n')
    sc = load_scenario(p)
    assert sc.signing_key_file == str(tmp_path / "keys" / "fleet.key") and sc.require_signing
    f = Fleet(n=1, scenario=sc)
    assert f.signing_key_id == key_id(passphrase_key("scenario-pass")) and f.require_signing
    f = Fleet(n=1, scenario=sc, signing_key=KEY)  # the argument (CLI --signing-key) wins over the file
    assert f.signing_key_id == key_id(KEY)


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ("[signing]\nkeyfile = 'x'\n", "unknown key"),
        ("[signing]\nrequire = 'yes'\n", "expected true/false"),
        ("[signing]\nkey_file = 3\n", "key_file"),
    ],
)
def test_scenario_signing_errors(tmp_path: Path, table: str, message: str) -> None:
    p = tmp_path / "s.toml"
    p.write_text(table)
    with pytest.raises(ScenarioError, match=message):
        load_scenario(p)


def test_scenario_require_without_key_and_missing_key_file(tmp_path: Path) -> None:
    p = tmp_path / "s.toml"
    p.write_text("[signing]\nrequire = true\n")
    with pytest.raises(ValueError, match="needs a signing key"):
        Fleet(n=1, scenario=p)
    p.write_text("[signing]\nkey_file = 'missing.key'\n")
    with pytest.raises(ScenarioError, match=r"signing\.key_file: .*missing\.key"):
        Fleet(n=1, scenario=p)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--require-signing", "--duration", "0"], "needs a signing key"),
        (["--signing-key", "/nonexistent/fleet.key", "--duration", "0"], "/nonexistent/fleet.key"),
    ],
)
def test_cli_signing_errors(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("sitl-mock: error:") and message in err and "\n" not in err


@pytest.mark.integration
def test_cli_signed_run_prints_key_id_and_counters(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    k = tmp_path / "fleet.key"
    k.write_bytes(KEY)
    k.chmod(0o600)
    g = Gcs()
    try:
        argv = ["--vehicles", "1", "--out", g.url, "--signing-key", str(k), "--require-signing"]
        assert main([*argv, "--duration", "0.6", "--status", "0.25"]) == 0
    finally:
        g.close()
    err = capsys.readouterr().err
    assert f"signing key {key_id(KEY)} (required)" in err
    assert "signing: in 0 rejected unsigned=0 bad_signature=0 replay=0" in err
    assert KEY.hex() not in err
