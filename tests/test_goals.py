"""Goal bookkeeping: operator changes, achievements, recurrence."""

from __future__ import annotations

import pytest

from gcs_assign.goals import GoalBook, parse_priority


def test_parse_priority() -> None:
    assert parse_priority("HIGH") == 2
    assert parse_priority(" low ") == 1
    assert parse_priority(0) == 0
    for bad in ("urgent", 3, -1, True, None, 1.5):
        with pytest.raises(ValueError):
            parse_priority(bad)


def test_achieve_and_recur() -> None:
    book = GoalBook([2, 2, 1], recurring=[False, True, False], recur_after_s=[0, 100.0, 0], recur_priority=[2, 1, 1])
    ev = book.achieve(2, sim_time=10.0)
    assert ev is not None and ev.priority == 0 and book.snapshot() == (2, 0, 1)
    assert book.achieve(2, sim_time=11.0) is None  # already achieved: no double count
    assert book.tick(109.0) == []
    (back,) = book.tick(110.0)
    assert (back.goal, back.priority, back.reason) == (2, 1, "recurred")
    assert book.snapshot() == (2, 1, 1)
    assert book.achieved_count == [0, 1, 0]
    # a non-recurring goal stays achieved
    book.achieve(1, 120.0)
    assert book.tick(10_000.0) == [] and book.snapshot()[0] == 0


def test_operator_change_cancels_recurrence_and_rejects_unknown_goal() -> None:
    book = GoalBook([2, 0], recurring=[True, True], recur_after_s=[5.0, 5.0])
    book.achieve(1, 0.0)
    assert book.set_priority(1, "none", 1.0) is None  # unchanged value, but the recurrence is cancelled
    assert book.tick(100.0) == []
    ev = book.set_priority(2, "high", 2.0)
    assert ev is not None and ev.reason == "operator" and book.snapshot() == (0, 2)
    with pytest.raises(KeyError):
        book.set_priority(3, "low", 0.0)
    assert book.as_list()[1]["priority"] == "high"
