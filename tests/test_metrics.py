"""The indices against closed forms, on both reference definitions, and the index window.

For e(t) = e0 exp(-t / tau) from the window's start, over a window long against tau:
ISE = e0^2 tau / 2, IAE = e0 tau, ITAE = e0 tau^2 (the tails beyond 40 tau are below 1e-17).
The trapezoid rule at step h is exact to O((h / tau)^2): with h / tau = 1e-3 the bound 1e-5
relative leaves a factor 10 of margin over the rule's own error (h^2 / 12 tau^2 ~ 1e-7).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from heli_hil.metrics import AxisAccumulator, tracking_indices

H = 0.0005


def _decay(e0: float, tau: float, t0: float = 0.0):
    t = t0 + np.arange(0.0, 40.0 * tau, H)
    return t, e0 * np.exp(-(t - t0) / tau)


@pytest.mark.parametrize("e0,tau", [(0.2, 0.5), (-0.1, 2.0)])
def test_accumulator_against_closed_forms_on_both_definitions(e0, tau):
    t0 = 5.0                                  # the window opens late: ITAE weighs by t - t0, not t
    t, e = _decay(e0, tau, t0)
    es = 3 * e0 * np.exp(-(t - t0) / (tau / 2))   # the shaped-reference error: another decay
    acc = AxisAccumulator()
    for ti, ei, si in zip(t, e, es):
        acc.add(float(ti), float(ei), 0.0, float(si))
    got = acc.result()
    for res, a, ta in ((got, e0, tau), (got["shaped"], 3 * e0, tau / 2)):
        assert res["ise"] == pytest.approx(a * a * ta / 2, rel=1e-5)
        assert res["iae"] == pytest.approx(abs(a) * ta, rel=1e-5)
        assert res["itae"] == pytest.approx(abs(a) * ta * ta, rel=1e-5)
    # RMSE over the samples: sqrt(mean e^2) = sqrt(ISE / T) to the same accuracy
    assert got["rmse"] == pytest.approx(math.sqrt(e0 * e0 * tau / 2 / (t[-1] - t[0])), rel=1e-3)
    assert got["window_s"] == pytest.approx([t0, t[-1]])
    # the array version agrees on the same samples
    arr = tracking_indices(t, e)
    for k in ("ise", "iae", "itae", "rmse"):
        assert got[k] == pytest.approx(arr[k], rel=1e-9)


def test_an_empty_window_gives_no_figure_not_zero():
    acc = AxisAccumulator()
    acc.add(1.0, 0.5, 0.0)
    r = acc.result()
    assert r["ise"] is None and r["shaped"]["ise"] is None and r["window_s"] is None and r["samples"] == 1
