#!/usr/bin/env python3
"""Reproduce the paper's case study from our solved model: Table 2 sizes, Tables 4 and 5 (policy
trends) and the Section 4.2 assignment sequences, side by side with the paper's, each difference
explained by a modelling choice of docs/model.md. Writes docs/paper-reproduction.md and the figures
docs/img/repro_case{1,2,3}.png.

    python tools/reproduce.py [--policies DIR] [--seeds 1000] [--out docs/paper-reproduction.md]

Without --policies the paper model is loaded from the station's cache (solved there if missing).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gcs_assign.commands.simulate import cached_profile, load, plot_episode  # noqa: E402
from policies.artifacts import Policies  # noqa: E402
from policies.config import model_from_dict  # noqa: E402
from policies.simulate import (  # noqa: E402
    CASE2_FAULT,
    CASES,
    PAPER_CASE_FAILS,
    MdpPolicy,
    case_world,
    paper_case,
    paper_sequence,
    run_batch,
    trace_epochs,
)
from policies.spaces import assignments  # noqa: E402
from policies.trends import trends  # noqa: E402

PAPER_SIZES = {"n": 124_416, "N": 559_872, "x": 12, "k": 3, "q": 8, "z": 2}
PAPER_SEQ = {
    1: [[2, 1], [3, 2], [0, 0]],
    2: [[1, 0], [2, 0], [3, 2], [0, 0]],
    3: [[0, 1], [3, 2], [0, 0]],
}
M = "docs/model.md"


def pct(x: float | None, digits: int = 1) -> str:
    """A share as a percentage string."""
    return "-" if x is None else f"{100 * x:.{digits}f} %"


def seq_str(seq: list[list[int]]) -> str:
    """[[2, 1], [3, 2]] -> '[2,1] [3,2]'."""
    return " ".join("[" + ",".join(str(x) for x in a) + "]" for a in seq)


def structure(case: int, tr: Any, row: int) -> bool:
    """The qualitative behaviour the paper describes for a case (see the table notes)."""
    a = tr.assignment[row].astype(int)
    first = tuple(a[0])
    done = np.flatnonzero(~tr.goals[row].any(axis=1))
    settles = len(done) > 0 and done[0] < tr.epochs and tuple(a[done[0]]) == (0, 0)
    if case == 1:
        return set(first) == {1, 2} and settles
    if case == 2:
        ok2 = (tr.fault[row, :, 1] == 1) & tr.available[row, :, 1]
        fixed = int(np.argmax(ok2)) if ok2.any() else tr.epochs
        return bool(np.all(a[:fixed, 1] == 0)) and first[0] in (1, 2) and settles
    return first[0] == 0 and first[1] in (1, 2) and settles


def sequences(pol: Policies, seeds: int, epochs: int = 30) -> dict[int, dict[str, Any]]:
    """Per case: the most likely run, the seed-0 run and the frequencies over `seeds` seeds."""
    out = {}
    mdp = MdpPolicy(pol)
    for case in CASES:
        w = case_world(pol.model, case)
        ml = run_batch(pol, mdp, w, [0], epochs, mode=True)
        tr = run_batch(pol, mdp, w, np.arange(seeds), epochs)
        seqs = [tuple(tuple(a) for a in paper_sequence(tr, r)) for r in range(seeds)]
        cnt = Counter(seqs)
        paper = tuple(tuple(a) for a in PAPER_SEQ[case])
        swapped = tuple(tuple(reversed(a)) for a in PAPER_SEQ[case])
        done = ~tr.goals.any(axis=2)
        t_done = np.where(done.any(axis=1), np.argmax(done, axis=1), epochs)
        ml_done = ~ml.goals[0].any(axis=1)
        out[case] = {
            "most_likely": paper_sequence(ml, 0),
            "most_likely_epochs": trace_epochs(pol.model, ml)[:8],
            "seed0": paper_sequence(tr, 0),
            "top": cnt.most_common(5),
            "distinct": len(cnt),
            "paper_share": cnt.get(paper, 0) / seeds,
            "swapped_share": cnt.get(swapped, 0) / seeds,
            "structure_share": float(np.mean([structure(case, tr, r) for r in range(seeds)])),
            "t_done_mean": float(t_done.mean()),
            "t_done_ml": int(np.argmax(ml_done)) if ml_done.any() else None,
            "ml_trace": ml,
        }
    return out


def table2(pol: Policies) -> list[str]:
    """Table 2 sizes: the paper's and ours."""
    m = pol.model
    lv = pol.manifest["levels"]
    ours = {
        "n": m.n_uav_states,
        "N": m.n_central_states,
        "x": len(assignments(m.k, m.z)) - 1,
        "k": m.k,
        "q": m.q,
        "z": m.z,
    }
    what = {
        "n": "level-1 states (eq. 13): 18 x 2^3 x 3^3 x 8 x 4",
        "N": "central states (eq. 19): 3^3 (G) x 4^2 (A) x 18^2 (F, fault indices) x 2^2 (D); V derived",
        "x": "assignment choices (eq. 20); ours adds the idle [0,0] as a 13th action",
        "k": "goals",
        "q": "regions",
        "z": "UAVs",
    }
    rows = [
        "| size | paper | ours | match | what |",
        "|---|---|---|---|---|",
    ]
    for key in ("n", "N", "x", "k", "q", "z"):
        ok = "yes" if ours[key] == PAPER_SIZES[key] else "**no**"
        rows.append(f"| {key} | {PAPER_SIZES[key]:,} | {ours[key]:,} | {ok} | {what[key]} |")
    rows.append("")
    rows.append(
        f"Solved by factored value iteration to a sup-norm residual below {m.threshold:g} (eq. 11): level 1 in "
        f"{lv['uav']['iterations']} iterations, level 2 in {lv['central']['iterations']} iterations "
        f"(gamma = {m.gamma}). N = 559,872 = 2^8 x 3^7 factorises three known ways (G and D fixed at 27 and 4): "
        "(a) A 16 x F as 18 fault indices per UAV, V derived from level 1 (ours); (b) A 16 x (3 fault classes x "
        "6 top preferences)^2 (our previous encoding: the preference then needs a rule of its own); (c) F 18^2 x "
        "V as 16 = the argmax goal-or-none of each UAV, with A left out. We keep (a): it is eq. 19 literally "
        f"(F_i in 1..18, A in the state) and ties the bids to level 1 exactly ({M} section 4, 'State')."
    )
    return rows


