"""Real time, end to end: heli-rig in another process, heli-hil flying against it, on every kind of bus
that runs here (SocketCAN has its own suite in a guest kernel: tests/test_socketcan.py).

- a pty with the project's serial framing; a python-can-remote hub on 127.0.0.1 (two clients);
  SLCAN: heli-rig emulating a LAWICEL adapter on a pty, the host on python-can's `slcan` interface;
- 10 s flights at 500 Hz (issue 6) and 5 s at 1 kHz (issue 5; 500 Hz is covered by the 10 s ones).
Checked against the rig's own logs (rig_rx.csv, rig_log.csv), not the host's counters against
themselves: every tick flown is a command at the rig and the commands span the periods the host
says it flew or skipped; the overruns are what the host's per-tick log and the rig's view of the
commands' arrivals say; every encoder sample the host counted is one the rig logged; references
reached, frames counted on both sides equal.  How late the ticks were is `heli-hil bench`'s
business, never asserted here: these machines are noisy.
"""
from __future__ import annotations

import csv
import json
import sys

import pytest

from tests._procs import Child
from tests._runs import RIGS, summary, telemetry, write_config

CASES = [("serial", 500.0, 10.0), ("serial", 1000.0, 5.0), ("hub", 500.0, 10.0), ("hub", 1000.0, 5.0),
         ("slcan", 500.0, 10.0)]


def _rig(tmp_path, bus_args: list[str]) -> Child:
    # The watchdog has its own tests (test_runtime_safety, test_rig_process); here a loaded machine
    # stalling either process for 50 ms must not turn an accounting test into a watchdog test.
    rig_cfg = tmp_path / "rig.toml"
    rig_cfg.write_text((RIGS / "quanser.toml").read_text() + "\n[firmware]\nwatchdog_ms = 1000.0\n")
    return Child([sys.executable, "-m", "firmware_sim", "--config", str(rig_cfg), *bus_args,
                  "--log-dir", str(tmp_path / "rig")])


def _fly(tmp_path, bus: str, rate: float, duration: float) -> dict:
    # This test is about accounting, not about how long a rig may fall silent: a loaded 2-core
    # machine can hold the rig process (or the CAN hub between them) off the CPU for a few hundred
    # ms, so the host's time limits (stale samples; the status and applied-command checks, which
    # follow the stale limit) get what the rig's watchdog gets here: up to 1 s (0.5 s at 1 kHz).
    cfg = write_config(tmp_path, duration=duration, extra="[safety]\nstale_ticks = 500\n")
    host = Child([sys.executable, "-m", "heli_hil", "run", str(cfg), "--bus", bus, "--rate", str(rate),
                  "--log-dir", str(tmp_path / "host")])
    assert host.proc.wait(timeout=duration + 60) == 0, host.stderr_text()
    return summary(tmp_path / "host")


