"""Exact lumping of variable domains in a factored MDP (a per-variable stochastic bisimulation).

Two values i, j of a state variable v are lumped into one block when, with every other variable's
values fixed, they are indistinguishable to value iteration:

  * every action's cost J(s, a) is the same at v = i and v = j;
  * every factor with v as a current (or next-state) parent gives the same distribution at i and j,
    after summing its own variable's probabilities over that variable's blocks;
  * v's own factor therefore sends i and j to each block of v with the same total probability.

This is the classic lumpability condition of a Markov chain (Kemeny and Snell), applied per action and
per variable of a factored MDP; the partition is found by refinement, from the one the costs induce
until nothing changes. If V_t is constant on blocks, so is V_{t+1} = T V_t, and from V_0 = 0 the
value iteration of the lumped MDP produces exactly the iterates of the original one on the lumped states:
same values, same residuals (eq. 11), same iterations, same greedy policy (eq. 12). Nothing here knows
the UAV problem: in the paper's level 1 it finds that the 18 fault indices act as four blocks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from policies.factored import Factor, FactoredMDP

TOL = 1e-12  # tolerance of "the same", per entry: relative above 1, absolute below (sums of probabilities
# may differ in the last bits)


@dataclass(frozen=True)
class Lumping:
    """The block of every value of every variable, one representative value per block, the lumped MDP."""

    blocks: tuple[np.ndarray, ...]  # blocks[v][value] -> block id (0-based, in order of first value)
    reps: tuple[np.ndarray, ...]  # reps[v][block] -> its smallest value
    mdp: FactoredMDP  # variable v has len(reps[v]) values

    @property
    def trivial(self) -> bool:
        """True when no two values were lumped (the lumped MDP is the original)."""
        return all(len(r) == len(b) for r, b in zip(self.reps, self.blocks, strict=True))

    def reduce(self, arr: np.ndarray) -> np.ndarray:
        """An array in broadcast form over the original variables, at the representative values."""
        out = np.asarray(arr)
        for v, r in enumerate(self.reps):
            if out.shape[v] > 1 and len(r) < len(self.blocks[v]):
                out = np.take(out, r, axis=v)
        return out

    def expand(self, arr: np.ndarray) -> np.ndarray:
        """An array in broadcast form over the lumped variables, spread back to every original value."""
        out = np.asarray(arr)
        for v, b in enumerate(self.blocks):
            if out.shape[v] > 1 and len(self.reps[v]) < len(b):
                out = np.take(out, b, axis=v)
        return out


def _indicator(part: np.ndarray) -> np.ndarray:
    """(values, blocks) 0/1 matrix of a partition."""
    ind = np.zeros((len(part), int(part.max()) + 1))
    ind[np.arange(len(part)), part] = 1.0
    return ind


def _by_blocks(table: np.ndarray, deterministic: bool, part: np.ndarray) -> np.ndarray:
    """A factor's table with its own variable's values replaced by their blocks: a map's values by block ids,
    a CPT's probabilities summed over each block."""
    return np.asarray(part[table], dtype=np.int64) if deterministic else table @ _indicator(part)


def _features(arr: np.ndarray, v: int) -> np.ndarray:
    """(values of v, features) matrix of an array's slices along axis v (unscaled: the tolerance is per entry)."""
    return np.moveaxis(np.asarray(arr, dtype=np.float64), v, 0).reshape(arr.shape[v], -1)


def _cost_features(mdp: FactoredMDP, v: int) -> list[np.ndarray]:
    """Cost slices along v. The common part and each action's part are compared separately: equal parts
    give equal J(s, a) = common + cost[a] (sufficient, and these arrays stay small in broadcast form)."""
    return [_features(c, v) for c in (mdp.cost_common, *mdp.cost) if c.shape[v] > 1]


def _factor_features(mdp: FactoredMDP, parts: list[np.ndarray], v: int) -> list[np.ndarray]:
    """Slices along v of every factor with v as a parent, its own variable aggregated over its blocks."""
    out = [parts[v].astype(np.float64)[:, None]]  # the current block: grouping only refines
    seen: set[tuple] = set()
    for facs in mdp.factors:
        for f in facs:
            keys = (*f.parents, *f.next_parents)
            ident = (id(f.table), f.var, keys)  # actions often share a factor's table: compare it once
            if v not in keys or ident in seen:
                continue
            seen.add(ident)
            t = _by_blocks(f.table, f.deterministic, parts[f.var]).astype(np.float64)
            out += [_features(t, ax) for ax, p in enumerate(keys) if p == v]
    return out


