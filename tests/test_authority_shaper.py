"""The authority-aware shaper (issue 19): references the rig can follow, in each direction.

The rig's authority about hover is lopsided: braking a fall needs thrust above hover, of which the
supervisor's 20 V clamp leaves 12.5 V a motor on the Quanser rig (7.46 V hover), where braking a rise
takes thrust off and has 27.5 V.  ``reference.AuthorityShaper`` asks for at most a share of each; the
numbers here are worked out again from the rig file (the linear model's b1 = l_a kf / (m_w l_w^2 +
2 m_f l_a^2) and hover voltage), not taken from the code under test.
"""
from __future__ import annotations

import math
import tomllib

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from heli_hil.cli import main
from heli_hil.compare.steps import step_responses
from heli_hil.reference import AuthorityShaper
from tests._procs import REPO
from tests._runs import RIGS, summary, telemetry

DT = 0.002
V_CLAMP = 20.0          # the supervisor's default [safety] v_max
SHARE = 0.5             # the scenario's default shaper_authority
OVERSHOOT_PCT = 10.0    # the bound for every shipped controller on the rig maker's 15 deg steps
#: how far past its target the shaped reference may go, a share of the step: the discrete-time third-order
#: approach rounds (1.2e-5 at worst over 1,500 random steps, limits and lags); one encoder count is 1.5 mrad
PAST = 1e-4


def _rig_numbers() -> tuple[float, float, float]:
    """(braking a fall, braking a rise) in rad/s^2 under the clamp, and the rotor lag, from quanser.toml."""
    r = tomllib.loads((RIGS / "quanser.toml").read_text())["rig"]
    b1 = r["l_a"] * r["kf"] / (r["m_w"] * r["l_w"] ** 2 + 2 * r["m_f"] * r["l_a"] ** 2)
    v_op = (r["l_w"] * r["m_w"] - r["l_a"] * (r["m_f"] + r["m_b"])) * r["g"] / (2 * r["kf"] * r["l_a"])
    assert 7.4 < v_op < 7.5
    return b1 * 2 * (V_CLAMP - v_op), b1 * 2 * (V_CLAMP + v_op), r["rotor_tau"]


def _shape(shaper: AuthorityShaper, target: float, seconds: float) -> np.ndarray:
    out = np.empty((int(seconds / DT), 3))
    for k in range(len(out)):
        shaper.step(target)
        out[k] = shaper.r, shaper.rd, shaper.rdd
    return out


def test_a_downward_15_degree_step_never_asks_more_braking_than_the_clamp_leaves_above_hover():
    up, down, lag = _rig_numbers()
    start, target = math.radians(7.5), math.radians(-7.5)
    sh = AuthorityShaper(SHARE * up, SHARE * down, lag, math.radians(45.0), DT, start)
    r, rd, rdd = _shape(sh, target, 10.0).T
    print(f"braking a fall: {max(rdd):.3f} rad/s^2 asked, {up:.3f} under the clamp; "
          f"the fall {-min(rdd):.3f} of {down:.3f}")
    assert max(rdd) <= SHARE * up + 1e-12 < up           # the braking of the fall: thrust above hover
    assert -min(rdd) <= SHARE * down + 1e-12 < down
    assert min(r) >= target - PAST * abs(target - start)             # never past the target
    assert abs(r[-1] - target) < 1e-4 and abs(rd[-1]) < 1e-3
    jerk = np.abs(np.diff(rdd)) / DT
    assert max(jerk) <= SHARE * (up + down) / lag * (1 + 1e-9)        # no faster than the rotors follow


@settings(max_examples=200, deadline=None)
@given(start=st.floats(-1.0, 1.0), target=st.floats(-1.0, 1.0), a_up=st.floats(0.05, 20.0),
       a_down=st.floats(0.05, 20.0), lag=st.floats(0.0, 0.3), rate_deg=st.floats(5.0, 200.0))
def test_the_shaped_reference_stays_within_its_limits_and_never_passes_the_target(start, target, a_up, a_down,
                                                                                   lag, rate_deg):
    rate = math.radians(rate_deg)
    sh = AuthorityShaper(a_up, a_down, lag, rate, DT, start)
    r, rd, rdd = _shape(sh, target, 6.0).T
    lo, hi = min(start, target), max(start, target)
    tol = PAST * abs(target - start) + 1e-12
    assert r.min() >= lo - tol and r.max() <= hi + tol
    assert rdd.max() <= a_up * (1 + 1e-12) and rdd.min() >= -a_down * (1 + 1e-12)
    assert np.abs(rd).max() <= rate * (1 + 1e-12)
    assert np.allclose(np.diff(r), rd[1:] * DT, rtol=0, atol=1e-15)    # r' and r'' are the reference's own


def _downward_step_flight(tmp_path, shaper_lines: str) -> tuple[float, float, dict]:
    """ADRC on the full rig: level at 7.5 deg, then a step down to -7.5 deg at 10 s, 10 s to settle."""
    sc = tmp_path / "down.toml"
    sc.write_text(f"""[scenario]
name = "down-15"
duration_s = 20.0
index_from_s = 10.0
rate_limit_deg_s = 45.0
{shaper_lines}
[[scenario.elevation]]
kind = "step"
value_deg = 7.5
[[scenario.elevation]]
kind = "step"
start = 10.0
value_deg = -15.0
""")
    log = tmp_path / shaper_lines.split('"')[1]
    assert main(["run", str(REPO / "configs" / "adrc.toml"), "--scenario", str(sc), "--log-dir", str(log)]) == 0
    s = summary(log)
    assert s["exit_reason"] == "duration" and s["faults"] == [] and s["rig_model"] == "full"
    rows = [r for r in telemetry(log) if r["t"] >= 9.0]
    t = [r["t"] for r in rows]
    steps = step_responses(t, [r["input_elevation"] for r in rows], [r["elevation"] for r in rows])
    assert len(steps) == 1 and steps[0]["direction"] == "down"
    v_peak = max(max(abs(r["v_front"]), abs(r["v_back"])) for r in rows if r["t"] >= 10.0)
    return steps[0]["overshoot_pct"], v_peak, s


def test_adrc_brakes_a_fall_like_a_rise_on_the_full_rig(tmp_path):
    """With the reference inside half the rig's authority the other half is the feedback's, so the
    clamp is never reached (no wind-up) and ADRC's loop stays the linear one it was designed as
    (critically damped, poles at -omega_c): the 15 deg fall overshoots no more than the issue's 10 %.
    The rig maker's pure rate limiter (45 deg/s at once) on the same flight drives the motors into
    the clamp and overshoots past the bound: the test can fail."""
    over, v_peak, _ = _downward_step_flight(tmp_path, 'shaper = "authority"')
    over_rl, v_peak_rl, _ = _downward_step_flight(tmp_path, 'shaper = "model"\nshaper_wn = 0.0')
    print(f"ADRC, 15 deg down on the full rig: authority shaper {over:.1f} % (peak {v_peak:.2f} V); "
          f"the rig maker's rate limiter {over_rl:.1f} % (peak {v_peak_rl:.2f} V)")
    assert v_peak < V_CLAMP and over <= OVERSHOOT_PCT
    assert v_peak_rl >= V_CLAMP - 1e-9 and over_rl > OVERSHOOT_PCT
