"""The one PID, the travel loop every architecture uses, and the PID controller.

``PID`` is a textbook industrial PID in plain floats: derivative on the
measurement (no derivative kick on reference steps) taken from the shared
filtered differentiator's rate plus an optional first-order filter ``tf``,
output limits, back-calculation anti-windup (the integrator lives in output
units, so the gains may have either sign) and bumpless transfer (``track``).

``TravelLoop`` turns the travel reference into the pitch reference (seed
paper section 3: "a classic PID controller is employed to produce pitch
reference through the travel reference in all of three control
architectures").  Its gains are given as travel *accelerations* (1/s^2 per
rad, ...) and divided by the linear model's b3 (< 0: pitching nose-up drives
travel negative), so that ``travel_kp = wn^2``, ``travel_kd = 2 zeta wn``
for a fast inner pitch loop.  The pitch reference is a feedback signal, so
no shaper knows its derivatives.  Differentiating the PID's output
numerically would differentiate the travel encoder twice (the D term already
holds lam'): tried, it put +-10 V of chatter on the motors.  Instead its rate
is taken from the PID law itself with the linear model's lam'' = b3 rho:
``r' = Kp (lam_ref' - lam') + Ki (lam_ref - lam) - Kd b3 rho`` (0 while the
output is limited; the optional ``travel_tf`` filter is ignored there), and
its second derivative is taken as 0.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

from .base import COMMON_PARAMS, HANDOVER_TAU_S, Controller, Param, Reference


class PID:
    """u = kp e + I - kd * filtered(dy/dt) + ff, limited to [u_min, u_max]; integrator in output units."""

    __slots__ = ("kp", "ki", "kd", "dt", "tf", "u_min", "u_max", "kb", "integral", "d_state", "_af", "u")

    def __init__(self, kp: float, ki: float, kd: float, dt: float, u_min: float, u_max: float,
                 tf: float = 0.0, tt: float | None = None) -> None:
        if not u_min < u_max:
            raise ValueError(f"PID: need u_min < u_max, got {u_min!r}, {u_max!r}")
        self.kp, self.ki, self.kd, self.dt, self.tf = float(kp), float(ki), float(kd), float(dt), float(tf)
        self.u_min, self.u_max = float(u_min), float(u_max)
        if tt is None:
            # Astrom-Hagglund rule of thumb: tracking time sqrt(Ti Td), or Ti without D.
            ti = abs(kp / ki) if ki != 0.0 and kp != 0.0 else 1.0
            td = abs(kd / kp) if kp != 0.0 else 0.0
            tt = math.sqrt(ti * td) if td > 0.0 else ti
        self.kb = 1.0 / max(float(tt), dt)
        self._af = self.tf / (self.tf + self.dt)   # backward-Euler first-order filter coefficient
        self.integral = 0.0
        self.d_state = 0.0    # filtered measured rate
        self.u = 0.0

    def reset(self) -> None:
        self.integral = 0.0
        self.d_state = 0.0
        self.u = 0.0

    def update(self, r: float, y: float, y_rate: float, ff: float = 0.0) -> float:
        """One step: reference ``r``, measurement ``y`` and its rate ``y_rate`` -> limited output."""
        e = r - y
        self.d_state = self._af * self.d_state + (1.0 - self._af) * y_rate
        u = self.kp * e + self.integral - self.kd * self.d_state + ff
        if u != u:
            # NaN in: hold the integrator and pass the NaN on, so that the runtime's supervisor stops
            # the flight (a clamped limit here would fly on, silently, on a broken measurement)
            self.d_state = 0.0 if self.d_state != self.d_state else self.d_state
            self.u = u
            return u
        u_sat = u if self.u_min <= u <= self.u_max else (self.u_max if u > self.u_max else self.u_min)
        if self.ki != 0.0:
            # Without integral action there is no integrator to wind up, and back-calculation
            # would build an offset that nothing ever removes.
            self.integral += self.dt * (self.ki * e + self.kb * (u_sat - u))
        self.u = u_sat
        return u_sat

    def track(self, u: float, r: float, y: float, y_rate: float, ff: float = 0.0) -> None:
        """Bumpless transfer: set the integrator so that the output would now be ``u``.

        A PID without integral action (ki = 0) has no state to carry the
        difference: an offset parked there would never decay and would hold
        the loop off its reference for good (seen: travel stuck 0.9 rad away
        after the paper's pitch phase).  It takes over with its P and D terms.
        """
        self.d_state = self._af * self.d_state + (1.0 - self._af) * y_rate
        if self.ki == 0.0:
            self.integral = 0.0
        else:
            self.integral = u - (self.kp * (r - y) - self.kd * self.d_state + ff)
        self.u = u


TRAVEL_PARAMS: dict[str, Param] = {
    "travel_kp": Param(0.8, float, 0.0, 100.0, doc="1/s^2, travel acceleration demand per rad of travel error"),
    "travel_ki": Param(0.0, float, 0.0, 100.0, doc="1/s^3, per rad s of integrated travel error"),
    "travel_kd": Param(1.6, float, 0.0, 100.0, doc="1/s, per rad/s of measured travel rate"),
    "travel_tf": Param(0.2, float, 0.0, 1.0, doc="s, extra first-order filter on the travel rate"),
    "pitch_ref_limit_deg": Param(20.0, float, 0.0, 32.0, lo_open=True,
                                 doc="deg, the pitch reference the travel loop may ask for"),
    "travel_feedforward": Param(False, bool,
                                doc="the travel loop's derivative on the error from the shaped travel "
                                    "reference's rate, and its acceleration fed forward as r''/b3 (false: "
                                    "derivative on the measured rate, no feedforward)"),
}


class TravelLoop:
    """Travel reference -> pitch reference (with its rate), or the direct pitch reference, bumplessly."""

    __slots__ = ("pid", "b3", "r", "r_d", "r_dd", "limit", "r_off", "off_decay", "ff")

    def __init__(self, p: Mapping[str, Any], b3: float, dt: float) -> None:
        self.limit = math.radians(p["pitch_ref_limit_deg"])
        self.b3 = b3
        self.pid = PID(p["travel_kp"] / b3, p["travel_ki"] / b3, p["travel_kd"] / b3, dt,
                       -self.limit, self.limit, tf=p["travel_tf"])
        self.r = self.r_d = self.r_dd = 0.0
        self.r_off = 0.0   # after a handover: what this loop's pitch reference lacks of the flying one's
        self.off_decay = math.exp(-dt / HANDOVER_TAU_S)
        # travel_feedforward: 1.0, the shaped reference's rate and acceleration enter the loop (a 2-DOF
        # travel loop: on a moving reference it does not lag by travel_kd / travel_kp times its speed)
        self.ff = 1.0 if p.get("travel_feedforward", False) else 0.0

    def reset(self) -> None:
        self.pid.reset()
        self.r = self.r_d = self.r_dd = 0.0
        self.r_off = 0.0

    def seed(self, ref: Reference, lam: float, lam_d: float, pitch_ref: float) -> None:
        """Start in a flight in progress (Controller.seed): the travel rate's filter at the measured
        rate; under travel tracking, the pitch reference continuing from the flying law's: the PID's
        integrator takes the difference where it has one (PID.track), and what it cannot carry is added
        to the reference, decaying over HANDOVER_TAU_S (a jump of the pitch reference would kick the
        pitch loop that follows it).  With travel_feedforward the filter and the law are seeded as
        ``update`` runs them (on the rate error, the acceleration added): seeded on the measured rate
        instead, a switch in on a turning beam jumped the pitch reference by travel_kd r' / b3 (28 deg)."""
        pid = self.pid
        ff = self.ff
        y_rate = lam_d - ff * ref.travel_d
        u_ff = ff * ref.travel_dd / self.b3
        pid.d_state = y_rate   # (track's filter step then keeps it there)
        if ref.track_travel:
            pid.track(pitch_ref, ref.travel, lam, y_rate, u_ff)
            own = pid.kp * (ref.travel - lam) + pid.integral - pid.kd * pid.d_state + u_ff
            own = pid.u_max if own > pid.u_max else (pid.u_min if own < pid.u_min else own)   # as update clips it
            self.r_off = pitch_ref - own
            self.r = pitch_ref

    def update(self, ref: Reference, lam: float, lam_d: float, rho: float) -> float:
        """Set ``r, r_d, r_dd`` (the pitch reference and its derivatives); return ``r``."""
        if ref.track_travel:
            pid = self.pid
            ff = self.ff
            r = pid.update(ref.travel, lam, lam_d - ff * ref.travel_d, ff * ref.travel_dd / self.b3)
            if self.r_off != 0.0:   # handing over from another law's pitch reference
                r += self.r_off
                self.r_off *= self.off_decay
                if -1e-7 < self.r_off < 1e-7:
                    self.r_off = 0.0
                r = self.limit if r > self.limit else (-self.limit if r < -self.limit else r)
            self.r = r
            if -self.limit < r < self.limit:
                self.r_d = (pid.kp * (ref.travel_d - lam_d) + pid.ki * (ref.travel - lam)
                            - pid.kd * (self.b3 * rho - ff * ref.travel_dd))
            else:
                self.r_d = 0.0
            self.r_dd = 0.0
        else:
            r = ref.pitch
            if r > self.limit:
                r = self.limit
            elif r < -self.limit:
                r = -self.limit
            self.pid.track(r, ref.travel, lam, lam_d - self.ff * ref.travel_d)
            self.r = r
            self.r_d = ref.pitch_d
            self.r_dd = ref.pitch_dd
        return self.r

    def design(self) -> dict[str, float]:
        return {"travel_pid_kp": self.pid.kp, "travel_pid_ki": self.pid.ki, "travel_pid_kd": self.pid.kd,
                "pitch_ref_limit_rad": self.limit}


def with_travel(*tables: Mapping[str, Param]) -> dict[str, Param]:
    """A controller's parameter spec: the common keys, the travel loop's and its own."""
    out: dict[str, Param] = dict(COMMON_PARAMS)
    out.update(TRAVEL_PARAMS)
    for t in tables:
        out.update(t)
    return out


class PidController(Controller):
    """Elevation PID on V_s, pitch PID on V_d, travel PID -> pitch reference; hover feedforward added."""

    name = "pid"
    INPUTS = ("angles; rates from the shared 2nd-order differentiator ([estimator]) through each loop's "
              "extra first-order filter (elevation_tf, pitch_tf; derivative on measurement); references "
              "(shaped values only: no derivative feedforward)")
    PARAMS = with_travel({
        "elevation_kp": Param(90.0, float, 0.0, 1000.0, doc="V/rad on V_s"),
        "elevation_ki": Param(50.0, float, 0.0, 1000.0, doc="V/(rad s)"),
        "elevation_kd": Param(45.0, float, 0.0, 1000.0, doc="V s/rad"),
        "elevation_tf": Param(0.0, float, 0.0, 1.0, doc="s, extra rate filter"),
        "pitch_kp": Param(25.0, float, 0.0, 1000.0, doc="V/rad on V_d"),
        "pitch_ki": Param(0.0, float, 0.0, 1000.0, doc="V/(rad s)"),
        "pitch_kd": Param(8.0, float, 0.0, 1000.0, doc="V s/rad"),
        "pitch_tf": Param(0.0, float, 0.0, 1.0, doc="s, extra rate filter"),
        "feedforward": Param(False, bool,
                             doc="elevation and pitch loops: derivative on the error from the shaped "
                                 "reference's rate, its acceleration fed forward as r''/b1, r''/b2 (false: "
                                 "derivative on the measured rate, no feedforward, the published PID)"),
    })

    def __init__(self, config: Mapping[str, Any], rig, dt: float) -> None:
        super().__init__(config, rig, dt)
        p = self.p
        v_op, lim = self.lin.v_op, self.v_limit
        # The deviations the amplifier can give: V_s - 2 V_op within 2(-lim - v_op)..2(lim - v_op).
        self.elev = PID(p["elevation_kp"], p["elevation_ki"], p["elevation_kd"], self.dt,
                        2.0 * (-lim - v_op), 2.0 * (lim - v_op), tf=p["elevation_tf"])
        self.pitch = PID(p["pitch_kp"], p["pitch_ki"], p["pitch_kd"], self.dt, -2.0 * lim, 2.0 * lim,
                         tf=p["pitch_tf"])
        self.travel = TravelLoop(p, self.lin.b3, self.dt)
        # feedforward (pid-pi): a 2-DOF PID.  With the derivative on the measured rate, a reference moving
        # at v leaves kd v for the integral to build up, and to unwind past the target when the reference
        # stops (the square wave's overshoot); on the rate error and with r''/b the loops only correct
        self._ff = 1.0 if p["feedforward"] else 0.0
        self._ff_s = self._ff / self.lin.b1
        self._ff_d = self._ff / self.lin.b2
        self._u_s = self._u_d = 0.0
        self._pre_unwind = (0.0, 0.0)
        self._tracking = False   # the last tick tracked travel (the pitch integral then held)

    def reset(self) -> None:
        self.elev.reset()
        self.pitch.reset()
        self.travel.reset()
        self.pitch_ref = 0.0
        self._pre_unwind = (0.0, 0.0)

    def seed(self, eps, rho, lam, eps_d, rho_d, lam_d, ref, v_front, v_back, pitch_ref=0.0):
        """The rate filters at the measured rates (with feedforward: at the rate errors, as ``update``
        runs them), the travel loop at the flying pitch reference."""
        ff = self._ff
        self.elev.d_state = eps_d - ff * ref.elevation_d
        self.pitch.d_state = rho_d - (0.0 if ref.track_travel else ff * ref.pitch_d)
        self.travel.seed(ref, lam, lam_d, pitch_ref)

    def update(self, eps, rho, lam, eps_d, rho_d, lam_d, ref):
        self._tracking = ref.track_travel
        tl = self.travel
        r_rho = tl.update(ref, lam, lam_d, rho)
        self.pitch_ref = r_rho
        ff = self._ff
        u_s = self.elev.update(ref.elevation, eps, eps_d - ff * ref.elevation_d, self._ff_s * ref.elevation_dd)
        pitch = self.pitch
        rho_e_d = rho_d - ff * tl.r_d
        u_ff = self._ff_d * tl.r_dd
        if ref.track_travel:
            # The pitch integral holds the trim it learned while pitch was tracked directly: under the
            # travel cascade (tuned for a fast inner loop) its lag made the travel loop oscillate, growing
            # until the pitch limit (pitch_ki 30 on `paper`: 30.1 deg at 45 s)
            held = pitch.integral
            u_d = pitch.update(r_rho, rho, rho_e_d, u_ff)
            pitch.integral = held
        else:
            u_d = pitch.update(r_rho, rho, rho_e_d, u_ff)
        self._u_s, self._u_d = u_s, u_d
        self._pre_unwind = (self.elev.integral, self.pitch.integral)
        vf, vb = self._voltages(u_s, u_d)
        self._after_applied()
        return vf, vb

    def _absorb(self, d_sum: float, d_diff: float) -> tuple[float, float]:
        """Each loop's integrator (in output units) takes its channel's difference, where it has one that
        integrates: under travel tracking the pitch integral is held, and V_d's difference parked there
        would stay for good, so it is handed over as the decaying offset instead."""
        rest = []
        for pid, d in ((self.elev, d_sum), (self.pitch, d_diff)):
            if pid.ki != 0.0 and not (pid is self.pitch and self._tracking):
                pid.integral += d
                d = 0.0
            rest.append(d)
        self._pre_unwind = (self.elev.integral, self.pitch.integral)
        return rest[0], rest[1]

    def _after_applied(self) -> None:
        # Feed the motor clip back (the PID's own limits cannot see the split), with the latest word
        # on what was applied: the law's own clip first, then the supervisor's when the loop calls
        # ``applied`` (which redoes the unwinding from the integrators as the law left them).
        self.elev.integral, self.pitch.integral = self._pre_unwind
        if self.saturated:
            self._unwind(self.elev, self._u_s, self.u_sum_applied)
            self._unwind(self.pitch, self._u_d, self.u_diff_applied)

    def _unwind(self, pid: PID, u: float, u_applied: float) -> None:
        if pid.ki != 0.0:   # no integral action: nothing to unwind, and an offset parked here would stay
            pid.integral += self.dt * pid.kb * (u_applied - u)

    def design(self) -> dict[str, Any]:
        d = {"elevation": {"kp": self.elev.kp, "ki": self.elev.ki, "kd": self.elev.kd},
             "pitch": {"kp": self.pitch.kp, "ki": self.pitch.ki, "kd": self.pitch.kd},
             "v_op": self.lin.v_op, "v_limit": self.v_limit}
        d.update(self.travel.design())
        return d
