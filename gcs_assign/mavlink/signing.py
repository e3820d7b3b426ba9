"""MAVLink 2 signing for the station: key loading, configuration, outgoing signing, our own incoming verification.

Incoming frames are verified here rather than by pymavlink's `check_signature`, which records a stream's timestamp
before it checks the signature (so one forged far-future frame locks the stream out). Here the signature is checked
first; only a frame that verifies may create or advance a (sysid, compid, link_id) stream. See docs/security.md.
"""

from __future__ import annotations

import collections
import hashlib
import hmac
import logging
import os
import stat
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import ardupilotmega as _mavlink

log = logging.getLogger(__name__)

KEY_LEN = 32
EPOCH_2015_UNIX_S = 1420070400  # 2015-01-01 00:00:00 UTC
TICKS_PER_S = 100_000  # the signing timestamp counts 10 us units
TIMESTAMP_MAX = (1 << 48) - 1
SIGNATURE_BLOCK_LEN = 13  # link id (1) + timestamp (6) + signature (6)
STX_V1, STX_V2 = 0xFE, 0xFD
HEADER_LEN_V2 = 10
IFLAG_SIGNED = 0x01

# verdicts of Verifier.check
SIGNED = "signed"  # signature good, timestamp fresh: the stream advanced
UNSIGNED = "unsigned"  # MAVLink 1, or MAVLink 2 without the signed flag
BAD_SIGNATURE = "bad_signature"  # signed flag set, signature does not verify with our key
REPLAY = "replay"  # signature good, timestamp not after the stream's last, or a new stream out of tolerance
MALFORMED = "malformed"  # not a whole MAVLink frame

# Verification.reason for REPLAY
REASON_OLD = "old"  # timestamp <= last accepted on that stream
REASON_BEHIND = "new_stream_behind"  # first timestamp of a stream too far behind our clock
REASON_AHEAD = "new_stream_ahead"  # first timestamp of a stream too far ahead of our clock


class SigningError(Exception):
    """A signing key could not be loaded or a signing setting is invalid (one line, names the file)."""


# --------------------------------------------------------------------------------------------- keys


def passphrase_key(passphrase: str) -> bytes:
    """The 32-byte key MAVProxy's `signing setup PASSPHRASE` derives: SHA-256 of the passphrase bytes."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def key_fingerprint(key: bytes) -> str:
    """A short, domain-separated id of a key for logs and status (never the key itself)."""
    return hashlib.sha256(b"gcs-assign signing key id\x00" + key).hexdigest()[:8]


def key_file_warnings(path: str | os.PathLike[str]) -> list[str]:
    """Problems with a key file that do not stop it loading: group/world-accessible, ambiguous 32-byte text."""
    p = Path(path)
    out: list[str] = []
    try:
        st = p.stat()
        data = p.read_bytes()
    except OSError:
        return out
    if os.name == "posix" and st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        out.append(
            f"{p}: signing key file is accessible by group/others (mode {stat.S_IMODE(st.st_mode):04o}); "
            f"run chmod 600 {p}"
        )
    if len(data) == KEY_LEN and all(32 <= b < 127 for b in data):
        out.append(
            f"{p}: 32 printable bytes are used as a raw key, not as a passphrase; "
            "end the file with a newline to use it as a passphrase"
        )
    return out


def load_key(path: str | os.PathLike[str]) -> bytes:
    """Key from a file: exactly 32 bytes are the raw key; otherwise the stripped text is a MAVProxy passphrase."""
    p = Path(path)
    if str(path) == "":
        raise SigningError("signing key: no file given")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise SigningError(f"{p}: cannot read signing key: {exc.strerror or exc}") from exc
    for w in key_file_warnings(p):
        log.warning("%s", w)
    if len(data) == KEY_LEN:
        return data
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SigningError(
            f"{p}: signing key file is neither 32 raw bytes nor a UTF-8 passphrase ({len(data)} bytes)"
        ) from exc
    phrase = text.strip()
    if not phrase:
        raise SigningError(f"{p}: signing key file is empty")
    return passphrase_key(phrase)


@dataclass(frozen=True, slots=True)
class SigningConfig:
    """Station signing: the shared 32-byte key, whether unsigned frames are rejected, our link id, the new-stream
    timestamp tolerance in seconds."""

    key: bytes = field(repr=False)
    require: bool
    link_id: int = 0
    timestamp_tolerance_s: float = 60.0

    def __post_init__(self) -> None:
        if not isinstance(self.key, bytes | bytearray) or len(self.key) != KEY_LEN:
            raise SigningError(f"signing key must be {KEY_LEN} bytes")
        if not (isinstance(self.link_id, int) and 0 <= self.link_id <= 255):
            raise SigningError(f"signing link_id must be 0..255, got {self.link_id!r}")
        tol = self.timestamp_tolerance_s
        if not (isinstance(tol, int | float) and 0 < tol < 86400 * 365):
            raise SigningError(f"signing timestamp_tolerance_s must be > 0 s, got {tol!r}")

    @property
    def key_id(self) -> str:
        """key_fingerprint of the key."""
        return key_fingerprint(bytes(self.key))


# --------------------------------------------------------------------------------------------- wire format


def mavlink_timestamp(unix_s: float) -> int:
    """Signing timestamp (10 us units since 2015-01-01 UTC) for a Unix time, clamped to 0..2**48-1."""
    return min(TIMESTAMP_MAX, max(0, int((unix_s - EPOCH_2015_UNIX_S) * TICKS_PER_S)))


def unix_time(timestamp: int) -> float:
    """Unix seconds of a signing timestamp."""
    return EPOCH_2015_UNIX_S + timestamp / TICKS_PER_S


def _x25crc(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX, the MAVLink checksum."""
    for b in data:
        t = (b ^ crc) & 0xFF
        t = (t ^ (t << 4)) & 0xFF
        crc = ((crc >> 8) ^ (t << 8) ^ (t << 3) ^ (t >> 4)) & 0xFFFF
    return crc


