"""Linear ADRC (seed paper section 3.1, eqs. 12-28): PD law + 3-state extended state observer per axis.

Each axis is treated as ``y'' = b0 u + f`` (elevation: b0 = b1, u = V_s - 2 V_op;
pitch: b0 = b2, u = V_d), the total disturbance ``f`` (the paper's D_eps, D_rho:
unknown forces, model error, the hover voltage's error) being the observer's
third state.  Best practice (controllers-notes.md), not the paper's
continuous Euler form:

- the extended plant is discretised exactly for a zero-order hold:
  ``Ad = [[1, T, T^2/2], [0, 1, T], [0, 0, 1]]``, ``Bd = b0 [T^2/2, T, 0]``;
- the *current* observer (it corrects with y[k] before u[k] is computed):
  ``x- = Ad x + Bd u[k-1]``, ``x = x- + L (y[k] - x-_1)``, all three poles of
  ``Ad - L C Ad`` at ``z = exp(-omega_o T)`` (for small omega_o T this is the
  paper's eq. 20, ``L = T [3 w, 3 w^2, w^3]``); forward Euler would go unstable
  at omega_o T >= 2;
- the control law (bandwidth parameterisation, Gao 2006):
  ``u = (kp (r - x1) + kd (r' - x2) + r'' - x3) / b0``, ``kp = omega_c^2``,
  ``kd = 2 omega_c``;
- anti-windup: the voltage actually applied after clipping (``u_*_applied``)
  is what the observer is told, so its disturbance estimate never winds up.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

from .base import Controller, Param
from .pid import TravelLoop, with_travel


class ESO:
    """Discrete current-form linear extended state observer of ``y'' = b0 u + f`` (plain floats)."""

    __slots__ = ("b0", "dt", "z", "l1", "l2", "l3", "x1", "x2", "x3", "_primed")

    def __init__(self, b0: float, omega_o: float, dt: float) -> None:
        self.b0, self.dt = b0, dt
        z = math.exp(-omega_o * dt)
        self.z = z
        # Triple pole at z of Ad - L C Ad (the same placement pyadrc uses).
        self.l1 = 1.0 - z ** 3
        self.l2 = (3.0 / (2.0 * dt)) * (1.0 - z) ** 2 * (1.0 + z)
        self.l3 = (1.0 - z) ** 3 / (dt * dt)
        self.x1 = self.x2 = self.x3 = 0.0
        self._primed = False

    def reset(self) -> None:
        self.x1 = self.x2 = self.x3 = 0.0
        self._primed = False

    def update(self, y: float, u_prev: float) -> None:
        if not self._primed:        # start on the measured angle, at rest: no observer transient
            self.x1, self.x2, self.x3 = y, 0.0, 0.0
            self._primed = True
            return
        t = self.dt
        bu = self.b0 * u_prev
        p3 = self.x3
        p2 = self.x2 + t * (p3 + bu)
        p1 = self.x1 + t * self.x2 + 0.5 * t * t * (p3 + bu)
        e = y - p1
        self.x1 = p1 + self.l1 * e
        self.x2 = p2 + self.l2 * e
        self.x3 = p3 + self.l3 * e


class AdrcController(Controller):
    """ADRC on elevation and pitch, travel PID -> pitch reference, hover voltage feedforward."""

    name = "adrc"
    INPUTS = ("angles only: each ESO estimates its axis' rate and total disturbance (the shared rate "
              "estimates are not used, except the travel rate in the travel loop); shaped references with "
              "their derivatives")
    PARAMS = with_travel({
        "omega_c_elevation": Param(2.0, float, 0.0, 200.0, lo_open=True, doc="rad/s, closed-loop bandwidth"),
        "omega_o_elevation": Param(12.0, float, 0.0, 2000.0, lo_open=True, doc="rad/s, observer bandwidth"),
        "omega_c_pitch": Param(3.5, float, 0.0, 200.0, lo_open=True, doc="rad/s"),
        "omega_o_pitch": Param(20.0, float, 0.0, 2000.0, lo_open=True, doc="rad/s"),
        "b0_scale": Param(1.0, float, 0.0, 10.0, lo_open=True,
                          doc="b0 = b0_scale * (b1, b2) of the linear model; > 1 is the robust side"),
    })

    def __init__(self, config: Mapping[str, Any], rig, dt: float) -> None:
        super().__init__(config, rig, dt)
        p = self.p
        s = p["b0_scale"]
        self.b0_e = s * self.lin.b1
        self.b0_p = s * self.lin.b2
        self.eso_e = ESO(self.b0_e, p["omega_o_elevation"], self.dt)
        self.eso_p = ESO(self.b0_p, p["omega_o_pitch"], self.dt)
        wc_e, wc_p = p["omega_c_elevation"], p["omega_c_pitch"]
        self.kp_e, self.kd_e = wc_e * wc_e, 2.0 * wc_e
        self.kp_p, self.kd_p = wc_p * wc_p, 2.0 * wc_p
        self.travel = TravelLoop(p, self.lin.b3, self.dt)

    def reset(self) -> None:
        self.eso_e.reset()
        self.eso_p.reset()
        self.travel.reset()
        self.pitch_ref = 0.0
        self.u_sum_applied = self.u_diff_applied = 0.0

    def seed(self, eps, rho, lam, eps_d, rho_d, lam_d, ref, v_front, v_back, pitch_ref=0.0):
        """Each ESO starts on the measured angle and rate, its disturbance estimate the one that explains
        the applied voltage on a beam that is not accelerating (f = -b0 u: what the observer would
        converge to, so it does not move off at once); the law's PD terms on the current errors are then
        the difference from the applied voltages that ``take_over`` hands over, decaying."""
        self.travel.seed(ref, lam, lam_d, pitch_ref)
        u_s = v_front + v_back - 2.0 * self.lin.v_op
        u_d = v_front - v_back
        for eso, y, y_d, u in ((self.eso_e, eps, eps_d, u_s), (self.eso_p, rho, rho_d, u_d)):
            eso.x1, eso.x2 = y, y_d
            eso.x3 = -eso.b0 * u
            eso._primed = True
        self.u_sum_applied, self.u_diff_applied = u_s, u_d

    def update(self, eps, rho, lam, eps_d, rho_d, lam_d, ref):
        # Rates are not needed: the ESO estimates them (x2) from the angles.
        tl = self.travel
        tl.update(ref, lam, lam_d, rho)
        self.pitch_ref = tl.r
        oe, op = self.eso_e, self.eso_p
        oe.update(eps, self.u_sum_applied)
        op.update(rho, self.u_diff_applied)
        u_s = (self.kp_e * (ref.elevation - oe.x1) + self.kd_e * (ref.elevation_d - oe.x2)
               + ref.elevation_dd - oe.x3) / self.b0_e
        u_d = (self.kp_p * (tl.r - op.x1) + self.kd_p * (tl.r_d - op.x2) + tl.r_dd - op.x3) / self.b0_p
        return self._voltages(u_s, u_d)

    def design(self) -> dict[str, Any]:
        d: dict[str, Any] = {"v_op": self.lin.v_op, "v_limit": self.v_limit}
        for axis, eso, kp, kd in (("elevation", self.eso_e, self.kp_e, self.kd_e),
                                  ("pitch", self.eso_p, self.kp_p, self.kd_p)):
            d[axis] = {"b0": eso.b0, "kp": kp, "kd": kd, "observer_L": [eso.l1, eso.l2, eso.l3],
                       "observer_pole_z": eso.z,
                       "observer_pole_s": math.log(eso.z) / self.dt,
                       "controller_poles_s": [-math.sqrt(kp), -math.sqrt(kp)]}
        d.update(self.travel.design())
        return d
