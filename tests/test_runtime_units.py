"""The runtime's parts on their own: the overrun policy, the indices, the reference shaper, scenarios."""
from __future__ import annotations

import math

import numpy as np
import pytest

from heli_hil.cli import main
from heli_hil.clock import LockstepClock
from heli_hil.metrics import AxisAccumulator, tracking_indices
from heli_hil.reference import RawReference, Segment, Shaper
from heli_hil.scenario import load_scenario
from heli_hil.schema import ConfigError
from tests._procs import REPO
from tests._runs import summary, telemetry, write_config


class StallingClock(LockstepClock):
    """Lockstep time, except that waking for the deadlines in ``stalls`` comes ``by`` seconds late,
    as a real loop does when the machine takes the CPU away."""

    def __init__(self, stalls: dict[float, float]) -> None:
        super().__init__()
        self.stalls = stalls
        self.wakes: list[float] = []

    def wait_until(self, t: float) -> float:
        for at, by in self.stalls.items():
            if abs(t - at) < 1e-9:
                t = t + by
        now = super().wait_until(t)
        self.wakes.append(now)
        return now




def test_overrun_policy_skips_missed_periods_never_bunches(tmp_path, monkeypatch):
    from heli_hil import runner
    from heli_hil.config import load_config

    period = 1 / 500
    # the loop arms first (a few ticks); stall one flight deadline by 5.5 periods, another by 0.4
    clock = StallingClock({})
    monkeypatch.setattr(runner, "LockstepClock", lambda: clock)
    cfg = load_config(write_config(tmp_path, duration=2.0), log_dir=str(tmp_path / "l"))
    orig_wait = clock.wait_until
    flight = {"t0": None}

    def wait(t):
        if flight["t0"] is None and len(clock.wakes) > 20:
            flight["t0"] = t
        if flight["t0"] is not None:
            k = round((t - flight["t0"]) / period)
            if k == 100:
                t += 5.5 * period
            elif k == 300:
                t += 0.4 * period
        return orig_wait(t)

    clock.wait_until = wait
    assert runner.run(cfg) == 0
    s = summary(tmp_path / "l")
    tm = s["timing"]
    assert tm["ticks"] + tm["missed"] == tm["expected"] == 1000
    assert tm["missed"] == 5                         # the 5 whole periods lost, and only those
    assert tm["overruns"] >= 1                        # the stalled tick finished past its period
    ts = [r["t"] for r in telemetry(tmp_path / "l")]
    gaps = np.diff(ts)
    assert gaps.min() > 0.3 * period                  # never bunched: no two ticks closer than the shortest stall
    assert (gaps > 5 * period).sum() == 1             # exactly one hole, where the periods were skipped


def test_summary_indices_equal_the_trapezoid_over_the_logged_telemetry(tmp_path):
    cfg = write_config(tmp_path, duration=6.0)
    assert main(["run", str(cfg), "--log-dir", str(tmp_path / "l")]) == 0
    s = summary(tmp_path / "l")
    rows = telemetry(tmp_path / "l")
    t = np.array([r["t"] for r in rows])
    t = t - t[0]
    for ax in ("elevation", "pitch"):
        # the paper's error against the reference input, and the error against the shaped reference
        for got, ref in ((s["tracking"][ax], f"input_{ax}"), (s["tracking"][ax]["shaped"], f"ref_{ax}")):
            e = np.array([r[ref] - r[ax] for r in rows])
            want = tracking_indices(t, e)
            for k in ("ise", "iae", "itae", "rmse"):
                # telemetry prints 7 significant digits: agree to 1e-4 relative
                assert got[k] == pytest.approx(want[k], rel=1e-4, abs=1e-9), (ax, ref, k)
        assert s["tracking"][ax]["window_s"] == pytest.approx([rows[0]["t"], rows[-1]["t"]], abs=1e-6)
    # the two definitions differ where the shaper lags the step (the take-off from the table)
    assert s["tracking"]["elevation"]["ise"] > 2 * s["tracking"]["elevation"]["shaped"]["ise"]


def test_accumulator_matches_numpy_trapezoid_on_uneven_steps():
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.001, 0.003, 500))
    t -= t[0]
    e = np.sin(3 * t) + 0.1 * rng.standard_normal(t.size)
    u = np.cos(t)
    acc = AxisAccumulator()
    for ti, ei, ui in zip(t, e, u):
        acc.add(float(ti), float(ei), float(ui))
    got, want = acc.result(), tracking_indices(t, e, u)
    for k in want:
        assert got[k] == pytest.approx(want[k], rel=1e-12)


