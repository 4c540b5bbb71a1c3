"""Integral backstepping (seed paper section 3.3): eq. 42 and the corrected eq. 43.

Per axis with ``y'' = b u`` (deviations from hover): e1 = R - y, E1 = int e1,
e2 = c1 e1 + R' + a1 E1 - y' (eqs. 34-36) and the desired e2' = -c2 e2 - e1 give

    u = [(1 + a1 - c1^2) e1 + (c1 + c2) e2 - c1 a1 E1 + R''] / b      (eq. 42)

with the Lyapunov function V = a1 E1^2 / 2 + e1^2 / 2 + e2^2 / 2 and
V' = -c1 e1^2 - c2 e2^2 (checked symbolically, controllers-notes.md).  The
paper's eq. 43 for pitch reuses e2 and misprints the gains; the right law is
the same pattern with the pitch errors e3, e4 and gains c3, c4, alpha2.  The
paper's "P matrix" (eqs. 29-31) plays no part in the law.

Reference derivatives come from the shaper (elevation, direct pitch) or from
the travel loop (the pitch reference's rate; its second derivative is 0).
Anti-windup: conditional integration, E1 frozen while the output is clipped
and the error would drive it further the same way.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from .base import Controller, Param
from .pid import TravelLoop, with_travel


class BacksteppingAxis:
    """One axis of integral backstepping (plain floats); ``law`` is eq. 42."""

    __slots__ = ("c1", "c2", "a1", "b", "dt", "E1", "e1", "e2")

    def __init__(self, c1: float, c2: float, a1: float, b: float, dt: float) -> None:
        self.c1, self.c2, self.a1, self.b, self.dt = c1, c2, a1, b, dt
        self.E1 = self.e1 = self.e2 = 0.0

    def reset(self) -> None:
        self.E1 = self.e1 = self.e2 = 0.0

    def update(self, r: float, r_d: float, r_dd: float, y: float, y_d: float, hold: bool) -> float:
        e1 = r - y
        if not (hold and e1 * self.E1 > 0.0):
            self.E1 += self.dt * e1
        e2 = self.c1 * e1 + r_d + self.a1 * self.E1 - y_d
        self.e1, self.e2 = e1, e2
        return self.law(e1, e2, self.E1, r_dd)

    def law(self, e1: float, e2: float, E1: float, r_dd: float) -> float:
        c1, c2, a1 = self.c1, self.c2, self.a1
        return ((1.0 + a1 - c1 * c1) * e1 + (c1 + c2) * e2 - c1 * a1 * E1 + r_dd) / self.b

    def lyapunov(self) -> float:
        """V = a1 E1^2 / 2 + e1^2 / 2 + e2^2 / 2 at the last update."""
        return 0.5 * (self.a1 * self.E1 * self.E1 + self.e1 * self.e1 + self.e2 * self.e2)

    def equivalent_pid(self) -> dict[str, float]:
        """The same law written as a PID with reference feedforward (for the design summary)."""
        c1, c2, a1 = self.c1, self.c2, self.a1
        return {"kp": (1.0 + a1 + c1 * c2) / self.b, "ki": a1 * c2 / self.b, "kd": (c1 + c2) / self.b}


class BacksteppingController(Controller):
    """Integral backstepping on elevation and pitch, travel PID -> pitch reference, hover feedforward."""

    name = "backstepping"
    axis_class = BacksteppingAxis
    PARAMS = with_travel({
        "c1": Param(2.0, float, 0.0, 100.0, lo_open=True, doc="1/s, elevation error rate"),
        "c2": Param(3.0, float, 0.0, 100.0, lo_open=True, doc="1/s, elevation e2 rate"),
        "alpha1": Param(1.0, float, 0.0, 100.0, lo_open=True, doc="1/s^2, elevation integral weight"),
        "c3": Param(3.0, float, 0.0, 100.0, lo_open=True, doc="1/s, pitch error rate"),
        "c4": Param(4.0, float, 0.0, 100.0, lo_open=True, doc="1/s, pitch e4 rate"),
        "alpha2": Param(3.0, float, 0.0, 100.0, lo_open=True, doc="1/s^2, pitch integral weight"),
    })

    def __init__(self, config: Mapping[str, Any], rig, dt: float) -> None:
        super().__init__(config, rig, dt)
        p = self.p
        cls = self.axis_class
        self.elev = cls(p["c1"], p["c2"], p["alpha1"], self.lin.b1, self.dt)
        self.pitch = cls(p["c3"], p["c4"], p["alpha2"], self.lin.b2, self.dt)
        self.travel = TravelLoop(p, self.lin.b3, self.dt)

    def reset(self) -> None:
        self.elev.reset()
        self.pitch.reset()
        self.travel.reset()
        self.pitch_ref = 0.0
        self.saturated = False

    def seed(self, eps, rho, lam, eps_d, rho_d, lam_d, ref, v_front, v_back, pitch_ref=0.0):
        """The travel loop at the flying pitch reference (the law reads the shared rates as they are)."""
        self.travel.seed(ref, lam, lam_d, pitch_ref)

    def _absorb(self, d_sum: float, d_diff: float) -> tuple[float, float]:
        """E1 of each axis takes its channel's difference: the law moves by c2 a1 / b per unit of E1."""
        rest = []
        for axis, d in ((self.elev, d_sum), (self.pitch, d_diff)):
            g = axis.c2 * axis.a1 / axis.b
            if g != 0.0:
                axis.E1 += d / g
                d = 0.0
            rest.append(d)
        return rest[0], rest[1]

    def update(self, eps, rho, lam, eps_d, rho_d, lam_d, ref):
        tl = self.travel
        tl.update(ref, lam, lam_d, rho)
        self.pitch_ref = tl.r
        hold = self.saturated
        u_s = self.elev.update(ref.elevation, ref.elevation_d, ref.elevation_dd, eps, eps_d, hold)
        u_d = self.pitch.update(tl.r, tl.r_d, tl.r_dd, rho, rho_d, hold)
        return self._voltages(u_s, u_d)

    def lyapunov(self) -> tuple[float, float]:
        """(V_elevation, V_pitch) at the last update."""
        return self.elev.lyapunov(), self.pitch.lyapunov()

    def design(self) -> dict[str, Any]:
        d: dict[str, Any] = {"v_op": self.lin.v_op, "v_limit": self.v_limit}
        for axis, a in (("elevation", self.elev), ("pitch", self.pitch)):
            # Error dynamics (E1, e1, e2): E1' = e1, e1' = -c1 e1 - a1 E1 + e2, e2' = -c2 e2 - e1.
            m = np.array([[0.0, 1.0, 0.0], [-a.a1, -a.c1, 1.0], [0.0, -1.0, -a.c2]])
            poles = np.linalg.eigvals(m)
            d[axis] = {"c": [a.c1, a.c2], "alpha": a.a1, "b": a.b,
                       "error_poles": [[float(z.real), float(z.imag)] for z in sorted(poles, key=lambda z: z.real)],
                       "equivalent_pid": a.equivalent_pid()}
        d.update(self.travel.design())
        return d
