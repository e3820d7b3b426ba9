"""State spaces of both levels as mixed-radix products of small named fields: the ONE place that encodes.

A state index is the C-order (last field fastest) mixed-radix number of the fields' 0-based digits, so
grouping adjacent fields into one solver variable leaves every index unchanged (used by level 2).

Level 1 (eq. 13): f 1..18, r_1..r_k 0/1, g_1..g_k 0..2, l 1..q, c 0..k.
Level 2 (eq. 19, docs/model.md): g_1..g_k 0..2, a_1..a_z 0..k, then per UAV i: d_i 0/1, f_i 1..18 (the
bids are derived from level 1, not enumerated).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from policies.config import N_FAULTS, Model


class StateError(ValueError):
    """A state field out of its range; the message names the field."""


@dataclass(frozen=True)
class Field:
    """One state field: values low..low+size-1."""

    name: str
    low: int
    size: int


class MixedRadix:
    """Mixed-radix encoding of named integer fields (C order: the last field varies fastest)."""

    def __init__(self, fields: Sequence[Field]) -> None:
        self.fields = tuple(fields)
        self.names = tuple(f.name for f in self.fields)
        self.sizes = tuple(f.size for f in self.fields)
        self.lows = np.array([f.low for f in self.fields], dtype=np.int64)
        self.size = int(np.prod(self.sizes, dtype=np.int64))
        strides = np.ones(len(self.sizes), dtype=np.int64)
        for i in range(len(self.sizes) - 2, -1, -1):
            strides[i] = strides[i + 1] * self.sizes[i + 1]
        self.strides = strides
        self._pos = {n: i for i, n in enumerate(self.names)}

    def index_of(self, name: str) -> int:
        """Position of a field."""
        return self._pos[name]

    def encode_digits(self, digits: np.ndarray) -> np.ndarray:
        """Flat index of 0-based digits, shape (..., m) -> (...)."""
        d = np.asarray(digits, dtype=np.int64)
        return d @ self.strides

    def digits(self, index: np.ndarray | int) -> np.ndarray:
        """0-based digits of flat indices, shape (...) -> (..., m)."""
        idx = np.asarray(index, dtype=np.int64)
        return (idx[..., None] // self.strides) % np.array(self.sizes, dtype=np.int64)

    def encode(self, values: Mapping[str, int | np.ndarray]) -> np.ndarray | int:
        """Flat index from field values (in their own ranges, e.g. f 1..18); vectorised; checks ranges."""
        total: np.ndarray | int = 0
        for f, stride in zip(self.fields, self.strides, strict=True):
            if f.name not in values:
                raise StateError(f"{f.name}: missing")
            v = np.asarray(values[f.name], dtype=np.int64)
            if np.any(v < f.low) or np.any(v >= f.low + f.size):
                raise StateError(f"{f.name}: {values[f.name]!r} is not in {f.low}..{f.low + f.size - 1}")
            total = total + (v - f.low) * stride
        return int(total) if np.ndim(total) == 0 else total

    def decode(self, index: np.ndarray | int) -> dict[str, np.ndarray | int]:
        """Field values (in their own ranges) of flat indices; vectorised."""
        idx = np.asarray(index, dtype=np.int64)
        if np.any(idx < 0) or np.any(idx >= self.size):
            raise StateError(f"state index {index!r} is not in 0..{self.size - 1}")
        d = self.digits(idx) + self.lows
        if d.ndim == 1:
            return {n: int(d[i]) for i, n in enumerate(self.names)}
        return {n: d[..., i] for i, n in enumerate(self.names)}

    def grouped_sizes(self, groups: Sequence[Sequence[str]]) -> tuple[int, ...]:
        """Sizes of solver variables made of adjacent fields (must cover all fields in order)."""
        flat = [n for g in groups for n in g]
        if tuple(flat) != self.names:
            raise ValueError("groups must list every field once, in order")
        return tuple(int(np.prod([self.sizes[self._pos[n]] for n in g])) for g in groups)


# ------------------------------------------------------------------------------------------- level 1


def uav_space(model: Model) -> MixedRadix:
    """Level-1 state space (eq. 13)."""
    k = model.k
    fields = [Field("f", 1, N_FAULTS)]
    fields += [Field(f"r{j + 1}", 0, 2) for j in range(k)]
    fields += [Field(f"g{j + 1}", 0, 3) for j in range(k)]
    fields += [Field("l", 1, model.q), Field("c", 0, k + 1)]
    return MixedRadix(fields)


def uav_decisions(model: Model) -> tuple[str, ...]:
    """Level-1 decisions in order (eq. 14): goal1..goalk, serv, charge, continue."""
    return (*model.goal_names(), "serv", "charge", "continue")


def preference_names(model: Model) -> tuple[str, ...]:
    """Preference values in order: goal1..goalk, serv, charge, none."""
    return (*model.goal_names(), "serv", "charge", "none")


def _check_int(name: str, v: object, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int | np.integer):
        raise StateError(f"{name}: {v!r} is not an integer")
    if not lo <= int(v) <= hi:
        raise StateError(f"{name}: {v!r} is not in {lo}..{hi}")
    return int(v)


def _check_seq(name: str, v: object, n: int) -> list[object]:
    if isinstance(v, str | bytes) or not isinstance(v, Sequence | np.ndarray):
        raise StateError(f"{name}: {v!r} is not a list of {n} values")
    items = list(v)  # type: ignore[arg-type]
    if len(items) != n:
        raise StateError(f"{name}: has {len(items)} values, expected {n}")
    return items


def uav_state_index(
    model: Model, fault: int, range_flags: Sequence[int], goals: Sequence[int], location: int, commitment: int
) -> int:
    """Level-1 state index of one situation (checks every field, naming it on error)."""
    k = model.k
    values: dict[str, int] = {"f": _check_int("fault", fault, 1, N_FAULTS)}
    for j, r in enumerate(_check_seq("range", range_flags, k)):
        values[f"r{j + 1}"] = _check_int(f"range[{j}]", r, 0, 1)
    for j, g in enumerate(_check_seq("goals", goals, k)):
        values[f"g{j + 1}"] = _check_int(f"goals[{j}]", g, 0, 2)
    values["l"] = _check_int("location", location, 1, model.q)
    values["c"] = _check_int("commitment", commitment, 0, k)
    return int(uav_space(model).encode(values))


# ------------------------------------------------------------------------------------------- level 2


def assignments(k: int, z: int) -> tuple[tuple[int, ...], ...]:
    """Level-2 decisions (eq. 20): every assignment with distinct non-zero goals, the x proper ones first
    in the paper's enumeration order (UAV 1's goal varying fastest: the tie order of section 4.2), then
    the idle assignment (0, ..., 0) last (docs/model.md)."""
    out = [
        tuple(reversed(b))
        for b in itertools.product(range(k + 1), repeat=z)
        if any(b) and len([g for g in b if g]) == len({g for g in b if g})
    ]
    return (*out, (0,) * z)


def central_space(model: Model, fault_values: int = N_FAULTS) -> MixedRadix:
    """Level-2 state space (eq. 19, docs/model.md section 4): G, A, per UAV d_i and f_i (1..18, or fault
    blocks 1..B when the central model is built on blocks); the bids are derived, not enumerated."""
    k, z = model.k, model.z
    fields = [Field(f"g{j + 1}", 0, 3) for j in range(k)]
    fields += [Field(f"a{i + 1}", 0, k + 1) for i in range(z)]
    for i in range(z):
        fields += [Field(f"d{i + 1}", 0, 2), Field(f"f{i + 1}", 1, fault_values)]
    return MixedRadix(fields)


def central_groups(model: Model) -> list[list[str]]:
    """Solver variables of level 2: each goal, the joint assignment, each UAV's (d, phi, p)."""
    k, z = model.k, model.z
    groups = [[f"g{j + 1}"] for j in range(k)]
    groups.append([f"a{i + 1}" for i in range(z)])
    groups += [[f"d{i + 1}", f"f{i + 1}"] for i in range(z)]
    return groups