@pytest.mark.parametrize("kind,rate,duration", CASES, ids=[f"{k}-{int(r)}Hz" for k, r, _ in CASES])
def test_flight_against_heli_rig_in_another_process(tmp_path, can_hub, kind, rate, duration):
    if kind == "serial":
        rig = _rig(tmp_path, ["--bus", "serial:pty"])
        bus = "serial:" + rig.wait_for_line("serial port", timeout=20).split()[-1]
    elif kind == "slcan":
        rig = _rig(tmp_path, ["--bus", "serial:pty", "--slcan"])
        bus = "can:slcan:" + rig.wait_for_line("serial port", timeout=20).split()[-1]
    else:
        bus = f"can:remote:{can_hub}"
        rig = _rig(tmp_path, ["--bus", bus])
    rig.wait_for_line("ready", timeout=20)
    try:
        s = _fly(tmp_path, bus, rate, duration)
    finally:
        rig.terminate()
    rs = json.loads((tmp_path / "rig" / "rig_summary.json").read_text())

    tm = s["timing"]
    expected = round(duration * rate)
    period = 1.0 / rate
    assert tm["expected"] == expected
    assert tm["ticks"] > 0.5 * expected                        # it did fly (a starved run is a failure)
    # every tick accounted for, on the rig's clock: one MotorCommand at the rig a tick flown, and the safe
    # stop's 0 V; the first and the last flight command are as many periods apart as the host says it
    # flew and skipped (within the rig's once-a-period reads and a hub's jitter)
    with open(tmp_path / "rig" / "rig_rx.csv", newline="") as fh:
        cmds = [float(r["t"]) for r in csv.DictReader(fh) if r["frame"] == "MotorCommand"]
    # (a send the transport reported failed may still have reached the wire: python-can's slcan times
    # out after its bytes went out, under load; such frames are counted as tx_errors)
    assert tm["ticks"] + 1 <= len(cmds) <= tm["ticks"] + 1 + s["frames"]["tx_errors"], (len(cmds), tm, s["frames"])
    slack = (0.005 if kind != "hub" else 0.05) * rate
    span = (cmds[-2] - cmds[0]) * rate
    assert tm["ticks"] - 1 - slack <= span <= tm["ticks"] + tm["missed"] - 1 + slack, (span, tm)
    # overruns: recounted from the host's per-tick log (a tick after skipped periods, or late + compute past
    # the period; the log rounds to 0.1 us), and at least every gap the rig saw of more than 2.5 periods
    # between two commands (the rig's own stalls, its late periods, may add such gaps)
    with open(tmp_path / "host" / "timing.csv", newline="") as fh:
        trows = list(csv.DictReader(fh))
    recount = borderline = 0
    prev = -1
    for r in trows:
        k, lc = int(r["tick"]), float(r["lateness_us"]) + float(r["compute_us"])
        recount += k - prev > 1 or lc > period * 1e6
        borderline += abs(lc - period * 1e6) <= 0.2
        prev = k
    assert abs(recount - tm["overruns"]) <= borderline, (recount, tm["overruns"])
    if kind != "hub":                                          # a hub delivers in bunches: no such view there
        gaps = sum(1 for a, b in zip(cmds[:-1], cmds[1:-1]) if b - a > 2.5 * period + 0.002)
        assert gaps <= tm["overruns"] + rs["late_periods"], (gaps, tm["overruns"], rs["late_periods"])
    assert all(tm["lateness_us"][k] is not None for k in ("p50", "p99", "p999", "max"))
    assert tm["clock"] == "realtime" and tm["scheduler"]
    assert s["exit_reason"] == "duration" and s["faults"] == []
    rows = telemetry(tmp_path / "host")
    assert len(rows) == tm["ticks"]                            # one telemetry row per tick flown

    # references reached: elevation from the table (-27.5 deg) to 0.2 rad, pitch 0.1 rad from t = 1 s
    tail = [r for r in rows if r["t"] >= duration - 1.0]
    if duration >= 10.0:
        assert all(abs(r["elevation"] - 0.2) <= 0.02 * 0.2 + 0.0016 for r in tail)  # 2 % + one encoder count
        assert all(abs(r["pitch"] - 0.1) <= 0.02 * 0.1 + 0.0016 for r in tail)
    else:
        assert tail[-1]["elevation"] > 0.1                      # 5 s: well on its way up

    # frames counted on both sides equal: nothing lost unnoticed
    fr, rc = s["frames"], rs["counters"]
    assert fr["rejected"] == 0 and rc["rejected"] == 0
    assert rc["rx"] == fr["tx"]                                # every frame the host sent reached the rig
    # every rig sample from the host's first to its last arrived or was counted missed, as the rig logged them
    with open(tmp_path / "rig" / "rig_log.csv", newline="") as fh:
        rig_samples = sum(1 for r in csv.DictReader(fh) if fr["encoder_first"] <= int(r["sample"]) <= fr["encoder_last"])
    assert fr["encoder"] + fr["missed"] == rig_samples, (fr, rig_samples)
    assert fr["encoder"] >= tm["ticks"] * min(1.0, 1000.0 / rate) * 0.5
    if kind != "hub":                                          # a hub relays; a point-to-point line drops nothing
        assert fr["missed"] == 0
    assert rc["replayed"] == 0 and rc["watchdog_trips"] == 0
    if kind in ("hub", "slcan"):
        assert (tmp_path / "host" / "frames.asc").stat().st_size > 0   # raw frames through python-can's logger
