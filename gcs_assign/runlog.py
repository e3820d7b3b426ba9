"""Rerun recording of a station run (`RunLog`) and its read-back summary (`summarise`); layout in docs/rerun.md."""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import math
import os
import socket
import threading
import uuid
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Self, TypeVar
from urllib.parse import urlsplit

import pyarrow as pa

# Rerun's Rust logger reads RUST_LOG once, when rerun is first imported. Two of its warnings duplicate what this
# module reports itself as one clean line: the dropped in-memory buffer of a stream whose file sink could not be
# opened, and a truncated .rrd read up to its last complete message (`summarise` says "complete": false).
# A user's own RUST_LOG wins.
RERUN_LOG_DEFAULT = "warn,re_sdk::log_sink=error,re_log_encoding=error"
os.environ.setdefault("RUST_LOG", RERUN_LOG_DEFAULT)

import rerun as rr  # noqa: E402
import rerun.blueprint as rrb  # noqa: E402
from rerun.chunk import RrdReader  # noqa: E402

__all__ = [
    "HEALTHY_FAULT_INDEX",
    "TIMELINE_DECISION",
    "TIMELINE_SIM",
    "LatLon",
    "RunLog",
    "RunLogError",
    "check_writable",
    "default_blueprint",
    "summarise",
]

TIMELINE_SIM = "sim_time"  # duration timeline: simulated (vehicle) seconds since the run started
TIMELINE_DECISION = "decision"  # sequence timeline: the decision epoch in force when a row was logged
HEALTHY_FAULT_INDEX = 1  # eq. 13: Table 1 row 1 (controllable, observable) with a healthy camera

# Archetype names of our own structured rows (read back by `summarise`).
ARCH_DECISION = "gcs.Decision"
ARCH_UPLOAD = "gcs.Upload"
ARCH_GOAL = "gcs.Goal"
ARCH_VEHICLE = "gcs.VehicleState"
ARCH_BIDS = "gcs.Bids"
ARCH_LINK = "gcs.Link"
ARCH_EVENT = "gcs.Event"

PRIORITY_NAMES = {0: "none", 1: "low", 2: "high"}
_PRIORITY_COLOURS = {0: (150, 150, 150), 1: (240, 190, 40), 2: (220, 50, 40)}
_ACHIEVED_COLOUR = (40, 180, 70)
_VEHICLE_COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (148, 103, 189), (140, 86, 75), (227, 119, 194)]

LatLon = tuple[float, float]


_log = logging.getLogger(__name__)
_F = TypeVar("_F", bound=Callable[..., None])


def _never_raises(method: _F) -> _F:
    """Recording must not stop the station: a failing log call is counted and reported, not raised."""

    @functools.wraps(method)
    def wrapper(self: RunLog, *args: Any, **kwargs: Any) -> None:
        try:
            method(self, *args, **kwargs)
        except Exception as exc:
            self.errors += 1
            if self.errors <= 10:
                _log.warning("runlog: %s failed: %s: %s", method.__name__, type(exc).__name__, exc)

    return wrapper  # type: ignore[return-value]


class RunLogError(Exception):
    """A recording cannot be written or read (one-line message naming the file or URL)."""


def _colour(sysid: int) -> tuple[int, int, int]:
    return _VEHICLE_COLOURS[sysid % len(_VEHICLE_COLOURS)]


def _flat_earth(origin: LatLon) -> Callable[[float, float], tuple[float, float]]:
    """Return lat/lon -> (east_m, north_m) about `origin`: gcs_assign.geo's tangent plane, else equirectangular."""
    try:
        from gcs_assign.geo import LocalFrame

        return LocalFrame(float(origin[0]), float(origin[1])).to_en
    except (ImportError, AttributeError, TypeError, ValueError):
        pass
    lat0, lon0 = math.radians(origin[0]), math.radians(origin[1])
    radius = 6_371_000.0
    cos0 = math.cos(lat0)

    def to_local(lat: float, lon: float) -> tuple[float, float]:
        return (math.radians(lon) - lon0) * cos0 * radius, (math.radians(lat) - lat0) * radius

    return to_local


