"""Every controller flies the seed paper's references on the paper-linear and the full models.

Scenario A (eq. 44): R_eps = 0.2 rad, R_rho = 0.1 rad tracked directly (track_travel False).
Scenario B (eq. 45): R_eps = 0.2 rad, R_lambda = 0.5 rad through the travel loop.
"Reached and held within 2 % of the step": the true plant angle stays inside
+-2 % of (target - start) over the last 3 s of the run.  On `full` the beam
takes off from the table (-27.5 deg), so the elevation step is 0.68 rad there.
"""
import numpy as np
import pytest

from _closed_loop import MODELS, R_EPS, R_LAM, R_RHO, band_error, fly, model_available

TABLES = {
    "adrc": {"name": "adrc"},
    "fuzzy-wide": {"name": "fuzzy", "case": "wide"},
    "fuzzy-narrow": {"name": "fuzzy", "case": "narrow"},
    "backstepping": {"name": "backstepping"},
    "lqr": {"name": "lqr"},
    "pid": {"name": "pid"},
}
V_LIMIT = 24.0
HOLD_S = 3.0


def _needs(model):
    if not model_available(model):
        pytest.skip(f"plant model {model!r} is not in heli_plant.models yet")


def _check_voltages(run):
    # The amplifier limit: no command beyond +-v_limit (clipping is the controller's job).
    assert np.max(np.abs(run.vf)) <= V_LIMIT and np.max(np.abs(run.vb)) <= V_LIMIT
    assert np.all(np.isfinite(run.vf)) and np.all(np.isfinite(run.vb))


#: flight lengths (elevation and pitch, travel): the rig maker's LQR is the slow one by design: its
#: published figures are 7.8 s to 2 % on an elevation step and 22 s on a travel step (rig-facts),
#: which the runtime reproduces (test_controllers_lqr.py); the others settle well inside 12 / 25 s
DURATIONS = {"lqr": (16.0, 35.0)}


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("ctl", list(TABLES))
def test_elevation_and_pitch_references_reached_and_held_within_2_percent(ctl, model):
    _needs(model)
    run = fly(TABLES[ctl], model, R_EPS, R_RHO, 0.0, track_travel=False,
              duration=DURATIONS.get(ctl, (12.0, 25.0))[0])
    w = run.final_window(HOLD_S)
    err_e, band_e = band_error(run.eps[w], R_EPS, run.start[0])
    err_p, band_p = band_error(run.rho[w], R_RHO, run.start[1])
    assert err_e <= band_e, f"elevation off by {err_e:.4g} rad, band {band_e:.4g}"
    assert err_p <= band_p, f"pitch off by {err_p:.4g} rad, band {band_p:.4g}"
    _check_voltages(run)


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("ctl", list(TABLES))
def test_travel_reference_reached_and_held_within_2_percent(ctl, model):
    _needs(model)
    run = fly(TABLES[ctl], model, R_EPS, 0.0, R_LAM, track_travel=True, duration=DURATIONS.get(ctl, (12.0, 25.0))[1])
    w = run.final_window(HOLD_S)
    err_l, band_l = band_error(run.lam[w], R_LAM, run.start[2])
    err_e, band_e = band_error(run.eps[w], R_EPS, run.start[0])
    assert err_l <= band_l, f"travel off by {err_l:.4g} rad, band {band_l:.4g}"
    assert err_e <= band_e, f"elevation off by {err_e:.4g} rad, band {band_e:.4g}"
    # The pitch must come back level once travel has arrived (lam'' ~ rho): 0.02 rad is ~1 deg.
    assert np.max(np.abs(run.rho[w])) < 0.02
    _check_voltages(run)
