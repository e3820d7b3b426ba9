"""The model-level closed loop for team artifacts (`gcs-assign simulate --policies DIR --planner ...` when the
central level is decided by multiagent rollout): the vectorised dynamics and eq. 21 cost of
policies.rollout.FastModel, charged with the stored level-1 preferences, so no dense bids are needed.

FastModel.step draws the same outcomes from the same uniforms as policies.simulate.Dynamics.step (tested in
tests/test_teams_rollout.py), so a report here is the one policies.simulate.run_planner would give with bids.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from policies.artifacts import TeamPolicies
from policies.rollout import FastModel, _State
from policies.simulate import (
    BatchPolicy,
    World,
    case_world,
    decide_batch,
    episode_uniforms,
    planner_report,
    random_world,
)
from policies.spaces import preference_names


def team_fast_model(pol: TeamPolicies) -> FastModel:
    """The artifact's model as FastModel (stored preference table and H table)."""
    return FastModel(pol.model, np.asarray(pol.prefs), np.asarray(pol.h_table))


def run_team_planner(
    pol: TeamPolicies,
    planner: BatchPolicy,
    *,
    seed: int,
    epochs: int,
    episodes: int,
    case: int | None = None,
) -> dict[str, Any]:
    """M episodes (seeds seed..seed+M-1; the start of policies.simulate.random_world, or a Table 3 case),
    one decision at a time and each timed in CPU time; the report of policies.simulate.run_planner."""
    model = pol.model
    fast = getattr(planner, "fast", None)  # TeamPolicies.planner()'s: the same model and tables, built once
    if fast is None or fast.model is not model:
        fast = team_fast_model(pol)
    names = preference_names(model)
    seeds = np.arange(seed, seed + episodes)
    costs, ms, first = [], [], None
    for e, s in enumerate(seeds):
        w: World = case_world(model, case) if case is not None else random_world(model, [s])
        u = episode_uniforms([s], epochs, fast.n_uniforms)
        total, trace = 0.0, []
        for t in range(epochs):
            t0 = time.process_time()
            prefs, mu = decide_batch(planner, w)
            ms.append((time.process_time() - t0) * 1000.0)
            st = _State.of(w)
            ref = np.where(st.available, fast.ref_prefs(st), st.away)
            total += model.gamma**t * float(fast.cost(st, mu, ref)[0])
            if e == 0:
                trace.append(
                    {
                        "epoch": t,
                        "goals": [int(x) for x in w.goals[0]],
                        "assignment": [int(x) for x in mu[0]],
                        "faults": [int(x) for x in w.fault[0]],
                        "available": [bool(x) for x in w.available[0]],
                        "preferences": [names[int(p)] for p in prefs[0]],
                    }
                )
            w = fast.step(st, prefs, mu, u[:, t]).world()
        costs.append(total)
        if e == 0:
            first = trace
    return planner_report(planner.name, costs, np.array(ms), first)