def _map_xy(east_m: float, north_m: float) -> list[float]:
    """Local metres -> 2-D view coordinates: the view's y axis points down, so north is logged as -y."""
    return [float(east_m), -float(north_m)]


def _arr(values: Sequence[Any], kind: pa.DataType) -> pa.Array:
    return pa.array(list(values), type=kind)


def _one(value: Any, kind: pa.DataType) -> pa.Array:
    return pa.array([value], type=kind)


def check_writable(path: str | Path) -> None:
    """Raise RunLogError (one line) unless a recording can be written at `path`; leaves no file behind."""
    from gcs_assign.paths import unwritable_reason

    reason = unwritable_reason(path, "recording")
    if reason is not None:
        raise RunLogError(f"{Path(path)}: {reason}")


def _probe_viewer(url: str, timeout_s: float = 1.0) -> None:
    """Raise RunLogError unless something accepts TCP connections at the gRPC URL's host:port."""
    parts = urlsplit(url)
    if parts.scheme not in ("rerun", "rerun+http", "rerun+https") or not parts.hostname:
        raise RunLogError(f"bad Rerun viewer URL {url!r}: expected rerun+http://HOST:PORT/proxy")
    try:
        port = parts.port or (443 if parts.scheme == "rerun+https" else 9876)
    except ValueError as exc:
        raise RunLogError(f"bad Rerun viewer URL {url!r}: {exc}") from None
    try:
        with socket.create_connection((parts.hostname, port), timeout=timeout_s):
            pass
    except OSError as exc:
        raise RunLogError(f"no Rerun viewer reachable at {url} ({exc.strerror or exc})") from None


