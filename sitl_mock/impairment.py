"""Seeded link impairment per vehicle and direction: loss, latency/jitter, duplication, reordering, corruption."""

from __future__ import annotations

import random
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any


@dataclass(frozen=True)
class ImpairmentParams:
    """Per-packet probabilities in percent, delays in wall-clock milliseconds."""

    loss_pct: float = 0.0
    latency_ms: float = 0.0
    jitter_ms: float = 0.0  # extra uniform delay in [0, jitter_ms]
    duplicate_pct: float = 0.0  # a second copy, 1..5 ms after the first
    reorder_pct: float = 0.0  # held back by reorder_ms so later packets overtake it
    reorder_ms: float = 30.0
    corrupt_pct: float = 0.0  # one random byte XOR-ed with a random non-zero value

    def __post_init__(self) -> None:
        for name in ("loss_pct", "duplicate_pct", "reorder_pct", "corrupt_pct"):
            v = getattr(self, name)
            if not 0.0 <= v <= 100.0:
                raise ValueError(f"{name} must be within 0..100, not {v}")
        for name in ("latency_ms", "jitter_ms", "reorder_ms"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be >= 0")

    @property
    def active(self) -> bool:
        """False when the link is perfect (the fast path skips the RNG)."""
        return any(
            (self.loss_pct, self.latency_ms, self.jitter_ms, self.duplicate_pct, self.reorder_pct, self.corrupt_pct)
        )

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], where: str = "impairment") -> ImpairmentParams:
        """Build from a TOML table, rejecting unknown keys."""
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {sorted(unknown)}; known: {sorted(known)}")
        return cls(**{k: float(v) for k, v in data.items()})


NO_IMPAIRMENT = ImpairmentParams()


class Impairment:
    """Applies ImpairmentParams to packets with its own seeded RNG (one per vehicle, direction and link)."""

    def __init__(self, params: ImpairmentParams, rng: random.Random) -> None:
        self.params = params
        self.rng = rng
        self.dropped = 0
        self.duplicated = 0
        self.corrupted = 0
        self.reordered = 0

    def apply(self, data: bytes) -> list[tuple[float, bytes]]:
        """The deliveries for one packet: a list of (delay_seconds, bytes); empty when lost."""
        p = self.params
        if not p.active:
            return [(0.0, data)]
        rng = self.rng
        if p.loss_pct and rng.random() * 100.0 < p.loss_pct:
            self.dropped += 1
            return []
        if p.corrupt_pct and data and rng.random() * 100.0 < p.corrupt_pct:
            buf = bytearray(data)
            buf[rng.randrange(len(buf))] ^= rng.randrange(1, 256)
            data = bytes(buf)
            self.corrupted += 1
        delay = p.latency_ms / 1000.0
        if p.jitter_ms:
            delay += rng.random() * p.jitter_ms / 1000.0
        if p.reorder_pct and rng.random() * 100.0 < p.reorder_pct:
            delay += p.reorder_ms / 1000.0
            self.reordered += 1
        out = [(delay, data)]
        if p.duplicate_pct and rng.random() * 100.0 < p.duplicate_pct:
            out.append((delay + 0.001 + rng.random() * 0.004, data))
            self.duplicated += 1
        return out
