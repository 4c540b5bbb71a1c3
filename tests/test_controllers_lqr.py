"""LQR: designed from Q and R at start-up; the closed loop is stable; K and the poles are reported."""
import json

import numpy as np
import pytest
from scipy.linalg import expm

from _closed_loop import DT
from heli_plant.params import RigParams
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


def test_the_pitch_integrator_variant_designs_a_stable_attitude_loop_and_leaves_the_rest_alone():
    base = make_controller({"name": "lqr"}, RigParams(model="paper-linear"), DT)
    ctl = make_controller({"name": "lqr", "pitch_integral_q": 20.0}, RigParams(model="paper-linear"), DT)
    att = ctl.design()["attitude"]
    assert np.array(att["K"]).shape == (2, 6) and all(re < 0 for re, _ in att["poles"])
    assert "attitude" not in base.design()
    assert np.allclose(ctl.k, base.k)                  # travel flights: the rig maker's design itself
    ka = np.array(att["K"])
    # the integrator of pitch drives V_d only (front and back opposite), that of elevation V_s only
    assert np.isclose(ka[0, 5], -ka[1, 5]) and abs(ka[0, 5]) > 0 and np.isclose(ka[0, 4], ka[1, 4])


def test_the_pitch_integrator_hands_its_share_over_when_the_travel_loop_takes_over_and_back():
    """At a switch between the attitude and the travel design, the integrators' share of V_s and V_d
    carries over: with every error state zero the command is the integrators' alone, and equal on both
    sides of the switch."""
    from heli_hil.controllers.base import Reference
    ctl = make_controller({"name": "lqr", "pitch_integral_q": 20.0}, RigParams(model="paper-linear"), DT)
    ref = Reference(elevation=0.1, pitch=0.05, travel=0.3)
    for _ in range(500):                               # errors on elevation and pitch build both integrators
        ctl.update(0.09, 0.03, 0.0, 0.0, 0.0, 0.0, ref)
    assert ctl.ir != 0.0 and ctl.ie != 0.0
    held = ctl.update(0.1, 0.05, 0.0, 0.0, 0.0, 0.0, ref)           # attitude, every error zero
    ref.track_travel = True
    after = ctl.update(0.1, 0.0, 0.3, 0.0, 0.0, 0.0, ref)           # travel, every error zero
    assert after == pytest.approx(held, abs=1e-9) and ctl.ir == 0.0 and ctl.il != 0.0
    ref.track_travel = False
    back = ctl.update(0.1, 0.05, 0.0, 0.0, 0.0, 0.0, ref)
    assert back == pytest.approx(held, abs=1e-9)


# -- the rig maker's published figures, reproduced ----------------------------------------------
# rig-facts: Quanser's LQR on the linear model at 2 ms with the 45 deg/s reference limiter gives
# 18.5 % overshoot and 7.8 s to 2 % on an elevation step, 16 % and 22 s on a 30 deg travel step.
# Flown here through the whole runtime (lockstep, encoder quantisation, the shared rate filter),
# so the bounds leave a few percent and about a second for those differences.

def _step_run(tmp_path, axis: str, value_deg: float, duration: float):
    import subprocess
    import sys

    from heli_hil.compare.steps import step_responses
    from tests._procs import REPO, clean_env
    from tests._runs import telemetry

    travel = axis == "travel"
    sc = tmp_path / "step.toml"
    sc.write_text(f'[scenario]\nname = "step"\nduration_s = {duration}\nindex_from_s = 5.0\nshaper = "model"\nshaper_wn = 0.0\n'
                  f'rate_limit_deg_s = 45.0\n' + ('travel_from_s = 5.0\n' if travel else '')
                  + f'[[scenario.{axis}]]\nkind = "step"\nstart = 5.0\nvalue_deg = {value_deg}\n')
    p = subprocess.run([sys.executable, "-m", "heli_hil", "run", str(REPO / "configs" / "lqr.toml"), "--rig",
                        "quanser-linear", "--scenario", str(sc), "--log-dir", str(tmp_path / "l")],
                       cwd=REPO, env=clean_env(), capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    rows = telemetry(tmp_path / "l")
    t = np.array([r["t"] for r in rows])
    steps = step_responses(t, np.array([r[f"input_{axis}"] for r in rows]), np.array([r[axis] for r in rows]))
    assert len(steps) == 1
    return steps[0]


def test_the_rig_makers_elevation_step_figures(tmp_path):
    s = _step_run(tmp_path, "elevation", 7.5, 20.0)
    print("elevation step", s)
    assert 15.0 <= s["overshoot_pct"] <= 22.0, s
    assert s["settling_s"] is not None and 6.5 <= s["settling_s"] <= 9.5, s


def test_the_rig_makers_travel_step_figures(tmp_path):
    s = _step_run(tmp_path, "travel", 30.0, 35.0)
    print("travel step", s)
    assert 13.0 <= s["overshoot_pct"] <= 19.0, s
    assert s["settling_s"] is not None and 19.0 <= s["settling_s"] <= 25.0, s


@pytest.mark.parametrize("pitch_integral_q", [0.0, 20.0])
def test_shaped_attitude_takes_the_shaped_rates_on_elevation_and_pitch_and_the_measured_travel_rate(
        pitch_integral_q):
    """rate_reference "shaped-attitude" (lqr-pi): the elevation and pitch rate states are errors from the
    shaped reference's rates, as with "shaped"; the travel rate state is the measured rate, as the rig
    maker's "zero" (a travel reference shaped by the paper's linear model, 45 deg/s within 0.4 s, pitched
    the "shaped" design into the stops)."""
    from heli_hil.controllers.base import Reference

    def out(mode, track_travel, **rates):
        ctl = make_controller({"name": "lqr", "rate_reference": mode, "pitch_integral_q": pitch_integral_q},
                              RigParams(), DT)
        ctl.reset()
        ref = Reference(elevation=0.1, pitch=0.05, travel=0.3, track_travel=track_travel)
        for k, v in rates.items():
            setattr(ref, k, v)
        return ctl.update(0.1, 0.05, 0.3, 0.0, 0.0, 0.0, ref)

    for track in (False, True):
        for axis in ("elevation_d", "pitch_d") if not track else ("elevation_d",):
            assert out("shaped-attitude", track, **{axis: 0.2}) == pytest.approx(out("shaped", track, **{axis: 0.2}))
            assert out("shaped-attitude", track, **{axis: 0.2}) != pytest.approx(out("zero", track, **{axis: 0.2}))
    assert out("shaped-attitude", True, travel_d=0.2) == pytest.approx(out("zero", True, travel_d=0.2))
    assert out("shaped", True, travel_d=0.2) != pytest.approx(out("zero", True, travel_d=0.2))
