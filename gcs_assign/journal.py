"""Crash-safe station state: an SQLite journal in WAL mode (goal priorities, achievements, assignments, events).

Every change the station makes is committed before it acts on it, so `kill -9` and a restart resume the
mission: the last priorities, achieved goals and assignments are read back, and the event history is kept.
"""

from __future__ import annotations

import json
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

SCHEMA_VERSION = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    wall REAL NOT NULL,
    sim REAL NOT NULL,
    kind TEXT NOT NULL,
    data TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS goals (goal INTEGER PRIMARY KEY, priority INTEGER NOT NULL, achieved INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS assignment (uav INTEGER PRIMARY KEY, goal INTEGER NOT NULL);
"""


class JournalError(Exception):
    """The journal file cannot be used (corrupt, another mission's, or newer schema)."""


@dataclass(frozen=True)
class Resumed:
    """What a restarted station reads back from its journal."""

    priorities: tuple[int, ...]
    achieved: tuple[int, ...]
    assignment: tuple[int, ...]
    epoch: int
    events: int


class Journal:
    """An append-only event log plus the current mission state, in one SQLite file (WAL, synchronous=FULL)."""

    def __init__(self, path: str | Path, mission_key: str) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._db = sqlite3.connect(str(self.path), isolation_level=None, check_same_thread=False)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.executescript(_SCHEMA)
            meta = dict(self._db.execute("SELECT key, value FROM meta").fetchall())
        except sqlite3.DatabaseError as exc:
            raise JournalError(f"{self.path}: not a usable journal ({exc})") from exc
        if not meta:
            with self._tx():
                self._db.execute("INSERT INTO meta VALUES ('schema', ?)", (str(SCHEMA_VERSION),))
                self._db.execute("INSERT INTO meta VALUES ('mission', ?)", (mission_key,))
                self._db.execute("INSERT INTO meta VALUES ('epoch', '0')")
        elif meta.get("mission") != mission_key:
            raise JournalError(
                f"{self.path}: journal belongs to another mission ({meta.get('mission')!r}, expected {mission_key!r})"
            )
        elif int(meta.get("schema", "0")) > SCHEMA_VERSION:
            raise JournalError(f"{self.path}: journal schema {meta.get('schema')} is newer than {SCHEMA_VERSION}")

    def _tx(self) -> sqlite3.Connection:
        return _Tx(self._db)  # type: ignore[return-value]

    def resume(self) -> Resumed | None:
        """The saved state, or None if the journal holds no mission state yet."""
        goals = self._db.execute("SELECT goal, priority, achieved FROM goals ORDER BY goal").fetchall()
        if not goals:
            return None
        assign = self._db.execute("SELECT uav, goal FROM assignment ORDER BY uav").fetchall()
        epoch = int(self._db.execute("SELECT value FROM meta WHERE key='epoch'").fetchone()[0])
        (n_events,) = self._db.execute("SELECT COUNT(*) FROM events").fetchone()
        return Resumed(
            priorities=tuple(int(p) for _, p, _ in goals),
            achieved=tuple(int(a) for _, _, a in goals),
            assignment=tuple(int(g) for _, g in assign),
            epoch=epoch,
            events=int(n_events),
        )

    def save_goals(self, priorities: list[int] | tuple[int, ...], achieved: list[int] | tuple[int, ...]) -> None:
        """Store every goal's priority and achievement count (one transaction, fsynced)."""
        with self._tx():
            for j, (p, a) in enumerate(zip(priorities, achieved, strict=True), start=1):
                self._db.execute("INSERT OR REPLACE INTO goals VALUES (?, ?, ?)", (j, int(p), int(a)))

    def save_assignment(self, assignment: tuple[int, ...] | list[int], epoch: int) -> None:
        """Store the current assignment and decision epoch (one transaction, fsynced)."""
        with self._tx():
            for i, g in enumerate(assignment):
                self._db.execute("INSERT OR REPLACE INTO assignment VALUES (?, ?)", (i, int(g)))
            self._db.execute("INSERT OR REPLACE INTO meta VALUES ('epoch', ?)", (str(int(epoch)),))

    def record(self, kind: str, sim: float, **data: Any) -> None:
        """Append one event to the history."""
        with self._tx():
            self._db.execute(
                "INSERT INTO events (wall, sim, kind, data) VALUES (?, ?, ?, ?)",
                (time.time(), float(sim), kind, json.dumps(data, default=str, sort_keys=True)),
            )

    def events(self, kind: str | None = None) -> list[dict[str, Any]]:
        """The event history, oldest first (optionally of one kind)."""
        q = "SELECT id, wall, sim, kind, data FROM events"
        rows = self._db.execute(q + (" WHERE kind = ?" if kind else "") + " ORDER BY id", (kind,) if kind else ())
        return [{"id": i, "wall": w, "sim": s, "kind": k, **json.loads(d)} for i, w, s, k, d in rows.fetchall()]

    def close(self) -> None:
        """Close the database (a WAL checkpoint happens on close)."""
        self._db.close()


class _Tx:
    """BEGIN IMMEDIATE ... COMMIT, rolled back on error."""

    def __init__(self, db: sqlite3.Connection) -> None:
        self.db = db

    def __enter__(self) -> sqlite3.Connection:
        self.db.execute("BEGIN IMMEDIATE")
        return self.db

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        self.db.execute("COMMIT" if exc_type is None else "ROLLBACK")
