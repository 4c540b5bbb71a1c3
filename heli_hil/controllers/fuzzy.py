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
``volts = output_scale * radians(u) / b``.  Near zero the map is then about
the PD ``u = (s_u / s_e) e + (s_u / s_de) e'``, e.g. kp = 18 1/s^2, kd = 9 1/s
for the wide elevation case: a sensible acceleration loop, which is why this
reading was chosen (``output_scale_elevation`` = 1).  The paper's pitch
universes read the same way give kp = kd = 1 (wide): a 1 rad/s loop, too slow
to be the inner loop of travel, so ``output_scale_pitch`` defaults to 9
(wide: kp = kd = 9, narrow: 18, 18), tuned on the ``full`` model.

A fuzzy PD has no integral action.  With the hover voltage V_op added as
feedforward (as in every architecture) it holds the 2 % band on the ``full``
model too (the gravity torque ~ cos eps leaves about 0.002 rad of offset at
eps = 0.2 rad), so the default stays the pure fuzzy PD.  For rigs where the
hover voltage is further off, an integral term *outside* the fuzzy map is
available (``ki_elevation``, ``ki_pitch``, V/(rad s); default 0), frozen while
the output is clipped.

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


@lru_cache(maxsize=8)
def fuzzy_table(s_e: float, s_de: float, s_u: float) -> tuple[float, ...]:
    """The map on a GRID x GRID lattice over [-2 s_e, 2 s_e] x [-2 s_de, 2 s_de], row-major in e."""
    e = np.linspace(-2.0 * s_e, 2.0 * s_e, GRID)
    de = np.linspace(-2.0 * s_de, 2.0 * s_de, GRID)
    ee, dd = np.meshgrid(e, de, indexing="ij")
    return tuple(float(v) for v in mamdani(ee, dd, s_e, s_de, s_u))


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


_DEG = 180.0 / math.pi


class FuzzyController(Controller):
    """Fuzzy PD on elevation and pitch (+ small elevation integral), travel PID -> pitch reference."""

    name = "fuzzy"
    PARAMS = with_travel({
        "case": Param("wide", ("wide", "narrow"), doc="membership ranges: Table 1 (wide) or Table 2 (narrow)"),
        "output_scale_elevation": Param(1.0, float, 0.0, 100.0, lo_open=True,
                                        doc="volts = scale * radians(u_level) / b1"),
        "output_scale_pitch": Param(9.0, float, 0.0, 100.0, lo_open=True,
                                    doc="volts = scale * radians(u_level) / b2"),
        "ki_elevation": Param(0.0, float, 0.0, 1000.0, doc="V/(rad s), integral outside the fuzzy map"),
        "ki_pitch": Param(0.0, float, 0.0, 1000.0, doc="V/(rad s)"),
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
        self.travel = TravelLoop(p, self.lin.b3, self.dt)

    def reset(self) -> None:
        self.int_e = self.int_p = 0.0
        self.travel.reset()
        self.pitch_ref = 0.0
        self.saturated = False

    def update(self, eps, rho, lam, eps_d, rho_d, lam_d, ref):
        tl = self.travel
        tl.update(ref, lam, lam_d, rho)
        self.pitch_ref = tl.r
        e_e = ref.elevation - eps
        e_p = tl.r - rho
        if not self.saturated:
            self.int_e += self.dt * e_e
            self.int_p += self.dt * e_p
        u_s = self.gain_e * self.map_e(e_e * _DEG, (ref.elevation_d - eps_d) * _DEG) + self.ki_e * self.int_e
        u_d = self.gain_p * self.map_p(e_p * _DEG, (tl.r_d - rho_d) * _DEG) + self.ki_p * self.int_p
        return self._voltages(u_s, u_d)

    def design(self) -> dict[str, Any]:
        d: dict[str, Any] = {"case": self.p["case"], "rules": "PD anti-diagonal, out = clip(i_e + i_de - 2)",
                             "sets": SET_NAMES, "table": f"{GRID}x{GRID} bilinear",
                             "output": "u_level deg/s^2 -> volts = scale * radians(u) / b",
                             "v_op": self.lin.v_op, "v_limit": self.v_limit}
        for axis, m, g, ki in (("elevation", self.map_e, self.gain_e, self.ki_e),
                               ("pitch", self.map_p, self.gain_p, self.ki_p)):
            s_e, s_de, s_u = CASES[self.p["case"]][axis]
            d[axis] = {"error_step_deg": s_e, "rate_step_deg_s": s_de, "output_step": s_u,
                       "volts_per_level": g, "ki": ki,
                       "small_signal_kp_v_per_rad": g * s_u / s_e * _DEG,
                       "small_signal_kd_v_s_per_rad": g * s_u / s_de * _DEG}
        d.update(self.travel.design())
        return d
