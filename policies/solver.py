"""Value iteration on a factored MDP (eq. 10, stopping rule eq. 11) that never builds an S x S matrix.

The value function is a tensor over the state variables, kept in broadcast form: a variable that neither
the cost nor any transition factor needed by the value depends on carries an axis of size 1 (its values
are identical along it, exactly). One backup of action a is the expectation of V over the next state,
computed by eliminating the next-state variables one factor at a time from the tensor V(x'):

  * deterministic next variables: a gather with precomputed flat indices (identity maps only relabel an
    axis; consecutive gathers are fused into one);
  * random next variables: a contraction of the tensor with the factor's CPT, a numpy matmul along the
    variable's axis (batched over the axes the CPT shares with the tensor), or a few weighted gathers
    when each CPT row has only a few nonzeros among many values.

A CPT whose dependence on the current-state parents already in the tensor has a small exact rank r is
optionally split into r parent-free CPTs with deferred weights (the expectation is linear and the later
steps act pointwise on current axes). Steps with identical content and input are shared between actions
(prefix sharing), which is what makes the split pay: e.g. the "not achieved" part of a goal factor is the
same for every assignment. The planner keeps the split only when its estimated work is smaller.

All index arrays and tables are built once (`FactoredSolver.__init__`); an iteration is a fixed sequence
of numpy operations on arrays no larger than the (reduced) state tensor.

Before planning, `FactoredSolver` lumps the values of each variable that value iteration cannot tell
apart (policies.lumping, exact: same iterates, residuals and policy) and plans on the lumped MDP; its
public methods take and return arrays over the original variables.
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from policies.factored import Factor, FactoredMDP, expand
from policies.lumping import Lumping, lump

Key = tuple[str, int]  # ("n", v): next-state axis of variable v; ("c", v): current-state axis
TIE_RTOL = 1e-10  # actions whose Q is within TIE_RTOL * (1 + |max Q|) of the best count as tied
MAX_TERMS = 16  # cap on the number of deferred-weight terms per action
BATCH_COST = 1400  # element-equivalents per matrix product inside a batched matmul (measured, ~0.5 us)
KEEP_BUFFER = 1 << 16  # ops with outputs of at least this many elements reuse one buffer (large fresh
# allocations are page-faulted in every backup; small ones are cheaper fresh, they stay hot in cache)
MAX_BATCHES = 64  # in-place matmul along a middle axis only when the leading axes are few


def _digest(tag: str, *arrays: np.ndarray) -> bytes:
    h = hashlib.sha1(tag.encode())
    for arr in arrays:
        h.update(str((arr.shape, arr.dtype.str)).encode())
        h.update(np.ascontiguousarray(arr).tobytes())
    return h.digest()


@dataclass
class SolveResult:
    """Outcome of value iteration: values in broadcast form and the solver figures."""

    values: np.ndarray
    iterations: int
    residual: float
    seconds: float
    converged: bool


# ------------------------------------------------------------------------------------------- plan ops


class _Gather:
    """out = W.flat[lin] (deterministic next variables, fused)."""

    kind = "gather"

    def __init__(self, lin: np.ndarray) -> None:
        self.lin = lin
        self.size = lin.size
        self.buf: np.ndarray | None = None

    def digest(self) -> bytes:
        """Content hash (ops with equal digests on equal inputs give equal outputs)."""
        return _digest("gather", self.lin)

    def __call__(self, w: np.ndarray) -> np.ndarray:
        buf = self.buf if self.buf is not None else np.empty(self.lin.shape, dtype=w.dtype)
        if self.lin.size >= KEEP_BUFFER:
            self.buf = buf
        # mode="clip" lets numpy write into `out` unbuffered; every index is in range by construction
        return np.take(w.reshape(-1), self.lin, out=buf, mode="clip")


class _Branch:
    """out = sum_n prob_n * W.flat[lin_n] (random variable whose CPT rows have few nonzeros)."""

    kind = "branch"

    def __init__(self, lins: list[np.ndarray], probs: list[np.ndarray]) -> None:
        self.lins, self.probs = lins, probs
        self.size = lins[0].size * len(lins)
        self.buf: np.ndarray | None = None
        self.tmp: np.ndarray | None = None

    def digest(self) -> bytes:
        """Content hash."""
        return _digest("branch", *self.lins, *self.probs)

    def __call__(self, w: np.ndarray) -> np.ndarray:
        flat = w.reshape(-1)
        if self.buf is None or self.tmp is None:
            out, tmp = np.empty(self.lins[0].shape, dtype=w.dtype), np.empty(self.lins[0].shape, dtype=w.dtype)
            if out.size >= KEEP_BUFFER:
                self.buf, self.tmp = out, tmp
        else:
            out, tmp = self.buf, self.tmp
        np.take(flat, self.lins[0], out=out, mode="clip")
        out *= self.probs[0]
        for lin, p in zip(self.lins[1:], self.probs[1:], strict=True):
            np.take(flat, lin, out=tmp, mode="clip")
            tmp *= p
            out += tmp
        return out


class _MatMul:
    """A dense CPT contraction as one numpy matmul: `T @ W` (left) or `W @ T` (right) on reshaped views,
    after an optional transpose of W."""

    kind = "matmul"

    def __init__(
        self, perm: tuple[int, ...] | None, view: tuple[int, ...], table: np.ndarray, out: tuple[int, ...], right: bool
    ) -> None:
        self.perm, self.view, self.table, self.out, self.right = perm, view, table, out, right
        self.buf: np.ndarray | None = None  # output and transposed-input buffers, reused every backup
        self.tbuf: np.ndarray | None = None
        # work estimate in element-equivalents: output, a transposed copy, and a fixed cost per small
        # matrix product of the batch (tiny products are dominated by call overhead)
        batches = int(np.prod(view[:-2])) if len(view) > 2 else 1
        n_out = int(np.prod(out))
        k = view[-1] if right else view[-2]
        self.size = n_out * (2 if perm else 1) + n_out * k // 8 + BATCH_COST * batches

    def digest(self) -> bytes:
        """Content hash."""
        return _digest(f"matmul{self.perm}{self.view}{self.out}{self.right}", self.table)

    def __call__(self, w: np.ndarray) -> np.ndarray:
        keep = w.size >= KEEP_BUFFER
        if self.perm is not None:
            t = np.transpose(w, self.perm)
            if not keep:
                w = t.reshape(self.view)
            else:
                if self.tbuf is None:
                    self.tbuf = np.empty(t.shape, dtype=w.dtype)
                np.copyto(self.tbuf, t)
                w = self.tbuf
        w = w.reshape(self.view)
        a, b = (w, self.table) if self.right else (self.table, w)
        if self.buf is None:
            r = np.matmul(a, b)
            if keep:
                self.buf = r
            return r.reshape(self.out)
        np.matmul(a, b, out=self.buf)
        return self.buf.reshape(self.out)


_Op = _Gather | _Branch | _MatMul


@dataclass
class _Term:
    ops: list[_Op]
    weight: np.ndarray | None  # deferred weight, broadcast over current axes (canonical order), or None
    perm: tuple[int, ...] | None = None  # transpose of this term's final tensor into canonical order
    bshape: tuple[int, ...] = ()  # this term's broadcast shape (terms of a split can end in other layouts)
    keys: list[bytes] = field(default_factory=list)  # chained digests of the op prefixes
    keep: list[bool] = field(default_factory=list)  # prefix result shared with another term/action


@dataclass
class _ActionPlan:
    terms: list[_Term]
    perm: tuple[int, ...] | None  # transpose of the first term's final tensor into canonical variable order
    bshape: tuple[int, ...]  # broadcast shape (ndim m, internal order) of E[V(s') | s, a]: all terms summed
    layout: tuple[int, ...] = ()  # variables of the first term's final tensor, in its axis order


# ------------------------------------------------------------------------------ relevance (exact reduction)


def _relevant_variables(mdp: FactoredMDP) -> set[int]:
    """Variables the value can depend on: cost axes, closed under parents of the factors needed."""
    m = len(mdp.sizes)
    rel: set[int] = set()
    for c in (*mdp.cost, mdp.cost_common):
        rel |= {v for v in range(m) if c.shape[v] > 1}
    while True:
        new = set(rel)
        for facs in mdp.factors:
            for f in _needed(facs, rel):
                new |= set(f.parents)
        if new == rel:
            return rel
        rel = new


def _needed(facs: Sequence[Factor], rel: set[int]) -> list[Factor]:
    """The factors of one action that the value of the variables `rel` depends on (closed under next parents)."""
    by_var = {f.var: f for f in facs}
    need = set(rel)
    stack = list(rel)
    while stack:
        for p in by_var[stack.pop()].next_parents:
            if p not in need:
                need.add(p)
                stack.append(p)
    return [by_var[v] for v in sorted(need)]


# ------------------------------------------------------------------------------------------- solver


class _Engine:
    """Plans the per-action contractions of a FactoredMDP once, then runs value iteration (eq. 10-12) on it.

    `split`: None chooses by estimated work, True/False forces the low-rank split on/off."""

    def __init__(self, mdp: FactoredMDP, split: bool | None = None) -> None:
        self.mdp = mdp
        self.m = len(mdp.sizes)
        self.sizes = tuple(int(s) for s in mdp.sizes)
        self.relevant = _relevant_variables(mdp)
        self.rshape = tuple(self.sizes[v] if v in self.relevant else 1 for v in range(self.m))
        self._set_order(tuple(range(self.m)))
        if split is None:
            plain = self._plan_all(False)
            splitp = self._plan_all(True)
            self.split = self._work(splitp) < self._work(plain)
            self.plans = splitp if self.split else plain
        else:
            self.split = split
            self.plans = self._plan_all(split)
        # internal axis order: the final layout of the largest backup, so that it needs no transpose
        big = max(self.plans, key=lambda p: int(np.prod(p.bshape)))
        if big.perm is not None:
            old = (self.order, self.plans)
            self._set_order(big.layout + tuple(v for v in range(self.m) if v not in big.layout))
            self.plans = self._plan_all(self.split)
            if max(self.plans, key=lambda p: int(np.prod(p.bshape))).perm is not None:
                self._set_order(old[0])
                self.plans = old[1]
        # maximise over the actions with the smallest Q tensors first, broadcasting as late as possible; the
        # schedule (shapes, buffers) is fixed here so that a backup does no shape arithmetic
        qshape = [np.broadcast_shapes(p.bshape, c.shape) for p, c in zip(self.plans, self._cost_i, strict=True)]
        self._max_order = sorted(range(len(self.plans)), key=lambda a: math.prod(qshape[a]))
        self._qbuf = [np.empty(qshape[a]) for a in self._max_order]
        self._accbuf: list[np.ndarray | None] = []
        self._acc_mode: list[str] = []
        acc: tuple[int, ...] | None = None
        for a in self._max_order:
            q = qshape[a]
            both = q if acc is None else np.broadcast_shapes(acc, q)
            mode = "init" if acc is None else "same" if acc == q else "into_q" if both == q else "new"
            self._acc_mode.append(mode)
            self._accbuf.append(np.empty(both) if mode == "new" else None)
            acc = both
        # the largest action usually covers every axis: its Q is written into the output directly, with its
        # cost and the common cost laid out in full (two arrays of the value's size, flat subtractions)
        last = self._max_order[-1]
        self._direct = acc == self._rshape_i and qshape[last] == self._rshape_i
        if self._direct:
            self._cost_last = np.ascontiguousarray(np.broadcast_to(self._cost_i[last], self._rshape_i))
            self._common_full = np.ascontiguousarray(np.broadcast_to(self._common_i, self._rshape_i))
        self._gv = np.empty(self._rshape_i)

    def _set_order(self, order: tuple[int, ...]) -> None:
        """Internal axis order of every tensor (the public API stays in the variables' own order)."""
        self.order = order
        self.pos = {v: i for i, v in enumerate(order)}
        self.inverse = tuple(int(i) for i in np.argsort(order))
        self._rshape_i = tuple(self.rshape[v] for v in order)
        self._vshape_i = tuple(self.sizes[v] for v in order if v in self.relevant)
        self._cost_i = [np.transpose(np.asarray(c, dtype=np.float64), order) for c in self.mdp.cost]
        common = np.broadcast_to(np.asarray(self.mdp.cost_common, dtype=np.float64), self.rshape)
        self._common_i = np.ascontiguousarray(np.transpose(common, order))

    def _to_internal(self, arr: np.ndarray) -> np.ndarray:
        return np.transpose(np.broadcast_to(arr, self.rshape), self.order)

    def _to_public(self, arr: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(np.transpose(arr, self.inverse))

    # ---------------------------------------------------------------- planning

    def _plan_all(self, split: bool) -> list[_ActionPlan]:
        plans = [self._plan(a, split) for a in range(len(self.mdp.actions))]
        count: dict[bytes, int] = {}
        for plan in plans:
            for term in plan.terms:
                key = b""
                term.keys = []
                for op in term.ops:
                    key = hashlib.sha1(key + op.digest()).digest()
                    term.keys.append(key)
                    count[key] = count.get(key, 0) + 1
        for plan in plans:
            for term in plan.terms:
                term.keep = [count[k] > 1 for k in term.keys]
        return plans

    def _work(self, plans: list[_ActionPlan]) -> float:
        """Estimated elements touched per backup: unique ops plus the weighted sums of terms."""
        seen: set[bytes] = set()
        work = 0.0
        for plan in plans:
            ev = int(np.prod(plan.bshape))
            for term in plan.terms:
                for key, op in zip(term.keys, term.ops, strict=True):
                    if key not in seen:
                        seen.add(key)
                        work += op.size
                if term.weight is not None:
                    work += 2 * ev
        return work

    def _order(self, facs: list[Factor]) -> list[Factor]:
        """Elimination order: next parents after their children, smallest intermediate tensor first."""
        layout: list[Key] = [("n", v) for v in self.order if v in self.relevant]
        pending = {f.var: f for f in facs}
        order: list[Factor] = []
        while pending:
            blocked = {p for f in pending.values() for p in f.next_parents}
            ready = [f for v, f in pending.items() if v not in blocked]
            best = min(ready, key=lambda f: (self._out_size(layout, f), not self._is_det(f), f.var))
            del pending[best.var]
            order.append(best)
            layout = self._emit(layout, best, None)
        return order

    def _plan(self, a: int, split: bool) -> _ActionPlan:
        facs = _needed(self.mdp.factors[a], self.relevant)
        start: list[Key] = [("n", v) for v in self.order if v in self.relevant]
        terms: list[tuple[list[_Op], list[Key], np.ndarray | None]] = [([], start, None)]
        for f in self._order(facs):
            new_terms = []
            for ops, layout, w in terms:
                branches = self._split(f, layout) if split else [(f, None)]
                if len(terms) * len(branches) > MAX_TERMS:
                    branches = [(f, None)]
                for fac, alpha in branches:
                    ops_r = list(ops)
                    lay_r = self._emit(layout, fac, ops_r)
                    w_r = alpha if w is None else (w if alpha is None else w * alpha)
                    if w_r is not None and not np.any(w_r):
                        continue
                    new_terms.append((ops_r, lay_r, w_r))
            terms = new_terms
        # each term has its own final layout: a basis CPT that is a map appends its axes (gather), a dense
        # one keeps the variable's place (matmul)
        out_terms = []
        for ops, layout, w in terms:
            cur = [k[1] for k in layout]
            perm = tuple(cur.index(v) for v in sorted(cur, key=self.pos.__getitem__))
            tshape = tuple(self.sizes[v] if v in cur else 1 for v in self.order)
            identity = perm == tuple(range(len(perm)))
            ops = self._push_perms(self._fuse(ops))
            if not identity and len(terms) == 1 and ops and isinstance(ops[-1], _Gather):
                ops[-1] = _Gather(np.ascontiguousarray(ops[-1].lin.transpose(perm)))
                identity = True
            out_terms.append(_Term(ops, w, None if identity else perm, tshape))
        shapes = [t.bshape for t in out_terms] + [t.weight.shape for t in out_terms if t.weight is not None]
        first = [k[1] for k in terms[0][1]]
        return _ActionPlan(out_terms, out_terms[0].perm, np.broadcast_shapes(*shapes), tuple(first))

    @staticmethod
    def _is_det(f: Factor) -> bool:
        return f.max_nonzeros <= 1

    def _new_axes(self, layout: list[Key], f: Factor) -> list[Key]:
        new = [("c", p) for p in f.parents if ("c", p) not in layout]
        new += [("n", p) for p in f.next_parents if ("n", p) not in layout]
        return list(dict.fromkeys(new))

    def _out_size(self, layout: list[Key], f: Factor) -> int:
        keys = [k for k in layout if k != ("n", f.var)] + self._new_axes(layout, f)
        return math.prod(self.sizes[k[1]] for k in keys)

    def _split(self, f: Factor, layout: list[Key]) -> list[tuple[Factor, np.ndarray | None]]:
        """Exact low-rank split of a CPT over its current parents already in the tensor:
        T[s, rest] = sum_r alpha_r(s) B_r[rest], each B_r a CPT without those parents."""
        if self._is_det(f):
            return [(f, None)]
        sc = [p for p in f.parents if ("c", p) in layout]
        if not sc:
            return [(f, None)]
        pos = [f.parents.index(p) for p in sc]
        others = [i for i in range(f.table.ndim) if i not in pos]
        t = np.transpose(f.table, pos + others)
        n_s = int(np.prod([self.sizes[p] for p in sc]))
        M = t.reshape(n_s, -1)
        # basis: the most frequent row first, then greedily the rows worst represented so far
        rows, inverse, counts = np.unique(M, axis=0, return_inverse=True, return_counts=True)
        inverse = inverse.reshape(-1)
        basis = [int(np.argmax(counts))]
        scale = float(np.max(np.abs(M))) or 1.0
        while True:
            B = rows[basis]
            coef, *_ = np.linalg.lstsq(B.T, rows.T, rcond=None)
            resid = np.max(np.abs(coef.T @ B - rows), axis=1)
            worst = int(np.argmax(resid))
            if resid[worst] <= 1e-13 * scale:
                break
            basis.append(worst)
            if len(basis) >= min(len(rows), n_s):
                return [(f, None)]
        if len(basis) >= n_s:
            return [(f, None)]
        coef = coef.T  # (unique rows, R)
        for r, b in enumerate(basis):  # rows equal to a basis row get an exact unit weight
            coef[b] = 0.0
            coef[b, r] = 1.0
        coef[np.abs(coef) < 1e-15] = 0.0
        alpha = coef[inverse]  # (n_s, R)
        rest_parents = tuple(p for p in f.parents if p not in sc)
        rest_shape = t.shape[len(sc) :]
        out = []
        wshape = [1] * self.m
        for p in sc:
            wshape[self.pos[p]] = self.sizes[p]
        order = np.argsort([self.pos[p] for p in sc])
        for r, b in enumerate(basis):
            table = np.ascontiguousarray(rows[b].reshape(rest_shape))
            fac = Factor(f.var, table, rest_parents, f.next_parents, f"{f.name} [basis {r}]")
            a = alpha[:, r].reshape([self.sizes[p] for p in sc])
            a = np.transpose(a, order).reshape(wshape)
            out.append((fac, np.ascontiguousarray(a)))
        return out

    def _coords(self, out_layout: list[Key]) -> dict[Key, np.ndarray]:
        nd = len(out_layout)
        coords = {}
        for i, key in enumerate(out_layout):
            shape = [1] * nd
            shape[i] = self.sizes[key[1]]
            coords[key] = np.arange(self.sizes[key[1]], dtype=np.intp).reshape(shape)
        return coords

    def _strides(self, layout: list[Key]) -> dict[Key, int]:
        out: dict[Key, int] = {}
        s = 1
        for key in reversed(layout):
            out[key] = s
            s *= self.sizes[key[1]]
        return out

    def _lin(self, layout: list[Key], out_layout: list[Key], var: int, value: np.ndarray) -> np.ndarray:
        """Flat input index for every output position when next axis `var` takes `value` (broadcast)."""
        strides = self._strides(layout)
        coords = self._coords(out_layout)
        lin: np.ndarray = np.zeros((1,) * len(out_layout), dtype=np.intp)
        for key in layout:
            coord = value.astype(np.intp) if key == ("n", var) else coords[key]
            lin = lin + strides[key] * coord
        shape = tuple(self.sizes[k[1]] for k in out_layout)
        return np.ascontiguousarray(np.broadcast_to(lin, shape))

    def _parent_index(self, f: Factor, out_layout: list[Key]) -> tuple[np.ndarray, ...]:
        coords = self._coords(out_layout)
        return tuple(coords[("c", p)] for p in f.parents) + tuple(coords[("n", p)] for p in f.next_parents)

    def _broadcast_table(self, f: Factor, tab: np.ndarray, out_layout: list[Key]) -> np.ndarray:
        """A parent-indexed table (no value axis) laid out to broadcast against `out_layout`."""
        keys = [("c", p) for p in f.parents] + [("n", p) for p in f.next_parents]
        pos = [out_layout.index(k) for k in keys]
        order = np.argsort(pos)
        arr = np.transpose(tab, order) if tab.ndim else tab
        shape = [1] * len(out_layout)
        for k in keys:
            shape[out_layout.index(k)] = self.sizes[k[1]]
        return np.ascontiguousarray(arr).reshape(shape)

    def _emit(self, layout: list[Key], f: Factor, ops: list[_Op] | None) -> list[Key]:
        """Append the op(s) eliminating f's variable from a tensor with `layout`; return the new layout
        (with `ops` None, only the layout: the planner's dry run)."""
        v = f.var
        if ("n", v) not in layout:  # nothing downstream depends on v': its expectation is 1
            return layout
        size = self.sizes[v]
        table = f.table
        nb = f.max_nonzeros
        det = nb <= 1
        if det:
            table = f.as_map
        # identity map onto a current axis not yet present: pure relabel, no data movement
        if (
            det
            and f.parents == (v,)
            and not f.next_parents
            and ("c", v) not in layout
            and np.array_equal(table, np.arange(size))
        ):
            return [("c", v) if k == ("n", v) else k for k in layout]
        new = self._new_axes(layout, f)
        out_layout = [k for k in layout if k != ("n", v)] + new
        if det:
            if ops is not None:
                idx = table[self._parent_index(f, out_layout)] if table.ndim else table
                ops.append(_Gather(self._lin(layout, out_layout, v, np.asarray(idx))))
            return out_layout
        pkeys = [("c", p) for p in f.parents] + [("n", p) for p in f.next_parents]
        shared = [k for k in layout if k in pkeys]
        if nb * 24 < size and shared:
            if ops is None:
                return out_layout
            # weighted gathers: branch n takes the n-th nonzero of each CPT row
            order = np.argsort(~(table > 0), axis=-1, kind="stable")[..., :nb]
            vals = np.take_along_axis(table, order, axis=-1)
            pidx = self._parent_index(f, out_layout)
            lins, probs = [], []
            for n in range(nb):
                col, p = order[..., n], vals[..., n]
                if np.any(p):
                    lins.append(self._lin(layout, out_layout, v, col[pidx] if col.ndim else col))
                    probs.append(self._broadcast_table(f, p, out_layout))
            ops.append(_Branch(lins, probs))
            return out_layout
        sz = self.sizes
        ax = layout.index(("n", v))
        n_rows = int(np.prod([sz[k[1]] for k in new], dtype=np.int64))
        t_new = [pkeys.index(k) for k in new]
        if not shared:
            pre, post = layout[:ax], layout[ax + 1 :]
            n_pre = int(np.prod([sz[k[1]] for k in pre], dtype=np.int64))
            n_post = int(np.prod([sz[k[1]] for k in post], dtype=np.int64))
            if n_pre <= MAX_BATCHES or n_post == 1:
                if ops is None:
                    return pre + new + post
                tab = np.ascontiguousarray(np.transpose(table, [*t_new, len(pkeys)]), dtype=np.float64)
                tab = tab.reshape(n_rows, size)
                new_layout = pre + new + post
                out_shape = tuple(sz[k[1]] for k in new_layout)
                if n_post == 1:  # (pre, x) @ T^T: the variable is the last axis
                    ops.append(_MatMul(None, (n_pre, size), np.ascontiguousarray(tab.T), out_shape, right=True))
                else:  # T @ (pre, x, post), batched over the few leading axes
                    ops.append(_MatMul(None, (n_pre, size, n_post), tab, out_shape, right=False))
                return new_layout
        # batched matmul over the shared axes: W -> (shared, x, rest), T -> (shared, new, x)
        rest = [k for k in layout if k not in pkeys and k != ("n", v)]
        if ops is None:
            return shared + new + rest
        order_in = [*shared, ("n", v), *rest]
        perm = tuple(layout.index(k) for k in order_in)
        s_sizes = tuple(sz[k[1]] for k in shared)
        n_rest = int(np.prod([sz[k[1]] for k in rest], dtype=np.int64))
        t_axes = [pkeys.index(k) for k in shared] + t_new + [len(pkeys)]
        tab = np.ascontiguousarray(np.transpose(table, t_axes), dtype=np.float64).reshape((*s_sizes, n_rows, size))
        new_layout = shared + new + rest
        out_shape = tuple(sz[k[1]] for k in new_layout)
        ident = perm == tuple(range(len(perm)))
        ops.append(_MatMul(None if ident else perm, (*s_sizes, size, n_rest), tab, out_shape, right=False))
        return new_layout

    @staticmethod
    def _fuse(ops: list[_Op]) -> list[_Op]:
        out: list[_Op] = []
        for op in ops:
            if isinstance(op, _Gather) and out and isinstance(out[-1], _Gather):
                out[-1] = _Gather(np.take(out[-1].lin.reshape(-1), op.lin))
            else:
                out.append(op)
        return out

    @staticmethod
    def _push_perms(ops: list[_Op]) -> list[_Op]:
        """Move a contraction's input transpose into the gather before it (a gather writes any layout at
        the same cost), also across a contraction of the leading axis that keeps the other axes in place."""
        ops = list(ops)
        for i, op in enumerate(ops):
            if not isinstance(op, _Gather) or i + 1 >= len(ops) or not isinstance(ops[i + 1], _MatMul):
                continue
            m1 = ops[i + 1]
            if m1.perm is not None:
                ops[i] = _Gather(np.ascontiguousarray(op.lin.transpose(m1.perm)))
                ops[i + 1] = _MatMul(None, m1.view, m1.table, m1.out, m1.right)
                continue
            if i + 2 >= len(ops) or not isinstance(ops[i + 2], _MatMul):
                continue
            m2 = ops[i + 2]
            lead = not m1.right and len(m1.view) == 3 and m1.view[0] == 1 and m1.view[1] == op.lin.shape[0]
            same_rest = len(m1.out) == op.lin.ndim and tuple(m1.out[1:]) == op.lin.shape[1:]
            if lead and same_rest and m2.perm is not None and m2.perm[0] == 0:
                perm = m2.perm
                ops[i] = _Gather(np.ascontiguousarray(op.lin.transpose(perm)))
                ops[i + 1] = _MatMul(None, m1.view, m1.table, tuple(m1.out[k] for k in perm), False)
                ops[i + 2] = _MatMul(None, m2.view, m2.table, m2.out, m2.right)
        return ops

    # ---------------------------------------------------------------- backups

    def _expected(self, a: int, gv: np.ndarray, cache: dict[bytes, np.ndarray]) -> np.ndarray:
        """E[gv(s') | s, a] for gv in internal order and broadcast form; `cache` holds shared prefixes."""
        plan = self.plans[a]
        w0 = np.ascontiguousarray(gv).reshape(self._vshape_i)
        total: np.ndarray | None = None
        for term in plan.terms:
            w, start = w0, 0
            for i in range(len(term.ops) - 1, -1, -1):
                if term.keep[i] and term.keys[i] in cache:
                    w, start = cache[term.keys[i]], i + 1
                    break
            for i in range(start, len(term.ops)):
                w = term.ops[i](w)
                if term.keep[i]:
                    cache[term.keys[i]] = w
            if term.perm is not None:
                w = np.transpose(w, term.perm)
            w = w.reshape(term.bshape)
            if term.weight is not None:
                w = w * term.weight
            total = w if total is None else total + w
        assert total is not None
        return total

    def _bellman(self, values: np.ndarray, out: np.ndarray) -> np.ndarray:
        """eq. 10 in internal order: out <- max_a (-J(., a) + gamma E[V(s')])."""
        gv = np.multiply(self.mdp.gamma, values, out=self._gv)
        cache: dict[bytes, np.ndarray] = {}
        order = self._max_order
        n = len(order) - 1 if self._direct else len(order)
        acc: np.ndarray | None = None
        for i in range(n):
            a = order[i]
            q = np.subtract(self._expected(a, gv, cache), self._cost_i[a], out=self._qbuf[i])
            mode = self._acc_mode[i]
            if mode == "init":
                acc = q
            elif mode == "same":
                np.maximum(acc, q, out=acc)
            elif mode == "into_q":
                acc = np.maximum(q, acc, out=q)  # q is not read again this backup
            else:
                acc = np.maximum(acc, q, out=self._accbuf[i])
        if not self._direct:
            return np.subtract(acc, self._common_i, out=out)
        np.subtract(self._expected(order[-1], gv, cache), self._cost_last, out=out)
        if acc is not None:
            np.maximum(out, acc, out=out)
        return np.subtract(out, self._common_full, out=out)

    def expected_next(self, a: int, values: np.ndarray) -> np.ndarray:
        """E[V(s') | s, a] in broadcast form (variables' own order) for V of shape `rshape`."""
        ev = self._expected(a, self._to_internal(values), {})
        return self._to_public(ev)

    def q_action(self, a: int, values: np.ndarray) -> np.ndarray:
        """Q(s, a) = -J(s, a) + gamma * E[V(s')] (eq. 18), broadcast form over the relevant variables."""
        q = self._expected(a, self.mdp.gamma * self._to_internal(values), {}) - self._cost_i[a] - self._common_i
        return self._to_public(q)

    def bellman(self, values: np.ndarray) -> np.ndarray:
        """One value-iteration step V <- max_a Q(., a) (eq. 10), broadcast form of shape `rshape`."""
        out = np.empty(self._rshape_i)
        return self._to_public(self._bellman(np.ascontiguousarray(self._to_internal(values)), out))

    def max_iterations(self) -> int:
        """Iteration cap from ||V_{t+1} - V_t|| <= gamma^t max|J| (a safety net, never reached normally)."""
        jmax = max(float(np.max(np.abs(c + self._common_i))) for c in self._cost_i) + 1.0
        g = self.mdp.gamma
        return math.ceil(math.log(self.mdp.threshold / jmax) / math.log(g)) + 50

    def solve(
        self,
        progress: Callable[[int, float], None] | None = None,
        extrapolate: bool = False,
        max_iter: int | None = None,
    ) -> SolveResult:
        """Value iteration from V = 0 until ||V_{t+1} - V_t||_inf < threshold (eq. 11).

        With `extrapolate`, stop instead when the MacQueen/Porteus bounds are closer than the threshold
        and return their midpoint (an option; the default is the paper's rule)."""
        t0 = time.perf_counter()
        g, thr = self.mdp.gamma, self.mdp.threshold
        cap = max_iter or self.max_iterations()
        v = np.zeros(self._rshape_i)
        nxt = np.empty(self._rshape_i)
        diff = np.empty(self._rshape_i)
        it, resid, converged = 0, math.inf, False
        lo = hi = 0.0
        while it < cap:
            self._bellman(v, nxt)
            it += 1
            np.subtract(nxt, v, out=diff)
            if extrapolate:
                lo, hi = float(diff.min()), float(diff.max())
                resid = g / (1 - g) * (hi - lo)
            else:  # max |d| = max(max d, -min d) exactly, without writing |d|
                resid = max(float(diff.max()), -float(diff.min()))
            v, nxt = nxt, v
            if progress is not None:
                progress(it, resid)
            if resid < thr:
                converged = True
                if extrapolate:
                    v = v + g / (1 - g) * (lo + hi) / 2
                break
        return SolveResult(self._to_public(v), it, resid, time.perf_counter() - t0, converged)

    # ---------------------------------------------------------------- results

    def q_table(self, values: np.ndarray) -> np.ndarray:
        """Q(s, a) for every state and action (eq. 18) as an (S, A) array."""
        cols = [expand(self.q_action(a, values), self.sizes) for a in range(len(self.plans))]
        return np.stack(cols, axis=1)

    def greedy(self, values: np.ndarray, prefer: Sequence[int] | None = None) -> np.ndarray:
        """Greedy policy (eq. 12) in broadcast form; ties (TIE_RTOL) go to the first of `prefer` (default
        action order)."""
        order = list(prefer) if prefer is not None else list(range(len(self.plans)))
        qs = [np.broadcast_to(self.q_action(a, values), self.rshape) for a in order]
        best = qs[0].copy()
        for q in qs[1:]:
            np.maximum(best, q, out=best)
        tol = TIE_RTOL * (1.0 + np.abs(best))
        pol = np.full(self.rshape, -1, dtype=np.int16)
        for a, q in zip(order, qs, strict=True):
            pick = (pol < 0) & (q >= best - tol)
            pol[pick] = a
        return pol


class FactoredSolver:
    """Value iteration (eq. 10-12) on a FactoredMDP: lumps equivalent values of each variable first
    (policies.lumping, exact), then plans and iterates on the lumped MDP. Arrays in and out are in broadcast
    form over the original variables (`rshape`).

    `split`: None chooses by estimated work, True/False forces the low-rank split on/off.
    `lump_values`: False solves the original MDP as given (for cross-checks)."""

    def __init__(self, mdp: FactoredMDP, split: bool | None = None, lump_values: bool = True) -> None:
        self.mdp = mdp
        self.m = len(mdp.sizes)
        self.sizes = tuple(int(s) for s in mdp.sizes)
        self._split_arg = split
        lumping = lump(mdp) if lump_values else None
        self.lumping: Lumping | None = None if lumping is None or lumping.trivial else lumping
        self.engine = _Engine(self.lumping.mdp if self.lumping else mdp, split)
        self._plain: _Engine | None = None if self.lumping else self.engine
        self.relevant = _relevant_variables(mdp)
        self.rshape = tuple(self.sizes[v] if v in self.relevant else 1 for v in range(self.m))

    @property
    def plans(self) -> list[_ActionPlan]:
        """The per-action plans of the engine that iterates (one per action)."""
        return self.engine.plans

    @property
    def split(self) -> bool:
        """Whether the engine uses the low-rank split."""
        return self.engine.split

    def _route(self, values: np.ndarray) -> tuple[_Engine, np.ndarray, Callable[[np.ndarray], np.ndarray]]:
        """The engine to ask about `values`, the values as it takes them, and how its answer comes back: the
        lumped engine when the values are constant on every block (solver outputs are), else the unlumped
        one (lazily built), which gives the exact answer for any input."""
        full = np.broadcast_to(values, self.rshape)
        if self.lumping is None:
            return self.engine, full, lambda arr: arr
        red = self.lumping.reduce(full)
        small = red[tuple(slice(None) if e > 1 else slice(0, 1) for e in self.engine.rshape)]
        if np.array_equal(np.broadcast_to(self.lumping.expand(small), self.rshape), full):
            return self.engine, small, self.lumping.expand
        if self._plain is None:
            self._plain = _Engine(self.mdp, self._split_arg)
        return self._plain, full, lambda arr: arr

    def expected_next(self, a: int, values: np.ndarray) -> np.ndarray:
        """E[V(s') | s, a] in broadcast form for V of shape `rshape`."""
        engine, v, back = self._route(values)
        return back(engine.expected_next(a, v))

    def q_action(self, a: int, values: np.ndarray) -> np.ndarray:
        """Q(s, a) = -J(s, a) + gamma * E[V(s')] (eq. 18), broadcast form over the relevant variables."""
        engine, v, back = self._route(values)
        return back(engine.q_action(a, v))

    def bellman(self, values: np.ndarray) -> np.ndarray:
        """One value-iteration step V <- max_a Q(., a) (eq. 10), broadcast form of shape `rshape`."""
        engine, v, back = self._route(values)
        return np.ascontiguousarray(np.broadcast_to(back(engine.bellman(v)), self.rshape))

    def max_iterations(self) -> int:
        """Iteration cap from ||V_{t+1} - V_t|| <= gamma^t max|J| (a safety net, never reached normally)."""
        return self.engine.max_iterations()

    def solve(
        self,
        progress: Callable[[int, float], None] | None = None,
        extrapolate: bool = False,
        max_iter: int | None = None,
    ) -> SolveResult:
        """Value iteration from V = 0 until ||V_{t+1} - V_t||_inf < threshold (eq. 11); on the lumped MDP
        the iterates, residuals and stopping iteration are those of the original one.

        With `extrapolate`, stop instead when the MacQueen/Porteus bounds are closer than the threshold
        and return their midpoint (an option; the default is the paper's rule)."""
        res = self.engine.solve(progress, extrapolate, max_iter)
        values = self.lumping.expand(res.values) if self.lumping else res.values
        values = np.ascontiguousarray(np.broadcast_to(values, self.rshape))
        return SolveResult(values, res.iterations, res.residual, res.seconds, res.converged)

    def q_table(self, values: np.ndarray) -> np.ndarray:
        """Q(s, a) for every state and action (eq. 18) as an (S, A) array."""
        engine, v, back = self._route(values)  # one block check for all actions
        cols = [expand(back(engine.q_action(a, v)), self.sizes) for a in range(len(self.mdp.actions))]
        return np.stack(cols, axis=1)

    def greedy(self, values: np.ndarray, prefer: Sequence[int] | None = None) -> np.ndarray:
        """Greedy policy (eq. 12) in broadcast form; ties (TIE_RTOL) go to the first of `prefer` (default
        action order)."""
        engine, v, back = self._route(values)
        return np.ascontiguousarray(np.broadcast_to(back(engine.greedy(v, prefer)), self.rshape))


def greedy_from_q(q: np.ndarray, prefer: Sequence[int] | None = None) -> np.ndarray:
    """Greedy actions of an (S, A) Q table with the solver's tie rule (for explicit cross-checks)."""
    order = list(prefer) if prefer is not None else list(range(q.shape[1]))
    best = q.max(axis=1)
    tol = TIE_RTOL * (1.0 + np.abs(best))
    pol = np.full(q.shape[0], -1, dtype=np.int64)
    for a in order:
        pick = (pol < 0) & (q[:, a] >= best - tol)
        pol[pick] = a
    return pol
