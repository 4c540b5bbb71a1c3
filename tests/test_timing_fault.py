"""The timing fault: a loop that loses more than ``[safety] max_missed_share`` of its periods over the
last ``missed_window_s`` stops safely (0 V, disarmed, exit 1, fault ``timing`` with the figures).

The window's arithmetic on the supervisor alone; a lockstep flight whose clock loses periods on a
fixed pattern (the fault fires at the exact tick the window first holds too many, and not at all
below the limit); and a real flight against heli-rig in another process whose host is SIGSTOPped
in bursts: a stop of at least S seconds loses at least floor(S / T) - 1 periods whatever the
machine's speed, so the bursts below are enough by construction.
"""
from __future__ import annotations

import csv
import signal
import sys
import time

import pytest

from heli_hil import runner
from heli_hil.config import SafetyConfig, load_config
from heli_hil.safety import Fault, Supervisor
from tests._procs import Child, process_state
from tests._runs import RIGS, rig_log, summary, write_config

DT = 0.002   # 500 Hz


def test_the_window_holds_exactly_its_share_of_lost_periods():
    sup = Supervisor(SafetyConfig(max_missed_share=0.1, missed_window_s=1.0), DT)
    assert sup.window == 500 and sup.lost_limit == 50
    sup.check_periods(50, 50, 0)              # 50 lost then this tick flown: at the limit, not past it
    assert sup.lost_in_window == 50
    for i in range(449):                      # 449 flown: the 500 periods since the start hold the 50 still
        sup.check_periods(0, 50, i + 1)
    assert sup.lost_in_window == 50
    sup.check_periods(0, 50, 450)             # the 501st period: the first lost one leaves the window
    assert sup.lost_in_window == 49
    for i in range(500):                      # 500 flown: the window is clean again
        sup.check_periods(0, 50, 451 + i)
    assert sup.lost_in_window == 0 and sup.lost_peak == 50
    sup.check_periods(30, 80, 951)
    with pytest.raises(Fault) as exc:
        sup.check_periods(21, 101, 952)       # 30 + 21 = 51 of the last 500
    assert exc.value.kind == "timing"
    assert "lost 51 of its last 500 periods" in exc.value.detail and "limit 10 % over 1 s" in exc.value.detail
    assert "500 Hz" in exc.value.detail and "101 periods missed, 952 flown" in exc.value.detail


def test_a_stall_longer_than_the_window_fills_it_and_share_one_never_trips():
    sup = Supervisor(SafetyConfig(max_missed_share=0.5, missed_window_s=0.1), DT)   # 50 periods, 25 may go
    with pytest.raises(Fault):
        sup.check_periods(10_000, 10_000, 1)
    off = Supervisor(SafetyConfig(max_missed_share=1.0, missed_window_s=0.1), DT)
    for _ in range(100):
        off.check_periods(10_000, 0, 0)       # all but the flown tick lost, every time: never more than 49
    assert off.lost_in_window == off.window - 1


def _lose_every(monkeypatch, n: int, from_s: float) -> None:
    """From flight time ``from_s`` on, every n-th deadline is woken one period late: one period lost in n."""
    real = runner._open_sim

    def open_sim(cfg, clock, log_dir):
        sim = real(cfg, clock, log_dir)
        wait, calls = clock.wait_until, {"n": 0, "t0": None}

        def wait_until(t):
            if calls["t0"] is None:
                calls["t0"] = t
            if t - calls["t0"] >= from_s:
                calls["n"] += 1
                if calls["n"] % n == 0:
                    t += 1.5 * DT   # behind by 1.5 periods: the next one lost, skipped
            return wait(t)
        clock.wait_until = wait_until
        return sim
    monkeypatch.setattr(runner, "_open_sim", open_sim)