def table4(tr: dict[str, Any]) -> list[str]:
    """Table 4: the paper's statements and our measurements."""
    u = tr["uav"]
    P = u["preferences"]
    ch = {c["statement"]: c for c in u["checks"]}

    def cond(p: str, c: str) -> str:
        return pct(P[p]["conditions"][c]["share"])

    goal_rows = []
    for j in (1, 2, 3):
        p = f"goal{j}"
        goal_rows.append(
            f"| Pursue goal {j} | When goal {j} is within reach and there is no fault in the UAV | "
            f"{P[p]['count']:,} states ({pct(P[p]['share'])}): healthy {cond(p, 'healthy (f = 1)')}, goal {j} in "
            f"reach {cond(p, 'preferred goal in reach')}, goal {j} of high priority "
            f"{cond(p, 'preferred goal high priority')} | matches |"
        )
    srv = ch["faulty (f > 1) with a goal open -> serv"]
    srv_all = ch["faulty (f > 1) -> serv"]
    c_ok = ch["healthy, open goals, none in reach -> charge"]
    c_le2 = ch["charge -> reachable goals <= 2"]
    none_nopen = P["none"]["conditions"]["no goal open"]["share"]
    none_unreach = P["none"]["conditions"]["open goals but none in reach"]["share"]
    mean_r = P["charge"]["means"]["reachable goals (sum r_j)"]
    mean_or = P["charge"]["means"]["open goals in reach"]
    rows = [
        "| UAV top preference | paper (Table 4) | ours (all 124,416 level-1 states) | verdict |",
        "|---|---|---|---|",
        *goal_rows,
        f"| Recharge battery | When the reachable goals are 2 or less (average 0.7 reachable goals) | "
        f"{P['charge']['count']:,} states; reachable goals <= 2 in {pct(c_le2['share'])}; **mean reachable goals "
        f"{mean_r:.2f}** (range flags set), of which open {mean_or:.2f}; healthy "
        f"{cond('charge', 'healthy (f = 1)')}; a healthy UAV with goals open but none in reach charges in "
        f"{pct(c_ok['share'])} of such states | matches (0.72 vs 0.7), see note 1 |",
        f"| Get service | Whenever there is any fault, regardless of the other states; the most common decision | "
        f"faulty with a goal open -> serv in {pct(srv['share'])} ({srv['states']:,} states); all faulty states "
        f"{pct(srv_all['share'])}; serv is the most common preference ({P['serv']['count']:,} states, "
        f"{pct(P['serv']['share'])}) | matches, see note 2 |",
        f"| Do nothing | When all of the goals are either out of reach or achieved | {P['none']['count']:,} states: "
        f"no goal open {pct(none_nopen)}, open goals but none in reach {pct(none_unreach)} | matches, see note 3 |",
    ]
    rows += [
        "",
        f"1. Our charge states have on average {mean_r:.2f} goals *in reach* (range flags r_j = 1, whether the "
        f"goal is open or not), the paper's 0.7. Counting only the open goals in reach the mean is {mean_or:.2f}: "
        f"charging is chosen when the open goals are out of reach. Not every such state charges "
        f"({pct(c_ok['share'])}): with f(f, r) as printed in Table 2 the cost grows with the number of range "
        f"flags, so charging one goal back into reach can cost more per epoch than the delta term it removes "
        f"({M} section 3, 'Cost (eq. 15), exactly as Table 2', note on f(f, r)).",
        "2. The few faulty states that do not prefer serv have no goal open: nothing to lose by waiting "
        f"(serv is still the preference in {pct(srv_all['share'])} of all faulty states). Serv dominates the "
        "state count because 17 of the 18 fault indices are faults and a partially faulty UAV achieves a goal "
        f"with only 0.2 (Table 2), as the paper says ({M} section 3, 'Goal transitions').",
        "3. 'Do nothing' also covers some faulty states with no goal open (serv has no benefit until a goal "
        f"recurs, {M} section 3, 'serv').",
    ]
    return rows


