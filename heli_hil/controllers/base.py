"""The one controller interface.

A controller is a plain object: no I/O, no clock of its own.  Each tick the
runtime gives it the measured angles, their filtered rates (from the shared
``heli_hil.differentiator``) and the shaped references with their derivatives;
it returns the front and back motor voltages (absolute volts, hover feedforward
included).  Voltage limits and anti-windup are its own business; the safety
limits are the runtime's.
"""
from __future__ import annotations

from typing import Any, Mapping

from firmware_sim.params import LinearCoefficients, RigParams, linear_coefficients


class ControllerConfigError(ValueError):
    """A controller parameter that is missing, mistyped or out of range; the message names it."""


class Reference:
    """Shaped references of one tick, with first and second derivatives (rad, rad/s, rad/s^2).

    ``track_travel`` True: the travel loop (a PID) turns ``travel`` into the
    pitch reference and ``pitch*`` are ignored; False: ``pitch*`` is tracked
    directly (the seed paper's first test, R_rho = 0.1 rad).  Mutable and
    reused every tick: the loop allocates nothing.
    """

    __slots__ = ("elevation", "elevation_d", "elevation_dd",
                 "pitch", "pitch_d", "pitch_dd",
                 "travel", "travel_d", "travel_dd", "track_travel")

    def __init__(self, elevation: float = 0.0, pitch: float = 0.0, travel: float = 0.0,
                 track_travel: bool = False) -> None:
        self.elevation = elevation
        self.elevation_d = 0.0
        self.elevation_dd = 0.0
        self.pitch = pitch
        self.pitch_d = 0.0
        self.pitch_dd = 0.0
        self.travel = travel
        self.travel_d = 0.0
        self.travel_dd = 0.0
        self.track_travel = track_travel


class Controller:
    """Base of every controller.  Subclasses set ``name`` and implement ``update``."""

    name = "base"

    def __init__(self, config: Mapping[str, Any], rig: RigParams, dt: float) -> None:
        if not dt > 0:
            raise ControllerConfigError(f"{self.name}: time step must be > 0, got {dt!r}")
        self.config = dict(config)
        self.rig = rig
        self.dt = float(dt)
        self.lin: LinearCoefficients = linear_coefficients(rig)
        #: the pitch reference actually tracked on the last tick (from the travel PID or direct)
        self.pitch_ref = 0.0

    def reset(self) -> None:
        """Forget all internal state (integrators, observers, filters)."""

    def update(self, eps: float, rho: float, lam: float,
               eps_d: float, rho_d: float, lam_d: float,
               ref: Reference) -> tuple[float, float]:
        """One control step -> (v_front, v_back) in volts."""
        raise NotImplementedError

    def design(self) -> dict[str, Any]:
        """The derived design (gains, poles, K...) as plain JSON-able values for summary.json."""
        return {}