def _close(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal to TOL entry by entry, relative to the entries compared (absolute below 1)."""
    return bool(np.all(np.abs(a - b) <= TOL * np.maximum(1.0, np.maximum(np.abs(a), np.abs(b)))))


def _keys(feats: np.ndarray) -> list[bytes]:
    """A hash key per row: entries on a grid of 1e-9 below magnitude 1 and of 9 significant digits above
    (the decade is part of the key). Equal rows get equal keys and near-equal rows almost always do; only
    the TOL check merges anything."""
    big = np.abs(feats) > 1.0
    if not big.any():
        return [g.tobytes() for g in np.round(feats * 1e9).astype(np.int64)]
    decade = np.zeros(feats.shape)
    decade[big] = np.floor(np.log10(np.abs(feats[big])))
    grid = np.round(feats / (1e-9 * 10.0**decade)).astype(np.int64)
    return [g.tobytes() + d.tobytes() for g, d in zip(grid, decade, strict=True)]


def _group(features: list[np.ndarray], n: int) -> np.ndarray:
    """Partition of n values: value i joins the block of the first value that agrees with it to TOL in every
    feature (see _close). Only values with equal hash keys are compared; near-equal values whose keys differ
    (rounding at a cell boundary) stay apart: a finer partition, still exact."""
    feats = np.concatenate([m.reshape(n, -1) for m in features], axis=1)
    seen: dict[bytes, int] = {}
    cand = [seen.setdefault(key, len(seen)) for key in _keys(feats)]
    part = np.full(n, -1, dtype=np.int64)
    reps: list[int] = []
    for i in range(n):
        for b, r in enumerate(reps):
            if cand[r] == cand[i] and _close(feats[i], feats[r]):
                part[i] = b
                break
        else:
            part[i] = len(reps)
            reps.append(i)
    return part


def lump(mdp: FactoredMDP) -> Lumping:
    """The per-variable lumping of `mdp` (the coarsest, but for values a hash grid line keeps apart: see
    _group) and the lumped MDP (see the module docstring)."""
    m = len(mdp.sizes)
    # start from the partition the costs induce (compared once), then refine by the factors until stable
    parts = []
    for v, n in enumerate(mdp.sizes):
        costs = _cost_features(mdp, v)
        parts.append(_group(costs, n) if costs and n > 1 else np.zeros(n, dtype=np.int64))
    changed = True
    while changed:
        changed = False
        for v in range(m):
            if mdp.sizes[v] == 1:
                continue
            new = _group(_factor_features(mdp, parts, v), mdp.sizes[v])
            if new.max() != parts[v].max():  # refinement only (the old block is part of the signature)
                parts[v], changed = new, True
    reps = [np.array([int(np.flatnonzero(p == b)[0]) for b in range(int(p.max()) + 1)], dtype=np.intp) for p in parts]
    lumping = Lumping(tuple(parts), tuple(reps), mdp)
    if lumping.trivial:
        return lumping
    factors = tuple(tuple(_lump_factor(f, parts, reps) for f in facs) for facs in mdp.factors)
    reduced = FactoredMDP(
        names=mdp.names,
        sizes=tuple(len(r) for r in reps),
        actions=mdp.actions,
        factors=factors,
        cost=tuple(lumping.reduce(c) for c in mdp.cost),
        gamma=mdp.gamma,
        threshold=mdp.threshold,
        cost_common=lumping.reduce(mdp.cost_common),
    )
    return Lumping(tuple(parts), tuple(reps), reduced)


def _lump_factor(f: Factor, parts: list[np.ndarray], reps: list[np.ndarray]) -> Factor:
    """A factor of the lumped MDP: parents at their representatives, its own variable by blocks."""
    t = f.table
    for ax, p in enumerate((*f.parents, *f.next_parents)):
        if len(reps[p]) < len(parts[p]):
            t = np.take(t, reps[p], axis=ax)
    table = _by_blocks(t, f.deterministic, parts[f.var])
    return Factor(f.var, np.array(table, order="C"), f.parents, f.next_parents, f.name)  # keeps 0-d maps 0-d
