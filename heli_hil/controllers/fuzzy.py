"""Mamdani fuzzy PD (seed paper section 3.2), tabulated at start-up, bilinear lookup per tick.

Inputs per axis: the angle error e = R - y (deg) and its rate e' = R' - y' (deg/s);
five triangular sets NH/NL/Z/PL/PH on each, the paper's Table 1 (``case =
"wide"``) or Table 2 (``"narrow"``; its pitch-rate NL "-540 / 0" is a misprint
for -30 / 0, the pattern of the row).  All sets of one variable are equally
spaced triangles ``[p - s, p, p + s]`` with peaks ``p = -2s..2s``, so a
variable is described by its step ``s``.

Rules (25 per axis): the paper's Table 3 is not in its text; we use the
standard PD-type Mamdani table (output set one step up per step of error and
of error rate, along the anti-diagonal): out = clip(i_e + i_de - 2, NH..PH).
Min implication, max aggregation, centroid defuzzification (not "height",
which is a different controller).

Inputs are saturated at the outer sets' peaks (+-2s): beyond them the
triangles would fall back to zero and nothing would fire (a hole in the map
at large errors); with the saturation NH/PH act as shoulders, as any real
implementation does.

Output scaling (the paper's u_eps up to +-810 and u_rho up to +-90 cannot be
volts): the defuzzified value is read as an angular *acceleration demand* in
deg/s^2 and divided by the linear model's b1 (elevation) or b2 (pitch):
``volts = output_scale * radians(u) / b``.  One scale per axis for both
cases: the paper's output universes are the same in Tables 1 and 2, so the
cases differ only by their input sets, as in the paper.

True small-signal gains.  The sets' step ratios s_u/s_e, s_u/s_de are *not*
the map's slope: near the origin the centroid of a clipped Z plus a sliver of
PL moves 1.46 times faster (1.5 in the continuum limit; the 201-point table's
first cell gives 1.4614).  ``design()`` reports per axis the table's own slope
at the origin (``FuzzyMap.origin_slopes``: central differences over one cell,
exactly what the bilinear table applies there) in V/rad and V s/rad as
``small_signal_kp_v_per_rad`` / ``small_signal_kd_v_s_per_rad``, the sets'
ratios as ``nominal_kp_v_per_rad`` / ``nominal_kd_v_s_per_rad``, their ratio
``slope_over_nominal``, and the linear-model PD loop's ``small_signal_wn_rad_s``
and ``small_signal_zeta`` (rate filter and integral left out).  With the
former default ``output_scale_elevation = 1`` the narrow elevation loop was
kp 460 V/rad, kd 307 V s/rad (designed as 315 / 210), the wide one 307 / 153.

Chatter and overshoot (the issue), cause by measurement.  Narrow case, before:
held-elevation V_s standard deviation 5.1 V on ``full`` and 12.0 V on
``paper-linear`` (ADRC 0.33 / 0.62 V), V_front 2.6 / 5.8 V, elevation total
variation 13,518 / 68,125 V over the paper scenario (ADRC 448 / 715), 472 /
4,477 slew-limited ticks; on the elevation square wave every downward step
overshot 129 % (wide) and 133 % (narrow) on ``full``: the beam fell onto the
table.  The cause is the derivative gain against encoder quantisation, not the
map: with exact angles (``fly(..., quantise=False)``) the same controller
holds with 0.02 V of V_s standard deviation.  One encoder count (1.53e-3 rad)
through the shared 20 Hz differentiator is a 4.35 deg/s rate spike; times the
true 307 V s/rad that is 23 V on V_s, so at hover the beam limit-cycles across
one count, the slew limiter (4 V a tick) clipping it.  The same excess gain
drops the beam: a 15 deg downward step asks for far more than the amplifier
has, the law sits at -20 V on both motors for 0.2-0.25 s, the beam falls at
65 deg/s and upward braking is only b1 (2 x 20 - 2 V_op) = 2.15 rad/s^2 (behind a 0.1 s
rotor lag): it cannot stop in the 15 deg it has.  Not the cause: the map's
resolution (exact angles are clean), the e' saturation at +-2 s_de (the spikes
are 4.35 deg/s, well inside +-30), the missing integral (it holds within one
count at hover).  And higher gain buys nothing: the tables fix kd/kp = T =
s_e/s_de (0.5 s wide, 0.67 s narrow elevation), and for e'' = -K (e + T e')
the slowest pole is fastest at critical damping, K = 4/T^2; at the old K =
39.5 1/s^2 the narrow loop had poles -1.7 and -24.6 rad/s (slower than
critical's double -3, with 4.4 x the derivative noise).

The fix (tables, rules and centroid unchanged):
``output_scale_elevation`` 0.23 puts the narrow case at critical damping on
the true slope (kp 106 V/rad, kd 71 V s/rad, wn 3.0 rad/s, zeta 1.00); the
wide case gets kp 71, kd 35, zeta 0.61, less damped, which is the paper's own
verdict ("the elevation motion response is not satisfactory" in the first
case).  ``rate_tf_elevation`` 0.05 s and ``rate_tf_pitch`` 0.02 s: a
first-order filter on the measured rate fed to the map (the reference rate
R' from the shaper is clean and bypasses it); 0.05 s is 8.5 deg of lag at the
3 rad/s loop; on pitch (kept at scale 9, kp = kd = 45 V/rad narrow, for its
stiffness against the paper's 0.6 rad/s^2 pitch disturbance and as travel's
inner loop) 0.03 s already costs damping on ``full``.  ``ki_elevation`` 12
V/(rad s), outside the map, frozen while ``saturated`` (the law's clip, or the
supervisor's once the loop calls ``applied``): at the lower gain a hover
voltage that is off must not leave an offset (the kf-0.22 rig: 0.10-0.15 rad
for ever without it, 0.001 rad after 20 s with it; 23 would add overshoot).

After, same runs (narrow / wide): held V_s std 0.53 / 0.28 V on ``full``,
0.90 / 0.27 V on ``paper-linear``; V_front 0.31 / 0.21 V and 0.67 / 0.22 V;
elevation total variation 592 / 347 V and 1,233 / 585 V; slew-limited ticks
4 / 2 and 8 / 7.  Square wave on ``full``: downward overshoot 17-19 % / 43 %
(ADRC 42 %), the beam's lowest point -10.3 / -14.0 deg, never at -20 V;
on ``paper-linear`` 9 % / 31 %.

Measured with ``heli-hil run`` (lockstep, 500 Hz) on configs/fuzzy-narrow.toml
and configs/fuzzy.toml, "before" being the former defaults
(``output_scale_elevation = 1.0``, ``ki_elevation = 0``, ``rate_tf_* = 0``):
scenario paper (V_s std over t = 6-10 s, V_front over 7-8 s, total variation
= summary.json tracking.elevation.total_variation, slew hits =
timing.supervisor.slewed_ticks); paper-linear with a copy whose [rig] config
is rigs/quanser-linear.toml; the square wave with a copy whose [scenario]
file is scenarios/quanser-elevation-square.toml (overshoot = how far the
elevation goes past each new level, over the 15 deg step).  docs/fuzzy.md has
the tables and the procedure.

Per tick nothing calls a fuzzy library: the static map is computed once with
numpy at construction (201 x 201 grid over the saturated inputs, cached per
case) and read with bilinear interpolation in plain floats.
"""
from __future__ import annotations