def signature(key: bytes, signed_part: bytes) -> bytes:
    """48-bit signature: first 6 bytes of SHA-256(key + header + payload + crc + link_id + timestamp)."""
    return hashlib.sha256(bytes(key) + bytes(signed_part)).digest()[:6]


class SignatureBlock(NamedTuple):
    """The 13-byte trailer of a signed MAVLink 2 frame."""

    link_id: int
    timestamp: int
    signature: bytes


def signature_block(frame: bytes) -> SignatureBlock | None:
    """The trailer of a whole signed MAVLink 2 frame, or None if the frame is unsigned or not whole."""
    if len(frame) < HEADER_LEN_V2 + 2 + SIGNATURE_BLOCK_LEN or frame[0] != STX_V2 or not frame[2] & IFLAG_SIGNED:
        return None
    if len(frame) != HEADER_LEN_V2 + frame[1] + 2 + SIGNATURE_BLOCK_LEN:
        return None
    tail = frame[-SIGNATURE_BLOCK_LEN:]
    return SignatureBlock(tail[0], int.from_bytes(tail[1:7], "little"), bytes(tail[7:]))


def frame_ids(frame: bytes) -> tuple[int, int, int] | None:
    """(sysid, compid, msgid) of a MAVLink 1 or 2 frame's header, None if too short."""
    if len(frame) >= HEADER_LEN_V2 and frame[0] == STX_V2:
        return frame[5], frame[6], frame[7] | frame[8] << 8 | frame[9] << 16
    if len(frame) >= 6 and frame[0] == STX_V1:
        return frame[3], frame[4], frame[5]
    return None


def sign_frame(frame: bytes, key: bytes, link_id: int, timestamp: int) -> bytes:
    """Sign a whole MAVLink 2 frame (replacing any signature): set the flag, redo the CRC, append the block."""
    b = bytearray(frame)
    if len(b) < HEADER_LEN_V2 + 2 or b[0] != STX_V2:
        raise ValueError("only whole MAVLink 2 frames can be signed")
    end = HEADER_LEN_V2 + b[1]
    want = end + 2 + (SIGNATURE_BLOCK_LEN if b[2] & IFLAG_SIGNED else 0)
    if len(b) != want:
        raise ValueError(f"frame length {len(b)} does not match its header (expected {want})")
    msgid = b[7] | b[8] << 8 | b[9] << 16
    msgtype = _mavlink.mavlink_map.get(msgid)
    if msgtype is None:
        raise ValueError(f"unknown message id {msgid}: no CRC extra to re-checksum")
    del b[end + 2 :]
    b[2] |= IFLAG_SIGNED
    b[end : end + 2] = struct.pack("<H", _x25crc(bytes(b[1:end]) + bytes([msgtype.crc_extra])))
    b += bytes([link_id & 0xFF]) + (timestamp & TIMESTAMP_MAX).to_bytes(6, "little")
    b += signature(key, bytes(b))
    return bytes(b)