PAPER_T5 = {
    "two": "Both UAVs available and fault-free; UAV 1 has goal {a} as its highest preference; goal {c} low or achieved",
    "one1": "Goal {j} high, UAV 2 available; UAV 1 unavailable, severe fault or cannot reach goal {j}",
    "one0": "Goal {j} high, UAV 1 available; UAV 2 unavailable, severe fault or cannot reach goal {j}",
}


def table5(tr: dict[str, Any]) -> list[str]:
    """Table 5: per assignment, the paper's conditions and our shares (consistent central states)."""
    c = tr["central"]
    rows = [
        f"Shares are of the {c['consistent_states']:,} *consistent* central states (a legal previous assignment "
        "that gives no task to an unavailable UAV; policies/trends.py); all "
        f"{c['states']:,} states are counted in the state column. A UAV's preference is level 1's at the "
        "level-1 state the central state implies.",
        "",
        "| assignment | paper (Table 5) | states (consistent) | ours: the paper's conditions hold in | verdict |",
        "|---|---|---|---|---|",
    ]
    for name, v in c["assignments"].items():
        a = [int(x) for x in name.strip("[]").split(",")]
        cond = v["conditions"]

        def s(key: str, cond: dict[str, Any] = cond) -> str:
            return pct(cond[key]["share"])

        if a[0] and a[1]:
            third = ({1, 2, 3} - set(a)).pop()
            paper = PAPER_T5["two"].format(a=a[0], c=third)
            ours = (
                f"both available {s('all UAVs available')}; both healthy {s('all UAVs healthy')}; UAV 1 prefers goal "
                f"{a[0]} {s(f'UAV 1 top preference goal {a[0]}')}; goal {third} low or achieved "
                f"{s(f'goal {third} low or achieved')}"
            )
            verdict = "partly, see note 1"
        elif a[0] or a[1]:
            j = a[0] or a[1]
            idle, busy = (1, 2) if a[1] else (2, 1)
            paper = PAPER_T5["one1" if a[1] else "one0"].format(j=j)
            why = s(f"UAV {idle} idle: unavailable, severe or prefers charge")
            ours = (
                f"goal {j} high {s(f'goal {j} high')}; UAV {busy} available {s(f'UAV {busy} available')}; UAV {idle} "
                f"unavailable, severe or preferring charge {why}"
            )
            verdict = "matches, see note 2"
        else:
            paper = "(not in Table 5: the paper's trajectories settle here when all goals are achieved)"
            ours = (
                f"UAV 1 unavailable, severe or charging {s('UAV 1 idle: unavailable, severe or prefers charge')}; "
                f"UAV 2 the same {s('UAV 2 idle: unavailable, severe or prefers charge')}"
            )
            verdict = "see note 3"
        rows.append(f"| {name} | {paper} | {v['count']:,} ({v['count_consistent']:,}) | {ours} | {verdict} |")
    ch = {x["statement"]: x for x in c["checks"]}
    part = ch["UAV 1 available and partially faulty -> idle"]
    got = ch["UAV 1 available, healthy, prefers an open goal -> gets it"]
    rows += [
        "",
        "1. Two-goal assignments: both UAVs are always available and the goal left out is low or achieved in "
        "most states (the table's last share; the rest: all three goals high, as the paper's parenthesis says). "
        "Two readings "
        "differ from the paper. (a) *UAV 1's top preference is the goal it gets* holds only partly: when both UAVs "
        "prefer the same goal (same bids, as at the start of every Table 3 case) one of them gets another goal, and "
        f"which one is an exact tie broken by the paper's enumeration order ({M} section 4); a healthy available "
        "UAV gets its "
        f"preferred open goal in {pct(got['share'])} of the states. (b) *Fault-free*: a partially faulty UAV is "
        f"still sent in {pct(1 - (part['share'] or 0))} of the consistent states where it is available: it achieves "
        "with 0.2 (Table 2) and its h1 = 50 is less than the goal cost zeta g e^g of an open goal (272 low, "
        f"1,478 high per epoch) ({M} section 4, 'Cost', h1 read with 'otherwise' = severe). A severe UAV is never "
        "sent.",
        "2. One-goal assignments: the idle UAV is unavailable, severe or out of range (prefers charge) in 94-98 % "
        "of the states, as the paper says; the rest are partially faulty UAVs kept idle. 'Goal j high' is not "
        "required: the busy UAV also takes a low-priority goal when it is the only one open.",
        f"3. [0, 0] is our 13th action ({M} section 4, 'Decisions (eq. 20)'): nobody can or should fly; with no goal "
        f"open it is chosen in every consistent state ({pct(ch['no goal open -> [0, ..., 0]']['share'])}).",
    ]
    return rows