@pytest.mark.parametrize("every,faults", [(4, True), (20, False)])
def test_a_lockstep_flight_losing_periods_stops_on_timing_past_the_share(tmp_path, monkeypatch, every, faults):
    """One period in 4 lost from t = 1 s (20 % of the periods: of each 4 deadlines one is lost, so 1 in 5
    periods of the loop) against a 10 % share: the fault, at the first tick whose window holds 51 lost
    periods; one in 20 (about 5 %): the flight completes."""
    cfg_path = write_config(tmp_path, duration=4.0, extra="[safety]\nmax_missed_share = 0.1\nmissed_window_s = 1.0\n")
    _lose_every(monkeypatch, every, 1.0)
    cfg = load_config(cfg_path, log_dir=str(tmp_path / "l"))
    code = runner.run(cfg)
    s = summary(tmp_path / "l")
    if not faults:
        assert code == 0 and s["faults"] == [] and s["timing"]["missed"] > 0
        return
    assert code == 1 and [f["kind"] for f in s["faults"]] == ["timing"]
    assert "lost 51 of its last 500 periods" in s["faults"][0]["detail"]
    # from timing.csv (one row a flown tick, its period's index): the periods between flown ones were lost;
    # every tick it logged had at most 50 of the 500 periods up to its own lost (the fault's tick is the first
    # past that, and it logs no row)
    assert max(_lost_in_windows(tmp_path / "l")) == 50
    last = rig_log(tmp_path / "l")[-1]
    assert last["v_front"] == 0.0 and last["v_back"] == 0.0 and last["armed"] == 0


def _lost_in_windows(log_dir, window: int = 500) -> list[int]:
    """For each flown tick of timing.csv, the periods lost among the ``window`` periods up to its own."""
    with open(log_dir / "timing.csv", newline="") as fh:
        flown = [int(r["tick"]) for r in csv.DictReader(fh)]
    lost = [0] * (flown[-1] + 1)
    for a, b in zip(flown, flown[1:]):
        for k in range(a + 1, b):
            lost[k] = 1
    return [sum(lost[max(0, k - window + 1):k + 1]) for k in flown]


def test_sigstop_bursts_on_a_real_flight_stop_it_on_timing(tmp_path):
    """heli-rig on a pty in its own process (watchdog 1 s, so the rig does not trip first), the host flying
    at 500 Hz with a 10 % share over 1 s (50 periods); the test SIGSTOPs the host for 0.12 s every 0.3 s.
    Each stop loses at least 59 periods (floor(0.12 / 0.002) - 1), so the first burst is enough: the host
    stops on timing at the first tick after it, exit 1, and its safe stop's disarm reaches the rig."""
    rig_cfg = tmp_path / "rig.toml"
    rig_cfg.write_text((RIGS / "quanser.toml").read_text() + "\n[firmware]\nwatchdog_ms = 1000.0\n")
    rig = Child([sys.executable, "-m", "firmware_sim", "--config", str(rig_cfg), "--bus", "serial:pty",
                 "--log-dir", str(tmp_path / "rig")])
    port = rig.wait_for_line("serial port", timeout=20).split()[-1]
    rig.wait_for_line("ready", timeout=20)
    bursts = 0
    try:
        cfg = write_config(tmp_path, duration=30.0,
                           extra="[safety]\nmax_missed_share = 0.1\nmissed_window_s = 1.0\nstale_ticks = 500\n")
        host = Child([sys.executable, "-m", "heli_hil", "run", str(cfg), "--bus", f"serial:{port}",
                      "--log-dir", str(tmp_path / "l")])
        end = time.monotonic() + 30
        while not (tmp_path / "l" / "telemetry.csv").exists() or \
                len((tmp_path / "l" / "telemetry.csv").read_text().splitlines()) < 200:
            assert time.monotonic() < end and host.proc.poll() is None, host.stderr_text()
            time.sleep(0.05)
        while host.proc.poll() is None and bursts < 3:
            host.send_signal(signal.SIGSTOP)
            while process_state(host.pid) not in ("T", "t", "Z", "gone"):   # until it has stopped
                time.sleep(0.001)
            time.sleep(0.12)                                                  # then 0.12 s stopped at least
            host.send_signal(signal.SIGCONT)
            bursts += 1
            time.sleep(0.3)
        assert host.wait(timeout=20) == 1, host.stderr_text()
    finally:
        rig.terminate()
    s = summary(tmp_path / "l")
    assert [f["kind"] for f in s["faults"]] == ["timing"], s["faults"]
    assert "of its last 500 periods" in s["faults"][0]["detail"] and "limit 10 % over 1 s" in s["faults"][0]["detail"]
    assert "timing" in host.stderr_text()
    assert s["timing"]["missed"] >= 59    # one burst's worth at least
    assert max(_lost_in_windows(tmp_path / "l")) <= 50   # no tick it flew was past the limit: it stopped at the first
    with open(tmp_path / "rig" / "rig_rx.csv", newline="") as fh:
        rx = list(csv.DictReader(fh))
    assert any(r["frame"] == "Enable" and r["verdict"] == "disarmed" for r in rx)   # the host's safe stop
    last = rig_log(tmp_path / "rig")[-1]
    assert last["v_front"] == 0.0 and last["v_back"] == 0.0 and last["armed"] == 0
