"""The rig maker's LQR with integral action, designed at start-up on the linear model.

State ``x = [eps, rho, lam, eps', rho', lam', int eps, int lam]`` (errors from the
references), inputs ``[V_f, V_b]`` as deviations from hover; the linear model
``eps'' = b1 (V_f + V_b)``, ``rho'' = b2 (V_f - V_b)``, ``lam'' = b3 rho``.
``K = R^-1 B^T P`` with P from ``scipy.linalg.solve_continuous_are`` (about
0.7 ms: start-up only); the step applies ``u = -K x`` in plain floats.

Anti-windup: the lab convention, the integrators' share of each motor voltage
is held within +-``integrator_limit_v`` (7.5 V), and an integration step that
would push a clipped output further is skipped.

Reference structure, as the rig maker's: the angle states are errors from the references, the
rate states are the measured rates (``rate_reference = "zero"``, the default).  With it the
closed loop reproduces the rig maker's published figures on the linear model with its 45 deg/s
rate limiter (elevation 15 deg steps: 18 % overshoot, 8.4 s to 2 %, against 18.5 % and 7.8 s;
travel 60 deg steps: 16 % against 16 %; ``tests/test_controllers_lqr.py``).  Feeding the shaped
reference's rates into the rate states (``"shaped"``) is a different, much more aggressive
controller: on the travel steps it pitched past the 32 deg stops within 0.4 s.  ``"shaped-attitude"``
(``configs/lqr-pi.toml``) takes the shaped rates on elevation and pitch only and keeps the measured
travel rate: on the authority-shaped square wave it follows the ramps instead of lagging them (5.7 /
5.6 % against 21 / 10 %), and a travel step shaped by the paper's linear model (``paper-travel``, r'
at 45 deg/s within 0.4 s) does not pitch the beam into the stops (with "shaped": 30 deg, a fault).

Pitch integrator (``pitch_integral_q`` > 0; ``configs/lqr-pi.toml``, not the rig maker's): in attitude
experiments (travel free) the rig maker's design has no integral of the pitch error, so a rig whose
rotors differ by a few percent, or whose pitch encoder was zeroed by eye, holds its pitch off the
reference for good (the robustness sweep: 1.3-2.6 deg).  The 8-state design cannot take one: with
``lam'' = b3 rho`` the pitch integral and the travel rate are both integrals of the pitch, an
uncontrollable mode at s = 0.  So attitude flights get a design of their own over
``[eps, rho, eps', rho', int eps, int rho]`` (the same Q entries, ``pitch_integral_q`` on ``int rho``;
the same R), and travel flights keep the 8-state one, whose travel integrator is already integral
action on V_d.  Switching between the two (the travel loop taking over, or handing back) carries each
integrator's share of V_s and V_d over to the other design's integrators, so the command does not jump.

Travel: the LQR handles it through its state, not through the travel PID.
With ``ref.track_travel`` False the pitch reference is tracked directly and
travel is left free (travel columns of K and the travel integrator off): a
nonzero pitch cannot be held at a fixed travel (lam'' = b3 rho), so holding
travel there would mean ignoring the pitch reference.  With ``ref.pitch`` 0
the controller then simply damps pitch, as every other architecture does in
that mode.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np
from scipy.linalg import solve_continuous_are

from .base import COMMON_PARAMS, Controller, ControllerConfigError, Param

_Q_LAB = [100.0, 1.0, 10.0, 0.0, 0.0, 2.0, 10.0, 0.1]
_R_LAB = [0.05, 0.05]


class LqrController(Controller):
    """u = -K (x - x_ref) + V_op on both motors."""

    name = "lqr"
    INPUTS = ("angles and their integrals; rates from the shared 2nd-order differentiator ([estimator]); "
              "shaped references (angle-state errors; the rate states are the measured rates, as the rig "
              "maker's); travel by its own state, not the travel PID")
    PARAMS = dict(COMMON_PARAMS, **{
        "q": Param(list(_Q_LAB), list, 0.0, 1e6,
                   doc="diag Q over [eps, rho, lam, eps', rho', lam', int eps, int lam]"),
        "r": Param(list(_R_LAB), list, 0.0, 1e6, lo_open=True, doc="diag R over [V_f, V_b]"),
        "integrator_limit_v": Param(7.5, float, 0.0, 100.0, doc="V, integrators' share of each motor voltage"),
        "pitch_ref_limit_deg": Param(20.0, float, 0.0, 32.0, lo_open=True, doc="deg, direct pitch reference limit"),
        "pitch_integral_q": Param(0.0, float, 0.0, 1e6,
                                  doc="Q on the integral of the pitch error in attitude flights (0: none, the "
                                      "rig maker's design; > 0: a 6-state attitude design with it)"),
        "rate_reference": Param("zero", ("zero", "shaped", "shaped-attitude"),
                                doc="rate states: measured rates (zero, the rig maker's), errors from the "
                                    "shaped reference's rates (shaped), or those on elevation and pitch with "
                                    "the measured travel rate (shaped-attitude)"),
    })

    def __init__(self, config: Mapping[str, Any], rig, dt: float) -> None:
        super().__init__(config, rig, dt)
        c = self.lin
        a = np.zeros((8, 8))
        a[0, 3] = a[1, 4] = a[2, 5] = 1.0
        a[5, 1] = c.b3
        a[6, 0] = 1.0
        a[7, 2] = 1.0
        b = np.zeros((8, 2))
        b[3] = (c.b1, c.b1)
        b[4] = (c.b2, -c.b2)
        r = np.diag(self.p["r"])
        k, poles = _lqr(a, b, np.diag(self.p["q"]), r, "controller.q")
        self.a, self.b, self.k, self.poles = a, b, k, poles
        self.kf = tuple(float(v) for v in k[0])
        self.kb = tuple(float(v) for v in k[1])
        # the attitude design with a pitch integrator: [eps, rho, eps', rho', int eps, int rho]
        self.pitch_int = self.p["pitch_integral_q"] > 0.0
        self.ka = self.poles_a = None
        if self.pitch_int:
            aa = np.zeros((6, 6))
            aa[0, 2] = aa[1, 3] = 1.0
            aa[4, 0] = 1.0
            aa[5, 1] = 1.0
            ba = np.zeros((6, 2))
            ba[2] = (c.b1, c.b1)
            ba[3] = (c.b2, -c.b2)
            qv = self.p["q"]
            qa = np.diag([qv[0], qv[1], qv[3], qv[4], qv[6], self.p["pitch_integral_q"]])
            self.ka, self.poles_a = _lqr(aa, ba, qa, r, "controller.pitch_integral_q")
        self.kaf = tuple(float(v) for v in self.ka[0]) if self.pitch_int else None
        self.kab = tuple(float(v) for v in self.ka[1]) if self.pitch_int else None
        self.int_limit = self.p["integrator_limit_v"]
        self.rate_ff = 0.0 if self.p["rate_reference"] == "zero" else 1.0
        self.rate_ff_travel = 1.0 if self.p["rate_reference"] == "shaped" else 0.0
        self.pitch_limit = math.radians(self.p["pitch_ref_limit_deg"])
        self.ie = 0.0
        self.il = 0.0
        self.ir = 0.0              # the pitch integrator (attitude design only)
        self._travel_mode = False  # which design flew the last tick (the pitch-integrator variant)
        self._tracking = False     # whether the last tick tracked travel (its integrator live)

    def reset(self) -> None:
        self.ie = self.il = self.ir = 0.0
        self._travel_mode = False
        self.pitch_ref = 0.0
        self.saturated = False

    def update(self, eps, rho, lam, eps_d, rho_d, lam_d, ref):
        self._tracking = ref.track_travel
        if self.pitch_int:
            if ref.track_travel != self._travel_mode:
                self._hand_over(ref.track_travel)
            if not ref.track_travel:
                return self._update_attitude(eps, rho, eps_d, rho_d, ref)
        kf, kb = self.kf, self.kb
        x0 = eps - ref.elevation
        ff = self.rate_ff
        x3 = eps_d - ff * ref.elevation_d
        if ref.track_travel:
            r_rho = 0.0
            x2 = lam - ref.travel
            x5 = lam_d - self.rate_ff_travel * ref.travel_d
            x4 = rho_d
        else:
            r_rho = ref.pitch
            if r_rho > self.pitch_limit:
                r_rho = self.pitch_limit
            elif r_rho < -self.pitch_limit:
                r_rho = -self.pitch_limit
            x2 = x5 = 0.0
            x4 = rho_d - ff * ref.pitch_d
        self.pitch_ref = r_rho
        x1 = rho - r_rho
        # Integrators with the lab's anti-windup.
        self.ie, self.il, cf, cb = self._integrate(kf[6], kf[7], kb[6], kb[7], self.ie, self.il,
                                                   self.ie + self.dt * x0,
                                                   self.il + self.dt * x2 if ref.track_travel else self.il)
        uf = -(kf[0] * x0 + kf[1] * x1 + kf[2] * x2 + kf[3] * x3 + kf[4] * x4 + kf[5] * x5 + cf)
        ub = -(kb[0] * x0 + kb[1] * x1 + kb[2] * x2 + kb[3] * x3 + kb[4] * x4 + kb[5] * x5 + cb)
        return self._voltages(uf + ub, uf - ub)

    def _pitch_ref(self, ref) -> float:
        r_rho = ref.pitch
        if r_rho > self.pitch_limit:
            return self.pitch_limit
        if r_rho < -self.pitch_limit:
            return -self.pitch_limit
        return r_rho

    def _update_attitude(self, eps, rho, eps_d, rho_d, ref):
        """The attitude design with the pitch integrator: travel free, the pitch reference tracked."""
        kf, kb = self.kaf, self.kab
        ff = self.rate_ff
        r_rho = self._pitch_ref(ref)
        self.pitch_ref = r_rho
        x0 = eps - ref.elevation
        x1 = rho - r_rho
        x2 = eps_d - ff * ref.elevation_d
        x3 = rho_d - ff * ref.pitch_d
        self.ie, self.ir, cf, cb = self._integrate(kf[4], kf[5], kb[4], kb[5], self.ie, self.ir,
                                                   self.ie + self.dt * x0, self.ir + self.dt * x1)
        uf = -(kf[0] * x0 + kf[1] * x1 + kf[2] * x2 + kf[3] * x3 + cf)
        ub = -(kb[0] * x0 + kb[1] * x1 + kb[2] * x2 + kb[3] * x3 + cb)
        return self._voltages(uf + ub, uf - ub)

    def _integrate(self, kf_a, kf_b, kb_a, kb_b, a, b, a_new, b_new):
        """Two integrators stepped with the lab's anti-windup: the step ``(a, b) -> (a_new, b_new)`` is
        skipped when it would grow their share of a motor voltage (gains ``kf_*`` front, ``kb_*`` back)
        past ``integrator_limit_v``, or while the output is clipped.  Returns the integrators and their
        shares of the front and back voltage, (a, b, cf, cb)."""
        cf_old = kf_a * a + kf_b * b
        cb_old = kb_a * a + kb_b * b
        cf = kf_a * a_new + kf_b * b_new
        cb = kb_a * a_new + kb_b * b_new
        grow = abs(cf) > abs(cf_old) or abs(cb) > abs(cb_old)
        lim = self.int_limit
        if (abs(cf) > lim or abs(cb) > lim or self.saturated) and grow:
            return a, b, cf_old, cb_old
        return a_new, b_new, cf, cb

    def _hand_over(self, to_travel: bool) -> None:
        """Carry the integrators' shares of V_s (front + back) and V_d (front - back) from one design to
        the other's integrators: int eps carries V_s, int rho (attitude) or int lam (travel) carries V_d.
        (On the decoupled linear model with equal R each design's integrator drives one channel only.)"""
        self._travel_mode = to_travel
        kf, kb, af, ab = self.kf, self.kb, self.kaf, self.kab
        if to_travel:   # attitude (ie, ir) -> travel (ie, il)
            s = (af[4] + ab[4]) * self.ie + (af[5] + ab[5]) * self.ir
            d = (af[4] - ab[4]) * self.ie + (af[5] - ab[5]) * self.ir
            m = ((kf[6] + kb[6], kf[7] + kb[7]), (kf[6] - kb[6], kf[7] - kb[7]))
        else:           # travel (ie, il) -> attitude (ie, ir)
            s = (kf[6] + kb[6]) * self.ie + (kf[7] + kb[7]) * self.il
            d = (kf[6] - kb[6]) * self.ie + (kf[7] - kb[7]) * self.il
            m = ((af[4] + ab[4], af[5] + ab[5]), (af[4] - ab[4], af[5] - ab[5]))
        (m00, m01), (m10, m11) = m
        det = m00 * m11 - m01 * m10
        if abs(det) <= 1e-12 * (abs(m00 * m11) + abs(m01 * m10)):
            return   # (cannot happen for a stabilising design: each integrator has its own channel)
        ie = (s * m11 - m01 * d) / det
        other = (m00 * d - m10 * s) / det
        self.ie = ie
        if to_travel:
            self.il, self.ir = other, 0.0
        else:
            self.ir = other

    def _absorb(self, d_sum: float, d_diff: float) -> tuple[float, float]:
        """The live integrators of the design that flew this tick take the difference: the same 2 x 2
        solve as ``_hand_over`` (int eps carries V_s, int rho or int lam V_d; u = -(K x + c)).  In an
        attitude flight of the rig maker's design only int eps integrates: the travel integrator is held,
        and a share of V_d parked there would hold the pitch off its reference for good, so V_d's
        difference is handed over as the decaying offset instead."""
        if self.pitch_int and not self._travel_mode:
            gf, gb, other = (self.kaf[4], self.kaf[5]), (self.kab[4], self.kab[5]), "ir"
        elif self._tracking:
            gf, gb, other = (self.kf[6], self.kf[7]), (self.kb[6], self.kb[7]), "il"
        else:
            m00, m10 = self.kf[6] + self.kb[6], self.kf[6] - self.kb[6]
            if m00 == 0.0:
                return d_sum, d_diff
            die = -d_sum / m00
            self.ie += die
            return 0.0, d_diff + m10 * die
        m00, m01 = gf[0] + gb[0], gf[1] + gb[1]
        m10, m11 = gf[0] - gb[0], gf[1] - gb[1]
        det = m00 * m11 - m01 * m10
        if abs(det) <= 1e-12 * (abs(m00 * m11) + abs(m01 * m10)):
            return d_sum, d_diff
        s, d = -d_sum, -d_diff
        self.ie += (s * m11 - m01 * d) / det
        setattr(self, other, getattr(self, other) + (m00 * d - m10 * s) / det)
        return 0.0, 0.0

    def design(self) -> dict[str, Any]:
        d = {"state": ["eps", "rho", "lam", "eps_d", "rho_d", "lam_d", "int_eps", "int_lam"],
             "inputs": ["v_front", "v_back"],
             "Q_diag": list(self.p["q"]), "R_diag": list(self.p["r"]),
             "K": [[float(v) for v in row] for row in self.k],
             "poles": _poles(self.poles),
             "integrator_limit_v": self.int_limit, "rate_reference": self.p["rate_reference"],
             "v_op": self.lin.v_op, "v_limit": self.v_limit}
        if self.pitch_int:
            d["attitude"] = {"state": ["eps", "rho", "eps_d", "rho_d", "int_eps", "int_rho"],
                             "pitch_integral_q": self.p["pitch_integral_q"],
                             "K": [[float(v) for v in row] for row in self.ka], "poles": _poles(self.poles_a)}
        return d


def _lqr(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray, key: str) -> tuple[np.ndarray, np.ndarray]:
    """K = R^-1 B^T P and the closed loop's poles; a Q and R with no stabilising gain is the config's error."""
    try:
        pmat = solve_continuous_are(a, b, q, r)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ControllerConfigError(f"{key}: no stabilising LQR for this Q and R ({exc})") from None
    k = np.linalg.solve(r, b.T @ pmat)
    poles = np.linalg.eigvals(a - b @ k)
    if not np.all(np.isfinite(k)) or np.max(poles.real) >= 0.0:
        raise ControllerConfigError(f"{key}: Q and R give no stabilising gain "
                                    "(every state must be detectable through Q)")
    return k, poles


def _poles(poles) -> list:
    return [[float(z.real), float(z.imag)] for z in sorted(poles, key=lambda z: z.real)]
