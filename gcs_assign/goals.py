"""Goal priorities at runtime: operator changes, achievements and recurrence (pure, no I/O)."""

from __future__ import annotations

from dataclasses import dataclass, field

PRIORITY_NAMES = {0: "none", 1: "low", 2: "high"}
PRIORITY_VALUES = {v: k for k, v in PRIORITY_NAMES.items()}


def parse_priority(value: object) -> int:
    """Turn 'none'|'low'|'high' (any case), 0|1|2 or '0'|'1'|'2' into the priority of eq. 13; ValueError otherwise."""
    if isinstance(value, int) and not isinstance(value, bool) and value in PRIORITY_NAMES:
        return value
    if isinstance(value, str):
        text = value.strip().lower()
        if text in PRIORITY_VALUES:
            return PRIORITY_VALUES[text]
        if text in ("0", "1", "2"):
            return int(text)
    raise ValueError(f"bad priority {value!r}: expected none, low, high or 0, 1, 2")


@dataclass
class GoalEvent:
    """A change of one goal's priority, with why it happened."""

    goal: int
    priority: int
    reason: str  # "operator" | "achieved" | "recurred" | "restored"
    sim_time: float


@dataclass
class GoalBook:
    """The k goal priorities, their achievements and scheduled recurrences."""

    priorities: list[int]
    recurring: list[bool] = field(default_factory=list)
    recur_after_s: list[float] = field(default_factory=list)
    recur_priority: list[int] = field(default_factory=list)
    achieved_count: list[int] = field(default_factory=list)
    _due: dict[int, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        k = len(self.priorities)
        for p in self.priorities:
            parse_priority(p)
        self.recurring = self.recurring or [False] * k
        self.recur_after_s = self.recur_after_s or [0.0] * k
        self.recur_priority = self.recur_priority or [max(1, p) for p in self.priorities]
        self.achieved_count = self.achieved_count or [0] * k
        if not (len(self.recurring) == len(self.recur_after_s) == len(self.recur_priority) == k):
            raise ValueError("recurrence settings must have one entry per goal")

    @property
    def k(self) -> int:
        """Number of goals."""
        return len(self.priorities)

    def snapshot(self) -> tuple[int, ...]:
        """The priorities as a tuple (the G of eq. 13/19)."""
        return tuple(self.priorities)

    def _check(self, goal: int) -> None:
        if not 1 <= goal <= self.k:
            raise KeyError(f"unknown goal {goal} (goals are 1..{self.k})")

    def set_priority(self, goal: int, priority: object, sim_time: float) -> GoalEvent | None:
        """Operator change of one goal's priority; None if it did not change. Cancels a pending recurrence."""
        self._check(goal)
        p = parse_priority(priority)
        self._due.pop(goal, None)
        if self.priorities[goal - 1] == p:
            return None
        self.priorities[goal - 1] = p
        return GoalEvent(goal, p, "operator", sim_time)

    def achieve(self, goal: int, sim_time: float) -> GoalEvent | None:
        """Mark a goal achieved: its priority becomes 0, and a recurring goal is scheduled to come back."""
        self._check(goal)
        if self.priorities[goal - 1] == 0:
            return None
        self.priorities[goal - 1] = 0
        self.achieved_count[goal - 1] += 1
        if self.recurring[goal - 1]:
            self._due[goal] = sim_time + self.recur_after_s[goal - 1]
        return GoalEvent(goal, 0, "achieved", sim_time)

    def tick(self, sim_time: float) -> list[GoalEvent]:
        """Raise the recurring goals whose time has come."""
        events = []
        for goal, due in sorted(self._due.items()):
            if sim_time >= due:
                del self._due[goal]
                p = self.recur_priority[goal - 1]
                self.priorities[goal - 1] = p
                events.append(GoalEvent(goal, p, "recurred", sim_time))
        return events

    def as_list(self) -> list[dict[str, object]]:
        """The goals for the control API: id, priority name and value, achieved count, recurrence due."""
        return [
            {
                "id": j,
                "priority": PRIORITY_NAMES[p],
                "value": p,
                "achieved": self.achieved_count[j - 1],
                "recurs_at": self._due.get(j),
            }
            for j, p in enumerate(self.priorities, start=1)
        ]
