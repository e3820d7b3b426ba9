"""MAVLink 2 signing on the mock vehicles, the way ArduPilot behaves once a signing key is set up.

* Keys: `load_key(path)`: a file of exactly 32 bytes is the raw key; anything else is a text passphrase (stripped)
  hashed with SHA-256, as MAVProxy's `signing setup PASSPHRASE` does.
* Outgoing: every frame of both components (autopilot and camera) on every link is signed with pymavlink's own
  signing (`MAVLink.signing`), link id = the output's index. The timestamp (10 us units since 2015-01-01 UTC) comes
  from the real clock: max(now, last + 1), never decreasing, raised to the timestamp of any accepted incoming signed
  frame (the MAVLink guide's rule). It does not only count +1 per frame, so it never falls behind real time.
* Incoming: our own check, not pymavlink's `check_signature` (which stores a stream's timestamp before it compares
  the signature, so one forged far-future frame locks a stream out). The signature is checked first; only a frame
  that verifies may create or advance a (sysid, compid, link_id) stream. Unsigned frames are rejected when signing
  is required, except RADIO_STATUS and RADIO (SiK radios inject them unsigned; ArduPilot accepts them too).

Every rejection is counted: `unsigned`, `bad_signature`, `replay`. Independent of gcs_assign: the wire format is
the MAVLink guide's (see docs/mavlink.md, "MAVLink 2 signing").
"""

from __future__ import annotations

import collections
import hashlib
import hmac
import logging
import os
import stat
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sitl_mock.mav import mavlink

log = logging.getLogger("sitl_mock")

KEY_LEN = 32
EPOCH_2015_UNIX_S = 1420070400  # 2015-01-01 00:00:00 UTC
TICKS_PER_S = 100_000  # 10 us units
TIMESTAMP_MAX = (1 << 48) - 1
SIGNATURE_BLOCK_LEN = 13  # link id (1) + timestamp (6) + signature (6)
MIN_SIGNED_FRAME_LEN = 10 + 2 + SIGNATURE_BLOCK_LEN  # header + crc + block (an empty payload cannot occur)
IFLAG_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
STX_V2 = mavlink.PROTOCOL_MARKER_V2
#: A new stream's first timestamp must lie within this of our own timestamp (either side).
NEW_STREAM_TOLERANCE_S = 60.0
#: Streams remembered per link (least recently used forgotten first).
MAX_STREAMS = 256
#: Messages ArduPilot accepts unsigned even with signing set up (injected by telemetry radios).
UNSIGNED_ALLOWED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_RADIO})

UNSIGNED = "unsigned"
BAD_SIGNATURE = "bad_signature"
REPLAY = "replay"
REJECT_KINDS = (UNSIGNED, BAD_SIGNATURE, REPLAY)
#: Replay reasons (a breakdown of `replay`).
REPLAY_REASONS = ("replay_old", "replay_new_stream_behind", "replay_new_stream_ahead")
COUNTER_KEYS = ("signed_out", "accepted_signed", "accepted_unsigned", *REJECT_KINDS, *REPLAY_REASONS)


class SigningKeyError(ValueError):
    """A signing key file that cannot be used (one line naming the file)."""


# ------------------------------------------------------------------------------------------------ keys