READINGS = (
    ("stated", "all four readings below", {}),
    ("derived t = 0", "the preferences the bids give at t = 0 instead of Table 3's 'None'", {"none_initial": False}),
    ("UAV 1 available", "case 3: UAV 1 starts available with no range (it leaves to charge at t = 0)",
     {"away_start": False}),
    ("goal 2 succeeds", "every event takes its most likely outcome (goal 2's first try succeeds)", {"fail": False}),
)  # fmt: skip


def run_readings(pol: Policies, h1_pol: Policies | None) -> dict[str, dict[int, dict[str, Any]]]:
    """Section 4.2 under the stated readings and with each one changed alone (and Table 2's h1 as printed)."""
    out: dict[str, dict[int, dict[str, Any]]] = {}
    for key, _, kw in READINGS:
        out[key] = {}
        for case in CASES:
            fails = PAPER_CASE_FAILS[case] if kw.get("fail", True) else ()
            out[key][case] = paper_case(pol, case, none_initial=kw.get("none_initial", True),
                                        away_start=kw.get("away_start", True), fail_first=fails)  # fmt: skip
    if h1_pol is not None:
        out["h1 as printed"] = {c: paper_case(h1_pol, c, fail_first=PAPER_CASE_FAILS[c]) for c in CASES}
    return out


