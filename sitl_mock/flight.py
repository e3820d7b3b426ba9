"""Flight tasks: each moves a vehicle body for up to dt seconds and returns the simulated time it used.

The body is anything with the `Body` attributes (the vehicle core); this module imports nothing of the vehicle.
"""

from __future__ import annotations

import math
from typing import Protocol

from sitl_mock.params import FlightParams

EPS = 1e-9


class Body(Protocol):
    """What a task moves: position (east/north/alt m), velocity (m/s), flight parameters, speed limit."""

    x: float
    y: float
    alt: float
    vx: float
    vy: float
    vz: float
    params: FlightParams

    def speed(self) -> float: ...


class Task:
    """One step of a flight plan; `done` once finished."""

    done = False
    kind = "hold"

    def step(self, v: Body, dt: float) -> float:  # pragma: no cover - interface
        raise NotImplementedError


class Hover(Task):
    """Hold position for ever."""

    def step(self, v: Body, dt: float) -> float:
        v.vx = v.vy = v.vz = 0.0
        return dt


class Wait(Task):
    """Hold position for a number of seconds."""

    def __init__(self, seconds: float) -> None:
        self.left = max(0.0, seconds)
        self.done = self.left <= 0.0

    def step(self, v: Body, dt: float) -> float:
        v.vx = v.vy = v.vz = 0.0
        used = min(dt, self.left)
        self.left -= used
        self.done = self.left <= EPS
        return used


class Climb(Task):
    """Climb vertically to an altitude above home."""

    kind = "takeoff"

    def __init__(self, alt: float) -> None:
        self.alt = alt

    def step(self, v: Body, dt: float) -> float:
        v.vx = v.vy = 0.0
        dz = self.alt - v.alt
        if dz <= EPS:
            self.done = True
            v.vz = 0.0
            return 0.0
        need = dz / v.params.climb_rate
        if need <= dt:
            v.alt = self.alt
            v.vz = v.params.climb_rate
            self.done = True
            return need
        v.alt += v.params.climb_rate * dt
        v.vz = v.params.climb_rate
        return dt


class Goto(Task):
    """Fly straight to a point (east, north, alt), horizontal and vertical legs at once."""

    kind = "goto"

    def __init__(self, east: float, north: float, alt: float) -> None:
        self.east, self.north, self.alt = east, north, alt

    def step(self, v: Body, dt: float) -> float:
        dx, dy, dz = self.east - v.x, self.north - v.y, self.alt - v.alt
        dist = math.hypot(dx, dy)
        speed = v.speed()
        rate = v.params.climb_rate if dz > 0 else v.params.descent_rate
        th = dist / speed
        tv = abs(dz) / rate
        need = max(th, tv)
        if need <= dt:
            if need > EPS:
                v.vx, v.vy, v.vz = dx / need, dy / need, dz / need
            else:
                v.vx = v.vy = v.vz = 0.0
            v.x, v.y, v.alt = self.east, self.north, self.alt
            self.done = True
            return need
        if th > dt:
            f = speed * dt / dist
            v.x += dx * f
            v.y += dy * f
            v.vx, v.vy = dx / dist * speed, dy / dist * speed
        else:
            v.x, v.y = self.east, self.north
            v.vx, v.vy = (dx / dt, dy / dt)
        if tv > dt:
            v.alt += math.copysign(rate * dt, dz)
            v.vz = math.copysign(rate, dz)
        else:
            v.alt = self.alt
            v.vz = dz / dt
        return dt


class Land(Task):
    """Descend to the ground: fast above land_slow_alt, then land_speed."""

    kind = "land"

    def step(self, v: Body, dt: float) -> float:
        v.vx = v.vy = 0.0
        used = 0.0
        p = v.params
        while used < dt - EPS and v.alt > EPS:
            rate = p.descent_rate if v.alt > p.land_slow_alt + EPS else p.land_speed
            floor = p.land_slow_alt if v.alt > p.land_slow_alt + EPS else 0.0
            need = (v.alt - floor) / rate
            v.vz = -rate
            if need <= dt - used:
                v.alt = floor
                used += need
            else:
                v.alt -= rate * (dt - used)
                used = dt
        if v.alt <= EPS:
            v.alt = 0.0
            self.done = True
        return used
