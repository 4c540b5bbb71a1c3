"""The controllers' figures on the full rig, for the configs that meet them (docs/controllers.md, "The variants
on the rig maker's test signals"): the rig maker's elevation square wave (15 deg steps) within 10 %
overshoot and 4 s to the 2 % band both ways, ADRC and the best variant within 5 % and 3 s; travel-180
within 10 s to 2 % with the pitch inside +-30 deg (the supervisor's limit: a fault otherwise).

Lockstep on the embedded rig, through exactly what ``heli-hil compare`` flies (``compare.runs.run_job``),
so the figures are those of the comparison's "Step responses" tables.  The published fuzzy, LQR and
PID miss the square wave's figures and every published design travel-180's (their own loops; the
documented numbers): they are not held here.
"""
from __future__ import annotations

import math

import pytest

from heli_hil.compare.runs import Job, run_job
from tests._procs import REPO

CONFIGS = REPO / "configs"
MEETS = ["adrc", "fuzzy-pi", "lqr-pi", "pid-pi"]
SQUARE_OVERSHOOT_PCT, SQUARE_SETTLING_S = 10.0, 4.0
BEST_OVERSHOOT_PCT, BEST_SETTLING_S = 5.0, 3.0
TRAVEL_SETTLING_S, PITCH_LIMIT_DEG = 10.0, 30.0


def _fly(tmp_path, config: str, experiment: str) -> dict:
    job = Job("quanser", str(CONFIGS / "rigs" / "quanser.toml"), experiment,
              str(CONFIGS / "scenarios" / f"{experiment}.toml"), config, str(CONFIGS / f"{config}.toml"),
              str(tmp_path / experiment / config))
    res = run_job(job)
    assert res["exit_code"] == 0 and not res["failed"], res["failed"]
    return res


@pytest.mark.parametrize("config", MEETS)
def test_the_elevation_square_wave_within_10_percent_and_4_s_both_ways(tmp_path, config):
    s = _fly(tmp_path, config, "quanser-elevation-square")["steps"]["elevation"]["summary"]
    assert s["steps"] == 5
    for d in ("up", "down"):
        assert s[f"overshoot_{d}_pct"] <= SQUARE_OVERSHOOT_PCT, (d, s)
        assert s[f"settling_{d}_s"] is not None and s[f"settling_{d}_s"] <= SQUARE_SETTLING_S, (d, s)
    if config in ("adrc", "pid-pi"):   # the best: ADRC 0.9 / 0.3 %, 2.1 / 2.6 s; pid-pi 1.0 / 0.3 %, 2.6 / 2.7 s
        assert max(s["overshoot_up_pct"], s["overshoot_down_pct"]) <= BEST_OVERSHOOT_PCT, s
        assert max(s["settling_up_s"], s["settling_down_s"]) <= BEST_SETTLING_S, s


@pytest.mark.parametrize("config", ["fuzzy-pi", "lqr-pi", "pid-pi"])
def test_travel_180_within_10_s_with_the_pitch_inside_30_degrees(tmp_path, config):
    res = _fly(tmp_path, config, "travel-180")
    s = res["steps"]["travel"]["summary"]
    assert s["steps"] == 1
    assert s["settling_s"] is not None and s["settling_s"] <= TRAVEL_SETTLING_S, s
    pitch = [abs(v) for v in res["trace"]["pitch"] if v is not None]
    assert math.degrees(max(pitch)) < PITCH_LIMIT_DEG
