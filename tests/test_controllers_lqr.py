"""LQR: designed from Q and R at start-up; the closed loop is stable; K and the poles are reported."""
import json

import numpy as np
from scipy.linalg import expm

from _closed_loop import DT
from firmware_sim.params import RigParams
from heli_hil.controllers import make_controller


def test_closed_loop_is_stable_and_poles_are_reported():
    ctl = make_controller({"name": "lqr"}, RigParams(model="paper-linear"), DT)
    d = json.loads(json.dumps(ctl.design()))       # JSON-able for summary.json
    k = np.array(d["K"])
    poles = np.array([complex(re, im) for re, im in d["poles"]])
    assert k.shape == (2, 8) and len(poles) == 8
    assert np.all(poles.real < 0)
    # The reported poles are those of A - B K (not copied from elsewhere).
    assert np.allclose(np.sort_complex(np.linalg.eigvals(ctl.a - ctl.b @ k)), np.sort_complex(poles))
    # And the sampled loop at 500 Hz (ZOH plant, u = -K x) is stable too.
    n = 8
    m = np.zeros((n + 2, n + 2))
    m[:n, :n], m[:n, n:] = ctl.a, ctl.b
    e = expm(m * DT)
    ad, bd = e[:n, :n], e[:n, n:]
    assert np.max(np.abs(np.linalg.eigvals(ad - bd @ k))) < 1.0


def test_default_weights_are_the_lab_values_and_gains_are_symmetric_in_elevation():
    ctl = make_controller({"name": "lqr"}, RigParams(model="paper-linear"), DT)
    d = ctl.design()
    assert d["Q_diag"] == [100.0, 1.0, 10.0, 0.0, 0.0, 2.0, 10.0, 0.1]
    assert d["R_diag"] == [0.05, 0.05]
    k = np.array(d["K"])
    # Both motors lift equally for elevation, and oppose each other for pitch (V_s / V_d structure).
    assert np.isclose(k[0, 0], k[1, 0]) and np.isclose(k[0, 1], -k[1, 1])
