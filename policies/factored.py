"""A generic factored MDP description (a dynamic Bayesian network per action) and its explicit expansion.

State = product of variables X_0..X_{m-1} (sizes), flat index in C order (policies.spaces). For each
action, every next variable X_i' has exactly one Factor:
  * a CPT: `table[cur parents..., next parents..., x_i']` (float, rows sum to 1), or
  * a deterministic map: `table[cur parents..., next parents...] -> x_i'` (integer table).
Parents are current-state variables (`parents`) and, optionally, next-state variables defined by other
factors of the same action (`next_parents`, acyclic). Costs are arrays broadcastable to the state shape
(size 1 on the axes they do not depend on): J(s, a) = cost_common(s) + cost[a](s), to be minimised.

`explicit_matrices` expands the same factors forward (one row at a time, never through the solver) so the
explicit cross-checks test the solver's contractions rather than the model twice.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp

ROW_TOL = 1e-12


@dataclass(frozen=True)
class Factor:
    """One next-state variable's conditional distribution (CPT) or deterministic map, given its parents."""

    var: int
    table: np.ndarray
    parents: tuple[int, ...] = ()
    next_parents: tuple[int, ...] = ()
    name: str = ""

    @property
    def deterministic(self) -> bool:
        """True for an integer table (a map), False for a probability table."""
        return self.table.dtype.kind in "iu"

    @cached_property
    def max_nonzeros(self) -> int:
        """The largest number of possible next values in one row (1 for a map); planning asks often."""
        if self.deterministic:
            return 1
        return int(np.max(np.count_nonzero(self.table.reshape(-1, self.table.shape[-1]), axis=1)))

    @cached_property
    def as_map(self) -> np.ndarray:
        """The factor as an integer map: the table itself, or the one next value of each CPT row
        (meaningful when max_nonzeros is 1)."""
        return self.table if self.deterministic else np.argmax(self.table, axis=-1).astype(np.intp)