def test_shaper_reaches_a_step_within_its_rate_limit_and_its_derivatives_are_consistent():
    dt = 0.002
    sh = Shaper(wn=3.0, rate_limit=math.radians(45), dt=dt)
    rs, rds = [], []
    for _ in range(3000):
        sh.step(0.5)
        rs.append(sh.r)
        rds.append(sh.rd)
        assert abs(sh.rd) <= math.radians(45) + 1e-12
    assert abs(rs[-1] - 0.5) < 1e-6
    # the reported rate is the rate at which the reference actually moves
    assert np.allclose(np.diff(rs) / dt, rds[1:], atol=1e-9)


def test_pure_rate_limiter():
    sh = Shaper(wn=0.0, rate_limit=1.0, dt=0.01)
    for _ in range(10):
        sh.step(5.0)
    assert sh.r == pytest.approx(0.1) and sh.rd == pytest.approx(1.0) and sh.rdd == 0.0


def test_segments():
    sq = Segment("square", start=1.0, amplitude=0.1, frequency_hz=0.5)
    assert sq.at(0.5) == 0.0 and sq.at(1.5) == pytest.approx(0.1) and sq.at(2.5) == pytest.approx(-0.1)
    ramp = Segment("ramp", start=0.0, end=2.0, value=1.0)
    assert ramp.at(1.0) == pytest.approx(0.5) and ramp.at(5.0) == 1.0
    raw = RawReference((Segment("step", value=0.2), Segment("sine", amplitude=0.1, frequency_hz=1.0)))
    assert raw.at(0.25) == pytest.approx(0.3)


@pytest.mark.parametrize("path", sorted((REPO / "configs" / "scenarios").glob("*.toml")), ids=lambda p: p.stem)
def test_shipped_scenarios_load(path):
    sc = load_scenario(path)
    assert sc.duration_s > 0 and sc.name == path.stem


def test_unknown_scenario_key_is_named(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text("[scenario]\nduration_s = 3.0\nshaper_speed = 'fast'\n")
    with pytest.raises(ConfigError, match="shaper_speed"):
        load_scenario(p)


@pytest.mark.parametrize("line,key", [("shaper = 'fast'", "shaper"), ("shaper_authority = 1.5", "shaper_authority"),
                                      ("shaper_authority = 0", "shaper_authority")])
def test_a_bad_shaper_is_named(tmp_path, line, key):
    p = tmp_path / "s.toml"
    p.write_text(f"[scenario]\nduration_s = 3.0\n{line}\n")
    with pytest.raises(ConfigError, match=rf"\[scenario\] {key}\b"):
        load_scenario(p)


def test_a_clamp_below_hover_is_the_configs_error_with_the_authority_shaper(tmp_path, capsys):
    from heli_hil.cli import main
    from tests._runs import write_config
    cfg = write_config(tmp_path, extra="[safety]\nv_max = 7.0\n")
    assert main(["check-config", str(cfg)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "v_max" in err[0] and "hover" in err[0] and "Traceback" not in err[0], err


def test_status_line_once_a_second(tmp_path, capsys):
    """`status_line = "on"` (auto: only on a terminal): one line a second of flight with rate, lateness, angles."""
    cfg = write_config(tmp_path, duration=3.0, extra="")
    text = cfg.read_text().replace('status_line = "off"', 'status_line = "on"')
    cfg.write_text(text)
    assert main(["run", str(cfg), "--log-dir", str(tmp_path / "l")]) == 0
    err = capsys.readouterr().err
    lines = [ln for ln in err.split("\r") if ln.startswith("t ")]
    assert len(lines) == 3                              # t = 0, 1, 2 s of a 3 s flight
    for ln in lines:
        for field in ("rate", "Hz", "late p99", "elev", "pitch", "travel", "missed"):
            assert field in ln
    # the first line has no second before it to count a rate over (it said a few Hz: the arming's time)
    import re
    assert re.search(r"rate +- Hz", lines[0]) and all(re.search(r"rate +[0-9.]+ Hz", ln) for ln in lines[1:]), lines