def check_assignment(model: Model, assignment: Sequence[int], name: str = "assignment") -> tuple[int, ...]:
    """Validate an assignment tuple (length z, entries 0..k, distinct non-zero goals)."""
    items = _check_seq(name, assignment, model.z)
    vals = tuple(_check_int(f"{name}[{i}]", a, 0, model.k) for i, a in enumerate(items))
    nz = [a for a in vals if a]
    if len(nz) != len(set(nz)):
        raise StateError(f"{name}: {list(vals)} assigns a goal to two UAVs")
    return vals


def central_state_index(
    model: Model,
    goals: Sequence[int],
    assignment: Sequence[int],
    faults: Sequence[int],
    available: Sequence[bool],
) -> int:
    """Level-2 state index (eq. 19): goals 0..2, assignment, fault indices 1..18, availability booleans."""
    k, z = model.k, model.z
    values: dict[str, int] = {}
    for j, g in enumerate(_check_seq("goals", goals, k)):
        values[f"g{j + 1}"] = _check_int(f"goals[{j}]", g, 0, 2)
    for i, a in enumerate(check_assignment(model, assignment)):
        values[f"a{i + 1}"] = a
    fl = _check_seq("faults", faults, z)
    avail = _check_seq("available", available, z)
    for i in range(z):
        if not isinstance(avail[i], bool | np.bool_):
            raise StateError(f"available[{i}]: {avail[i]!r} is not a boolean")
        values[f"d{i + 1}"] = int(bool(avail[i]))
        values[f"f{i + 1}"] = _check_int(f"faults[{i}]", fl[i], 1, N_FAULTS)
    return int(central_space(model).encode(values))
