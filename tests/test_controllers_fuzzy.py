"""Fuzzy: the tabulated map agrees with scikit-fuzzy (the oracle) over a grid, both cases; design()
reports the map's true slope at the origin; the narrow case holds hover without chatter."""
import math

import numpy as np
import pytest

from _closed_loop import MODELS, R_EPS, R_RHO, fly, model_available
from heli_plant.params import RigParams
from heli_hil.controllers import make_controller
from heli_hil.controllers.base import Reference
from heli_hil.controllers.fuzzy import CASES, GRID, FuzzyMap, rule_consequent

skfuzzy = pytest.importorskip("skfuzzy")
from skfuzzy import control as ctrl  # noqa: E402

NAMES = ("NH", "NL", "Z", "PL", "PH")


def _oracle(s_e, s_de, s_u):
    """The same Mamdani system written with skfuzzy.control (min, max, centroid)."""
    e = ctrl.Antecedent(np.linspace(-3 * s_e, 3 * s_e, 1201), "e")
    de = ctrl.Antecedent(np.linspace(-3 * s_de, 3 * s_de, 1201), "de")
    u = ctrl.Consequent(np.linspace(-3 * s_u, 3 * s_u, 1201), "u", defuzzify_method="centroid")
    for var, s in ((e, s_e), (de, s_de), (u, s_u)):
        for k, name in enumerate(NAMES):
            p = (k - 2) * s
            var[name] = skfuzzy.trimf(var.universe, [p - s, p, p + s])
    rules = [ctrl.Rule(e[NAMES[i]] & de[NAMES[j]], u[NAMES[rule_consequent(i, j)]])
             for i in range(5) for j in range(5)]
    return ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules))


def test_rule_table_is_the_pd_anti_diagonal():
    assert rule_consequent(2, 2) == 2          # Z, Z -> Z
    assert rule_consequent(4, 4) == 4          # PH, PH -> PH
    assert rule_consequent(0, 4) == 2          # NH, PH -> Z
    assert rule_consequent(3, 2) == 3          # PL, Z -> PL
    assert rule_consequent(0, 1) == 0          # saturates at NH


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("axis", ["elevation", "pitch"])
def test_table_within_tolerance_of_scikit_fuzzy_over_a_grid(case, axis):
    s_e, s_de, s_u = CASES[case][axis]
    fmap = FuzzyMap(s_e, s_de, s_u)
    sim = _oracle(s_e, s_de, s_u)
    worst = 0.0
    # 11 x 11 points, off the table's lattice, across the whole saturated input range.
    for e in np.linspace(-1.97 * s_e, 1.93 * s_e, 11):
        for de in np.linspace(-1.91 * s_de, 1.99 * s_de, 11):
            sim.input["e"] = e
            sim.input["de"] = de
            sim.compute()
            worst = max(worst, abs(fmap(float(e), float(de)) - sim.output["u"]))
    # Tolerance: 0.5 % of the output set step (1.35 of 540 level for elevation): the bilinear
    # table error plus the two discretisations of the centroid; the notes measured ~0.3 %.
    assert worst < 0.005 * s_u, worst
    print(f"{case} {axis}: worst |table - skfuzzy| = {worst:.4g} (step {s_u})")


def test_inputs_beyond_the_outer_sets_saturate_instead_of_falling_into_a_hole():
    fmap = FuzzyMap(*CASES["wide"]["elevation"])
    # Far beyond +-45 deg every triangle is 0: without saturation nothing would fire.
    assert fmap(200.0, 0.0) == pytest.approx(fmap(30.0, 0.0))
    assert fmap(200.0, 0.0) > 400.0          # PH region: centroid of the PH set, 540
    assert fmap(float("nan"), 0.0) == pytest.approx(0.0, abs=1e-9)


