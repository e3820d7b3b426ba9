"""Policy trends (Tables 4 and 5): the vectorised counts of policies.trends against a brute-force count that
decodes the tiny model's states one by one."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest

from policies.artifacts import Policies, load_policies, solve_to_dir
from policies.config import model_fault_class, preset
from policies.spaces import central_space, preference_names, uav_space
from policies.trends import format_trends, trends

TINY = preset("tiny")
K, Z = TINY.k, TINY.z


@pytest.fixture(scope="module")
def pol(tmp_path_factory: pytest.TempPathFactory) -> Policies:
    d: Path = tmp_path_factory.mktemp("evid-trends") / "tiny"
    solve_to_dir(TINY, d)
    return load_policies(d)


@pytest.fixture(scope="module")
def tr(pol: Policies) -> dict:
    return trends(pol)


def _fclass(f: int) -> int:
    return 0 if f == 1 else (1 if f <= 4 else 2)


def test_uav_counts_brute_force(pol: Policies, tr: dict) -> None:
    space = uav_space(TINY)
    names = preference_names(TINY)
    count: Counter[str] = Counter()
    cond: Counter[tuple[str, str]] = Counter()
    reach_sum: Counter[str] = Counter()
    faulty_open = faulty_open_serv = 0
    for s in range(space.size):
        d = space.decode(s)
        goals = [d[f"g{j + 1}"] for j in range(K)]
        ranges = [d[f"r{j + 1}"] for j in range(K)]
        p = pol.preference(pol.bids[s], d["c"], goals)
        name = names[p]
        count[name] += 1
        reach_sum[name] += sum(ranges)
        if d["f"] == 1:
            cond[(name, "healthy (f = 1)")] += 1
        if _fclass(d["f"]) == 2:
            cond[(name, "severe (f >= 5)")] += 1
        if not any(goals):
            cond[(name, "no goal open")] += 1
        if p < K and ranges[p] == 1:
            cond[(name, "preferred goal in reach")] += 1
        if p < K and goals[p] == 2:
            cond[(name, "preferred goal high priority")] += 1
        if sum(ranges) == 0:
            cond[(name, "no flag set (all r_j = 0)")] += 1
        if d["f"] > 1 and any(goals):
            faulty_open += 1
            faulty_open_serv += p == K
    u = tr["uav"]
    assert u["states"] == space.size
    for name in names:
        got = u["preferences"][name]
        assert got["count"] == count[name]
        for c in ("healthy (f = 1)", "severe (f >= 5)", "no goal open", "preferred goal in reach",
                  "preferred goal high priority", "no flag set (all r_j = 0)"):  # fmt: skip
            assert got["conditions"][c]["count"] == cond[(name, c)], (name, c)
        if count[name]:
            assert got["means"]["reachable goals (sum r_j)"] == pytest.approx(reach_sum[name] / count[name])
    check = next(c for c in u["checks"] if c["statement"] == "faulty (f > 1) with a goal open -> serv")
    assert (check["states"], check["count"]) == (faulty_open, faulty_open_serv)
    assert u["most_common"] == count.most_common(1)[0][0]


CENTRAL_CONDITIONS = (
    "all UAVs available",
    "all UAVs healthy",
    "goal 1 high",
    "UAV 1 top preference is its assigned goal",
    "UAV 2 idle: unavailable, severe or prefers charge",
)


def test_central_counts_brute_force(pol: Policies, tr: dict) -> None:
    space = central_space(TINY)
    count: Counter[str] = Counter()
    count_c: Counter[str] = Counter()
    cond: Counter[tuple[str, str]] = Counter()
    pref_cache: dict[tuple, int] = {}

    def pref(f: int, goals: list[int], a: int, av: int) -> int:
        """Level 1's preference at the level-1 state the central state implies (independent of policies.central)."""
        key = (f, tuple(goals), a, av)
        if key not in pref_cache:
            loc = TINY.goal_regions[a - 1] if a and av else TINY.base_region
            c = a if a and av and goals[a - 1] > 0 else 0
            pref_cache[key] = pol.preference(pol.uav_values(f, [1] * K, goals, loc, c), c, goals)
        return pref_cache[key]

    for s in range(space.size):
        d = space.decode(s)
        goals = [d[f"g{j + 1}"] for j in range(K)]
        act = pol.actions[int(pol.central_policy[s])]
        key = str(list(act))
        count[key] += 1
        prev = [d[f"a{i}"] for i in range(1, Z + 1)]
        ok = len([a for a in prev if a]) == len({a for a in prev if a})  # a legal previous assignment
        ok &= all(d[f"d{i}"] == 1 or prev[i - 1] == 0 for i in range(1, Z + 1))  # no task while away
        if not ok:
            continue
        ph = {i: model_fault_class(d[f"f{i}"]) for i in range(1, Z + 1)}
        pr = {i: pref(d[f"f{i}"], goals, prev[i - 1], d[f"d{i}"]) for i in range(1, Z + 1)}
        count_c[key] += 1
        if d["d1"] == 1 and d["d2"] == 1:
            cond[(key, "all UAVs available")] += 1
        if ph[1] == 0 and ph[2] == 0:
            cond[(key, "all UAVs healthy")] += 1
        if goals[0] == 2:
            cond[(key, "goal 1 high")] += 1
        if act[0] > 0 and pr[1] == act[0] - 1:
            cond[(key, "UAV 1 top preference is its assigned goal")] += 1
        if act[1] == 0 and (d["d2"] == 0 or ph[2] == 2 or pr[2] == K + 1):
            cond[(key, "UAV 2 idle: unavailable, severe or prefers charge")] += 1
    c = tr["central"]
    assert c["states"] == space.size and c["consistent_states"] == sum(count_c.values())
    assert c["x"] == len(pol.actions) - 1
    for key, v in c["assignments"].items():
        assert v["count"] == count[key], key
        assert v["count_consistent"] == count_c[key], key
        for name in CENTRAL_CONDITIONS:
            assert v["conditions"][name]["count"] == cond[(key, name)], (key, name)
    assert sum(v["count"] for v in c["assignments"].values()) == space.size


def test_format_and_json(tr: dict) -> None:
    import json

    json.dumps(tr)  # JSON-able for `policy trends --json`
    text = format_trends(tr)
    assert "Table 4" in text and "Table 5" in text
    for name in preference_names(TINY):
        assert f"| {name} |" in text
    assert "| [0, 0] |" in text
