"""The shared filtered differentiator: exact discretisation, correct rates, config errors named."""
import math

import numpy as np
import pytest

from heli_hil.differentiator import Differentiator, DifferentiatorConfigError, differentiator_from_table

DT = 0.002


def test_step_response_equals_the_continuous_filter_sampled():
    d = Differentiator(DT, 20.0, 0.9)
    d.update(0.0)
    wn, z = 2 * math.pi * 20.0, 0.9
    wd = wn * math.sqrt(1 - z * z)
    for k in range(1, 60):
        got = d.update(1.0)
        # Rate of a unit angle step through wn^2 s / (s^2 + 2 z wn s + wn^2): its impulse response.
        want = wn * wn / wd * math.exp(-z * wn * k * DT) * math.sin(wd * k * DT)
        assert got == pytest.approx(want, rel=1e-9, abs=1e-9)


def test_ramp_rate_is_recovered_and_first_sample_gives_no_spike():
    d = Differentiator(DT)
    assert d.update(-0.48) == 0.0        # the beam resting on the table: no rate spike
    for k in range(1, 500):
        rate = d.update(-0.48 + 0.5 * k * DT)
    # The held samples make a staircase: read at the same phase of each step the filtered
    # rate sits ~0.5 % under the slope (it averages to the slope); allow 1 %.
    assert rate == pytest.approx(0.5, rel=0.01)


def test_sine_amplitude_matches_the_filter_gain():
    f = 2.0
    d = Differentiator(DT)
    t = np.arange(5000) * DT
    rates = np.array([d.update(math.sin(2 * math.pi * f * tk)) for tk in t])
    w, wn, z = 2 * math.pi * f, 2 * math.pi * 20.0, 0.9
    gain = w * wn * wn / abs(complex(wn * wn - w * w, 2 * z * wn * w))
    # Amplitude over the last 2 s, after the transient; 1 % for sampling of the peak.
    assert np.max(np.abs(rates[-1000:])) == pytest.approx(gain, rel=0.01)


def test_from_table_defaults_and_errors_name_the_key():
    d = differentiator_from_table({}, DT)
    assert (d.cutoff_hz, d.zeta) == (20.0, 0.9)
    d = differentiator_from_table({"rate_filter_hz": 10.0, "rate_filter_zeta": 0.7}, DT)
    assert (d.cutoff_hz, d.zeta) == (10.0, 0.7)
    for table, key in (({"rate_filter_hz": -1.0}, "rate_filter_hz"),
                       ({"rate_filter_zeta": "x"}, "rate_filter_zeta"),
                       ({"rate_filter_hz": 300.0}, "rate_filter_hz"),
                       ({"cutoff": 3.0}, "cutoff")):
        with pytest.raises(DifferentiatorConfigError, match=f"estimator.{key}"):
            differentiator_from_table(table, DT)
    assert issubclass(DifferentiatorConfigError, ValueError)