import math
from functools import lru_cache
from typing import Any, Mapping

import numpy as np

from .base import Controller, Param
from .pid import TravelLoop, with_travel

#: set steps (deg, deg/s, output level) per case and axis: (error, error rate, output)
CASES: dict[str, dict[str, tuple[float, float, float]]] = {
    "wide": {"elevation": (15.0, 30.0, 270.0), "pitch": (30.0, 30.0, 30.0)},      # Table 1
    "narrow": {"elevation": (10.0, 15.0, 270.0), "pitch": (15.0, 15.0, 30.0)},    # Table 2 (corrected)
}
SET_NAMES = ("NH", "NL", "Z", "PL", "PH")
GRID = 201
OUTPUT_POINTS = 1201   # output universe samples over [-3 s_u, 3 s_u]


def rule_consequent(i_e: int, i_de: int) -> int:
    """Index (0 = NH .. 4 = PH) of the output set of the rule (e is set i_e, e' is set i_de)."""
    return min(4, max(0, i_e + i_de - 2))


def tri(x: np.ndarray, a: float, b: float, c: float) -> np.ndarray:
    """Triangular membership with feet a, c and peak b (vectorised)."""
    return np.maximum(0.0, np.minimum((x - a) / (b - a), (c - x) / (c - b)))


def mamdani(e: np.ndarray, de: np.ndarray, s_e: float, s_de: float, s_u: float) -> np.ndarray:
    """The Mamdani map at points (e, de) (already saturated), vectorised over the points."""
    e = np.asarray(e, float).ravel()
    de = np.asarray(de, float).ravel()
    u = np.linspace(-3.0 * s_u, 3.0 * s_u, OUTPUT_POINTS)
    peaks = np.arange(-2, 3)
    mu_e = np.stack([tri(e, (p - 1) * s_e, p * s_e, (p + 1) * s_e) for p in peaks], axis=1)      # n x 5
    mu_de = np.stack([tri(de, (p - 1) * s_de, p * s_de, (p + 1) * s_de) for p in peaks], axis=1)
    mu_u = np.stack([tri(u, (p - 1) * s_u, p * s_u, (p + 1) * s_u) for p in peaks], axis=0)      # 5 x N
    strength = np.zeros((e.size, 5))
    for i in range(5):
        for j in range(5):
            k = rule_consequent(i, j)
            strength[:, k] = np.maximum(strength[:, k], np.minimum(mu_e[:, i], mu_de[:, j]))
    out = np.empty(e.size)
    chunk = 2048
    for s in range(0, e.size, chunk):
        agg = np.max(np.minimum(strength[s:s + chunk, :, None], mu_u[None, :, :]), axis=1)      # c x N
        # Centroid of the piecewise-linear aggregate (trapezoid rule on a uniform grid).
        w = agg.copy()
        w[:, 0] *= 0.5
        w[:, -1] *= 0.5
        out[s:s + chunk] = (w @ u) / np.sum(w, axis=1)
    return out