def default_blueprint() -> rrb.Blueprint:
    """The default viewer layout: 2-D map, geo map, SOC / assignment / health time series, event log."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(origin="/map", name="Map (local metres, north up)"),
                rrb.MapView(origin="/geo", name="Geo map", zoom=15.0),
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/series/soc", name="State of charge"),
                rrb.TimeSeriesView(origin="/series/assignment", name="Assignment (goal, 0 = none)"),
                rrb.Tabs(
                    rrb.TimeSeriesView(origin="/series/fault_index", name="Fault index"),
                    rrb.TimeSeriesView(origin="/series/available", name="Available"),
                    rrb.TimeSeriesView(origin="/series/range_flags", name="Range flags"),
                    rrb.TimeSeriesView(origin="/series/bids", name="Bids"),
                    rrb.TimeSeriesView(origin="/series/priority", name="Goal priorities"),
                    rrb.TimeSeriesView(origin="/series/link", name="Link counters"),
                ),
            ),
            rrb.TextLogView(origin="/events", name="Events"),
            column_shares=[2, 2, 1],
        ),
        collapse_panels=True,
    )


class RunLog:
    """A Rerun recording of one station run: an .rrd file (footer on close) and/or a live viewer stream.

    Every method takes the lock, stamps the current sim time and decision epoch and logs; safe to call
    from any thread. With neither a path nor a viewer URL the log is disabled and every method is a no-op.
    `vehicle_interval_s` > 0 throttles `log_vehicle` per vehicle (in sim time) unless a discrete field changed.
    """

    def __init__(
        self,
        path: str | Path | None,
        *,
        rerun_connect: str | None = None,
        application_id: str = "gcs-assign",
        recording_id: str | None = None,
        meta: Mapping[str, str | int | float | bool] | None = None,
        track_step_m: float = 5.0,
        max_track_points: int = 2000,
        vehicle_interval_s: float = 0.0,
    ) -> None:
        self.path = Path(path) if path is not None else None
        self.rerun_connect = rerun_connect
        self.recording_id = recording_id or uuid.uuid4().hex
        self._lock = threading.RLock()
        self._sim_s = 0.0
        self._epoch = 0
        self._closed = False
        self._track_step_m = float(track_step_m)
        self._max_track = max(2, int(max_track_points))
        self._vehicle_interval_s = float(vehicle_interval_s)
        self._vehicle_last: dict[int, tuple[float, tuple[Any, ...]]] = {}
        self._tracks: dict[int, tuple[list[list[float]], list[list[float]]]] = {}
        self._last: dict[str, float] = {}
        self._goal_regions: dict[int, int] = {}
        self._centroids: dict[int, tuple[LatLon, tuple[float, float]]] = {}
        self._sysids: list[int] = []
        self._rec: rr.RecordingStream | None = None
        # When set, the sim time is read from here at every log call (the station's vehicle clock), so that a row
        # logged before the caller's next set_time (the first decision) still gets its true time.
        self.sim_clock: Callable[[], float] | None = None
        self.errors = 0  # log calls that failed (bad arguments); reported through `logging`, never raised
        if self.path is None and rerun_connect is None:
            return
        sinks: list[Any] = []
        if self.path is not None:
            check_writable(self.path)  # before any Rerun object exists: nothing buffered, nothing to drop
            try:
                sinks.append(rr.FileSink(str(self.path)))
            except (RuntimeError, OSError) as exc:
                raise RunLogError(f"{self.path}: cannot write recording ({exc})") from None
        if rerun_connect is not None:
            _probe_viewer(rerun_connect)
            try:
                sinks.append(rr.GrpcSink(rerun_connect))
            except (RuntimeError, ValueError) as exc:
                raise RunLogError(f"bad Rerun viewer URL {rerun_connect!r}: {exc}") from None
        rec = rr.RecordingStream(application_id, recording_id=self.recording_id)
        try:
            rec.set_sinks(*sinks, default_blueprint=default_blueprint())
        except (RuntimeError, OSError, ValueError) as exc:
            raise RunLogError(f"cannot open recording sinks: {exc}") from None
        self._rec = rec
        if meta:
            rec.send_property("gcs_assign", rr.AnyValues(**{k: v for k, v in meta.items()}))

    # -- plumbing -------------------------------------------------------------------------------------

    @property
    def enabled(self) -> bool:
        """True while the log writes somewhere (not disabled, not closed)."""
        return self._rec is not None and not self._closed

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def _stamp(self) -> rr.RecordingStream | None:
        """Apply the current times to the stream (set_time is per thread in Rerun); None when disabled."""
        rec = self._rec
        if rec is None or self._closed:
            return None
        if self.sim_clock is not None:
            with contextlib.suppress(Exception):  # a failing clock keeps the last time; logging never raises
                now = float(self.sim_clock())
                if math.isfinite(now):
                    self._sim_s = now
        rec.set_time(TIMELINE_SIM, duration=self._sim_s)
        rec.set_time(TIMELINE_DECISION, sequence=self._epoch)
        return rec

    def _series(self, rec: rr.RecordingStream, entity: str, value: float, name: str, *, step: bool = False) -> None:
        """Log one scalar; `step` series (discrete states) are drawn as steps and logged only when they change."""
        value = float(value)
        if entity not in self._last:
            mode = rr.components.InterpolationMode.StepAfter if step else rr.components.InterpolationMode.Linear
            rec.log(entity, rr.SeriesLines(names=[name], interpolation_mode=mode), static=True)
        elif step and self._last[entity] == value:
            return
        self._last[entity] = value
        rec.log(entity, rr.Scalars(value))

    def set_time(self, sim_s: float) -> None:
        """Set the simulated time (seconds) stamped on everything logged after this call."""
        with self._lock:
            self._sim_s = float(sim_s) if math.isfinite(sim_s) else self._sim_s

    @property
    def sim_time(self) -> float:
        """The current simulated time in seconds."""
        return self._sim_s

    def close(self) -> None:
        """Flush and close every sink; the .rrd footer is written here. Idempotent; later calls log nothing."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            rec, self._rec = self._rec, None
            if rec is None:
                return
            with contextlib.suppress(Exception):  # a slow or gone viewer must not stop the footer being written
                rec.flush(timeout_sec=5.0)
            rec.disconnect()

    # -- layout -----------------------------------------------------------------------------------------

    @_never_raises
    def log_layout(
        self,
        regions: Sequence[tuple[int, Sequence[LatLon], LatLon]],
        goals: Sequence[tuple[int, int, int]],
        base: LatLon,
        origin: LatLon,
        *,
        sysids: Sequence[int] = (),
        to_local: Callable[[float, float], tuple[float, float]] | None = None,
    ) -> None:
        """Log the static search area: regions (id, lat/lon polygon, centroid), goals (id, region, priority), base.

        `sysids` lists the fleet in UAV-index order (names the assignment series); `to_local` maps lat/lon to
        (east_m, north_m), by default a flat earth about `origin`.
        """
        with self._lock:
            rec = self._stamp()
            if rec is None:
                return
            local = to_local or _flat_earth(origin)
            self._sysids = [int(s) for s in sysids]
            for region_id, polygon, centroid in regions:
                rid = int(region_id)
                ring = [list(p) for p in polygon]
                if ring and ring[0] != ring[-1]:
                    ring.append(ring[0])
                xy = [_map_xy(*local(lat, lon)) for lat, lon in ring]
                c_local = local(*centroid)
                self._centroids[rid] = ((float(centroid[0]), float(centroid[1])), c_local)
                rec.log(
                    f"map/regions/{rid}", rr.LineStrips2D([xy], labels=[f"R{rid}"], colors=[(90, 90, 90)]), static=True
                )
                rec.log(
                    f"geo/regions/{rid}",
                    rr.GeoLineStrings(lat_lon=[ring], colors=[(90, 90, 90)], radii=rr.Radius.ui_points(1.5)),
                    static=True,
                )
            bx, by = local(*base)
            rec.log(
                "map/base",
                rr.Points2D([_map_xy(bx, by)], labels=["base"], colors=[(0, 0, 0)], radii=[4.0]),
                static=True,
            )
            rec.log(
                "geo/base",
                rr.GeoPoints(lat_lon=[list(base)], colors=[(0, 0, 0)], radii=rr.Radius.ui_points(8.0)),
                static=True,
            )
            rec.log("map/origin", rr.AnyValues(lat=float(origin[0]), lon=float(origin[1])), static=True)
        for goal_id, region_id, priority in goals:
            self._goal_regions[int(goal_id)] = int(region_id)
            self._draw_goal(int(goal_id), int(priority), achieved=False)

    def _draw_goal(self, goal_id: int, priority: int, *, achieved: bool) -> None:
        with self._lock:
            rec = self._stamp()
            region = self._goal_regions.get(goal_id)
            if rec is None or region is None or region not in self._centroids:
                return
            (lat, lon), (east, north) = self._centroids[region]
            colour = _ACHIEVED_COLOUR if achieved else _PRIORITY_COLOURS.get(priority, (0, 0, 0))
            label = f"G{goal_id} {PRIORITY_NAMES.get(priority, priority)}{' done' if achieved else ''}"
            rec.log(
                f"map/goals/{goal_id}",
                rr.Points2D([_map_xy(east, north)], labels=[label], colors=[colour], radii=[6.0], show_labels=True),
            )
            rec.log(
                f"geo/goals/{goal_id}",
                rr.GeoPoints(lat_lon=[[lat, lon]], colors=[colour], radii=rr.Radius.ui_points(10.0)),
            )

    # -- per-vehicle state --------------------------------------------------------------------------------

    @_never_raises
    def log_vehicle(
        self,
        sysid: int,
        lat: float,
        lon: float,
        alt: float,
        east_m: float,
        north_m: float,
        soc: float,
        range_flags: Sequence[int | bool],
        fault_index: int,
        available: bool,
        region: int,
        mode: str,
    ) -> None:
        """Log one vehicle's position (point + growing track) and state (SOC, flags, fault, availability)."""
        with self._lock:
            rec = self._stamp()
            if rec is None:
                return
            sid = int(sysid)
            colour = _colour(sid)
            flags = [int(bool(f)) for f in range_flags]
            discrete = (tuple(flags), int(fault_index), bool(available), int(region), str(mode))
            last = self._vehicle_last.get(sid)
            if last is not None and last[1] == discrete and self._sim_s - last[0] < self._vehicle_interval_s:
                return  # throttled: nothing discrete changed within vehicle_interval_s of sim time
            self._vehicle_last[sid] = (self._sim_s, discrete)
            rec.log(
                f"vehicles/{sid}",
                rr.DynamicArchetype(
                    ARCH_VEHICLE,
                    components={
                        "lat": _one(float(lat), pa.float64()),
                        "lon": _one(float(lon), pa.float64()),
                        "alt": _one(float(alt), pa.float64()),
                        "east_m": _one(float(east_m), pa.float64()),
                        "north_m": _one(float(north_m), pa.float64()),
                        "soc": _one(float(soc), pa.float64()),
                        "range_flags": _arr(flags, pa.int64()),
                        "fault_index": _one(int(fault_index), pa.int64()),
                        "available": _one(bool(available), pa.bool_()),
                        "region": _one(int(region), pa.int64()),
                        "mode": _one(str(mode), pa.string()),
                    },
                ),
            )
            positions_ok = all(math.isfinite(v) for v in (lat, lon, east_m, north_m))
            if positions_ok:
                xy = _map_xy(east_m, north_m)
                rec.log(
                    f"map/vehicles/{sid}",
                    rr.Points2D([xy], labels=[f"UAV {sid}"], colors=[colour], radii=[5.0], show_labels=True),
                )
                rec.log(
                    f"geo/vehicles/{sid}",
                    rr.GeoPoints(lat_lon=[[float(lat), float(lon)]], colors=[colour], radii=rr.Radius.ui_points(9.0)),
                )
                local_track, geo_track = self._tracks.setdefault(sid, ([], []))
                if not local_track or math.dist(local_track[-1], xy) >= self._track_step_m:
                    local_track.append(xy)
                    geo_track.append([float(lat), float(lon)])
                    if len(local_track) > self._max_track:  # decimate: keep every other point, and the newest
                        del local_track[-2::-2]
                        del geo_track[-2::-2]
                    if len(local_track) >= 2:
                        rec.log(f"map/tracks/{sid}", rr.LineStrips2D([local_track], colors=[colour]))
                        rec.log(
                            f"geo/tracks/{sid}",
                            rr.GeoLineStrings(lat_lon=[geo_track], colors=[colour], radii=rr.Radius.ui_points(2.0)),
                        )
            self._series(rec, f"series/soc/{sid}", soc, f"UAV {sid}")
            self._series(rec, f"series/fault_index/{sid}", int(fault_index), f"UAV {sid}", step=True)
            self._series(rec, f"series/available/{sid}", int(bool(available)), f"UAV {sid}", step=True)
            self._series(rec, f"series/region/{sid}", int(region), f"UAV {sid}", step=True)
            for i, flag in enumerate(flags):
                self._series(rec, f"series/range_flags/{sid}/{i}", flag, f"UAV {sid} flag {i}", step=True)

    @_never_raises
    def log_bids(self, sysid: int, values: Mapping[str, float], preference: str) -> None:
        """Log one UAV's level-1 bids (value per decision name) and its resulting preference."""
        with self._lock:
            rec = self._stamp()
            if rec is None:
                return
            sid = int(sysid)
            names = [str(k) for k in values]
            rec.log(
                f"bids/{sid}",
                rr.DynamicArchetype(
                    ARCH_BIDS,
                    components={
                        "names": _arr(names, pa.string()),
                        "values": _arr([float(v) for v in values.values()], pa.float64()),
                        "preference": _one(str(preference), pa.string()),
                    },
                ),
            )
            for name, value in values.items():
                self._series(rec, f"series/bids/{sid}/{name}", value, f"UAV {sid} {name}")

    # -- events -------------------------------------------------------------------------------------------

    @_never_raises
    def log_decision(self, epoch: int, trigger: str, inputs: Mapping[str, Any], assignment: Sequence[int]) -> None:
        """Log a decision epoch: text event, structured row (inputs as JSON), assignment series per UAV."""
        with self._lock:
            self._epoch = int(epoch)
            rec = self._stamp()
            if rec is None:
                return
            assign = [int(a) for a in assignment]
            text = f"decision {self._epoch} ({trigger}): assignment {tuple(assign)}"
            rec.log(
                "events/decisions",
                rr.TextLog(text, level="INFO"),
                rr.DynamicArchetype(
                    ARCH_DECISION,
                    components={
                        "epoch": _one(self._epoch, pa.int64()),
                        "trigger": _one(str(trigger), pa.string()),
                        "assignment": _arr(assign, pa.int64()),
                        "sysids": _arr(self._sysids, pa.int64()),
                        "inputs": _one(json.dumps(inputs, default=str, sort_keys=True), pa.string()),
                    },
                ),
            )
            for i, goal in enumerate(assign):
                key = str(self._sysids[i]) if i < len(self._sysids) else f"uav{i}"
                self._series(rec, f"series/assignment/{key}", goal, f"UAV {key}", step=True)

    @_never_raises
    def log_upload(self, sysid: int, goal: int, n_items: int, result: str, retries: int) -> None:
        """Log a mission upload outcome (result e.g. "ok", "failed", "timeout") with its retry count."""
        with self._lock:
            rec = self._stamp()
            if rec is None:
                return
            level = "INFO" if result == "ok" else "WARN"
            text = f"upload UAV {sysid} goal {goal}: {n_items} items, {result} ({retries} retries)"
            rec.log(
                "events/uploads",
                rr.TextLog(text, level=level),
                rr.DynamicArchetype(
                    ARCH_UPLOAD,
                    components={
                        "sysid": _one(int(sysid), pa.int64()),
                        "goal": _one(int(goal), pa.int64()),
                        "n_items": _one(int(n_items), pa.int64()),
                        "result": _one(str(result), pa.string()),
                        "retries": _one(int(retries), pa.int64()),
                    },
                ),
            )

    @_never_raises
    def log_goal(self, goal_id: int, priority: int, achieved: bool) -> None:
        """Log a goal's priority (0 none, 1 low, 2 high) and whether it was just achieved."""
        with self._lock:
            rec = self._stamp()
            if rec is None:
                return
            gid, prio = int(goal_id), int(priority)
            what = "achieved" if achieved else f"priority {PRIORITY_NAMES.get(prio, prio)}"
            rec.log(
                "events/goals",
                rr.TextLog(f"goal {gid} {what}", level="INFO"),
                rr.DynamicArchetype(
                    ARCH_GOAL,
                    components={
                        "goal": _one(gid, pa.int64()),
                        "priority": _one(prio, pa.int64()),
                        "achieved": _one(bool(achieved), pa.bool_()),
                    },
                ),
            )
            self._series(rec, f"series/priority/{gid}", prio, f"goal {gid}", step=True)
            self._draw_goal(gid, prio, achieved=bool(achieved))

    @_never_raises
    def log_event(self, text: str, level: str = "INFO") -> None:
        """Log a free-text event (level: TRACE, DEBUG, INFO, WARN, ERROR, CRITICAL)."""
        with self._lock:
            rec = self._stamp()
            if rec is None:
                return
            rec.log("events/log", rr.TextLog(str(text), level=str(level).upper()))

    @_never_raises
    def log_link(self, counters: Mapping[str, Any]) -> None:
        """Log link counters (nested dicts flattened with '/'), as series and as one JSON row."""
        flat: dict[str, float] = {}

        def walk(prefix: str, node: Mapping[str, Any]) -> None:
            for key, value in node.items():
                name = f"{prefix}{key}"
                if isinstance(value, Mapping):
                    walk(f"{name}/", value)
                elif isinstance(value, int | float) and not isinstance(value, bool):
                    flat[name] = float(value)

        walk("", counters)
        with self._lock:
            rec = self._stamp()
            if rec is None:
                return
            rec.log(
                "link",
                rr.DynamicArchetype(
                    ARCH_LINK,
                    components={
                        "counters": _one(json.dumps(counters, default=str, sort_keys=True), pa.string()),
                    },
                ),
            )
            for name, value in flat.items():
                self._series(rec, f"series/link/{name}", value, name, step=True)


