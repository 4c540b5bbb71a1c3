"""References: what each axis should do, as raw signals, and the shaper that makes them flyable.

A step reference makes R' and R'' impulses, which the backstepping law and
any derivative feedforward cannot use; so every raw reference goes through a
shaper that returns the reference with its first and second derivatives
(controllers-notes.md).  Signals are plain-float closures evaluated once per
tick; nothing here allocates per tick.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

SEGMENT_KINDS = ("step", "ramp", "square", "sine")


@dataclass(frozen=True)
class Segment:
    """One piece of a raw reference; the axis' raw reference is the sum of its active segments.

    step: ``value`` from ``start`` (until ``end``); ramp: from 0 at ``start`` to
    ``value`` at ``end`` then held; square: ``offset`` +- ``amplitude`` at
    ``frequency_hz`` (starting high); sine: ``offset + amplitude sin(2 pi f t + phase)``.
    Times in s from the start of the flight, values in rad.
    """
    kind: str
    start: float = 0.0
    end: float = math.inf
    value: float = 0.0
    amplitude: float = 0.0
    frequency_hz: float = 0.0
    offset: float = 0.0
    phase: float = 0.0

    def at(self, t: float) -> float:
        if t < self.start:
            return 0.0
        k = self.kind
        if k == "ramp":
            if t >= self.end:
                return self.value
            return self.value * (t - self.start) / (self.end - self.start)
        if t >= self.end:
            return 0.0
        if k == "step":
            return self.value
        tau = t - self.start
        if k == "square":
            half = 0.5 / self.frequency_hz
            return self.offset + (self.amplitude if int(tau // half) % 2 == 0 else -self.amplitude)
        return self.offset + self.amplitude * math.sin(2.0 * math.pi * self.frequency_hz * tau + self.phase)


class RawReference:
    """The sum of an axis' segments, plus a constant ``base`` (where the axis starts)."""

    def __init__(self, segments: tuple[Segment, ...] = (), base: float = 0.0) -> None:
        self.segments = tuple(segments)
        self.base = base

    def at(self, t: float) -> float:
        v = self.base
        for s in self.segments:
            v += s.at(t)
        return v


class Shaper:
    """Critically damped 2nd-order reference model with a rate limit.

    r'' = wn^2 (u - r) - 2 wn r', with r' held within +-rate_limit; integrated
    semi-implicitly at the loop period.  ``wn = 0`` turns it into a pure rate
    limiter (r' = +-rate_limit towards u, r'' = 0), the rig maker's own shaping.
    """

    __slots__ = ("wn", "rate_limit", "dt", "r", "rd", "rdd")

    def __init__(self, wn: float, rate_limit: float, dt: float, initial: float = 0.0) -> None:
        self.wn = wn
        self.rate_limit = rate_limit if rate_limit > 0 else math.inf
        self.dt = dt
        self.reset(initial)

    def reset(self, value: float) -> None:
        self.r = value
        self.rd = 0.0
        self.rdd = 0.0

    def step(self, u: float) -> None:
        dt = self.dt
        lim = self.rate_limit
        if self.wn <= 0.0:
            step = u - self.r
            max_step = lim * dt
            if step > max_step:
                step = max_step
            elif step < -max_step:
                step = -max_step
            rd = step / dt
            self.rdd = 0.0
            self.rd = rd
            self.r += step
            return
        wn = self.wn
        rdd = wn * wn * (u - self.r) - 2.0 * wn * self.rd
        rd = self.rd + rdd * dt
        if rd > lim:
            rd = lim
        elif rd < -lim:
            rd = -lim
        self.rdd = (rd - self.rd) / dt
        self.rd = rd
        self.r += rd * dt
