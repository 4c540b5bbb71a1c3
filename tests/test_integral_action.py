"""Integral action on pitch, where the published design has none: the rig a lab has, not the nominal one.

Each shipped variant with a pitch integrator (``configs/*-pi.toml``) flies the seed paper's attitude
steps (elevation 0.2 rad, pitch 0.1 rad at 10 s, travel free; no disturbance pulses) in lockstep on the
full rig with its rotors 8 % apart (front 1.04, back 0.96 of kf) and its pitch encoder 1.5 deg off
(the rig's firmware adds it to what it reports, as a beam levelled by eye): the measured pitch the
controller sees is within 2 encoder counts of its reference from 10 s after the step to the end.
The published variant it is built on flies the same and is held to the same bound, which it must
miss: the test can fail, and does for a controller without integral action on pitch.
"""
from __future__ import annotations

import math

import pytest

from drivers.protocol import COUNTS_PER_REV_PITCH
from heli_hil.cli import main
from tests._procs import REPO
from tests._runs import RIGS, summary, telemetry

STEP_S, DURATION_S, HOLD_FROM_S = 10.0, 25.0, 20.0
TWO_COUNTS = 2 * 2 * math.pi / COUNTS_PER_REV_PITCH   # rad
SCENARIO = f"""[scenario]
name = "attitude-steps"
duration_s = {DURATION_S}
index_from_s = {STEP_S}
shaper = "model"
shaper_wn = 3.0
rate_limit_deg_s = 45.0
[[scenario.elevation]]
kind = "step"
start = {STEP_S}
value = 0.2
[[scenario.pitch]]
kind = "step"
start = {STEP_S}
value = 0.1
"""
#: the variant with integral action on pitch, and the published design it is built on
PAIRS = [("lqr-pi", "lqr"), ("fuzzy-pi", "fuzzy"), ("pid-pi", "pid")]


def _worst_pitch_hold_error(tmp_path, config: str) -> float:
    rig = tmp_path / "unequal.toml"
    rig.write_text((RIGS / "quanser.toml").read_text().replace(
        "[rig]\n", "[rig]\nkf_front_scale = 1.04\nkf_back_scale = 0.96\npitch_offset_deg = 1.5\n", 1))
    sc = tmp_path / "steps.toml"
    sc.write_text(SCENARIO)
    log = tmp_path / config
    assert main(["run", str(REPO / "configs" / f"{config}.toml"), "--rig", str(rig), "--scenario", str(sc),
                 "--log-dir", str(log)]) == 0
    s = summary(log)
    assert s["exit_reason"] == "duration" and s["faults"] == [] and s["rig_model"] == "full"
    hold = [r for r in telemetry(log) if r["t"] >= HOLD_FROM_S]
    assert hold and all(r["ref_pitch"] == pytest.approx(0.1, abs=1e-6) for r in hold)
    return max(abs(r["pitch"] - r["ref_pitch"]) for r in hold)


@pytest.mark.parametrize("variant,published", PAIRS, ids=[v for v, _ in PAIRS])
def test_pitch_held_within_two_counts_on_unequal_rotors_and_an_offset_encoder(tmp_path, variant, published):
    err = _worst_pitch_hold_error(tmp_path, variant)
    err_published = _worst_pitch_hold_error(tmp_path, published)
    print(f"{variant}: pitch within {math.degrees(err):.3f} deg of its reference from {HOLD_FROM_S:g} s; "
          f"{published}: {math.degrees(err_published):.3f} deg (2 counts: {math.degrees(TWO_COUNTS):.3f} deg)")
    assert err <= TWO_COUNTS, f"{variant}: pitch {math.degrees(err):.3f} deg off its reference"
    assert err_published > TWO_COUNTS, f"{published} held pitch too: the rig is not the test's rig"
