"""Fuzzy: the tabulated map agrees with scikit-fuzzy (the oracle) over a grid, both cases."""
import numpy as np
import pytest

from heli_hil.controllers.fuzzy import CASES, FuzzyMap, rule_consequent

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
