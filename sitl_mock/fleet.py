"""Fleet: N mock vehicles, one socket per vehicle per output, all driven by one engine thread."""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable, Hashable, Sequence
from pathlib import Path
from typing import Any, TypeVar

from sitl_mock.engine import Engine
from sitl_mock.faults import Fault, FaultKind
from sitl_mock.geo import LocalFrame
from sitl_mock.impairment import Impairment
from sitl_mock.link import Endpoint, LinkSpec, TcpClientEndpoint, TcpServerEndpoint, UdpEndpoint, parse_url
from sitl_mock.mav import COMP_AP, COMP_CAMERA, mavlink
from sitl_mock.params import parse_camera
from sitl_mock.scenario import Scenario, ScenarioError, load_scenario, rng_for
from sitl_mock.signing import COUNTER_KEYS, REJECT_KINDS, LinkSigning, SigningKeyError, VehicleSigning, check_key
from sitl_mock.signing import key_id as signing_key_id
from sitl_mock.signing import load_key as load_signing_key
from sitl_mock.vehicle import Vehicle

T = TypeVar("T")
TICK_SIM_S = 0.1  # physics/housekeeping tick in simulated seconds ...
TICK_MIN_WALL_S = 0.02  # ... but never more often than this in wall time (substeps cover the rest)
HEARTBEAT_ID = mavlink.MAVLINK_MSG_ID_HEARTBEAT


