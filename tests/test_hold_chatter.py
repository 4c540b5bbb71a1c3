"""Holds without chatter: every shipped controller config, holding the seed paper's attitude references
on the full rig, keeps its voltages quiet once the beam is held.

The beam held at 0.2 rad sits between two elevation counts (1.53 mrad apart) and toggles between them;
each toggle is a step of one count through the controller's gains, a rate spike through the shared
differentiator's derivative path the largest of them.  Each config's rate filter (``[estimator]``, and
the fuzzy map's own rate filters) is set against that (docs/controllers.md): over the last 10 s of the
flight the standard deviations of V_f + V_b (elevation's share) and of V_f - V_b (pitch's) are at most
0.5 V each.  The flight is ``paper-attitude`` with its duration taken from 30 to 40 s, so that the
window (30-40 s) is a hold: the disturbance pulses of 15-18 and 20-23 s, which the controllers must
answer with their voltages, end 7 s before it.  Lockstep on ``sim``: the same numbers every run.
At 20 Hz (the estimator's default) the LQR, the PID and backstepping chattered V_f + V_b by 1.0-1.3 V:
the test fails for them.
"""
from __future__ import annotations

import statistics

import pytest

from heli_hil.cli import main
from tests._procs import REPO
from tests._runs import summary, telemetry

CONFIGS = sorted(p.stem for p in (REPO / "configs").glob("*.toml"))
HOLD_S = 10.0
STD_LIMIT_V = 0.5


@pytest.mark.parametrize("config", CONFIGS)
def test_a_hold_on_the_full_rig_chatters_at_most_half_a_volt(tmp_path, config):
    sc = tmp_path / "paper-attitude-40s.toml"
    text = (REPO / "configs" / "scenarios" / "paper-attitude.toml").read_text()
    assert "\nduration_s = 30.0" in text
    sc.write_text(text.replace("\nduration_s = 30.0", "\nduration_s = 40.0", 1))
    log = tmp_path / "l"
    assert main(["run", str(REPO / "configs" / f"{config}.toml"), "--scenario", str(sc),
                 "--log-dir", str(log)]) == 0
    s = summary(log)
    assert s["exit_reason"] == "duration" and s["faults"] == [] and s["rig_model"] == "full"
    rows = telemetry(log)
    hold = [r for r in rows if r["t"] >= rows[-1]["t"] - HOLD_S]
    assert len(hold) >= HOLD_S * s["rate_hz"] - 1
    assert all(r["ref_elevation"] == pytest.approx(0.2) and r["ref_pitch"] == pytest.approx(0.1) for r in hold)
    v_sum = statistics.pstdev([r["v_front"] + r["v_back"] for r in hold])
    v_diff = statistics.pstdev([r["v_front"] - r["v_back"] for r in hold])
    print(f"{config}: over the last {HOLD_S:g} s std(V_f + V_b) {v_sum:.3f} V, std(V_f - V_b) {v_diff:.3f} V")
    assert v_sum <= STD_LIMIT_V and v_diff <= STD_LIMIT_V, (v_sum, v_diff)