# --------------------------------------------------------------------------------------------- state


class Signer:
    """Signs outgoing frames with a strictly increasing timestamp: max(now, last + 1)."""

    def __init__(self, config: SigningConfig, clock: Callable[[], float] = time.time) -> None:
        self.config = config
        self.clock = clock
        self.last_timestamp = 0
        self.signed = 0

    def next_timestamp(self) -> int:
        """The timestamp for the next frame (and remember it)."""
        ts = max(mavlink_timestamp(self.clock()), self.last_timestamp + 1)
        self.last_timestamp = min(ts, TIMESTAMP_MAX)
        return self.last_timestamp

    def sign(self, frame: bytes) -> bytes:
        """One signed copy of a whole MAVLink 2 frame."""
        out = sign_frame(frame, self.config.key, self.config.link_id, self.next_timestamp())
        self.signed += 1
        return out


class Verification(NamedTuple):
    """Verifier.check's answer: a verdict (SIGNED, UNSIGNED, BAD_SIGNATURE, REPLAY, MALFORMED) and detail."""

    verdict: str
    reason: str = ""
    link_id: int | None = None
    timestamp: int | None = None
    offset_s: float | None = None  # frame timestamp minus our clock (new streams only)


StreamKey = tuple[int, int, int]
"""(sysid, compid, link_id): the unit of replay protection."""


class Verifier:
    """Checks incoming frames: signature first, then replay protection per (sysid, compid, link_id).

    A frame whose signature fails never touches the stream table. A stream's first frame must lie within
    timestamp_tolerance_s of our own clock (either side); later frames need a timestamp above the last accepted.
    """

    def __init__(self, config: SigningConfig, clock: Callable[[], float] = time.time, max_streams: int = 65536) -> None:
        self.config = config
        self.clock = clock
        self.max_streams = max_streams
        self.streams: collections.OrderedDict[StreamKey, int] = collections.OrderedDict()
        self.counts: dict[str, int] = dict.fromkeys(
            (SIGNED, UNSIGNED, BAD_SIGNATURE, MALFORMED, REASON_OLD, REASON_BEHIND, REASON_AHEAD, "evicted"), 0
        )

    def check(self, frame: bytes) -> Verification:
        """Verify one whole frame (raw bytes as received); advances the stream only on SIGNED."""
        head = frame[:1]
        if head == bytes([STX_V1]) or (head == bytes([STX_V2]) and len(frame) > 2 and not frame[2] & IFLAG_SIGNED):
            self.counts[UNSIGNED] += 1
            return Verification(UNSIGNED)
        block = signature_block(frame)
        ids = frame_ids(frame)
        if block is None or ids is None:
            self.counts[MALFORMED] += 1
            return Verification(MALFORMED, "not a whole signed MAVLink 2 frame")
        if not hmac.compare_digest(signature(self.config.key, frame[:-6]), block.signature):
            self.counts[BAD_SIGNATURE] += 1
            return Verification(BAD_SIGNATURE, "signature does not match our key", block.link_id, block.timestamp)
        key = (ids[0], ids[1], block.link_id)
        last = self.streams.get(key)
        ts = block.timestamp
        if last is not None:
            if ts <= last:
                self.counts[REASON_OLD] += 1
                return Verification(REPLAY, REASON_OLD, block.link_id, ts)
            self.streams[key] = ts
            self.streams.move_to_end(key)
        else:
            offset = (ts - mavlink_timestamp(self.clock())) / TICKS_PER_S
            if abs(offset) > self.config.timestamp_tolerance_s:
                reason = REASON_AHEAD if offset > 0 else REASON_BEHIND
                self.counts[reason] += 1
                return Verification(REPLAY, reason, block.link_id, ts, offset)
            self.streams[key] = ts
            while len(self.streams) > self.max_streams:
                self.streams.popitem(last=False)
                self.counts["evicted"] += 1
        self.counts[SIGNED] += 1
        return Verification(SIGNED, "", block.link_id, ts)

    def forget(self, sysid: int | None = None) -> int:
        """Drop the streams of one sysid (or all); their next frame is a new stream again. Returns how many."""
        keys = [k for k in self.streams if sysid is None or k[0] == sysid]
        for k in keys:
            del self.streams[k]
        return len(keys)

    def stats(self) -> dict[str, int]:
        """Counts by verdict and replay reason, plus the number of streams tracked."""
        return {**self.counts, "streams": len(self.streams)}
