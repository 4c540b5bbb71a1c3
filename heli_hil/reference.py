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

from heli_plant.params import RigParams, authority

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


class _ShapedReference:
    """A shaped reference's state: r, r' and r'' (rad, rad/s, rad/s^2), read by the loop each tick."""

    __slots__ = ("r", "rd", "rdd")

    def reset(self, value: float) -> None:
        self.r = value
        self.rd = 0.0
        self.rdd = 0.0


class Shaper(_ShapedReference):
    """Critically damped 2nd-order reference model with a rate limit.

    r'' = wn^2 (u - r) - 2 wn r', with r' held within +-rate_limit; integrated
    semi-implicitly at the loop period.  ``wn = 0`` turns it into a pure rate
    limiter (r' = +-rate_limit towards u, r'' = 0), the rig maker's own shaping.
    """

    __slots__ = ("wn", "rate_limit", "dt")

    def __init__(self, wn: float, rate_limit: float, dt: float, initial: float = 0.0) -> None:
        self.wn = wn
        self.rate_limit = rate_limit if rate_limit > 0 else math.inf
        self.dt = dt
        self.reset(initial)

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


class AuthorityShaper(_ShapedReference):
    """A reference the rig can follow: its acceleration within what the rig has in each direction.

    The rig's authority about hover is not symmetric: braking a fall of the beam needs more thrust,
    and has only what the clamp leaves above hover (12.5 V a motor on the Quanser rig at 20 V), where
    braking a rise takes thrust off and has the rest (27.5 V).  A linear reference model asks for
    both alike; this one never asks for more than ``a_up`` (r'' > 0) or ``a_down`` (r'' < 0), nor
    changes r'' faster than the thrust can follow (``lag``: the rotor lag or the slew over the full
    swing), nor moves faster than ``rate_limit``.  ``heli_plant.params.authority`` gives the
    numbers from the rig file and the supervisor's clamp; the scenario's ``shaper_authority`` is the
    share of them the reference may use (the rest is the feedback's).

    Each period: the speed towards the target is the least of the rate limit, the speed from which
    the braking direction's acceleration (half of it: the velocity loop's lag needs the rest) stops
    the reference within the distance left, with the loop's delay counted, and the distance over
    ``9 lag``; a velocity loop (time constant ``3 lag``) asks for the acceleration, clamped to
    [-a_down, a_up], and r'' follows that through a first-order lag of ``lag``, so that
    |r'''| <= (a_up + a_down) / lag.  Near the target the three make a linear third-order system
    with a triple pole at -1/(3 lag): the reference settles without overshoot.
    """

    __slots__ = ("a_up", "a_down", "lag", "rate_limit", "dt", "_tv", "_tx", "_delay", "_k")

    BRAKE_SHARE = 0.5

    def __init__(self, a_up: float, a_down: float, lag: float, rate_limit: float, dt: float,
                 initial: float = 0.0) -> None:
        if not (a_up > 0.0 and a_down > 0.0 and math.isfinite(a_up) and math.isfinite(a_down)):
            raise ValueError(f"reference accelerations must be finite and > 0, got up {a_up!r}, down {a_down!r}")
        self.a_up = a_up
        self.a_down = a_down
        self.lag = lag = max(lag, 2.0 * dt)
        self.rate_limit = rate_limit if rate_limit > 0 else math.inf
        self.dt = dt
        self._tv = 3.0 * lag
        self._tx = 9.0 * lag
        self._delay = self._tv + lag
        self._k = dt / lag
        self.reset(initial)

    def step(self, u: float) -> None:
        e = u - self.r
        d = abs(e)
        rd = self.rd
        brake = self.BRAKE_SHARE * (self.a_down if e > 0.0 else self.a_up)
        delay = self._delay
        v = brake * (math.sqrt(delay * delay + 2.0 * d / brake) - delay)
        lin = d / self._tx
        if lin < v:
            v = lin
        if self.rate_limit < v:
            v = self.rate_limit
        a = ((v if e > 0.0 else -v) - rd) / self._tv
        if a > self.a_up:
            a = self.a_up
        elif a < -self.a_down:
            a = -self.a_down
        rdd = self.rdd + (a - self.rdd) * self._k
        dt = self.dt
        rd_new = rd + rdd * dt
        lim = self.rate_limit
        if rd_new > lim:
            rd_new = lim
            rdd = (rd_new - rd) / dt
        elif rd_new < -lim:
            rd_new = -lim
            rdd = (rd_new - rd) / dt
        self.rdd = rdd
        self.rd = rd_new
        self.r += rd_new * dt


#: the pitch the travel loop may lean on, where the controller has no pitch_ref_limit_deg of its own
DEFAULT_TRAVEL_PITCH_DEG = 20.0


def make_shapers(scenario, rig: RigParams, v_clamp: float, slew_v_per_s: float, dt: float,
                 travel_pitch: float = math.radians(DEFAULT_TRAVEL_PITCH_DEG)) -> dict:
    """The three axes' shapers for a scenario: ``scenario.shaper`` "model" the linear reference model
    (``shaper_wn``, ``rate_limit``), "authority" an AuthorityShaper per axis with ``shaper_authority``
    of what ``rig`` has under the supervisor's clamp and slew limit (``heli_plant.params.authority``)."""
    axes = ("elevation", "pitch", "travel")
    if scenario.shaper == "model":
        return {ax: Shaper(scenario.shaper_wn, scenario.rate_limit, dt) for ax in axes}
    a = authority(rig, v_clamp, slew_v_per_s, travel_pitch)
    k = scenario.shaper_authority
    ups = {"elevation": (a.elevation_up, a.elevation_down), "pitch": (a.pitch, a.pitch),
           "travel": (a.travel, a.travel)}
    return {ax: AuthorityShaper(k * ups[ax][0], k * ups[ax][1], a.lag_s, scenario.rate_limit, dt) for ax in axes}