# -- read back ----------------------------------------------------------------------------------------------


def _clean(value: Any) -> Any:
    """NaN/inf -> None, recursively, so the summary is valid JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, list):
        return [_clean(v) for v in value]
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    return value


def _rows(chunk: Any) -> list[dict[str, Any]]:
    """Decode one chunk into row dicts: our `gcs.*` components by short name, plus _sim, _epoch and _row."""
    batch = chunk.to_record_batch()
    columns: dict[str, list[Any]] = {}
    for field in batch.schema:
        meta = field.metadata or {}
        archetype = meta.get(b"rerun:archetype", b"").decode()
        column = batch.column(field.name)
        if field.name == "rerun.controls.RowId":
            columns["_row"] = column.to_pylist()
        elif field.name == TIMELINE_SIM:
            columns["_sim"] = [None if v is None else v / 1e9 for v in column.cast(pa.int64()).to_pylist()]
        elif field.name == TIMELINE_DECISION:
            columns["_epoch"] = column.to_pylist()
        elif archetype.startswith("gcs."):
            columns[field.name.split(":", 1)[-1]] = column.to_pylist()
            columns.setdefault("_arch", [archetype] * batch.num_rows)
    out = []
    for i in range(batch.num_rows):
        row: dict[str, Any] = {}
        for name, values in columns.items():
            v = values[i]
            if (
                not name.startswith("_")
                and isinstance(v, list)
                and len(v) == 1
                and name not in ("assignment", "range_flags", "sysids", "names", "values")
            ):
                v = v[0]
            row[name] = v
        out.append(row)
    return out


def _read(path: Path) -> tuple[list[tuple[str, dict[str, Any]]], dict[str, Any]]:
    """All (entity, row) pairs of the file's first recording, in logging order, plus file info."""
    if path.is_dir():
        raise RunLogError(f"{path}: is a directory, not an .rrd file")
    if not path.is_file():
        raise RunLogError(f"{path}: no such file")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            reader = RrdReader(str(path))
            recordings = reader.recordings()
            if not recordings:
                raise RunLogError(f"{path}: no recording in this .rrd file")
            info = {"application_id": recordings[0].application_id, "recording_id": recordings[0].recording_id}
            chunks = list(reader.stream(store=recordings[0]))
        except RunLogError:
            raise
        except Exception as exc:  # rerun raises RuntimeError / ValueError / OSError for bad files
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            reason = reason.replace(f"Failed to read RRD file at {path}: ", "")
            raise RunLogError(f"{path}: not a readable .rrd recording ({reason})") from None
    info["complete"] = not any("no footer" in str(w.message) for w in caught)
    pairs: list[tuple[str, dict[str, Any]]] = []
    meta: dict[str, Any] = {}
    for chunk in chunks:
        entity = chunk.entity_path
        if entity == "/__properties/gcs_assign":
            batch = chunk.to_record_batch()
            for field in batch.schema:
                values = batch.column(field.name).to_pylist()
                if field.name != "rerun.controls.RowId" and values and isinstance(values[-1], list) and values[-1]:
                    meta[field.name.split(":", 1)[-1]] = values[-1][0]
            continue
        if entity.startswith("/__properties"):
            continue
        pairs.extend((entity, row) for row in _rows(chunk))
    info["meta"] = meta
    pairs.sort(key=lambda p: p[1].get("_row") or b"")
    return pairs, info