@dataclass
class FactoredMDP:
    """Variables, per-action factors and costs of a discounted MDP (minimise sum of gamma^t J)."""

    names: tuple[str, ...]
    sizes: tuple[int, ...]
    actions: tuple[str, ...]
    factors: tuple[tuple[Factor, ...], ...]
    cost: tuple[np.ndarray, ...]
    gamma: float
    threshold: float
    cost_common: np.ndarray = field(default_factory=lambda: np.zeros(()))

    def __post_init__(self) -> None:
        m = len(self.sizes)
        if len(self.names) != m:
            raise ValueError("names and sizes differ in length")
        if len(self.factors) != len(self.actions) or len(self.cost) != len(self.actions):
            raise ValueError("one factor list and one cost array per action are required")
        if self.cost_common.ndim == 0:
            self.cost_common = self.cost_common.reshape((1,) * m)
        for arr in (*self.cost, self.cost_common):
            if arr.ndim != m or any(s not in (1, n) for s, n in zip(arr.shape, self.sizes, strict=True)):
                raise ValueError(f"cost of shape {arr.shape} is not broadcastable to {self.sizes}")
            if not np.all(np.isfinite(arr)):
                raise ValueError("costs must be finite")
        for a, facs in enumerate(self.factors):
            seen = sorted(f.var for f in facs)
            if seen != list(range(m)):
                raise ValueError(f"action {self.actions[a]}: every variable needs exactly one factor")
            for f in facs:
                self._check_factor(a, f)
            self.topological_order(a)

    @property
    def n_states(self) -> int:
        """Number of states S."""
        return int(np.prod(self.sizes, dtype=np.int64))

    def _check_factor(self, a: int, f: Factor) -> None:
        where = f"action {self.actions[a]}, factor {f.name or self.names[f.var]}"
        pshape = tuple(self.sizes[p] for p in f.parents) + tuple(self.sizes[p] for p in f.next_parents)
        if f.var in f.next_parents:
            raise ValueError(f"{where}: a variable cannot be its own next parent")
        if len(set(f.parents)) != len(f.parents) or len(set(f.next_parents)) != len(f.next_parents):
            raise ValueError(f"{where}: a parent is listed twice")
        if not f.deterministic and not np.all(np.isfinite(f.table)):
            raise ValueError(f"{where}: CPT entries must be finite")
        if f.deterministic:
            if f.table.shape != pshape:
                raise ValueError(f"{where}: map shape {f.table.shape} != parents {pshape}")
            if f.table.size and (f.table.min() < 0 or f.table.max() >= self.sizes[f.var]):
                raise ValueError(f"{where}: map value out of range")
        else:
            if f.table.shape != (*pshape, self.sizes[f.var]):
                raise ValueError(f"{where}: CPT shape {f.table.shape} != {(*pshape, self.sizes[f.var])}")
            if np.any(f.table < 0) or np.max(np.abs(f.table.sum(axis=-1) - 1.0)) > ROW_TOL:
                raise ValueError(f"{where}: CPT rows must be probabilities summing to 1")

    def topological_order(self, a: int) -> list[Factor]:
        """Factors of action a ordered so that every next parent comes before its children."""
        facs = {f.var: f for f in self.factors[a]}
        order: list[Factor] = []
        state: dict[int, int] = {}

        def visit(v: int) -> None:
            if state.get(v) == 2:
                return
            if state.get(v) == 1:
                raise ValueError(f"action {self.actions[a]}: next-parent cycle through {self.names[v]}")
            state[v] = 1
            for p in facs[v].next_parents:
                visit(p)
            state[v] = 2
            order.append(facs[v])

        for v in range(len(self.sizes)):
            visit(v)
        return order

    def full_cost(self, a: int) -> np.ndarray:
        """J(., a) as a flat array of length S."""
        c = np.broadcast_to(self.cost_common + self.cost[a], self.sizes)
        return np.ascontiguousarray(c, dtype=np.float64).reshape(-1)

    def cost_matrix(self) -> np.ndarray:
        """J as an (S, A) array."""
        return np.stack([self.full_cost(a) for a in range(len(self.actions))], axis=1)

    def explicit_size(self) -> tuple[int, int]:
        """(S, an upper bound on the number of nonzeros of all P_a together) for export size checks."""
        total = 0
        for facs in self.factors:
            total += math.prod(f.max_nonzeros for f in facs)
        return self.n_states, self.n_states * total

    def distribution(self, a: int, states: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Forward expansion of P(. | s, a) for a batch of states: (row in batch, next flat index, prob)."""
        sizes = np.array(self.sizes, dtype=np.int64)
        strides = np.ones(len(sizes), dtype=np.int64)
        for i in range(len(sizes) - 2, -1, -1):
            strides[i] = strides[i + 1] * sizes[i + 1]
        states = np.asarray(states, dtype=np.int64)
        cur = (states[:, None] // strides) % sizes
        rows = np.arange(len(states), dtype=np.int64)
        nxt = np.zeros_like(cur)
        prob = np.ones(len(states))
        for f in self.topological_order(a):
            psizes = [self.sizes[p] for p in f.parents] + [self.sizes[p] for p in f.next_parents]
            cols = [cur[:, p] for p in f.parents] + [nxt[:, p] for p in f.next_parents]
            pc = np.zeros(len(rows), dtype=np.int64)
            for col, size in zip(cols, psizes, strict=True):
                pc = pc * size + col
            if f.deterministic:
                nxt[:, f.var] = f.table.reshape(-1)[pc]
                continue
            tab = f.table.reshape(-1, f.table.shape[-1])[pc]  # (rows, size of var)
            r_sel, v_sel = np.nonzero(tab > 0)
            p_new = tab[r_sel, v_sel]
            rows, cur, nxt, prob = rows[r_sel], cur[r_sel], nxt[r_sel], prob[r_sel] * p_new
            nxt[:, f.var] = v_sel
        return rows, nxt @ strides, prob


def explicit_matrices(mdp: FactoredMDP, chunk: int = 1 << 14) -> list[sp.csr_matrix]:
    """P_a as S x S CSR matrices, expanded forward from the factors (for small models only)."""
    n = mdp.n_states
    out = []
    for a in range(len(mdp.actions)):
        blocks = []
        for start in range(0, n, chunk):
            states = np.arange(start, min(n, start + chunk), dtype=np.int64)
            rows, cols, prob = mdp.distribution(a, states)
            blocks.append(sp.csr_matrix((prob, (rows, cols)), shape=(len(states), n)))
        mat = sp.vstack(blocks, format="csr")
        mat.sum_duplicates()
        mat.sort_indices()
        out.append(mat)
    return out


def explicit_q(gamma: float, cost: np.ndarray, mats: Sequence[sp.csr_matrix], values: np.ndarray) -> np.ndarray:
    """Q(s, a) = -J(s, a) + gamma * (P_a V)(s) as an (S, A) array from explicit matrices (cross-checks)."""
    return np.stack([-cost[:, a] + gamma * (mats[a] @ values) for a in range(len(mats))], axis=1)


def explicit_value_iteration(
    gamma: float, cost: np.ndarray, mats: Sequence[sp.csr_matrix], threshold: float
) -> tuple[np.ndarray, int, float]:
    """Plain value iteration on explicit matrices from V = 0 until the sup norm of successive iterates is
    below `threshold` (eq. 10-11, the factored solver's rule): (values, iterations, final residual). The
    independent reference for cross-checks and the benchmark's baseline."""
    v = np.zeros(cost.shape[0])
    it = 0
    while True:
        nv = explicit_q(gamma, cost, mats, v).max(axis=1)
        it += 1
        resid = float(np.abs(nv - v).max())
        v = nv
        if resid < threshold:
            return v, it, resid


def expand(values: np.ndarray, sizes: Sequence[int]) -> np.ndarray:
    """A broadcast-form array (size 1 on irrelevant axes) as a flat array of length prod(sizes)."""
    return np.ascontiguousarray(np.broadcast_to(values, tuple(sizes))).reshape(-1)