@lru_cache(maxsize=1)
def _unit_table() -> tuple[float, ...]:
    e = np.linspace(-2.0, 2.0, GRID)
    ee, dd = np.meshgrid(e, e, indexing="ij")
    return tuple(float(v) for v in mamdani(ee, dd, 1.0, 1.0, 1.0))


@lru_cache(maxsize=8)
def fuzzy_table(s_e: float, s_de: float, s_u: float) -> tuple[float, ...]:
    """The map on a GRID x GRID lattice over [-2 s_e, 2 s_e] x [-2 s_de, 2 s_de], row-major in e.

    Every set is a triangle of the variable's step, so the map is scale-free: map(e, e'; s_e, s_de,
    s_u) = s_u map(e / s_e, e' / s_de; 1, 1, 1).  One unit table (about a second of numpy at
    start-up) serves every case and axis, scaled (equal to computing each to 1e-12 relative)."""
    return tuple(s_u * v for v in _unit_table())


class FuzzyMap:
    """Bilinear interpolation in the tabulated map (plain floats); inputs in deg and deg/s."""

    __slots__ = ("table", "e_max", "de_max", "_se", "_sde")

    def __init__(self, s_e: float, s_de: float, s_u: float) -> None:
        self.table = fuzzy_table(s_e, s_de, s_u)
        self.e_max = 2.0 * s_e
        self.de_max = 2.0 * s_de
        self._se = (GRID - 1) / (2.0 * self.e_max)     # grid cells per degree
        self._sde = (GRID - 1) / (2.0 * self.de_max)

    def __call__(self, e: float, de: float) -> float:
        em, dm = self.e_max, self.de_max
        if not e <= em:   # also catches NaN
            e = em if e > em else 0.0
        elif e < -em:
            e = -em
        if not de <= dm:
            de = dm if de > dm else 0.0
        elif de < -dm:
            de = -dm
        x = (e + em) * self._se
        y = (de + dm) * self._sde
        i = int(x)
        j = int(y)
        if i >= GRID - 1:
            i = GRID - 2
        if j >= GRID - 1:
            j = GRID - 2
        fx = x - i
        fy = y - j
        t = self.table
        k = i * GRID + j
        a = t[k]
        b = t[k + 1]
        c = t[k + GRID]
        d = t[k + GRID + 1]
        return (a + (b - a) * fy) * (1.0 - fx) + (c + (d - c) * fy) * fx

    def origin_slopes(self) -> tuple[float, float]:
        """(du/de in level per deg, du/de' in level per deg/s): the table's own slopes at the origin.

        Central differences over one table cell either side of the origin (a lattice node: GRID is
        odd).  The table is bilinear, so this is exactly the gain the controller applies to any
        error within one cell of zero (0.2 deg and 0.3 deg/s for the narrow elevation map); the
        centroid's slope falls off with amplitude (about 1.41 s_u/s_e at 0.05 s_e, 1.33 at 0.1 s_e).
        """
        he = 2.0 * self.e_max / (GRID - 1)
        hd = 2.0 * self.de_max / (GRID - 1)
        return ((self(he, 0.0) - self(-he, 0.0)) / (2.0 * he),
                (self(0.0, hd) - self(0.0, -hd)) / (2.0 * hd))


