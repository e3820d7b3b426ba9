"""Policy trends (the paper's Tables 4 and 5, section 4.3) derived from solved policies.

Level 1 (Table 4): every one of the n level-1 states is decoded, its top preference computed from the
saved bids (eq. 18) with the preference rule of docs/model.md section 3 (ties to `continue`, `continue`
is goal c when committed, a preferred goal of priority 0 reads as none), and for each preference the
conditions on the state variables are counted: fault class, goals in reach (r_j = 1), open goals, the
preferred goal's priority and range flag, commitment. The paper's statements are checked the other way
round too ("whenever there is any fault": the share of faulty states that prefer serv).

Level 2 (Table 5): every one of the N central states is decoded with its optimal assignment (eq. 12) and
for each assignment the conditions are counted: availability and fault class of each UAV, whether an
assigned UAV gets its top preference, the priority of the goals it gets and of the goals left over, and
why an unassigned UAV is idle (unavailable, faulty, preferring charge). A UAV's preference is level 1's
at the level-1 state the central state implies (policies.central). Two state sets are reported: all N
states, and the *consistent* ones, which the closed loop can be in: a legal previous assignment that
gives no task to an unavailable UAV. Conditions are given on the consistent set.

Everything is vectorised numpy over the decoded state arrays (the paper preset's 559,872 central states
take well under a second).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from policies.artifacts import Policies
from policies.config import HEALTHY, SEVERE
from policies.simulate import prefs_from_bids
from policies.spaces import central_space, preference_names, uav_space
from policies.uav import fault_classes

Mask = np.ndarray


def _group_stats(groups: np.ndarray, n_groups: int, masks: dict[str, Mask], base: Mask | None = None) -> list[dict]:
    """Per group: count and, per condition, the count and share of the group's states where it holds.

    `base` restricts the states (others are ignored). Conditions may be None-masked per state with NaN-free
    boolean arrays only."""
    sel = np.ones(len(groups), dtype=bool) if base is None else base
    g = groups[sel]
    total = np.bincount(g, minlength=n_groups)
    out = []
    cond_counts = {
        name: np.bincount(g, weights=m[sel].astype(np.float64), minlength=n_groups) for name, m in masks.items()
    }
    for a in range(n_groups):
        n = int(total[a])
        conds = {}
        for name in masks:
            c = round(float(cond_counts[name][a]))
            conds[name] = {"count": c, "share": (c / n) if n else None}
        out.append({"count": n, "conditions": conds})
    return out


def _means(groups: np.ndarray, n_groups: int, values: dict[str, np.ndarray], base: Mask | None = None) -> list[dict]:
    sel = np.ones(len(groups), dtype=bool) if base is None else base
    g = groups[sel]
    total = np.bincount(g, minlength=n_groups)
    sums = {name: np.bincount(g, weights=v[sel].astype(np.float64), minlength=n_groups) for name, v in values.items()}
    return [{name: (float(sums[name][a] / total[a]) if total[a] else None) for name in values} for a in range(n_groups)]


def _check(name: str, cond: Mask, holds: Mask) -> dict[str, Any]:
    n = int(cond.sum())
    c = int((cond & holds).sum())
    return {"statement": name, "states": n, "count": c, "share": (c / n) if n else None}


def uav_trends(pol: Policies) -> dict[str, Any]:
    """Table 4: per top preference, the conditions on the level-1 state variables (see module doc)."""
    m = pol.model
    k = m.k
    space = uav_space(m)
    d = space.decode(np.arange(space.size))
    f = np.asarray(d["f"])
    r = np.stack([d[f"r{j + 1}"] for j in range(k)], axis=1)
    g = np.stack([d[f"g{j + 1}"] for j in range(k)], axis=1)
    c = np.asarray(d["c"])
    prefs = prefs_from_bids(np.asarray(pol.bids), c, g, k)
    cls = fault_classes()[f - 1]
    open_ = g > 0
    reach = r > 0
    n_reach = reach.sum(axis=1)
    n_open_reach = (open_ & reach).sum(axis=1)
    any_open = open_.any(axis=1)
    pj = np.minimum(prefs, k - 1)
    rows = np.arange(len(prefs))
    is_goal = prefs < k
    pref_r = np.where(is_goal, r[rows, pj], 0) > 0
    pref_g = np.where(is_goal, g[rows, pj], 0)
    masks = {
        "healthy (f = 1)": cls == HEALTHY,
        "partially faulty (f in 2..4)": cls == 1,
        "severe (f >= 5)": cls == SEVERE,
        "camera failed (f > 9)": f > 9,
        "no goal open": ~any_open,
        "preferred goal in reach": is_goal & pref_r,
        "preferred goal high priority": is_goal & (pref_g == 2),
        "preferred goal low priority": is_goal & (pref_g == 1),
        "committed (c > 0)": c > 0,
        "committed to the preferred goal": is_goal & (c == prefs + 1),
        "no flag set (all r_j = 0)": n_reach == 0,
        "reachable goals <= 2": n_reach <= 2,
        "an open goal in reach": n_open_reach > 0,
        "open goals but none in reach": any_open & (n_open_reach == 0),
    }
    names = preference_names(m)
    stats = _group_stats(prefs, k + 3, masks)
    means = _means(
        prefs,
        k + 3,
        {
            "reachable goals (sum r_j)": n_reach,
            "open goals in reach": n_open_reach,
            "open goals": open_.sum(axis=1),
        },
    )
    per_pref = {}
    for p in range(k + 3):
        st = stats[p]
        per_pref[names[p]] = {
            "count": st["count"],
            "share": st["count"] / len(prefs),
            "conditions": st["conditions"],
            "means": means[p],
        }
    faulty = cls != HEALTHY
    healthy = cls == HEALTHY
    checks = [
        _check("faulty (f > 1) with a goal open -> serv", faulty & any_open, prefs == k),
        _check("faulty (f > 1) -> serv", faulty, prefs == k),
        _check(
            "healthy, uncommitted, an open goal in reach -> a goal in reach",
            healthy & (c == 0) & (n_open_reach > 0),
            is_goal & pref_r,
        ),
        _check("healthy with an open goal in reach -> a goal", healthy & (n_open_reach > 0), is_goal),
        _check(
            "healthy, open goals, none in reach -> charge", healthy & any_open & (n_open_reach == 0), prefs == k + 1
        ),
        _check("healthy, no goal open, uncommitted -> none", healthy & ~any_open & (c == 0), prefs == k + 2),
        _check("charge -> reachable goals <= 2", prefs == k + 1, n_reach <= 2),
    ]
    counts = np.bincount(prefs, minlength=k + 3)
    return {
        "states": len(prefs),
        "preferences": per_pref,
        "most_common": names[int(np.argmax(counts))],
        "checks": checks,
    }


def _consistent(d_: list[np.ndarray], a_: list[np.ndarray]) -> Mask:
    """States the closed loop can be in: the previous assignment is a legal one (no goal on two UAVs) and
    gives no task to an unavailable UAV (the policy never does: h3)."""
    ok = np.ones(len(d_[0]), dtype=bool)
    for i, (d, a) in enumerate(zip(d_, a_, strict=True)):
        ok &= (d == 1) | (a == 0)
        for a2 in a_[i + 1 :]:
            ok &= (a == 0) | (a != a2)
    return ok


def central_trends(pol: Policies) -> dict[str, Any]:
    """Table 5: per optimal assignment, the conditions on the central state variables (see module doc)."""
    m = pol.model
    k, z = m.k, m.z
    from policies.central import build_central
    from policies.uav import fault_classes

    space = central_space(m)
    dec = space.decode(np.arange(space.size))
    g = np.stack([dec[f"g{j + 1}"] for j in range(k)], axis=1)
    d = [np.asarray(dec[f"d{i + 1}"]) for i in range(z)]
    fidx = [np.asarray(dec[f"f{i + 1}"]) for i in range(z)]
    prev = [np.asarray(dec[f"a{i + 1}"]) for i in range(z)]
    phi = [fault_classes()[f - 1] for f in fidx]
    cm = build_central(m, pol.bids)  # the preferences are level 1's at the implied state (derived, not enumerated)
    gflat = g @ (3 ** np.arange(k - 1, -1, -1))
    pref_flat = cm.pref.reshape(3**k, k + 1, -1)
    p = [pref_flat[gflat, prev[i], d[i] * 18 + fidx[i] - 1] for i in range(z)]
    act = np.asarray(pol.central_policy, dtype=np.int64)
    actions = np.array(pol.actions, dtype=np.int64)
    mu = actions[act]  # (N, z)
    rows = np.arange(len(act))
    consistent = _consistent(d, prev)
    masks: dict[str, Mask] = {
        "all UAVs available": np.logical_and.reduce([x == 1 for x in d]),
        "all UAVs healthy": np.logical_and.reduce([x == HEALTHY for x in phi]),
    }
    masks["all UAVs available and healthy"] = masks["all UAVs available"] & masks["all UAVs healthy"]
    for j in range(k):
        masks[f"goal {j + 1} high"] = g[:, j] == 2
        masks[f"goal {j + 1} low or achieved"] = g[:, j] < 2
    assigned_goal = np.zeros((len(act), k), dtype=bool)
    for i in range(z):
        u = f"UAV {i + 1}"
        a_i = mu[:, i]
        gj = np.where(a_i > 0, g[rows, np.maximum(a_i - 1, 0)], -1)
        for j in range(k):
            assigned_goal[:, j] |= a_i == j + 1
        masks[f"{u} available"] = d[i] == 1
        masks[f"{u} healthy"] = phi[i] == HEALTHY
        masks[f"{u} top preference is its assigned goal"] = (a_i > 0) & (p[i] == a_i - 1)
        masks[f"{u} assigned a high-priority goal"] = gj == 2
        masks[f"{u} assigned a low-priority goal"] = gj == 1
        masks[f"{u} assigned an achieved goal (g = 0)"] = gj == 0
        idle = a_i == 0
        masks[f"{u} idle and unavailable"] = idle & (d[i] == 0)
        masks[f"{u} idle and severe"] = idle & (phi[i] == SEVERE)
        masks[f"{u} idle and faulty"] = idle & (phi[i] != HEALTHY)
        masks[f"{u} idle and prefers charge"] = idle & (p[i] == k + 1)
        masks[f"{u} idle: unavailable, severe or prefers charge"] = idle & (
            (d[i] == 0) | (phi[i] == SEVERE) | (p[i] == k + 1)
        )
        for j in range(k):
            masks[f"{u} top preference goal {j + 1}"] = p[i] == j
    left = (~assigned_goal) & (g > 0)
    masks["an open goal is left unassigned"] = left.any(axis=1)
    masks["every goal left unassigned is low or achieved"] = ~((~assigned_goal) & (g == 2)).any(axis=1)
    masks["a high-priority goal is left unassigned"] = ((~assigned_goal) & (g == 2)).any(axis=1)
    n_act = len(actions)
    st_all = np.bincount(act, minlength=n_act)
    st = _group_stats(act, n_act, masks, consistent)
    per_act = {}
    for a in range(n_act):
        per_act[str([int(x) for x in actions[a]])] = {
            "count": int(st_all[a]),
            "share": float(st_all[a] / len(act)),
            "count_consistent": st[a]["count"],
            "share_consistent": (st[a]["count"] / int(consistent.sum())) if consistent.any() else None,
            "conditions": st[a]["conditions"],
        }
    both_ok = masks["all UAVs available and healthy"]
    ready = np.logical_and.reduce([(d[i] == 1) & (phi[i] == HEALTHY) & (p[i] < k) for i in range(z)])
    n_open = (g > 0).sum(axis=1)
    n_busy = (mu > 0).sum(axis=1)
    high_left = masks["a high-priority goal is left unassigned"]
    c = consistent
    checks = [
        _check("all UAVs available, healthy, preferring a goal, >= z goals open -> every UAV busy",
               c & ready & (n_open >= z), n_busy == z),
        _check("all UAVs available and healthy, >= z goals open -> no high goal left while a UAV idles",
               c & both_ok & (n_open >= z), ~(high_left & (n_busy < z))),
    ]  # fmt: skip
    for i in range(z):
        u = f"UAV {i + 1}"
        checks.append(_check(f"{u} unavailable -> idle", c & (d[i] == 0), mu[:, i] == 0))
        checks.append(_check(f"{u} available and severe -> idle", c & (d[i] == 1) & (phi[i] == SEVERE), mu[:, i] == 0))
        checks.append(_check(f"{u} available and partially faulty -> idle", c & (d[i] == 1) & (phi[i] == 1),
                             mu[:, i] == 0))  # fmt: skip
        checks.append(_check(f"{u} available, healthy, prefers an open goal -> gets it",
                             c & (d[i] == 1) & (phi[i] == HEALTHY) & (p[i] < k), (mu[:, i] == p[i] + 1)))  # fmt: skip
        checks.append(_check(f"{u} prefers charge -> idle", c & (p[i] == k + 1), mu[:, i] == 0))
    checks.append(_check("no goal open -> [0, ..., 0]", c & (n_open == 0), n_busy == 0))
    return {
        "states": len(act),
        "consistent_states": int(consistent.sum()),
        "x": n_act - 1,
        "assignments": per_act,
        "checks": checks,
    }


def trends(pol: Policies) -> dict[str, Any]:
    """Tables 4 and 5 of the paper derived from the solved policies (JSON-able dict); ValueError for an
    artifact whose level 2 is on fault blocks (Table 5 is read on the 18 fault indices)."""
    if getattr(pol, "blocked", False):
        raise ValueError(
            f"policy trends: {pol.path}: level 2 is solved on fault blocks (z = {pol.model.z}); Tables 4 and 5 "
            "are derived on the 18 fault indices of a two-UAV artifact"
        )
    return {
        "model": pol.model.name,
        "model_hash": pol.model.hash,
        "uav": uav_trends(pol),
        "central": central_trends(pol),
    }


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f} %"


def _fmt_conditions(conds: dict[str, dict[str, Any]], keep: Callable[[str, float], bool]) -> str:
    parts = []
    for name, v in conds.items():
        s = v["share"]
        if s is not None and keep(name, s):
            parts.append(f"{name} {_pct(s)}")
    return "; ".join(parts)


UAV_COLUMNS = (
    "healthy (f = 1)",
    "severe (f >= 5)",
    "no goal open",
    "preferred goal in reach",
    "preferred goal high priority",
    "committed (c > 0)",
    "no flag set (all r_j = 0)",
)


def format_trends(d: dict[str, Any]) -> str:
    """The trends as readable markdown tables (what `gcs-assign policy trends` prints)."""
    u, c = d["uav"], d["central"]
    lines = [f"# Policy trends of model {d['model']} ({d['model_hash'][:12]})", ""]
    lines.append(f"## Table 4: top preference of a UAV ({u['states']:,} level-1 states)")
    lines.append("")
    head = ["preference", "states", "share", *UAV_COLUMNS, "mean reachable goals", "mean open goals in reach"]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "---|" * len(head))
    for name, v in u["preferences"].items():
        row = [name, f"{v['count']:,}", _pct(v["share"])]
        row += [_pct(v["conditions"][col]["share"]) for col in UAV_COLUMNS]
        mr, mo = v["means"]["reachable goals (sum r_j)"], v["means"]["open goals in reach"]
        row += ["-" if mr is None else f"{mr:.2f}", "-" if mo is None else f"{mo:.2f}"]
        lines.append("| " + " | ".join(row) + " |")
    lines.append("")
    lines.append(f"Most common preference: {u['most_common']}.")
    lines.append("")
    lines += _fmt_checks(u["checks"])
    lines.append("")
    lines.append(
        f"## Table 5: optimal assignment ({c['states']:,} central states, {c['consistent_states']:,} consistent)"
    )
    lines.append("")
    lines.append("| assignment | states | share | consistent | main conditions (share of the consistent states) |")
    lines.append("|---|---|---|---|---|")
    for name, v in c["assignments"].items():
        conds = _fmt_conditions(v["conditions"], lambda n, s: s >= 0.9)
        lines.append(
            f"| {name} | {v['count']:,} | {_pct(v['share'])} | {v['count_consistent']:,} "
            f"({_pct(v['share_consistent'])}) | {conds} |"
        )
    lines.append("")
    lines += _fmt_checks(c["checks"])
    return "\n".join(lines) + "\n"


def _fmt_checks(checks: list[dict[str, Any]]) -> list[str]:
    out = ["| statement | states | holds |", "|---|---|---|"]
    for ch in checks:
        out.append(f"| {ch['statement']} | {ch['states']:,} | {ch['count']:,} ({_pct(ch['share'])}) |")
    return out
