"""Filtered differentiator: angular rates from quantised encoder angles.

The rig reports encoder counts, not rates.  A raw backward difference of a
4096-count encoder at 500 Hz jumps by 0.0015 rad / 0.002 s = 0.77 rad/s per
count, which any derivative gain turns into motor chatter.  The rig maker's
answer (and ours by default) is the second-order filter

    H(s) = wn^2 s / (s^2 + 2 zeta wn s + wn^2),   wn = 2 pi * 20 Hz, zeta = 0.9,

i.e. a low-passed derivative.  It is realised as the state space
``x = [angle_f, rate_f]``, ``x' = A x + B y`` with ``A = [[0, 1], [-wn^2, -2 zeta wn]]``,
``B = [0, wn^2]``, discretised *exactly* for a zero-order-held input
(``Ad = expm(A T)``, ``Bd = A^-1 (Ad - I) B``) once at construction; the
per-sample update is then four multiply-adds on plain floats.

One instance per axis.  The first sample initialises the filter at rest on
the measured angle, so a beam starting at -27.5 deg does not produce a rate
spike on the first tick.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np
from scipy.linalg import expm

DEFAULT_CUTOFF_HZ = 20.0
DEFAULT_ZETA = 0.9


class DifferentiatorConfigError(ValueError):
    """A rate-filter setting that is missing, mistyped or out of range; the message names the key."""


class Differentiator:
    """Exactly discretised 2nd-order filtered derivative of one angle (plain floats per sample)."""

    __slots__ = ("dt", "cutoff_hz", "zeta", "_a11", "_a12", "_a21", "_a22", "_b1", "_b2",
                 "angle", "rate", "_primed")

    def __init__(self, dt: float, cutoff_hz: float = DEFAULT_CUTOFF_HZ, zeta: float = DEFAULT_ZETA) -> None:
        _check_positive("dt", dt)
        _check_positive("rate_filter_hz", cutoff_hz)
        _check_positive("rate_filter_zeta", zeta)
        if cutoff_hz >= 0.5 / dt:
            raise DifferentiatorConfigError(
                f"rate_filter_hz: {cutoff_hz!r} Hz is not below the Nyquist frequency {0.5 / dt:g} Hz")
        self.dt = float(dt)
        self.cutoff_hz = float(cutoff_hz)
        self.zeta = float(zeta)
        wn = 2.0 * math.pi * self.cutoff_hz
        a = np.array([[0.0, 1.0], [-wn * wn, -2.0 * self.zeta * wn]])
        b = np.array([0.0, wn * wn])
        ad = expm(a * self.dt)
        bd = np.linalg.solve(a, (ad - np.eye(2)) @ b)
        self._a11, self._a12 = float(ad[0, 0]), float(ad[0, 1])
        self._a21, self._a22 = float(ad[1, 0]), float(ad[1, 1])
        self._b1, self._b2 = float(bd[0]), float(bd[1])
        self.angle = 0.0   # filtered angle
        self.rate = 0.0    # filtered rate: the output
        self._primed = False

    def reset(self, angle: float | None = None) -> None:
        """Forget the history; with ``angle`` given, start at rest there, else on the next sample."""
        self.rate = 0.0
        if angle is None:
            self.angle = 0.0
            self._primed = False
        else:
            self.angle = float(angle)
            self._primed = True

    def seed(self, angle: float, rate: float) -> None:
        """Start as if it had followed ``angle`` moving at ``rate`` for long: its steady state on a ramp,
        the filtered angle 2 zeta / wn behind (x1' = x2 = rate, x2' = 0).  A filter handed over from
        another with other dynamics (a controller switch) then goes on from that rate instead of
        ringing from the other filter's lag."""
        wn = 2.0 * math.pi * self.cutoff_hz
        self.angle = float(angle) - 2.0 * self.zeta * rate / wn
        self.rate = float(rate)
        self._primed = True

    def update(self, angle: float) -> float:
        """Feed the angle measured this tick (rad); return the filtered rate (rad/s).

        The state is advanced over one period with this sample held, so the
        output is the filter's rate at the end of that hold: no extra sample of
        delay on top of the filter's own group delay (about 2 zeta / wn = 14 ms).
        """
        if not self._primed:
            self.angle = angle
            self.rate = 0.0
            self._primed = True
            return 0.0
        x1 = self.angle
        x2 = self.rate
        self.angle = self._a11 * x1 + self._a12 * x2 + self._b1 * angle
        self.rate = self._a21 * x1 + self._a22 * x2 + self._b2 * angle
        return self.rate


def _check_positive(key: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise DifferentiatorConfigError(f"{key}: expected a number, got {value!r}")
    if not math.isfinite(value) or value <= 0:
        raise DifferentiatorConfigError(f"{key}: must be a finite number > 0, got {value!r}")


_KEYS = {"rate_filter_hz": DEFAULT_CUTOFF_HZ, "rate_filter_zeta": DEFAULT_ZETA}


def differentiator_from_table(table: Mapping[str, Any] | None, dt: float) -> Differentiator:
    """A Differentiator from a config's ``[estimator]`` table (missing keys take the rig maker's defaults)."""
    table = {} if table is None else table
    if not isinstance(table, Mapping):
        raise DifferentiatorConfigError(f"estimator: expected a table, got {table!r}")
    for key in table:
        if key not in _KEYS:
            raise DifferentiatorConfigError(f"estimator.{key}: unknown key (known: {', '.join(sorted(_KEYS))})")
    values = {k: table.get(k, d) for k, d in _KEYS.items()}
    for k, v in values.items():
        try:
            _check_positive(k, v)
        except DifferentiatorConfigError as exc:
            raise DifferentiatorConfigError(f"estimator.{exc}") from None
    try:
        return Differentiator(dt, float(values["rate_filter_hz"]), float(values["rate_filter_zeta"]))
    except DifferentiatorConfigError as exc:
        raise DifferentiatorConfigError(f"estimator.{exc}") from None
