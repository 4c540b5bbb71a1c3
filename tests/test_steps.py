"""Step figures (overshoot, 2 % settling) against responses whose figures are known exactly."""
from __future__ import annotations

import math

import numpy as np
import pytest

from heli_hil.compare.steps import step_responses, summarise


def _second_order(t, t0, r0, r1, zeta, wn):
    """The step response of a standard 2nd-order system from r0 to r1 at t0 (r0 before)."""
    tt = np.clip(t - t0, 0.0, None)
    wd = wn * math.sqrt(1 - zeta * zeta)
    y = 1 - np.exp(-zeta * wn * tt) * (np.cos(wd * tt) + zeta / math.sqrt(1 - zeta * zeta) * np.sin(wd * tt))
    return r0 + (r1 - r0) * y


def test_overshoot_and_settling_of_a_second_order_step():
    zeta, wn = 0.5, 2.0
    t = np.arange(0.0, 30.0, 0.001)
    r = np.where(t >= 5.0, 0.3, 0.1)
    y = _second_order(t, 5.0, 0.1, 0.3, zeta, wn)
    (s,) = step_responses(t, r, y)
    # overshoot exp(-zeta pi / sqrt(1 - zeta^2)) = 16.3 %
    assert s["overshoot_pct"] == pytest.approx(100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta ** 2)), rel=1e-3)
    # the 2 % settling time: the last exit from the band, found by brute force on a fine grid
    tt = np.arange(0.0, 25.0, 1e-5)
    yy = _second_order(tt + 5.0, 5.0, 0.0, 1.0, zeta, wn)
    last_out = tt[np.nonzero(np.abs(yy - 1.0) > 0.02)[0][-1]]
    assert s["settling_s"] == pytest.approx(last_out, abs=2e-3)
    assert s["direction"] == "up" and s["from"] == pytest.approx(0.1)


def test_a_square_wave_down_steps_and_a_last_step_cut_short():
    t = np.arange(0.0, 22.0, 0.002)
    r = np.where((t // 10) % 2 == 0, 0.1, -0.1)
    r[t < 1.0] = np.nan                                       # an input that appears at 1 s: a step from y
    y = np.zeros_like(t)
    for t0, a, b, wn in ((1.0, 0.0, 0.1, 3.0), (10.0, 0.1, -0.1, 3.0), (20.0, -0.1, 0.1, 1.0)):
        m = t >= t0
        y[m] = _second_order(t[m], t0, a, b, 0.7, wn)
    steps = step_responses(t, r, y)
    assert [st["direction"] for st in steps] == ["up", "down", "up"]
    assert steps[0]["from"] == 0.0 and steps[1]["size"] == pytest.approx(-0.2)
    assert steps[2]["cut_by_end"] and steps[2]["settling_s"] is None     # 2 s left: not settled yet
    s = summarise(steps)
    assert s["cut_short"] == 1 and s["unsettled"] == 0
    assert s["settling_s"] == pytest.approx(max(steps[0]["settling_s"], steps[1]["settling_s"]))
    assert s["overshoot_down_pct"] == pytest.approx(steps[1]["overshoot_pct"])


def test_a_disturbance_closes_the_response_window():
    t = np.arange(0.0, 20.0, 0.002)
    r = np.where(t >= 2.0, 1.0, 0.0)
    y = _second_order(t, 2.0, 0.0, 1.0, 0.3, 1.0)             # slow: still ringing at 6 s
    (s,) = step_responses(t, r, y, breaks=(6.0,))
    assert s["window_s"] <= 4.0 + 1e-9 and s["settling_s"] is None and not s["cut_by_end"]
    assert summarise([s])["unsettled"] == 1
