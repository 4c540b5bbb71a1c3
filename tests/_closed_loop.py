"""Closed-loop test harness: a controller against a plant model by plain function calls (no bus).

What the real loop does, minimally: the plant advanced at the control rate
(500 Hz, the rig maker's), encoder quantisation at the rig's counts per
revolution, the shared differentiator for the rates, and a reference shaper.
The shaper here is deliberately minimal (a critically damped 2nd-order filter
per axis, wn = 3 rad/s: peak rate for the 0.68 rad take-off step is
0.68 * 3 / e = 0.75 rad/s, under the lab's 45 deg/s) and lives only in this
test helper; the production shaper is ``heli_hil/reference.py`` (runtime
engineer's).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drivers.protocol import (COUNTS_PER_REV_ELEVATION, COUNTS_PER_REV_PITCH, COUNTS_PER_REV_TRAVEL,
                              counts_to_rad, rad_to_counts)
from heli_plant.models import MODEL_CLASSES, make_plant
from heli_plant.params import RigParams
from heli_hil.controllers import make_controller
from heli_hil.controllers.base import Reference
from heli_hil.differentiator import Differentiator

DT = 0.002          # s, 500 Hz
R_EPS = 0.2         # rad, the seed paper's eq. 44
R_RHO = 0.1
R_LAM = 0.5         # rad, eq. 45
MODELS = ("paper-linear", "full")


def model_available(model: str) -> bool:
    return model in MODEL_CLASSES


class Shaper:
    """Critically damped 2nd-order reference filter: r'' = wn^2 (R - r) - 2 wn r' (semi-implicit Euler)."""

    def __init__(self, start: float, wn: float = 3.0) -> None:
        self.r, self.rd, self.rdd, self.wn = start, 0.0, 0.0, wn

    def step(self, target: float, dt: float) -> None:
        self.rdd = self.wn * self.wn * (target - self.r) - 2.0 * self.wn * self.rd
        self.rd += dt * self.rdd
        self.r += dt * self.rd


@dataclass
class Run:
    t: np.ndarray
    eps: np.ndarray         # true plant angles
    rho: np.ndarray
    lam: np.ndarray
    ref_eps: np.ndarray     # shaped references actually given
    ref_rho: np.ndarray     # the pitch reference the controller tracked (controller.pitch_ref)
    ref_lam: np.ndarray
    vf: np.ndarray
    vb: np.ndarray
    start: tuple[float, float, float]

    def final_window(self, seconds: float) -> slice:
        n = int(round(seconds / (self.t[1] - self.t[0])))
        return slice(len(self.t) - n, len(self.t))


def fly(controller_table: dict, model: str, r_eps: float, r_rho: float, r_lam: float,
        track_travel: bool, duration: float, d_eps: float = 0.0, d_rho: float = 0.0,
        rig: RigParams | None = None, quantise: bool = True, controller=None) -> Run:
    """Fly ``duration`` seconds; references shaped from the plant's starting angles to the targets."""
    rig = (rig or RigParams()).with_(model=model)
    plant = make_plant(rig)
    ctl = controller if controller is not None else make_controller(controller_table, rig, DT)
    diffs = [Differentiator(DT) for _ in range(3)]
    cpr = (COUNTS_PER_REV_ELEVATION, COUNTS_PER_REV_PITCH, COUNTS_PER_REV_TRAVEL)
    e0, p0, l0 = plant.angles
    shapers = [Shaper(e0), Shaper(p0), Shaper(l0)]
    ref = Reference(e0, p0, l0, track_travel=track_travel)
    n = int(round(duration / DT))
    out = {k: np.empty(n) for k in ("t", "eps", "rho", "lam", "ref_eps", "ref_rho", "ref_lam", "vf", "vb")}
    targets = (r_eps, r_rho, r_lam)
    for k in range(n):
        angles = plant.angles
        meas = [counts_to_rad(rad_to_counts(a, c), c) if quantise else a for a, c in zip(angles, cpr)]
        rates = [d.update(m) for d, m in zip(diffs, meas)]
        for s, tgt in zip(shapers, targets):
            s.step(tgt, DT)
        se, sp, sl = shapers
        ref.elevation, ref.elevation_d, ref.elevation_dd = se.r, se.rd, se.rdd
        ref.pitch, ref.pitch_d, ref.pitch_dd = sp.r, sp.rd, sp.rdd
        ref.travel, ref.travel_d, ref.travel_dd = sl.r, sl.rd, sl.rdd
        vf, vb = ctl.update(meas[0], meas[1], meas[2], rates[0], rates[1], rates[2], ref)
        out["t"][k] = plant.t
        out["eps"][k], out["rho"][k], out["lam"][k] = angles
        out["ref_eps"][k], out["ref_rho"][k], out["ref_lam"][k] = se.r, ctl.pitch_ref, sl.r
        out["vf"][k], out["vb"][k] = vf, vb
        plant.step(vf, vb, DT, d_eps, d_rho)
    return Run(start=(e0, p0, l0), **out)


def band_error(y: np.ndarray, target: float, start: float) -> tuple[float, float]:
    """(max |y - target| in the window, the 2 % band: 2 % of the step from ``start``)."""
    return float(np.max(np.abs(y - target))), 0.02 * abs(target - start)


def angle_rms(x: np.ndarray) -> float:
    return float(math.sqrt(np.mean(np.square(x))))
