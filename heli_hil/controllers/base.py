"""The one controller interface.

A controller is a plain object: no I/O, no clock of its own.  Each tick the
runtime gives it the measured angles, their filtered rates (from the shared
``heli_hil.differentiator``) and the shaped references with their derivatives;
it returns the front and back motor voltages (absolute volts, hover feedforward
included).  Voltage limits and anti-windup are its own business; the safety
limits are the runtime's.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

from heli_plant.params import LinearCoefficients, RigParams, linear_coefficients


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


class Param:
    """One controller parameter: default, kind and range; ``parse`` checks a config value against it.

    ``kind`` is ``float``, ``int``, ``bool``, ``list`` (of numbers, as long as the default,
    each checked against ``lo``/``hi``) or a tuple of allowed strings.
    ``lo``/``hi`` bound numbers; ``lo_open`` makes ``lo`` exclusive (gains that must be > 0).
    """

    __slots__ = ("default", "kind", "lo", "hi", "lo_open", "doc")

    def __init__(self, default: Any, kind: Any = float, lo: float | None = None, hi: float | None = None,
                 lo_open: bool = False, doc: str = "") -> None:
        self.default, self.kind, self.lo, self.hi, self.lo_open, self.doc = default, kind, lo, hi, lo_open, doc

    def parse(self, where: str, value: Any) -> Any:
        if isinstance(self.kind, tuple):
            if not isinstance(value, str) or value not in self.kind:
                raise ControllerConfigError(f"{where}: expected one of {', '.join(map(repr, self.kind))}, "
                                            f"got {value!r}")
            return value
        if self.kind is list:
            if not isinstance(value, (list, tuple)) or len(value) != len(self.default):
                raise ControllerConfigError(f"{where}: expected a list of {len(self.default)} numbers, got {value!r}")
            elem = Param(0.0, float, self.lo, self.hi, self.lo_open)
            return [elem.parse(f"{where}[{i}]", v) for i, v in enumerate(value)]
        if self.kind is bool:
            if not isinstance(value, bool):
                raise ControllerConfigError(f"{where}: expected true or false, got {value!r}")
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ControllerConfigError(f"{where}: expected a number, got {value!r}")
        if self.kind is int and not isinstance(value, int):
            raise ControllerConfigError(f"{where}: expected a whole number, got {value!r}")
        if not math.isfinite(value):
            raise ControllerConfigError(f"{where}: {value!r} is not finite")
        if self.lo is not None and (value <= self.lo if self.lo_open else value < self.lo):
            raise ControllerConfigError(f"{where}: must be {'>' if self.lo_open else '>='} {self.lo:g}, "
                                        f"got {value!r}")
        if self.hi is not None and value > self.hi:
            raise ControllerConfigError(f"{where}: must be <= {self.hi:g}, got {value!r}")
        return self.kind(value)


def parse_params(name: str, config: Mapping[str, Any], spec: Mapping[str, Param]) -> dict[str, Any]:
    """Every parameter of ``spec``: the config's value, checked, or the default.  Unknown keys are errors."""
    if not isinstance(config, Mapping):
        raise ControllerConfigError(f"controller: expected a table, got {config!r}")
    out: dict[str, Any] = {}
    for key, value in config.items():
        if key == "name":
            continue
        if key not in spec:
            raise ControllerConfigError(f"controller.{key}: unknown parameter of {name!r} "
                                        f"(known: {', '.join(sorted(spec))})")
        out[key] = spec[key].parse(f"controller.{key}", value)
    for key, p in spec.items():
        out.setdefault(key, p.default)
    return out


#: parameters every controller has
COMMON_PARAMS: dict[str, Param] = {
    "v_limit": Param(24.0, float, 0.0, 100.0, lo_open=True, doc="V, each motor's command is clipped to +-v_limit"),
}


#: V: a handover offset this small is over (1 mV: below what a motor amplifier resolves)
OFFSET_END_V = 1e-3
#: s: the time constant of the handover offsets after a switch or a gain change (``take_over``, and the
#: travel loop's pitch reference): what the incoming law lacks of the flying one's output decays over the
#: elevation loop's own time constant (ADRC's omega_c = 2 rad/s: 0.5 s), as fast as the loop can follow
HANDOVER_TAU_S = 0.5


def clip(v: float, limit: float) -> float:
    """``v`` clipped to [-limit, limit].  NaN stays NaN: a controller that has lost its numbers must
    say so, so that the runtime's supervisor stops the flight (0 V here would let the beam fall while
    the run reports a clean flight)."""
    if v > limit:
        return limit
    if v < -limit:
        return -limit
    return v