def summarise(path: str | Path) -> dict[str, Any]:
    """Read a recording back: decisions, uploads, goals achieved, fault changes, per-vehicle figures, sim time."""
    pairs, info = _read(Path(path))
    try:
        return _summarise(pairs, info)
    except (TypeError, ValueError, KeyError, AttributeError, IndexError) as exc:
        raise RunLogError(f"{path}: unexpected content in the recording ({type(exc).__name__}: {exc})") from None


def _summarise(pairs: list[tuple[str, dict[str, Any]]], info: dict[str, Any]) -> dict[str, Any]:
    decisions: list[dict[str, Any]] = []
    uploads: list[dict[str, Any]] = []
    goal_events: list[dict[str, Any]] = []
    faults: list[dict[str, Any]] = []
    vehicles: dict[int, dict[str, Any]] = {}
    link: dict[str, Any] | None = None
    sim_max = 0.0
    for entity, row in pairs:
        sim = row.get("_sim")
        if sim is not None:
            sim_max = max(sim_max, sim)
        arch = row.get("_arch")
        if arch == ARCH_DECISION and row.get("epoch") is not None:
            decisions.append(
                {
                    "epoch": row["epoch"],
                    "sim_time": sim,
                    "assignment": list(row.get("assignment") or []),
                    "trigger": row.get("trigger"),
                    "inputs": _loads(row.get("inputs")),
                }
            )
        elif arch == ARCH_UPLOAD and row.get("sysid") is not None:
            uploads.append(
                {
                    "sim_time": sim,
                    "sysid": row["sysid"],
                    "goal": row.get("goal"),
                    "n_items": row.get("n_items"),
                    "result": row.get("result"),
                    "retries": row.get("retries"),
                }
            )
        elif arch == ARCH_GOAL and row.get("goal") is not None:
            goal_events.append(
                {
                    "sim_time": sim,
                    "goal": row["goal"],
                    "priority": row.get("priority"),
                    "achieved": bool(row.get("achieved")),
                }
            )
        elif arch == ARCH_LINK and row.get("counters") is not None:
            link = _loads(row["counters"])
        elif arch == ARCH_VEHICLE and entity.startswith("/vehicles/"):
            try:
                sid = int(entity.rsplit("/", 1)[-1])
            except ValueError:
                continue
            _vehicle_row(vehicles, faults, sid, sim, row)
    for v in vehicles.values():
        v.pop("_prev_xy", None)
    return _clean(
        {
            **info,
            "decisions": decisions,
            "uploads": uploads,
            "goals_achieved": [{"goal": g["goal"], "sim_time": g["sim_time"]} for g in goal_events if g["achieved"]],
            "goal_events": goal_events,
            "faults": faults,
            "vehicles": [vehicles[s] for s in sorted(vehicles)],
            "link": link,
            "sim_seconds": sim_max,
        }
    )