def _fd_slopes(f, s_e, s_de):
    """Central differences of ``f(e, de)`` at the origin over one table cell (level per deg, per deg/s)."""
    he, hd = 4.0 * s_e / (GRID - 1), 4.0 * s_de / (GRID - 1)
    return (f(he, 0.0) - f(-he, 0.0)) / (2.0 * he), (f(0.0, hd) - f(0.0, -hd)) / (2.0 * hd)


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("axis", ["elevation", "pitch"])
def test_design_reports_the_true_small_signal_gains_of_the_map(case, axis):
    s_e, s_de, s_u = CASES[case][axis]
    d = make_controller({"name": "fuzzy", "case": case}, RigParams(), 0.002).design()[axis]
    g = d["volts_per_level"]                    # V per output level; inputs enter in deg, deg/s
    deg = 180.0 / math.pi

    # 1. The table itself: its slope at the origin, in V/rad and V s/rad.
    fmap = FuzzyMap(s_e, s_de, s_u)
    ke, kde = _fd_slopes(lambda e, de: fmap(e, de), s_e, s_de)
    assert d["small_signal_kp_v_per_rad"] == pytest.approx(g * ke * deg, rel=1e-9)
    assert d["small_signal_kd_v_s_per_rad"] == pytest.approx(g * kde * deg, rel=1e-9)

    # 2. The oracle: scikit-fuzzy's centroid at the same points gives the same slope (both are exact
    # centroids of the same piecewise-linear aggregate there; measured to agree to 1e-14).
    sim = _oracle(s_e, s_de, s_u)

    def sk(e, de):
        sim.input["e"] = e
        sim.input["de"] = de
        sim.compute()
        return sim.output["u"]
    ske, skde = _fd_slopes(sk, s_e, s_de)
    assert d["small_signal_kp_v_per_rad"] == pytest.approx(g * ske * deg, rel=1e-6)
    assert d["small_signal_kd_v_s_per_rad"] == pytest.approx(g * skde * deg, rel=1e-6)

    # 3. The nominal ratios are kept under their own names, and the true slope is the steeper one
    # (the 1.46x: the centroid of a clipped Z plus a sliver of PL moves faster than the sets).
    assert d["nominal_kp_v_per_rad"] == pytest.approx(g * s_u / s_e * deg, rel=1e-12)
    assert d["nominal_kd_v_s_per_rad"] == pytest.approx(g * s_u / s_de * deg, rel=1e-12)
    assert d["slope_over_nominal"] == pytest.approx(d["small_signal_kp_v_per_rad"] / d["nominal_kp_v_per_rad"])
    assert 1.45 < d["slope_over_nominal"] < 1.47


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_reported_gains_are_the_ones_the_controller_applies(case):
    # A small error (a tenth of a table cell) and a small reference rate, one tick from rest: the
    # deviations the law outputs are the reported gains times them.  The integrators are off (a tick
    # of them would add ki dt e) and the rates enter through the reference derivative, which the
    # law's rate filter does not touch.
    rig = RigParams()
    table = {"name": "fuzzy", "case": case, "ki_elevation": 0.0, "ki_pitch": 0.0}
    d = make_controller(table, rig, 0.002).design()
    v_op = make_controller(table, rig, 0.002).lin.v_op
    de_ = 0.1 * math.radians(4.0 * CASES[case]["elevation"][0] / (GRID - 1))
    dp_ = 0.1 * math.radians(4.0 * CASES[case]["pitch"][0] / (GRID - 1))
    rate_e = 0.1 * math.radians(4.0 * CASES[case]["elevation"][1] / (GRID - 1))
    rate_p = 0.1 * math.radians(4.0 * CASES[case]["pitch"][1] / (GRID - 1))
    for ref, want_s, want_d in (
            (Reference(elevation=de_), d["elevation"]["small_signal_kp_v_per_rad"] * de_, 0.0),
            (Reference(pitch=dp_), 0.0, d["pitch"]["small_signal_kp_v_per_rad"] * dp_)):
        vf, vb = make_controller(table, rig, 0.002).update(0, 0, 0, 0, 0, 0, ref)
        assert vf + vb - 2.0 * v_op == pytest.approx(want_s, rel=1e-9, abs=1e-12)
        assert vf - vb == pytest.approx(want_d, rel=1e-9, abs=1e-12)
    ref = Reference()
    ref.elevation_d, ref.pitch_d = rate_e, rate_p
    vf, vb = make_controller(table, rig, 0.002).update(0, 0, 0, 0, 0, 0, ref)
    assert vf + vb - 2.0 * v_op == pytest.approx(d["elevation"]["small_signal_kd_v_s_per_rad"] * rate_e, rel=1e-9)
    assert vf - vb == pytest.approx(d["pitch"]["small_signal_kd_v_s_per_rad"] * rate_p, rel=1e-9)