def passphrase_key(passphrase: str) -> bytes:
    """MAVProxy's `signing setup PASSPHRASE` key: SHA-256 of the passphrase (UTF-8, the same bytes as ASCII)."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def key_id(key: bytes) -> str:
    """A short fingerprint to compare keys between machines (the station shows the same one); never the key."""
    return hashlib.sha256(b"gcs-assign signing key id\x00" + bytes(key)).hexdigest()[:8]


def key_file_warnings(path: str | os.PathLike[str]) -> list[str]:
    """Problems that do not stop a key file loading: readable by group/others, 32 printable bytes (a raw key)."""
    p = Path(path)
    try:
        st = p.stat()
        data = p.read_bytes()
    except OSError:
        return []
    out = []
    if os.name == "posix" and st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        out.append(f"{p}: signing key file is accessible by group/others; run chmod 600 {p}")
    if len(data) == KEY_LEN and all(32 <= b < 127 for b in data):
        out.append(f"{p}: 32 printable bytes are used as a raw key; end the file with a newline for a passphrase")
    return out


def load_key(path: str | os.PathLike[str]) -> bytes:
    """The key in a file: exactly 32 bytes are the raw key; otherwise the stripped UTF-8 text is a passphrase."""
    if str(path) == "":
        raise SigningKeyError("signing key: no file given")
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise SigningKeyError(f"{p}: cannot read signing key: {e.strerror or e}") from None
    if len(data) == KEY_LEN:
        return data
    try:
        phrase = data.decode("utf-8").strip()
    except UnicodeDecodeError:
        raise SigningKeyError(
            f"{p}: signing key file is neither 32 raw bytes nor a UTF-8 passphrase ({len(data)} bytes)"
        ) from None
    if not phrase:
        raise SigningKeyError(f"{p}: signing key file is empty")
    return passphrase_key(phrase)


def check_key(key: object) -> bytes:
    """`key` as bytes if it is a 32-byte key, else ValueError."""
    if not isinstance(key, bytes | bytearray) or len(key) != KEY_LEN:
        raise ValueError(f"signing key must be {KEY_LEN} bytes")
    return bytes(key)


# ------------------------------------------------------------------------------------------------ time


def mavlink_timestamp(unix_s: float) -> int:
    """Signing timestamp of a Unix time: 10 us units since 2015-01-01 UTC, clamped to 48 bits."""
    return min(TIMESTAMP_MAX, max(0, int((unix_s - EPOCH_2015_UNIX_S) * TICKS_PER_S)))


class SigningClock:
    """One vehicle's signing timestamp: max(real clock, last + 1) per frame; raised by accepted incoming frames.

    Kept near real time like ArduPilot (which sets it from GPS time), never decreasing even if the clock steps back.
    """

    def __init__(self, clock: Callable[[], float] = time.time) -> None:
        self.clock = clock
        self.last = 0

    def now(self) -> int:
        """Our current timestamp, without using one up."""
        return max(mavlink_timestamp(self.clock()), self.last)

    def next(self) -> int:
        """The timestamp for the next outgoing frame (strictly above every earlier one)."""
        self.last = min(TIMESTAMP_MAX, max(mavlink_timestamp(self.clock()), self.last + 1))
        return self.last

    def observe(self, timestamp: int) -> None:
        """An accepted incoming signed frame carried `timestamp`: never send below it."""
        if timestamp > self.last:
            self.last = min(timestamp, TIMESTAMP_MAX)


# ------------------------------------------------------------------------------------------------ links


class LinkSigning:
    """Signing on one output link of one vehicle: stamps its encoders, checks what arrives, counts."""

    def __init__(
        self,
        key: bytes,
        require: bool,
        link_id: int,
        clock: SigningClock,
        tolerance_s: float = NEW_STREAM_TOLERANCE_S,
        max_streams: int = MAX_STREAMS,
    ) -> None:
        self._key = check_key(key)
        self.require = require
        self.link_id = link_id & 0xFF
        self.clock = clock
        self.tolerance_ticks = int(tolerance_s * TICKS_PER_S)
        self.max_streams = max_streams
        self.streams: collections.OrderedDict[tuple[int, int, int], int] = collections.OrderedDict()
        self.counts: dict[str, int] = dict.fromkeys(COUNTER_KEYS, 0)

    def __repr__(self) -> str:
        return f"LinkSigning(link_id={self.link_id}, require={self.require}, key_id={key_id(self._key)})"

    def setup(self, enc: Any) -> None:
        """Make a pymavlink encoder sign everything it packs (the timestamp is set per frame by `stamp`)."""
        enc.signing.secret_key = self._key
        enc.signing.link_id = self.link_id
        enc.signing.sign_outgoing = True
        enc.signing.timestamp = self.clock.now()

    def stamp(self, enc: Any) -> None:
        """Set the encoder's timestamp for the frame about to be packed."""
        enc.signing.timestamp = self.clock.next()
        self.counts["signed_out"] += 1

    def check(self, msg: Any) -> str | None:
        """None to accept a decoded message, else the rejection kind (counted). Signature first, then replay."""
        buf = msg.get_msgbuf()
        signed = len(buf) > 2 and buf[0] == STX_V2 and bool(buf[2] & IFLAG_SIGNED)
        if not signed:
            if self.require and msg.get_msgId() not in UNSIGNED_ALLOWED:
                return self._reject(UNSIGNED)
            self.counts["accepted_unsigned"] += 1
            return None
        if len(buf) < MIN_SIGNED_FRAME_LEN:
            return self._reject(BAD_SIGNATURE)
        want = hashlib.sha256(self._key + bytes(buf[:-6])).digest()[:6]
        if not hmac.compare_digest(want, bytes(buf[-6:])):
            return self._reject(BAD_SIGNATURE)  # no state touched: a forgery cannot lock a stream out
        link_id = buf[-SIGNATURE_BLOCK_LEN]
        ts = int.from_bytes(bytes(buf[-12:-6]), "little")
        stream = (msg.get_srcSystem(), msg.get_srcComponent(), link_id)
        last = self.streams.get(stream)
        if last is not None:
            if ts <= last:
                return self._reject(REPLAY, "replay_old")
            self.streams.move_to_end(stream)
        else:
            offset = ts - self.clock.now()
            if offset < -self.tolerance_ticks:
                return self._reject(REPLAY, "replay_new_stream_behind")
            if offset > self.tolerance_ticks:
                return self._reject(REPLAY, "replay_new_stream_ahead")
        self.streams[stream] = ts
        while len(self.streams) > self.max_streams:
            self.streams.popitem(last=False)
        self.clock.observe(ts)
        self.counts["accepted_signed"] += 1
        return None

    def _reject(self, kind: str, reason: str | None = None) -> str:
        self.counts[kind] += 1
        if reason is not None:
            self.counts[reason] += 1
        return kind


class VehicleSigning:
    """One vehicle's signing: the shared key, whether unsigned frames are refused, its clock and its links."""

    def __init__(self, key: bytes, require: bool = False, clock: Callable[[], float] = time.time) -> None:
        self._key = check_key(key)
        self.require = bool(require)
        self.clock = SigningClock(clock)
        self.links: list[LinkSigning] = []

    def __repr__(self) -> str:
        return f"VehicleSigning(require={self.require}, key_id={self.key_id}, links={len(self.links)})"

    @property
    def key_id(self) -> str:
        """The key's fingerprint."""
        return key_id(self._key)

    def link(self, link_id: int) -> LinkSigning:
        """Signing state for one more output link (link_id = the output's index)."""
        ls = LinkSigning(self._key, self.require, link_id, self.clock)
        self.links.append(ls)
        return ls

    def counts(self) -> dict[str, int]:
        """Counters summed over the vehicle's links."""
        out = dict.fromkeys(COUNTER_KEYS, 0)
        for ls in self.links:
            for k, v in ls.counts.items():
                out[k] += v
        return out

    def rejected(self) -> dict[str, int]:
        """Rejections by kind: unsigned, bad_signature, replay."""
        c = self.counts()
        return {k: c[k] for k in REJECT_KINDS}
