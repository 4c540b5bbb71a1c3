"""Lockstep runs of every shipped controller config against the embedded `full` rig (the paper's scenario).

What is checked is what the run wrote: summary.json's numbers, telemetry.csv, and the rig's own
log of the true angles (rig_log.csv; the host only sees encoder counts, 1.5 mrad apart on pitch,
so "within 2 % of a 0.1 rad step" is judged on the truth the virtual rig knows).
"""
from __future__ import annotations

import filecmp
import math
from pathlib import Path

import pytest

from heli_hil.cli import main
from tests._procs import REPO
from tests._runs import rig_log, summary, telemetry

CONFIGS = sorted(p for p in (REPO / "configs").glob("*.toml"))
R_EPS, R_RHO, R_LAM = 0.2, 0.1, 0.5      # the seed paper's references (rad)
PITCH_PHASE_END, TRAVEL_FROM = 25.0, 35.0  # configs/scenarios/paper.toml


def test_every_controller_has_a_config():
    names = {p.stem for p in CONFIGS}
    assert {"adrc", "fuzzy", "fuzzy-narrow", "backstepping", "lqr", "pid"} <= names


def _fly(cfg: Path, log_dir: Path, *extra: str) -> dict:
    assert main(["run", str(cfg), "--log-dir", str(log_dir), *extra]) == 0
    return summary(log_dir)


@pytest.mark.parametrize("cfg", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_controller_reaches_the_papers_references_on_the_full_rig(tmp_path, cfg):
    s = _fly(cfg, tmp_path)
    assert s["exit_reason"] == "duration" and s["faults"] == []
    assert s["rig_model"] == "full" and s["timing"]["clock"] == "lockstep"
    tm = s["timing"]
    assert tm["ticks"] == tm["expected"] == round(s["duration_s"] * s["rate_hz"]) and tm["missed"] == 0
    tr = s["tracking"]
    # 2 % of each step, over the last second of the flight, from the summary
    assert tr["elevation"]["max_abs_error_last_s"] <= 0.02 * R_EPS
    assert tr["travel"]["max_abs_error_last_s"] <= 0.02 * R_LAM
    # the indices exist and are sane: finite, non-negative, RMSE below the steps it tracks
    for ax in ("elevation", "pitch", "travel"):
        for k in ("ise", "iae", "itae", "rmse", "effort_u2", "total_variation"):
            assert tr[ax][k] is not None and tr[ax][k] >= 0 and math.isfinite(tr[ax][k])
    assert tr["elevation"]["rmse"] < R_EPS and tr["travel"]["rmse"] < R_LAM
    # the pitch step (tracked directly until 25 s) held within 2 % over the last second of its phase,
    # judged on the true pitch the rig logged
    truth = [r for r in rig_log(tmp_path) if PITCH_PHASE_END - 1.0 <= r["t"] < PITCH_PHASE_END]
    assert truth and max(abs(r["pitch"] - R_RHO) for r in truth) <= 0.02 * R_RHO
    assert max(abs(r["elevation"] - R_EPS) for r in truth) <= 0.02 * R_EPS
    # travel: 0.5 rad from where the travel loop took over, reached by the end
    rows = telemetry(tmp_path)
    start = next(r for r in rows if r["t"] >= TRAVEL_FROM)
    end = rows[-1]
    assert abs((end["travel"] - start["travel"]) - R_LAM) <= 0.02 * R_LAM
    # no voltage over the host's limit (20 V) -- nor, on the rig side, over the amplifier's 24 V
    assert max(max(abs(r["v_front"]), abs(r["v_back"])) for r in rows) <= 20.0 + 1e-9
    assert max(max(abs(r["v_front"]), abs(r["v_back"])) for r in rig_log(tmp_path)) <= 24.0
    assert s["design"]                                  # the derived design is reported


def test_lockstep_is_deterministic(tmp_path):
    cfg = REPO / "configs" / "adrc.toml"
    a = _fly(cfg, tmp_path / "a", "--duration", "12")
    b = _fly(cfg, tmp_path / "b", "--duration", "12")
    assert filecmp.cmp(tmp_path / "a" / "telemetry.csv", tmp_path / "b" / "telemetry.csv", shallow=False)
    assert filecmp.cmp(tmp_path / "a" / "rig_log.csv", tmp_path / "b" / "rig_log.csv", shallow=False)
    assert a["tracking"] == b["tracking"]


def test_lockstep_at_1khz_and_2khz(tmp_path):
    for rate in (1000, 2000):
        s = _fly(REPO / "configs" / "adrc.toml", tmp_path / str(rate), "--rate", str(rate), "--duration", "8")
        assert s["rate_hz"] == rate and s["timing"]["ticks"] == 8 * rate and s["timing"]["missed"] == 0
        assert s["tracking"]["elevation"]["max_abs_error_last_s"] <= 0.02 * R_EPS


def test_telemetry_has_a_header_and_a_row_per_tick(tmp_path):
    s = _fly(REPO / "configs" / "pid.toml", tmp_path, "--duration", "3")
    text = (tmp_path / "telemetry.csv").read_text().splitlines()
    assert text[0].split(",")[:9] == ["t", "ref_elevation", "ref_pitch", "ref_travel", "elevation", "pitch",
                                      "travel", "v_front", "v_back"]
    assert len(text) - 1 == s["timing"]["ticks"]
    ts = [float(line.split(",")[0]) for line in text[1:]]
    assert all(b > a for a, b in zip(ts, ts[1:]))


def test_a_killed_run_keeps_its_telemetry(tmp_path):
    """SIGKILL gives the process no chance to flush: rows reach the file as the run goes (every 50 ms)."""
    import signal
    import sys
    import time

    from tests._procs import Child

    host = Child([sys.executable, "-m", "heli_hil", "run", str(REPO / "configs" / "adrc.toml"),
                  "--clock", "realtime", "--log-dir", str(tmp_path)])
    try:
        end = time.monotonic() + 30
        rows = 0
        while time.monotonic() < end and rows < 1000:   # 2 s of flight at 500 Hz
            time.sleep(0.2)
            p = tmp_path / "telemetry.csv"
            rows = len(p.read_text().splitlines()) - 1 if p.exists() else 0
    finally:
        host.proc.send_signal(signal.SIGKILL)
        host.proc.wait(timeout=10)
    lines = (tmp_path / "telemetry.csv").read_text().splitlines()
    assert lines[0].startswith("t,ref_elevation") and len(lines) - 1 >= 1000
    assert not (tmp_path / "summary.json").exists()      # it really was killed mid-flight