# Hover chatter.  Bound on the front voltage's standard deviation over a held second: 1.0 V.  Why:
# V_front = V_op + (V_s + V_d) / 2, and the target for the held sum voltage V_s is 1.5 V; with
# the pitch loop's V_d at its worst measured here (0.9 V std, paper-linear) that is
# sqrt(1.5^2 + 0.9^2) / 2 = 0.87 V, rounded up to 1.0 V.  V_s itself is held to the 1.5 V.  Measured with
# this harness (quantised encoders, 500 Hz), worst held second of t = 5..12 s: the fixed narrow
# case 0.44 V on full, 0.68 V on paper-linear (ADRC 0.27 / 0.38 V, PID 0.50 / 1.14 V); the
# narrow case as it was (output_scale_elevation 1, no rate filter: one encoder count through the
# differentiator is a 4.35 deg/s spike, times 307 V s/rad of true derivative gain is 23 V on V_s)
# 2.6-3.1 V on full and 5.7-6.8 V on paper-linear.
HOVER_VF_STD_BOUND = 1.0
HOVER_VS_STD_BOUND = 1.5
CHATTERING = {"output_scale_elevation": 1.0, "rate_tf_elevation": 0.0, "rate_tf_pitch": 0.0, "ki_elevation": 0.0}


def _held_second_stds(table, model):
    run = fly(table, model, R_EPS, R_RHO, 0.0, track_travel=False, duration=11.0)
    w = run.final_window(1.0)                # 10..11 s: both references reached (shaper wn = 3 rad/s)
    assert np.max(np.abs(run.eps[w] - R_EPS)) < 0.02 * abs(R_EPS - run.start[0])   # it is holding
    return float(np.std(run.vf[w])), float(np.std(run.vf[w] + run.vb[w]))


@pytest.mark.parametrize("model", MODELS)
def test_narrow_case_holds_hover_without_chattering(model):
    if not model_available(model):
        pytest.skip(f"plant model {model!r} is not in heli_plant.models yet")
    std_vf, std_vs = _held_second_stds({"name": "fuzzy", "case": "narrow"}, model)
    assert std_vf < HOVER_VF_STD_BOUND, f"front voltage std {std_vf:.3g} V over a held second"
    assert std_vs < HOVER_VS_STD_BOUND, f"sum voltage std {std_vs:.3g} V over a held second"


@pytest.mark.parametrize("model", MODELS)
def test_the_chatter_bound_catches_the_old_tuning(model):
    # The bound is not vacuous: the narrow case as it was tuned before (the figures) breaks it.
    if not model_available(model):
        pytest.skip(f"plant model {model!r} is not in heli_plant.models yet")
    std_vf, _ = _held_second_stds({"name": "fuzzy", "case": "narrow", **CHATTERING}, model)
    assert std_vf > 2.0 * HOVER_VF_STD_BOUND, std_vf


def test_a_nan_rate_is_passed_on_not_read_as_zero():
    # The map reads a NaN input as 0; a lost rate estimate must reach the supervisor as NaN (which
    # stops the flight) rather than fly on silently without the D term.
    ctl = make_controller({"name": "fuzzy", "case": "narrow"}, RigParams(), 0.002)
    ref = Reference(elevation=0.1)
    vf, vb = ctl.update(0.0, 0.0, 0.0, float("nan"), 0.0, 0.0, ref)
    assert math.isnan(vf) and math.isnan(vb)
    ctl.reset()
    vf, vb = ctl.update(0.0, 0.0, 0.0, 0.0, float("nan"), 0.0, ref)
    assert math.isnan(vf) and math.isnan(vb)
    ctl.reset()                                     # and reset forgets the poisoned filter state
    assert all(math.isfinite(v) for v in ctl.update(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, ref))
