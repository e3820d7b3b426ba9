"""Shared pytest setup: the `sitl` marker's skip logic and the fixtures that start real ArduCopter SITL."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tests/sitl_harness.py importable from any rootdir

import sitl_harness

SITL_DIR = sitl_harness.find_sitl_dir()
SITL_SKIP = sitl_harness.skip_reason(SITL_DIR)
SITL_BUDGET_S = 600.0  # all SITL tests together (issue 12 item 9): the watchdog of each fleet ends at this bound
_SITL_USED = {"wall_s": 0.0}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Skip every test marked `sitl` with a clear reason when the binary is not there."""
    if SITL_SKIP is None:
        return
    mark = pytest.mark.skip(reason=SITL_SKIP)
    for item in items:
        if item.get_closest_marker("sitl") is not None:
            item.add_marker(mark)


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    """Say how much wall time the SITL instances used (the issue bounds it at 10 minutes)."""
    if _SITL_USED["wall_s"] > 0:
        terminalreporter.write_line(
            f"sitl: instances ran {_SITL_USED['wall_s']:.0f} s wall in all (budget {SITL_BUDGET_S:.0f} s)"
        )


@pytest.fixture(scope="session")
def sitl_dir() -> Path:
    """The folder holding arducopter, copter.parm and quad10ah.json (skips when absent)."""
    if SITL_SKIP is not None or SITL_DIR is None:
        pytest.skip(SITL_SKIP or "no SITL")
    return SITL_DIR


def _remaining() -> float:
    return SITL_BUDGET_S - _SITL_USED["wall_s"]


@pytest.fixture
def sitl_fleet(sitl_dir: Path, tmp_path: Path) -> Iterator[Callable[..., sitl_harness.SitlFleet]]:
    """A factory: `sitl_fleet(n, speedup=5, max_wall_s=...)` starts n instances (sysid 1..n) sending to one UDP
    port; every instance is ended by pid when the test ends, passes or fails, or when its bound passes."""
    started: list[sitl_harness.SitlFleet] = []

    def make(n: int, *, speedup: float = 5.0, max_wall_s: float = 300.0, **kwargs: object) -> sitl_harness.SitlFleet:
        left = _remaining()
        if left < 30:
            pytest.fail(f"SITL wall budget of {SITL_BUDGET_S:.0f} s used up")
        f = sitl_harness.SitlFleet(
            n,
            sitl_dir=sitl_dir,
            speedup=speedup,
            max_wall_s=min(max_wall_s, left),
            root=tmp_path,
            keep=True,
            **kwargs,
        )
        started.append(f)
        f.start()
        return f

    yield make
    for f in started:
        f.stop()
        if f.t0:
            _SITL_USED["wall_s"] += time.monotonic() - f.t0


@pytest.fixture(scope="session")
def sitl_policies(sitl_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """See _solve_once."""
    return _solve_once(tmp_path_factory)[0]


@pytest.fixture(scope="session")
def sitl_policy(sitl_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> object:
    """The paper model's solved policies (every SITL mission variant uses the paper preset)."""
    return _solve_once(tmp_path_factory)[1]


_SOLVED: list[tuple[Path, object]] = []


def _solve_once(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    """A policy cache directory holding the paper model solved once (`GCS_ASSIGN_CACHE` for station processes);
    $GCS_ASSIGN_CACHE itself when set, so that a developer's cache is reused."""
    import os

    from gcs_assign.mission import default_mission
    from gcs_assign.provision import obtain_policies

    if _SOLVED:
        return _SOLVED[0]
    old = os.environ.get("GCS_ASSIGN_CACHE")
    cache = Path(old) if old else tmp_path_factory.mktemp("sitl-policies")
    os.environ["GCS_ASSIGN_CACHE"] = str(cache)
    try:
        policy = obtain_policies(default_mission(), progress=None, say=lambda s: None)
    finally:
        if old is None:
            os.environ.pop("GCS_ASSIGN_CACHE", None)
    _SOLVED.append((cache, policy))
    return cache, policy


@pytest.fixture
def state_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A fresh control-state directory for the station's control files, and no token in the environment."""
    folder = tmp_path / "state"
    monkeypatch.setenv("GCS_ASSIGN_STATE_DIR", str(folder))
    monkeypatch.delenv("GCS_ASSIGN_TOKEN", raising=False)
    return folder
