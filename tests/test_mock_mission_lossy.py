"""Property: over a lossy, duplicating, reordering channel a retrying uploader and the mission server
never splice missions: the stored plan is always the old or the new one, ACCEPTED means the new one,
and a stalled server always returns to idle."""

from __future__ import annotations

import heapq
import itertools
import random
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st
from test_mock_support import M, plan, wire

from sitl_mock.impairment import Impairment, ImpairmentParams
from sitl_mock.mission import MissionItem, MissionServer

HOME = plan()[0]
RESULTS: list[int] = []  # outcomes seen (the last test checks the property was not vacuous)


def fields(it: Any) -> tuple:
    return (it.seq, it.frame, it.command, it.x, it.y, it.z)


class Uploader:
    """A GCS-side upload in the spirit of the spec: 1.5 s timeout, 5 retries, resend the last message."""

    def __init__(self, items: list[Any]) -> None:
        self.items = items
        self.last: Any = M.MAVLink_mission_count_message(1, 1, len(items), 0)
        self.retries = 0
        self.deadline = 1.5
        self.result: int | None = None

    def start(self) -> list[Any]:
        return [self.last]

    def on_message(self, m: Any, now: float) -> list[Any]:
        if self.result is not None:
            return []
        if m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and 0 <= m.seq < len(self.items):
            self.last = self.items[m.seq]
            self.retries = 0
            self.deadline = now + 1.5
            return [self.last]
        if m.get_type() == "MISSION_ACK" and m.type != M.MAV_MISSION_INVALID_SEQUENCE:
            self.result = m.type
        return []

    def tick(self, now: float) -> list[Any]:
        if self.result is not None or now < self.deadline:
            return []
        if self.retries >= 5:
            self.result = -1  # gave up
            return []
        self.retries += 1
        self.deadline = now + 1.5
        return [self.last]


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, 15),
    loss=st.floats(0, 70),
    dup=st.floats(0, 20),
    reorder=st.floats(0, 20),
    seed=st.integers(0, 10_000),
)
def test_lossy_upload_is_atomic_and_never_sticks(n: int, loss: float, dup: float, reorder: float, seed: int) -> None:
    old = plan(*[(10.0 * i, 0.0, 10.0) for i in range(3)])
    new = plan(*[(0.0, 7.0 * i, 15.0) for i in range(n)])
    now = 0.0
    home = MissionItem.from_msg(wire(HOME))
    srv = MissionServer(1, 1, lambda: home)
    srv.set_items([MissionItem.from_msg(wire(m)) for m in old])
    params = ImpairmentParams(loss_pct=loss, duplicate_pct=dup, reorder_pct=reorder, latency_ms=5, jitter_ms=5)
    up_ch = Impairment(params, random.Random(f"{seed}:up"))
    down_ch = Impairment(params, random.Random(f"{seed}:down"))
    queue: list[tuple[float, int, str, Any]] = []
    order = itertools.count()

    def to_vehicle(msgs: list[Any]) -> None:
        for m in msgs:
            for delay, data in up_ch.apply(m.pack(M.MAVLink(None, 255, 190))):
                heapq.heappush(queue, (now + delay, next(order), "v", data))

    def to_gcs(outs: list[tuple[Any, Any]]) -> None:
        for _, m in outs:
            for delay, data in down_ch.apply(m.pack(M.MAVLink(None, 1, 1))):
                heapq.heappush(queue, (now + delay, next(order), "g", data))

    gcs = Uploader(new)
    to_vehicle(gcs.start())
    parser_v, parser_g = M.MAVLink(None), M.MAVLink(None)
    stored_old = [fields(i) for i in srv.items()[1:]]
    stored_new = [fields(wire(i)) for i in new[1:]]
    while now < 300.0:  # the uploader gives up within 6 x 1.5 s per item
        nxt = queue[0][0] if queue else now + 0.1
        now = min(nxt, now + 0.1)
        while queue and queue[0][0] <= now:
            _, _, side, data = heapq.heappop(queue)
            parser = parser_v if side == "v" else parser_g
            for m in parser.parse_buffer(data) or []:
                if side == "v":
                    to_gcs(srv.handle(m, "L", now))
                else:
                    to_vehicle(gcs.on_message(m, now))
        to_gcs(srv.poll(now))
        to_vehicle(gcs.tick(now))
        stored = [fields(i) for i in srv.items()[1:]]
        assert stored in (stored_old, stored_new)  # never a mix
        if gcs.result is not None and not queue and srv.upload is None:
            break
    assert gcs.result is not None
    RESULTS.append(gcs.result)
    if gcs.result == M.MAV_MISSION_ACCEPTED:
        assert [fields(i) for i in srv.items()[1:]] == stored_new
    now += MissionServer.timeout_s + 1
    srv.poll(now)
    assert srv.upload is None  # back to idle whatever happened


def test_lossy_property_was_not_vacuous() -> None:
    if RESULTS:  # run after the property test in the same session
        assert RESULTS.count(M.MAV_MISSION_ACCEPTED) > len(RESULTS) // 4
