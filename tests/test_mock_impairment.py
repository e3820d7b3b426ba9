"""Link impairment: seeded, and each effect at roughly its configured rate."""

from __future__ import annotations

import random

import pytest

from sitl_mock.impairment import Impairment, ImpairmentParams

PKT = bytes(range(40))


def run(params: ImpairmentParams, n: int = 4000, seed: str = "s") -> list[list[tuple[float, bytes]]]:
    imp = Impairment(params, random.Random(seed))
    return [imp.apply(PKT) for _ in range(n)]


def test_perfect_link_passes_through() -> None:
    assert run(ImpairmentParams(), 10) == [[(0.0, PKT)]] * 10


def test_seeded_and_reproducible() -> None:
    p = ImpairmentParams(loss_pct=10, jitter_ms=5, duplicate_pct=5, corrupt_pct=5, reorder_pct=5)
    assert run(p, seed="a") == run(p, seed="a")
    assert run(p, seed="a") != run(p, seed="b")


def test_loss_rate() -> None:
    out = run(ImpairmentParams(loss_pct=20))
    lost = sum(1 for d in out if not d) / len(out)
    assert lost == pytest.approx(0.20, abs=0.03)


def test_latency_and_jitter_bounds() -> None:
    out = run(ImpairmentParams(latency_ms=50, jitter_ms=20), 500)
    delays = [d[0][0] for d in out]
    assert min(delays) >= 0.050 and max(delays) <= 0.070
    assert max(delays) - min(delays) > 0.01


def test_duplication_reorder_corruption() -> None:
    out = run(ImpairmentParams(duplicate_pct=10, reorder_pct=10, reorder_ms=30, corrupt_pct=10))
    dups = sum(1 for d in out if len(d) == 2) / len(out)
    held = sum(1 for d in out if d[0][0] >= 0.030) / len(out)
    bad = sum(1 for d in out if d[0][1] != PKT) / len(out)
    assert dups == pytest.approx(0.10, abs=0.03)
    assert held == pytest.approx(0.10, abs=0.03)
    assert bad == pytest.approx(0.10, abs=0.03)
    for d in out:
        if d[0][1] != PKT:  # exactly one byte differs
            assert sum(a != b for a, b in zip(d[0][1], PKT, strict=True)) == 1


@pytest.mark.parametrize("kw", [{"loss_pct": 120}, {"latency_ms": -1}, {"corrupt_pct": -0.1}])
def test_invalid(kw: dict) -> None:
    with pytest.raises(ValueError):
        ImpairmentParams(**kw)


def test_from_mapping_rejects_unknown() -> None:
    assert ImpairmentParams.from_mapping({"loss_pct": 5}).loss_pct == 5.0
    with pytest.raises(ValueError, match="unknown"):
        ImpairmentParams.from_mapping({"los_pct": 5})
