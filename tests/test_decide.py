"""The decision core wires level-1 bids into the central policy with the right commitments and names."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from gcs_assign.decide import UavInput, commitment_of, decide, decision_names, preference_names


class RecordingPolicy:
    """A fake policy that records its calls and prefers goal (sysid) for each UAV."""

    def __init__(self) -> None:
        self.level1_calls: list[tuple] = []
        self.central_calls: list[tuple] = []
        self.range_calls: list[list[tuple[int, ...]] | None] = []

    def uav_values(self, fault, range_flags, goals, location, commitment) -> np.ndarray:
        self.level1_calls.append((fault, tuple(range_flags), tuple(goals), location, commitment))
        v = np.full(len(goals) + 3, -100.0)
        v[location - 1] = -1.0  # prefers the goal numbered like its location
        return v

    def preference(self, values: np.ndarray, commitment: int, goals=None) -> int:
        return int(np.argmax(values))

    def central_assignment(
        self,
        goals: Sequence[int],
        assignment: Sequence[int],
        faults: Sequence[int],
        preferences: Sequence[int],
        available: Sequence[bool],
        range_flags: Sequence[Sequence[int]] | None = None,
    ) -> tuple[int, ...]:
        call = (tuple(goals), tuple(assignment), tuple(faults), tuple(preferences), tuple(available))
        self.range_calls.append(None if range_flags is None else [tuple(r) for r in range_flags])
        self.central_calls.append(call)
        return tuple(p + 1 if a and p < len(goals) else 0 for p, a in zip(preferences, available, strict=True))


def test_names_follow_eq14_and_table4() -> None:
    assert decision_names(3) == ["goal1", "goal2", "goal3", "serv", "charge", "continue"]
    assert preference_names(2) == ["goal1", "goal2", "serv", "charge", "none"]


def test_commitment_is_zero_for_achieved_goal() -> None:
    assert commitment_of((2, 1), (2, 2, 1), 0) == 2
    assert commitment_of((2, 1), (2, 0, 1), 0) == 0
    assert commitment_of((0, 3), (2, 2, 1), 1) == 3


def test_decide_passes_state_and_reports_changes() -> None:
    pol = RecordingPolicy()
    uavs = [
        UavInput(sysid=1, fault=1, range_flags=(1, 1, 1), location=2, available=True),
        UavInput(sysid=2, fault=12, range_flags=(1, 0, 1), location=1, available=False),
    ]
    d = decide(pol, epoch=3, trigger="fault", goals=(2, 2, 1), assignment=(2, 1), uavs=uavs)
    # commitments: UAV 1 assigned goal 2 (open), UAV 2 goal 1 (open)
    assert pol.level1_calls == [(1, (1, 1, 1), (2, 2, 1), 2, 2), (12, (1, 0, 1), (2, 2, 1), 1, 1)]
    assert pol.central_calls == [((2, 2, 1), (2, 1), (1, 12), (1, 0), (True, False))]
    assert pol.range_calls == [[(1, 1, 1), (1, 0, 1)]]  # eq. 8 flags reach the central look-up
    assert d.assignment == (2, 0)
    assert d.changed == (False, True)
    assert d.preferences == ("goal2", "goal1")
    assert d.bids[0]["goal2"] == -1.0 and d.bids[0]["continue"] == -100.0
    assert d.inputs()["uavs"][1]["fault"] == 12


def test_cause_limiter_bounds_each_cause_per_window_holds_the_rest_and_never_holds_start() -> None:
    from gcs_assign.decide import CauseLimiter

    lim = CauseLimiter(per_cause=3, total=5, window_s=60.0)
    admitted = [lim.admit(["uav1:range"], float(t))[0] for t in range(10)]
    assert sum(1 for a in admitted if a) == 3 and lim.held_count["uav1:range"] == 7
    allowed, held = lim.admit(["uav1:range", "uav2:fault", "start"], 10.0)
    assert allowed == ["uav2:fault", "start"] and held == ["uav1:range"]
    assert lim.admit(["uav1:range"], 60.5)[0] == ["uav1:range"]  # the first one left the window
    for t in range(5):  # the total bound holds other causes too
        lim.admit([f"goal{t}:operator"], 61.0 + t)
    assert lim.admit(["uav3:region"], 66.0) == ([], ["uav3:region"])