_DEG = 180.0 / math.pi


class FuzzyController(Controller):
    """Fuzzy PD on elevation and pitch (+ elevation integral outside the map), travel PID -> pitch reference."""

    name = "fuzzy"
    INPUTS = ("angles; rates from the shared 2nd-order differentiator ([estimator]) through the law's own "
              "first-order filter (rate_tf_elevation, rate_tf_pitch; on the measured rate only); shaped "
              "references with their first derivatives (e' = R' - filtered y')")
    PARAMS = with_travel({
        "case": Param("wide", ("wide", "narrow"), doc="membership ranges: Table 1 (wide) or Table 2 (narrow)"),
        "output_scale_elevation": Param(0.23, float, 0.0, 100.0, lo_open=True,
                                        doc="volts = scale * radians(u_level) / b1 (0.23: narrow case "
                                            "critically damped at the map's true slope)"),
        "output_scale_pitch": Param(9.0, float, 0.0, 100.0, lo_open=True,
                                    doc="volts = scale * radians(u_level) / b2"),
        "ki_elevation": Param(12.0, float, 0.0, 1000.0,
                              doc="V/(rad s), integral outside the fuzzy map, frozen while the output is clipped"),
        "ki_pitch": Param(0.0, float, 0.0, 1000.0, doc="V/(rad s)"),
        "rate_tf_elevation": Param(0.05, float, 0.0, 1.0,
                                   doc="s, first-order filter on the measured elevation rate fed to the map"),
        "rate_tf_pitch": Param(0.02, float, 0.0, 1.0,
                               doc="s, first-order filter on the measured pitch rate fed to the map"),
    })

    def __init__(self, config: Mapping[str, Any], rig, dt: float) -> None:
        super().__init__(config, rig, dt)
        p = self.p
        steps = CASES[p["case"]]
        self.map_e = FuzzyMap(*steps["elevation"])
        self.map_p = FuzzyMap(*steps["pitch"])
        self.gain_e = p["output_scale_elevation"] / (_DEG * self.lin.b1)   # volts per deg/s^2 of level
        self.gain_p = p["output_scale_pitch"] / (_DEG * self.lin.b2)
        self.ki_e = p["ki_elevation"]
        self.ki_p = p["ki_pitch"]
        self.int_e = 0.0
        self.int_p = 0.0
        # Backward-Euler first-order filters on the measured rates (the PID's ``tf`` form).
        self.af_e = p["rate_tf_elevation"] / (p["rate_tf_elevation"] + self.dt)
        self.af_p = p["rate_tf_pitch"] / (p["rate_tf_pitch"] + self.dt)
        self.rate_e = 0.0
        self.rate_p = 0.0
        self.travel = TravelLoop(p, self.lin.b3, self.dt)

    def reset(self) -> None:
        self.int_e = self.int_p = 0.0
        self.rate_e = self.rate_p = 0.0
        self._e_e = self._de_e = self._e_p = self._de_p = 0.0
        self.travel.reset()
        self.pitch_ref = 0.0
        self.saturated = False

    def seed(self, eps, rho, lam, eps_d, rho_d, lam_d, ref, v_front, v_back, pitch_ref=0.0):
        """The rate filters at the measured rates, the travel loop at the flying pitch reference."""
        self.rate_e, self.rate_p = eps_d, rho_d
        self.travel.seed(ref, lam, lam_d, pitch_ref)

    def update(self, eps, rho, lam, eps_d, rho_d, lam_d, ref):
        tl = self.travel
        tl.update(ref, lam, lam_d, rho)
        self.pitch_ref = tl.r
        e_e = ref.elevation - eps
        e_p = tl.r - rho
        if not self.saturated:
            # Conditional integration: ``saturated`` is the law's own clip, or the supervisor's once the
            # loop has told ``applied`` what went out.
            self.int_e += self.dt * e_e
            self.int_p += self.dt * e_p
        a = self.af_e
        self.rate_e = a * self.rate_e + (1.0 - a) * eps_d
        a = self.af_p
        self.rate_p = a * self.rate_p + (1.0 - a) * rho_d
        de_e = ref.elevation_d - self.rate_e
        de_p = tl.r_d - self.rate_p
        self._e_e, self._de_e, self._e_p, self._de_p = e_e, de_e, e_p, de_p   # (for a handover's _absorb)
        u_s = self.gain_e * self.map_e(e_e * _DEG, de_e * _DEG) + self.ki_e * self.int_e
        u_d = self.gain_p * self.map_p(e_p * _DEG, de_p * _DEG) + self.ki_p * self.int_p
        # The map reads a NaN input as 0 (a hole-free table); a NaN rate must not fly on without its D
        # term: pass it on, so that the runtime's supervisor stops the flight.
        if de_e != de_e:
            u_s = de_e
        if de_p != de_p:
            u_d = de_p
        return self._voltages(u_s, u_d)

    def _absorb(self, d_sum: float, d_diff: float) -> tuple[float, float]:
        """The integrals outside the map take what their channel lacks of the applied voltages *at rest*:
        the difference with the map's output at this error and a zero rate error, where their gain is not 0.
        The map's rate part of this tick (a rate that is the quantisation of one encoder count, or motion
        that ends) is handed over as the decaying offset instead: an integral that absorbed it would keep
        it after the rate has settled, an offset the slow integral of the paper's law takes seconds to
        work off (0.9 V, 1.6 deg of elevation, measured on a switch at one count's rate spike)."""
        if self.ki_e != 0.0:
            rate_part = self.gain_e * (self.map_e(self._e_e * _DEG, self._de_e * _DEG)
                                       - self.map_e(self._e_e * _DEG, 0.0))
            self.int_e += (d_sum + rate_part) / self.ki_e
            d_sum = -rate_part
        if self.ki_p != 0.0:
            rate_part = self.gain_p * (self.map_p(self._e_p * _DEG, self._de_p * _DEG)
                                       - self.map_p(self._e_p * _DEG, 0.0))
            self.int_p += (d_diff + rate_part) / self.ki_p
            d_diff = -rate_part
        return d_sum, d_diff

    def design(self) -> dict[str, Any]:
        d: dict[str, Any] = {"case": self.p["case"], "rules": "PD anti-diagonal, out = clip(i_e + i_de - 2)",
                             "sets": SET_NAMES, "table": f"{GRID}x{GRID} bilinear",
                             "output": "u_level deg/s^2 -> volts = scale * radians(u) / b",
                             "v_op": self.lin.v_op, "v_limit": self.v_limit}
        for axis, m, g, ki, tf, b in (
                ("elevation", self.map_e, self.gain_e, self.ki_e, self.p["rate_tf_elevation"], self.lin.b1),
                ("pitch", self.map_p, self.gain_p, self.ki_p, self.p["rate_tf_pitch"], self.lin.b2)):
            s_e, s_de, s_u = CASES[self.p["case"]][axis]
            slope_e, slope_de = m.origin_slopes()
            kp = g * slope_e * _DEG          # V/rad: d(volts)/d(e in rad) at the origin, as applied
            kd = g * slope_de * _DEG         # V s/rad
            acc_kp, acc_kd = kp * b, kd * b  # 1/s^2, 1/s on the linear model (e'' = -b u)
            d[axis] = {"error_step_deg": s_e, "rate_step_deg_s": s_de, "output_step": s_u,
                       "output_scale": self.p[f"output_scale_{axis}"], "volts_per_level": g,
                       "ki": ki, "rate_tf_s": tf,
                       # the true small-signal gains: the tabulated centroid map's slope at the origin
                       "small_signal_kp_v_per_rad": kp,
                       "small_signal_kd_v_s_per_rad": kd,
                       # the sets' step ratios s_u/s_e, s_u/s_de: what a linear PD with these sets would be
                       "nominal_kp_v_per_rad": g * s_u / s_e * _DEG,
                       "nominal_kd_v_s_per_rad": g * s_u / s_de * _DEG,
                       "slope_over_nominal": slope_e * s_e / s_u,
                       # the PD loop on the linear model, rate filter and integral left out
                       "small_signal_wn_rad_s": math.sqrt(acc_kp),
                       "small_signal_zeta": acc_kd / (2.0 * math.sqrt(acc_kp))}
        d.update(self.travel.design())
        return d