class Controller:
    """Base of every controller.  Subclasses set ``name``, ``PARAMS`` and implement ``update``.

    ``self.p`` holds the checked parameters (config values over defaults).
    """

    name = "base"
    PARAMS: Mapping[str, Param] = COMMON_PARAMS
    #: what the law reads each tick, stated in its design so a comparison shows where it is fair
    INPUTS = ("angles (encoder counts to rad); angle rates from the shared 2nd-order differentiator "
              "([estimator]); shaped references with their derivatives")

    def __init__(self, config: Mapping[str, Any], rig: RigParams, dt: float) -> None:
        if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not dt > 0 or not math.isfinite(dt):
            raise ControllerConfigError(f"{self.name}: time step must be > 0, got {dt!r}")
        self.config = dict(config)
        self.p: dict[str, Any] = parse_params(self.name, config, self.PARAMS)
        self.v_limit = float(self.p.get("v_limit", 24.0))
        self.rig = rig
        self.dt = float(dt)
        self.lin: LinearCoefficients = linear_coefficients(rig)
        #: the pitch reference actually tracked on the last tick (from the travel PID or direct)
        self.pitch_ref = 0.0
        #: the deviations from hover actually applied on the last tick, after clipping:
        #: Vs - 2 V_op and Vd.  Laws with an integrator or observer feed these back.
        self.u_sum_applied = 0.0
        self.u_diff_applied = 0.0
        #: True when the last output was clipped (by the law's own limit or, once told through
        #: ``applied``, by the supervisor)
        self.saturated = False
        self._vf_raw = self._vb_raw = 0.0   # what the law asked for on the last tick, before any clip
        # the handover offset (``take_over``): added to the law's output, decaying, after a switch
        self._off_f = self._off_b = 0.0
        self._off_decay = 1.0
        self._off_on = False

    def _voltages(self, u_sum: float, u_diff: float) -> tuple[float, float]:
        """Paper eqs. 27-28 plus the hover feedforward: deviations -> clipped absolute (V_f, V_b).

        ``u_sum`` = V_s - 2 V_op and ``u_diff`` = V_d are the laws' outputs
        (the paper's u_eps, u_rho about hover).  The applied deviations are
        remembered for anti-windup and observers.
        """
        v_op = self.lin.v_op
        lim = self.v_limit
        vf_raw = v_op + 0.5 * (u_sum + u_diff)
        vb_raw = v_op + 0.5 * (u_sum - u_diff)
        if self._off_on:   # taking over from another controller: its last voltages, handed over decaying
            vf_raw += self._off_f
            vb_raw += self._off_b
            self._off_f *= self._off_decay
            self._off_b *= self._off_decay
            if -OFFSET_END_V < self._off_f < OFFSET_END_V and -OFFSET_END_V < self._off_b < OFFSET_END_V:
                self._off_on = False
        vf = clip(vf_raw, lim)
        vb = clip(vb_raw, lim)
        self._vf_raw, self._vb_raw = vf_raw, vb_raw
        self.saturated = vf != vf_raw or vb != vb_raw
        self.u_sum_applied = vf + vb - 2.0 * v_op
        self.u_diff_applied = vf - vb
        return vf, vb

    def applied(self, v_front: float, v_back: float) -> None:
        """The voltages that actually went to the rig this tick, after the runtime's supervisor.

        The supervisor clamps to its own ``v_max`` and slew-limits, so what the rig applies can differ
        from what the law asked for even when the law's own clip did not bite.  Observers and
        anti-windup must be told the truth (an ESO told 24 V while 20 V went out estimates a
        disturbance that is not there), so the loop calls this after every command; a controller
        driven without a supervisor (a bare test) keeps what its own clip said.
        """
        v_op = self.lin.v_op
        self.u_sum_applied = v_front + v_back - 2.0 * v_op
        self.u_diff_applied = v_front - v_back
        self.saturated = v_front != self._vf_raw or v_back != self._vb_raw
        self._after_applied()

    def _after_applied(self) -> None:
        """Hook for laws whose anti-windup acts on the applied voltage at once (the PID's back-calculation)."""

    def reset(self) -> None:
        """Forget all internal state (integrators, observers, filters)."""

    def seed(self, eps: float, rho: float, lam: float, eps_d: float, rho_d: float, lam_d: float,
             ref: Reference, v_front: float, v_back: float, pitch_ref: float = 0.0) -> None:
        """Start from a flight in progress (after ``reset``): the measured state, the voltages applied on
        the last tick and the pitch reference the flying law tracked.  A law's filters of the measured
        rates start at those rates (not at rest: a switch while the beam moves would ramp them up from
        0), its travel loop at the flying pitch reference where it has the integrator to hold it, and a
        state that can carry the applied voltage (ADRC's disturbance estimate) is set so that its first
        output is close to those voltages; ``take_over`` hands over the rest.  The default sets nothing."""

    def take_over(self, v_front: float, v_back: float, tau_s: float) -> tuple[float, float]:
        """Bumpless handover, after this law's first ``update`` in a running flight: its output becomes
        the voltages applied on the last tick (``v_front``, ``v_back``) and the difference between them
        and what the law asked for is added to its output from now on, decaying with time constant
        ``tau_s`` (a disturbance its own feedback and integral action take over smoothly).  The voltages
        change at the switch by what the flight itself changes, not by the difference between two laws.
        Returns this tick's voltages."""
        d_sum = (v_front + v_back) - (self._vf_raw + self._vb_raw)
        d_diff = (v_front - v_back) - (self._vf_raw - self._vb_raw)
        rest_sum, rest_diff = self._absorb(d_sum, d_diff)
        self._off_f = 0.5 * (rest_sum + rest_diff)
        self._off_b = 0.5 * (rest_sum - rest_diff)
        self._off_decay = math.exp(-self.dt / tau_s) if tau_s > 0.0 else 0.0
        self._off_on = True
        self._vf_raw, self._vb_raw = v_front, v_back
        v_op = self.lin.v_op
        self.saturated = False
        self.u_sum_applied = v_front + v_back - 2.0 * v_op
        self.u_diff_applied = v_front - v_back
        return v_front, v_back

    def update(self, eps: float, rho: float, lam: float,
               eps_d: float, rho_d: float, lam_d: float,
               ref: Reference) -> tuple[float, float]:
        """One control step -> (v_front, v_back) in volts."""
        raise NotImplementedError

    def _absorb(self, d_sum: float, d_diff: float) -> tuple[float, float]:
        """Move what the law's output lacks of the applied voltages (``d_sum`` on V_f + V_b, ``d_diff`` on
        V_f - V_b) into its integrators, back-calculated, as far as it has them; return the rest, which
        ``take_over`` hands over as a decaying offset.  The default has no integrator: all of it."""
        return d_sum, d_diff

    def design(self) -> dict[str, Any]:
        """The derived design (gains, poles, K...) as plain JSON-able values for summary.json."""
        return {}