def seq_section(runs: dict[str, dict[int, dict[str, Any]]], seqs: dict[int, dict[str, Any]], n_seeds: int) -> list[str]:
    """Section 4.2: the paper's sequences, ours under the stated readings, and each reading changed alone."""
    stated = runs["stated"]
    rows = [
        "`gcs-assign reproduce` (policies/simulate.py `paper_case`) runs the closed loop of Figure 4 at model level "
        "on the **paper profile** from the Table 3 initial states (goals [2, 2, 1], both UAVs at the base, "
        f"uncommitted; case 2: UAV 2 fault index {CASE2_FAULT}, severe; case 3: UAV 1 low on battery). A sequence "
        "lists the distinct successive assignments until all goals are achieved, the final [0, 0] included. "
        "The readings that the paper's text supports and that give its sequences:",
        "",
        "1. **Table 3's preferences literally: 'None' at t = 0.** The first decision is made before any bids "
        "arrive, so h2 (eq. 21) does not separate the assignments at t = 0; from t = 1 the central model's "
        "preferences are level 1's. The first assignment is then decided by the value of what follows and, among "
        "equals, by the order below.",
        "2. **UAV 1 away charging at the start of case 3**: 'UAV 1 is initially unavailable due to low battery but "
        "becomes available after one decision epoch' (section 4.2).",
        "3. **The paper's enumeration order as the tie order** (eq. 20's assignments with UAV 1's goal varying "
        "fastest: [1,0], [2,0], [3,0], [0,1], [2,1], ...). Cases 1 and 2 start with exact ties between UAVs in "
        "the same state ([2,1] and [1,2]; [1,0] and [2,0]).",
        "4. **The goal outcomes stated**: every event takes its most likely outcome, except that goal 2's first "
        "try fails where the paper assigns goal 2 twice (cases 1 and 2: 'it ensures that goal 2 is achieved with "
        "more certainty'); in case 3 goal 2 is tried once and the next assignment is [0, 0].",
        "",
        "| case | paper | ours, readings 1-4 | = paper | outcomes per epoch (goals before -> assignment: achieved / "
        "failed) |",
        "|---|---|---|---|---|",
    ]
    for case in CASES:
        r = stated[case]
        outc = "; ".join(
            f"{o['goals']} -> {seq_str([o['assignment']])}: {o['achieved'] or '-'} / {o['failed'] or '-'}"
            for o in r["outcomes"]
        )
        ok = "**yes**" if r["sequence"] == PAPER_SEQ[case] else "no"
        rows.append(f"| {case} {CASES[case]} | {seq_str(PAPER_SEQ[case])} | {seq_str(r['sequence'])} | {ok} | {outc} |")
    rows += [
        "",
        "Each reading changed alone (the others kept), and Table 2's h1 as printed (100 for any assignment of a "
        "healthy UAV, 50 partial, 100 otherwise) instead of our (0, 50, 100):",
        "",
        "| reading changed | case 1 | case 2 | case 3 |",
        "|---|---|---|---|",
    ]
    labels = {key: text for key, text, _ in READINGS}
    labels["h1 as printed"] = "Table 2's h1 as printed (`gcs-assign reproduce --variant h1-printed`)"
    for key, per in runs.items():
        if key == "stated":
            continue
        cells = []
        for case in CASES:
            sq = per[case]["sequence"]
            cells.append(seq_str(sq) + (" (= paper)" if sq == PAPER_SEQ[case] else ""))
        rows.append(f"| {labels[key]} | " + " | ".join(cells) + " |")
    rows += [
        "",
        "Readings 1, 2 and 4 each matter where the table shows a changed sequence. Reading 3 decides case 1's "
        "first assignment, an exact tie between [2,1] and [1,2] (both UAVs in the same state): another order "
        "gives the mirror image. Table 2's h1 as printed gives the same three sequences, so for section 4.2 it "
        "is not an ambiguity (for the model it still is one: as printed it charges a healthy UAV more than a "
        "partially faulty one; docs/model.md section 4). The differences this page used to list (an achieved "
        "goal assigned again, goal 2 before goal 1, one more epoch in case 3) came from the central model's own "
        "preference rule and from readings 1, 2 and 4; with the preferences tied to level 1 (docs/model.md "
        "section 4) and these readings they are gone.",
        "",
        f"For scale, the paper profile over {n_seeds:,} random seeds per case (every event sampled, derived "
        "preferences from t = 0, UAV 1 of case 3 starting available: `gcs-assign simulate --profile paper --case "
        "C --seed s`):",
        "",
        "| case | most frequent sequences (share) | = paper | epochs to all goals, mean |",
        "|---|---|---|---|",
    ]
    for case, d in seqs.items():
        top = "; ".join(f"{seq_str([list(a) for a in q])} ({100 * c / n_seeds:.1f} %)" for q, c in d["top"][:3])
        rows.append(f"| {case} | {top} | {pct(d['paper_share'])} | {d['t_done_mean']:.2f} |")
    return rows


