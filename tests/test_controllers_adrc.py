"""ADRC: the ESO's third state finds a constant unknown disturbance and the error goes to zero; pyadrc agrees."""
import math

import numpy as np
import pytest

from _closed_loop import DT, R_EPS, fly
from heli_plant.models import make_plant
from heli_plant.params import RigParams
from heli_hil.controllers import make_controller
from heli_hil.controllers.base import Reference


def test_observer_third_state_converges_to_constant_elevation_disturbance_and_error_vanishes():
    d_eps = -0.4   # rad/s^2, unknown to the controller: ~5 V of V_s, a heavy push down
    ctl = make_controller({"name": "adrc"}, RigParams(model="paper-linear"), DT)
    # Exact angles here (quantise=False): x3 is an instantaneous estimate and encoder steps
    # would jitter it by a few %; the quantised loop is covered by the closed-loop tests.
    run = fly({}, "paper-linear", R_EPS, 0.0, 0.0, track_travel=False, duration=10.0, d_eps=d_eps, quantise=False,
              controller=ctl)
    # The ESO models eps'' = b1 u + f; on the linear plant f is exactly d_eps. 2 % of it after 10 s.
    assert ctl.eso_e.x3 == pytest.approx(d_eps, rel=0.02)
    # Error to zero: within 1e-4 rad over the last second (it started 0.2 rad away).
    assert np.max(np.abs(run.eps[-500:] - R_EPS)) < 1e-4


def test_observer_poles_are_where_the_bandwidth_puts_them():
    ctl = make_controller({"name": "adrc", "omega_o_elevation": 15.0}, RigParams(model="paper-linear"), DT)
    o = ctl.eso_e
    t = DT
    ad = np.array([[1, t, t * t / 2], [0, 1, t], [0, 0, 1]])
    c = np.array([[1.0, 0, 0]])
    l_vec = np.array([[o.l1], [o.l2], [o.l3]])
    poles = np.linalg.eigvals(ad - l_vec @ c @ ad)
    # A triple pole splits numerically by ~cbrt(eps_machine) ~ 1e-5 around z = exp(-w0 T).
    assert np.allclose(poles, math.exp(-15.0 * DT), atol=1e-4)
    assert ctl.design()["elevation"]["observer_pole_s"] == pytest.approx(-15.0)


def test_agrees_with_pyadrc_statespace_on_a_common_case():
    pyadrc = pytest.importorskip("pyadrc")
    wc, wo = 2.0, 12.0
    rig = RigParams(model="paper-linear")
    ctl = make_controller({"name": "adrc", "omega_c_elevation": wc, "omega_o_elevation": wo}, rig, DT)
    b1 = ctl.lin.b1
    ref_ctl = pyadrc.StateSpace(order=2, delta=DT, b0=b1, w_cl=wc, k_eso=wo / wc)
    plant = make_plant(rig)
    ref = Reference(elevation=R_EPS)   # a constant step: r' = r'' = 0, the case pyadrc implements
    u_prev = 0.0
    worst = 0.0
    for _ in range(3000):
        eps, rho, lam = plant.angles
        vf, vb = ctl.update(eps, rho, lam, 0.0, 0.0, 0.0, ref)
        ours = ctl.u_sum_applied
        theirs = ref_ctl(eps, u_prev, R_EPS)
        worst = max(worst, abs(ours - theirs))
        u_prev = theirs
        plant.step(vf, vb, DT)
    assert not ctl.saturated
    # Same law, same discretisation: only rounding differs (float64 over 3000 steps).
    assert worst < 1e-6, worst