class VehicleLink:
    """One vehicle on one output: its endpoint, MAVLink encoders per component, parsers, impairment, signing."""

    def __init__(
        self,
        engine: Engine,
        vehicle: Vehicle,
        spec: LinkSpec,
        up: Impairment,
        down: Impairment,
        signing: LinkSigning | None = None,
    ) -> None:
        self.engine = engine
        self.vehicle = vehicle
        self.spec = spec
        self.up = up
        self.down = down
        self.signing = signing
        comps = {COMP_AP, vehicle.ap.camera or COMP_CAMERA}
        self.enc = {c: mavlink.MAVLink(None, srcSystem=vehicle.sysid, srcComponent=c) for c in comps}
        if signing is not None:
            for enc in self.enc.values():
                signing.setup(enc)
        self._parsers: dict[object, Any] = {}
        self.endpoint: Endpoint | None = None
        self.tx_packets = 0
        self.tx_bytes = 0
        self.rx_packets = 0
        self.rx_messages = 0
        self.rx_bad = 0
        self.rx_rejected = 0  # decoded but refused by signing (unsigned, bad signature, replay)

    def open(self) -> None:
        """Create the socket(s); raises OSError (e.g. port in use)."""
        e = self.engine
        kind = self.spec.kind
        try:
            if kind in ("udpout", "udpin"):
                self.endpoint = UdpEndpoint(self.spec, self.on_data, e.watch, e.unwatch)
            elif kind == "tcp":
                self.endpoint = TcpClientEndpoint(self.spec, self.on_data, e.watch, e.unwatch, e.now)
            else:
                self.endpoint = TcpServerEndpoint(self.spec, self.on_data, e.watch, e.unwatch)
        except OSError as err:
            why = err.strerror or str(err)
            raise OSError(err.errno, f"vehicle {self.vehicle.sysid}: cannot open {self.spec}: {why}") from None

    def close(self) -> None:
        """Close the socket(s)."""
        if self.endpoint is not None:
            self.endpoint.close()
            self.endpoint = None

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The local (host, port) of a UDP socket or TCP listener."""
        ep = self.endpoint
        return getattr(ep, "local_address", None) if ep is not None else None

    def send(self, comp: int, msg: Any, to: object | None) -> None:
        """Encode msg from component comp and send it (through the downlink impairment)."""
        ep = self.endpoint
        if ep is None:
            return
        enc = self.enc[comp]
        if self.signing is not None:
            self.signing.stamp(enc)
        data = msg.pack(enc)
        self.tx_packets += 1
        self.tx_bytes += len(data)
        if not self.down.params.active:
            ep.send(data, to)
            return
        for delay, d in self.down.apply(data):
            if delay <= 0.0:
                ep.send(d, to)
            else:
                self.engine.after(delay, self._late_send, d, to)

    def _late_send(self, data: bytes, to: object | None) -> None:
        if self.endpoint is not None:
            self.endpoint.send(data, to)

    def on_data(self, data: bytes, key: object) -> None:
        """Bytes arrived from `key` (a UDP address, TCP client key, or None)."""
        self.rx_packets += 1
        if not self.up.params.active:
            self._parse(data, key)
            return
        for delay, d in self.up.apply(data):
            if delay <= 0.0:
                self._parse(d, key)
            else:
                self.engine.after(delay, self._parse, d, key)

    def _parse(self, data: bytes, key: object) -> None:
        parser = self._parsers.get(key)
        if parser is None:
            parser = mavlink.MAVLink(None)
            parser.robust_parsing = True
            self._parsers[key] = parser
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some malformed input even when robust
            self.rx_bad += 1
            return
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.rx_bad += 1
                continue
            if self.signing is not None and self.signing.check(m) is not None:
                self.rx_rejected += 1
                continue
            self.rx_messages += 1
            self.vehicle.handle(m, (self, key))


class Fleet:
    """N mock ArduCopters on MAVLink 2; `start()` runs them on a background thread until `stop()`."""

    def __init__(
        self,
        n: int | None = 2,
        outs: Sequence[str] = ("udpout:127.0.0.1:14550",),
        scenario: str | Path | Scenario | None = None,
        speed: float = 1.0,
        seed: int = 0,
        sysid_base: int = 1,
        signing_key: bytes | None = None,
        require_signing: bool = False,
        autopilot: str | None = None,
        streams: str | None = None,
        camera: int | str | None = None,
        ready_s: float | None = None,
        charge: str | None = None,
        deny_missions: bool | None = None,
    ) -> None:
        """Build the vehicles; autopilot ("ardupilot"/"px4"), streams ("request"/"always"), camera ("none" or a
        compid), ready_s, charge ("none"/"home"/"swap") and deny_missions override the scenario for every vehicle."""
        self.scenario = load_scenario(scenario)
        n = self.scenario.vehicles if n is None else n
        if not n >= 1 or sysid_base < 1 or sysid_base + n - 1 > 255:
            raise ValueError("need 1 <= n and sysids within 1..255")
        if speed <= 0:
            raise ValueError("speed must be > 0")
        self.specs = [parse_url(u) for u in outs]
        if not self.specs:
            raise ValueError("at least one output URL is needed")
        for spec in self.specs:
            last = spec.for_vehicle(n - 1)
            if last.port > 65535:
                raise ValueError(f"{spec}: vehicle {n} would listen on port {last.port}, above 65535")
        self.speed = speed
        self.seed = seed
        self.signing_key, self.require_signing = self._signing_setup(signing_key, require_signing)
        self.engine = Engine(speed)
        lat, lon, alt = self.scenario.origin
        self.frame = LocalFrame(lat, lon)
        self.vehicles: list[Vehicle] = []
        self.links: dict[int, list[VehicleLink]] = {}
        ap_over: dict[str, Any] = {
            k: val
            for k, val in (
                ("autopilot", autopilot),
                ("streams", streams),
                ("camera", parse_camera(camera) if camera is not None else None),
                ("ready_s", ready_s),
                ("deny_missions", deny_missions),
            )
            if val is not None
        }
        for index, spec in enumerate(self.scenario.vehicle_specs(n, sysid_base)):
            ap = dataclasses.replace(spec.autopilot, **ap_over) if ap_over else spec.autopilot
            maint = dataclasses.replace(spec.maintenance, charge=charge) if charge is not None else spec.maintenance
            v = Vehicle(
                spec.sysid,
                frame=self.frame,
                home_en=spec.home_en,
                home_alt_amsl=alt,
                flight=spec.flight,
                power=spec.power,
                battery=spec.battery,
                maintenance=maint,
                initial_soc=spec.initial_soc,
                faults=spec.faults,
                random_faults=spec.random_faults,
                rng=rng_for(seed, spec.sysid, "faults"),
                wall=self.engine.now,
                autopilot=ap,
            )
            v.emit = self._emitter(v)
            if self.signing_key is not None:
                v.signing = VehicleSigning(self.signing_key, self.require_signing)
            imp = self.scenario.impairment_for(spec.sysid)
            self.links[v.sysid] = [
                VehicleLink(
                    self.engine,
                    v,
                    ls.for_vehicle(index),
                    Impairment(imp.up, rng_for(seed, spec.sysid, f"up:{j}")),
                    Impairment(imp.down, rng_for(seed, spec.sysid, f"down:{j}")),
                    v.signing.link(j) if v.signing is not None else None,
                )
                for j, ls in enumerate(self.specs)
            ]
            self.vehicles.append(v)
        self._by_sysid = {v.sysid: v for v in self.vehicles}
        self._stream_gen: dict[int, int] = {}
        self._interval_seen: dict[int, int] = {}
        self._started = False
        self._stopped = False
        self._stagger = rng_for(seed, 0, "stagger")

    def _signing_setup(self, key: bytes | None, require: bool) -> tuple[bytes | None, bool]:
        """The key (argument, else the scenario's key_file) and whether signing is required (either asks)."""
        sc = self.scenario
        if key is None and sc.signing_key_file is not None:
            try:
                key = load_signing_key(sc.signing_key_file)
            except SigningKeyError as e:
                raise ScenarioError(f"{sc.name}: signing.key_file: {e}") from None
        require = bool(require or sc.require_signing)
        if key is None:
            if require:
                raise ValueError("require_signing needs a signing key")
            return None, False
        return check_key(key), require

    @property
    def signing_key_id(self) -> str | None:
        """Fingerprint of the signing key (None without signing); the key itself is never shown."""
        return None if self.signing_key is None else signing_key_id(self.signing_key)

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> Fleet:
        """Open every socket and start the engine thread."""
        if self._started:
            return self
        try:
            for links in self.links.values():
                for link in links:
                    link.open()
        except OSError:
            self._close_links()
            raise
        self.engine.t0 = self.engine.now()
        for v in self.vehicles:
            self._schedule(v)
        self._started = True
        self.engine.start()
        return self

    def stop(self) -> None:
        """Stop the engine thread and close every socket (idempotent)."""
        if self._stopped:
            return
        self._stopped = True
        self.engine.stop()
        self._close_links()
        self.engine.close()

    def _close_links(self) -> None:
        for links in self.links.values():
            for link in links:
                link.close()

    def __enter__(self) -> Fleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        """Started and not stopped."""
        return self._started and not self._stopped

    # ------------------------------------------------------------------ access
    def vehicle(self, sysid: int) -> Vehicle:
        """The vehicle with this sysid (KeyError when absent)."""
        return self._by_sysid[sysid]

    @property
    def sim_time(self) -> float:
        """Simulated seconds since start."""
        return self.engine.sim_time()

    def local_addresses(self, sysid: int) -> list[tuple[str, int] | None]:
        """Per output, the local (host, port) of this vehicle's socket."""
        return [link.local_address for link in self.links[sysid]]

    def call(self, fn: Callable[[], T], timeout: float = 5.0) -> T:
        """Run fn on the engine thread (after advancing every vehicle to now) and return its result."""
        if not self.running:
            return fn()
        done = threading.Event()
        box: dict[str, Any] = {}

        def run() -> None:
            try:
                t = self.engine.sim_time()
                for v in self.vehicles:
                    v.advance(t)
                box["value"] = fn()
            except BaseException as e:  # handed back to the caller
                box["error"] = e
            finally:
                done.set()

        self.engine.call_soon_threadsafe(run)
        if not done.wait(timeout):
            raise TimeoutError("the fleet engine did not answer")
        if "error" in box:
            raise box["error"]
        return box["value"]

    def reboot(self, sysid: int, full_pack: bool = False) -> bool:
        """Power-cycle one vehicle now (thread-safe); full_pack = a battery swap. False when armed or lost."""
        return self.call(lambda: self.vehicle(sysid).reboot(full_pack=full_pack))

    def inject_fault(
        self, sysid: int, kind: FaultKind | str, redundant: bool = False, camera: str = "critical"
    ) -> None:
        """Inject a fault into one vehicle now (thread-safe)."""
        fault = Fault(FaultKind(kind), redundant=redundant, camera=camera)
        self.call(lambda: self.vehicle(sysid).inject_fault(fault))

    def stats(self) -> dict[str, Any]:
        """Counters: packets/bytes sent and received, bad packets, signing rejections and `signing_stats()`,
        engine errors and CPU."""
        links = [link for ls in self.links.values() for link in ls]
        return {
            "tx_packets": sum(lk.tx_packets for lk in links),
            "tx_bytes": sum(lk.tx_bytes for lk in links),
            "rx_packets": sum(lk.rx_packets for lk in links),
            "rx_messages": sum(lk.rx_messages for lk in links),
            "rx_bad": sum(lk.rx_bad for lk in links),
            "rx_rejected": sum(lk.rx_rejected for lk in links),
            "signing": self.signing_stats(),
            "engine_errors": self.engine.errors,
            "engine_cpu_s": self.engine.cpu_s,
            "lost": [v.sysid for v in self.vehicles if v.lost],
        }

    def signing_stats(self) -> dict[str, Any]:
        """Signing: enabled, require, key_id, counters summed over the fleet (signed_out, accepted_signed,
        accepted_unsigned, unsigned, bad_signature, replay and the replay reasons) and `rejected` per sysid."""
        total = dict.fromkeys(COUNTER_KEYS, 0)
        per: dict[int, dict[str, int]] = {}
        for v in self.vehicles:
            if v.signing is None:
                continue
            for k, n in v.signing.counts().items():
                total[k] += n
            per[v.sysid] = v.signing.rejected()
        return {
            "enabled": self.signing_key is not None,
            "require": self.require_signing,
            "key_id": self.signing_key_id,
            **total,
            "rejected": {k: total[k] for k in REJECT_KINDS},
            "per_vehicle": per,
        }

    # ------------------------------------------------------------------ wiring
    def _emitter(self, v: Vehicle) -> Callable[[int, Any, Hashable | None], None]:
        def emit(comp: int, msg: Any, dest: Hashable | None) -> None:
            if dest is None:
                for link in self.links[v.sysid]:
                    link.send(comp, msg, None)
            else:
                link, key = dest  # type: ignore[misc]
                link.send(comp, msg, key)

        return emit

    def _schedule(self, v: Vehicle) -> None:
        e = self.engine
        tick = max(TICK_MIN_WALL_S, TICK_SIM_S / self.speed)
        first = e.now() + self._stagger.random() * tick
        e.at(first, self._tick, v, first, tick)
        self._start_streams(v)

    def _start_streams(self, v: Vehicle) -> None:
        gen = self._stream_gen.get(v.sysid, 0) + 1
        self._stream_gen[v.sysid] = gen
        self._interval_seen[v.sysid] = v.intervals_version
        e = self.engine
        phase = self._stagger.random()
        for mid, interval in v.intervals.items():
            if interval is None:
                continue
            period = interval / self.speed
            due = e.now() + phase * min(period, 1.0 / self.speed)
            e.at(due, self._stream, v, mid, gen, due)

    def _tick(self, v: Vehicle, due: float, period: float) -> None:
        e = self.engine
        v.advance(e.sim_time())
        v.poll()
        for link in self.links[v.sysid]:
            if link.endpoint is not None:
                link.endpoint.maintain()
        if v.intervals_version != self._interval_seen.get(v.sysid):
            self._start_streams(v)
        nxt = due + period
        now = e.now()
        if nxt < now:
            nxt = now + period
        e.at(nxt, self._tick, v, nxt, period)

    def _stream(self, v: Vehicle, mid: int, gen: int, due: float) -> None:
        if gen != self._stream_gen.get(v.sysid):
            return  # superseded after SET_MESSAGE_INTERVAL
        interval = v.intervals.get(mid)
        if interval is None:
            return
        e = self.engine
        if not v.silent:
            v.advance(e.sim_time())
            if not v.silent:
                self._send_stream(v, mid)
        period = interval / self.speed
        nxt = due + period
        now = e.now()
        if nxt < now - period:
            nxt = now + period  # fell far behind (stall): do not burst to catch up
        e.at(nxt, self._stream, v, mid, gen, nxt)

    def _send_stream(self, v: Vehicle, mid: int) -> None:
        links = self.links[v.sysid]
        if mid == HEARTBEAT_ID:
            hb = v.msg_heartbeat()
            cam = v.msg_camera_heartbeat()
            for link in links:
                link.send(COMP_AP, hb, None)
                if cam is not None:
                    link.send(v.ap.camera, cam, None)
            return
        msg = v.stream_message(mid)
        if msg is not None:
            for link in links:
                link.send(COMP_AP, msg, None)