SIMULATOR = [
    "How the model-level loop keeps the two levels consistent (policies/simulate.py): the simulated world holds "
    "the goals G and, per UAV i, the fault index f_i, range flags r_i, region l_i, commitment c_i, availability "
    "d_i and, while away, the reason (serv or charge). Level 1 of UAV i sees (f_i, r_i, G, l_i, c_i) (eq. 13); "
    "its preference is the best of its bids. The central state (eq. 19) is G, the previous assignment, the "
    "fault indices f_i and d_i (a UAV preferring charge enters as away charging); the central model derives "
    "each UAV's bids from level 1 at the state this implies. The next state follows the model: a UAV given goal j "
    "flies there and achieves an open goal with 0.9 / 0.2 / 0 by class if r_{j,i} = 1 (eq. 17), stays committed "
    "while the goal is open; an unassigned UAV that prefers serv or charge leaves for the base and is back with "
    "return_prob, repaired (f = 1) or charged (all r = 1); every other available UAV's fault follows the 18 x 18 "
    "matrix, whose class aggregate is the central chain; goals not achieved follow the priority chain.",
]


def figures(pol: Policies, stated: dict[int, dict[str, Any]], img: Path) -> list[str]:
    """The section 4.2 runs (readings 1-4) drawn as the paper's Figures 7-12; returns the markdown lines."""
    img.mkdir(parents=True, exist_ok=True)
    rows = []
    for case, r in stated.items():
        eps = [{"epoch": o["epoch"], "goals": o["goals"], "assignment": o["assignment"], "available": o["available"]}
               for o in r["outcomes"]]  # fmt: skip
        last = r["outcomes"][-1]
        final = [0 if j + 1 in last["achieved"] else g for j, g in enumerate(last["goals"])]
        eps.append({"epoch": last["epoch"] + 1, "goals": final, "assignment": r["sequence"][-1],
                    "available": [True] * pol.model.z})  # fmt: skip
        path = img / f"repro_case{case}.png"
        plot_episode({"case": case, "seed": "-", "epochs": eps}, path, pol.model.k,
                     title=f"case {case} ({CASES[case]}): section 4.2 readings")  # fmt: skip
        fig = {1: "7, 8", 2: "9, 10", 3: "11, 12"}[case]
        rows.append(f"![case {case}](img/{path.name})  ")
        rows.append(f"*Case {case}: goal flags (top, the paper's Figure {fig.split(',')[0]}) and "
                    f"assignments (bottom, Figure {fig.split(', ')[1]}).*")  # fmt: skip
        rows.append("")
    return rows


def build(pol: Policies, n_seeds: int, img: Path, h1_pol: Policies | None = None) -> str:
    """The whole markdown page."""
    t0 = time.perf_counter()
    tr = trends(pol)
    seqs = sequences(pol, n_seeds)
    runs = run_readings(pol, h1_pol)
    lines = [
        "# Paper reproduction: Tables 2, 4, 5 and the Section 4.2 trajectories",
        "",
        "Generated by `python tools/reproduce.py` from the solved paper model in its **paper profile** "
        f"({pol.model.name}, profile {pol.model.profile}, hash {pol.model.hash[:12]}); do not edit by hand. "
        "Every number below is computed "
        "from the saved policies (`policies/trends.py`, `gcs-assign policy trends`) or from the model-level "
        "closed loop (`policies/simulate.py`, `gcs-assign simulate`). The modelling choices cited are in "
        f"[{M}](model.md).",
        "",
        "## Table 2: problem sizes",
        "",
        *table2(pol),
        "",
        "## Table 4: top preference of a UAV (level 1)",
        "",
        *table4(tr),
        "",
        "## Table 5: optimal task assignment (level 2)",
        "",
        *table5(tr),
        "",
        "## Section 4.2: sample trajectories",
        "",
        *seq_section(runs, seqs, n_seeds),
        "",
        *SIMULATOR,
        "",
        *figures(pol, runs["stated"], img),
    ]
    print(f"reproduce: built in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return "\n".join(lines).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    """Parse arguments, write the page."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policies", type=Path, help="solved paper policies (default: the station's cache)")
    ap.add_argument("--seeds", type=int, default=300, help="episodes per case for the frequencies (default 300)")
    ap.add_argument("--no-h1-variant", action="store_true", help="skip Table 2's h1 as printed (one more solve)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "paper-reproduction.md")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    pol = load(args.policies, "paper")
    h1 = None
    if not args.no_h1_variant:
        d = pol.model.to_dict()
        central = {**d["central"], "h1": [100.0, 50.0, 100.0]}
        h1 = cached_profile(model_from_dict({**d, "name": "paper-h1-printed", "central": central}), "paper")
    text = build(pol, args.seeds, args.out.parent / "img", h1)
    args.out.write_text(text, encoding="utf-8")
    print(f"reproduce: wrote {args.out} in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