def _loads(text: Any) -> Any:
    try:
        return json.loads(text) if isinstance(text, str) else text
    except ValueError:
        return text


def _vehicle_row(
    vehicles: dict[int, dict[str, Any]],
    faults: list[dict[str, Any]],
    sid: int,
    sim: float | None,
    row: dict[str, Any],
) -> None:
    """Fold one vehicle state row into the per-vehicle figures and the list of fault-index changes."""
    soc = row.get("soc")
    fault = row.get("fault_index")
    v = vehicles.get(sid)
    if v is None:
        v = vehicles[sid] = {
            "sysid": sid,
            "samples": 0,
            "first_sim_time": sim,
            "soc_first": soc,
            "soc_min": soc,
            "fault_index_first": fault,
            "distance_m": 0.0,
            "_prev_xy": None,
        }
        if fault is not None and fault != HEALTHY_FAULT_INDEX:
            faults.append({"sim_time": sim, "sysid": sid, "fault_index": fault, "previous": None})
    elif fault is not None and fault != v.get("fault_index_last"):
        faults.append({"sim_time": sim, "sysid": sid, "fault_index": fault, "previous": v.get("fault_index_last")})
    v["samples"] += 1
    v["last_sim_time"] = sim
    if soc is not None and math.isfinite(soc):
        v["soc_last"] = soc
        v["soc_min"] = soc if v["soc_min"] is None or not math.isfinite(v["soc_min"]) else min(v["soc_min"], soc)
        if v["soc_first"] is None or not math.isfinite(v["soc_first"]):
            v["soc_first"] = soc
    v.setdefault("soc_last", None)
    v["fault_index_last"] = fault
    v["available_last"] = row.get("available")
    v["region_last"] = row.get("region")
    v["mode_last"] = row.get("mode")
    xy = (row.get("east_m"), row.get("north_m"))
    if all(isinstance(c, float) and math.isfinite(c) for c in xy):
        if v["_prev_xy"] is not None:
            v["distance_m"] += math.dist(v["_prev_xy"], xy)
        v["_prev_xy"] = xy
