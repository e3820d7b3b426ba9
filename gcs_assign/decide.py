"""The decision core of the station (section 3.3): per-UAV level-1 states -> bids -> central state -> assignment.

Pure: no sockets, no clocks. The station calls `decide` whenever an input of the state changes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

DECISION_NAMES_TAIL = ("serv", "charge", "continue")
PREFERENCE_NAMES_TAIL = ("serv", "charge", "none")


class PolicyLookup(Protocol):
    """What the decision core needs from solved policies (see policies.artifacts.Policies)."""

    def uav_values(
        self, fault: int, range_flags: Sequence[int], goals: Sequence[int], location: int, commitment: int
    ) -> np.ndarray: ...

    def preference(self, values: np.ndarray, commitment: int, goals: Sequence[int] | None = None) -> int: ...

    def central_assignment(
        self,
        goals: Sequence[int],
        assignment: Sequence[int],
        faults: Sequence[int],
        preferences: Sequence[int],
        available: Sequence[bool],
        range_flags: Sequence[Sequence[int]] | None = None,
    ) -> tuple[int, ...]: ...


@dataclass(frozen=True)
class UavInput:
    """One UAV's level-1 state variables as the station estimates them (eq. 13)."""

    sysid: int
    fault: int  # 1..18
    range_flags: tuple[int, ...]  # k flags, eq. 8
    location: int  # region 1..q
    available: bool

    def as_dict(self) -> dict[str, Any]:
        """A JSON-friendly view, for logs."""
        return {
            "sysid": self.sysid,
            "fault": self.fault,
            "range": list(self.range_flags),
            "location": self.location,
            "available": self.available,
        }


@dataclass(frozen=True)
class Decision:
    """One decision epoch: its inputs, every UAV's bids and preference, and the chosen assignment."""

    epoch: int
    trigger: str
    goals: tuple[int, ...]
    previous: tuple[int, ...]
    uavs: tuple[UavInput, ...]
    bids: tuple[dict[str, float], ...]
    preferences: tuple[str, ...]
    assignment: tuple[int, ...]
    changed: tuple[bool, ...] = field(default=())

    def inputs(self) -> dict[str, Any]:
        """The decision's inputs as a JSON-friendly dict (logged with each decision)."""
        return {
            "goals": list(self.goals),
            "previous_assignment": list(self.previous),
            "uavs": [u.as_dict() for u in self.uavs],
            "preferences": list(self.preferences),
        }


def decision_names(k: int) -> list[str]:
    """Names of the level-1 decisions in eq. 14 order: goal1..goalk, serv, charge, continue."""
    return [f"goal{j}" for j in range(1, k + 1)] + list(DECISION_NAMES_TAIL)


def preference_names(k: int) -> list[str]:
    """Names of the preferences (Table 4): goal1..goalk, serv, charge, none."""
    return [f"goal{j}" for j in range(1, k + 1)] + list(PREFERENCE_NAMES_TAIL)


def commitment_of(assignment: Sequence[int], goals: Sequence[int], uav: int) -> int:
    """The commitment c of eq. 13: the goal the UAV is assigned to while that goal is still open, else 0."""
    j = int(assignment[uav])
    return j if j > 0 and goals[j - 1] > 0 else 0


def decide(
    policy: PolicyLookup,
    epoch: int,
    trigger: str,
    goals: Sequence[int],
    assignment: Sequence[int],
    uavs: Sequence[UavInput],
) -> Decision:
    """Run one decision epoch (Figure 4): bids for each UAV (eq. 18), then the central policy (eq. 12)."""
    k = len(goals)
    names = decision_names(k)
    pnames = preference_names(k)
    bids: list[dict[str, float]] = []
    prefs: list[int] = []
    for i, u in enumerate(uavs):
        c = commitment_of(assignment, goals, i)
        values = policy.uav_values(u.fault, u.range_flags, goals, u.location, c)
        bids.append({n: float(v) for n, v in zip(names, values, strict=True)})
        prefs.append(int(policy.preference(values, c, goals)))  # an achieved goal reads as none (Table 4)
    new = tuple(
        int(a)
        for a in policy.central_assignment(
            goals, assignment, [u.fault for u in uavs], prefs, [u.available for u in uavs],
            range_flags=[list(u.range_flags) for u in uavs],  # eq. 8: no UAV sent to a goal out of its range
        )
    )
    prev = tuple(int(a) for a in assignment)
    return Decision(
        epoch=epoch,
        trigger=trigger,
        goals=tuple(int(g) for g in goals),
        previous=prev,
        uavs=tuple(uavs),
        bids=tuple(bids),
        preferences=tuple(pnames[p] for p in prefs),
        assignment=new,
        changed=tuple(a != b for a, b in zip(new, prev, strict=True)),
    )


class CauseLimiter:
    """Bounds decisions per cause per window (a storm of flapping inputs cannot become a storm of decisions).

    A cause is one trigger ("uav1:range", "goal2:operator"); at most `per_cause` decisions per `window_s` may be
    caused by it and at most `total` by all causes together. A cause over its bound is held, not lost: it is
    admitted again once the window has room. `start` and `resume` are never held. Pure: the caller passes time."""

    def __init__(self, per_cause: int = 6, total: int = 30, window_s: float = 60.0) -> None:
        if per_cause < 1 or total < 1 or not window_s > 0:
            raise ValueError("per_cause >= 1, total >= 1 and window_s > 0 are required")
        self.per_cause, self.total, self.window_s = per_cause, total, window_s
        self._times: dict[str, list[float]] = {}
        self._all: list[float] = []
        self.held_count: dict[str, int] = {}  # causes held, since the start

    def _trim(self, ts: list[float], now: float) -> list[float]:
        cut = now - self.window_s
        i = 0
        while i < len(ts) and ts[i] <= cut:
            i += 1
        del ts[:i]
        return ts

    def admit(self, causes: Sequence[str], now: float) -> tuple[list[str], list[str]]:
        """Split causes into (admitted, held); admitted ones are counted as one decision at `now`."""
        allowed: list[str] = []
        held: list[str] = []
        room_total = len(self._trim(self._all, now)) < self.total
        for c in causes:
            ts = self._trim(self._times.setdefault(c, []), now)
            if c in ("start", "resume") or (room_total and len(ts) < self.per_cause):
                allowed.append(c)
            else:
                held.append(c)
                self.held_count[c] = self.held_count.get(c, 0) + 1
        if allowed:
            self._all.append(now)
            for c in allowed:
                self._times[c].append(now)
        return allowed, held
