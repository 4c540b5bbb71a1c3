"""Estimate: raw encoder counts to calibrated angles, and their filtered rates."""
from __future__ import annotations

import math

from drivers import protocol as P

from .config import Calibration

_E = 2.0 * math.pi / P.COUNTS_PER_REV_ELEVATION
_R = 2.0 * math.pi / P.COUNTS_PER_REV_PITCH
_T = 2.0 * math.pi / P.COUNTS_PER_REV_TRAVEL


class Estimator:
    """Angles (rad, elevation 0 = horizontal) from counts; travel unwrapped; rates from the differentiators."""

    __slots__ = ("cal", "d_eps", "d_rho", "d_lam", "travel_counts", "_started",
                 "eps", "rho", "lam", "eps_d", "rho_d", "lam_d")

    def __init__(self, calibration: Calibration, differentiators) -> None:
        self.cal = calibration
        self.d_eps, self.d_rho, self.d_lam = differentiators
        self.travel_counts = 0
        self._started = False
        self.eps = self.rho = self.lam = 0.0
        self.eps_d = self.rho_d = self.lam_d = 0.0

    def angles_of(self, counts: tuple[int, int, int]) -> tuple[float, float, float]:
        e, p, tr = counts
        c = self.cal
        self.travel_counts = P.unwrap16(tr, self.travel_counts) if self._started else tr
        return (c.elevation_zero + c.elevation_sign * e * _E, c.pitch_sign * p * _R,
                c.travel_sign * self.travel_counts * _T)

    def start(self, counts: tuple[int, int, int]) -> None:
        """Initialise on the first sample so that the rates start at 0, not at a jump from nothing."""
        self._started = False
        self.eps, self.rho, self.lam = self.angles_of(counts)
        self._started = True
        for d, v in ((self.d_eps, self.eps), (self.d_rho, self.rho), (self.d_lam, self.lam)):
            d.reset(v)
        self.eps_d = self.rho_d = self.lam_d = 0.0

    def update(self, counts: tuple[int, int, int]) -> None:
        self.eps, self.rho, self.lam = self.angles_of(counts)
        self.eps_d = self.d_eps.update(self.eps)
        self.rho_d = self.d_rho.update(self.rho)
        self.lam_d = self.d_lam.update(self.lam)
