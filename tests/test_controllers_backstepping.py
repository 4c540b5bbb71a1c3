"""Backstepping: V = a1 E1^2/2 + e1^2/2 + e2^2/2 decreases along linear closed-loop trajectories; a sign error shows."""
import numpy as np

from _closed_loop import DT
from heli_plant.models import make_plant
from heli_plant.params import RigParams
from heli_hil.controllers.backstepping import BacksteppingAxis, BacksteppingController
from heli_hil.controllers.base import Reference


class _SignBrokenAxis(BacksteppingAxis):
    """Eq. 42 with the sign of the (c1 + c2) e2 term flipped: what a misprint would do."""

    def law(self, e1, e2, E1, r_dd):
        c1, c2, a1 = self.c1, self.c2, self.a1
        return ((1.0 + a1 - c1 * c1) * e1 - (c1 + c2) * e2 - c1 * a1 * E1 + r_dd) / self.b


class _SignBroken(BacksteppingController):
    axis_class = _SignBrokenAxis


def _lyapunov_trace(cls, seconds=6.0):
    """V of both axes on the linear model with exact rates, from a 0.2 / 0.1 rad step error."""
    rig = RigParams(model="paper-linear")
    ctl = cls({}, rig, DT)
    plant = make_plant(rig)
    ref = Reference(elevation=0.2, pitch=0.1)   # constant: R' = R'' = 0
    v = np.empty((int(seconds / DT), 2))
    for k in range(len(v)):
        eps, rho, lam = plant.angles
        eps_d, rho_d, lam_d = plant.rates
        vf, vb = ctl.update(eps, rho, lam, eps_d, rho_d, lam_d, ref)
        v[k] = ctl.lyapunov()
        plant.step(vf, vb, DT)
    return v, ctl


def _decreasing(v):
    # V' = -c1 e1^2 - c2 e2^2 <= 0 in continuous time; sampling at 2 ms may add O(dt^2) per step:
    # allow 1e-6 relative to the starting V on each step.
    return bool(np.all(np.diff(v, axis=0) <= 1e-6 * v[0]))


def test_lyapunov_function_decreases_along_closed_loop_trajectories_of_the_linear_model():
    v, ctl = _lyapunov_trace(BacksteppingController)
    assert not ctl.saturated    # the argument holds for the unclipped law
    assert _decreasing(v)
    # And it goes to zero: the slowest error pole of the default gains is at about -0.5/s.
    assert np.all(v[-1] < 0.1 * v[0])


def test_a_sign_broken_law_makes_v_grow_so_the_check_has_power():
    v, _ = _lyapunov_trace(_SignBroken, seconds=3.0)
    assert not _decreasing(v)
    assert np.max(v[-1] / v[0]) > 10.0
