"""Real time, end to end: heli-rig in another process, heli-hil flying against it, on every kind of bus
that runs here (SocketCAN has its own suite in a guest kernel: tests/test_socketcan.py).

- a pty with the project's serial framing; a python-can-remote hub on 127.0.0.1 (two clients);
  SLCAN: heli-rig emulating a LAWICEL adapter on a pty, the host on python-can's `slcan` interface;
- 10 s flights at 500 Hz (issue 6) and 5 s at 1 kHz on the pty (issue 5; 500 Hz is covered by the 10 s ones).
Checked against the rig's own logs (rig_rx.csv, rig_log.csv), not the host's counters against
themselves: every tick flown is a command at the rig, each placed where the host says it flew it
(the periods it flew and skipped) by causality on one clock, no slack for this machine's speed; the
overruns are what the host's per-tick log says; every encoder sample the host counted is one the rig
logged; the references commanded, frames counted on both sides equal.  How late the ticks were, and
how well the beam tracked, are `heli-hil bench`'s business, never asserted here: these machines are
noisy.
"""
from __future__ import annotations

import csv
import json
import sys

import pytest

from drivers import protocol as P
from tests._procs import Child
from tests._runs import RIGS, completed_or_stopped_by_the_machine, summary, telemetry, write_config

#: The hub at 1 kHz is not among them: python-can-remote relays every frame through a Python websocket
#: server, 2,000+ frames a second at 1 kHz, and on a 2-core machine with the other core busy it fell
#: behind by 63 ms (the beam lost in take-off) and by over 1 s (commands_not_applied): no code of ours
#: bounds how far a relay process on a loaded machine falls behind, so that flight is a figure (fly it
#: with heli-hil run --bus can:remote:... --rate 1000), not a pass/fail test.  The hub's path is the
#: same at 500 Hz, tested here; 1 kHz is tested on the pty and over SLCAN's framing at 500 Hz.
CASES = [("serial", 500.0, 10.0), ("serial", 1000.0, 5.0), ("hub", 500.0, 10.0), ("slcan", 500.0, 10.0)]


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
    # follow the stale limit) get what the rig's watchdog gets here: 1 s.  A hub on a loaded machine
    # delivers encoder frames in bunches, and rates estimated from a bunch spike (measured: 433 deg/s
    # of pitch "seen", a fault at the default 400): the rate limits are not under test here either.
    cfg = write_config(tmp_path, duration=duration, extra=(
        f"[safety]\nstale_ticks = {int(rate)}\nelevation_rate_limit_deg_s = 1000.0\n"
        "pitch_rate_limit_deg_s = 2000.0\ntravel_rate_limit_deg_s = 2000.0\n"))
    host = Child([sys.executable, "-m", "heli_hil", "run", str(cfg), "--bus", bus, "--rate", str(rate),
                  "--log-dir", str(tmp_path / "host")])
    code = host.proc.wait(timeout=duration + 60)
    s = summary(tmp_path / "host")
    # The flight completes, or the supervisor stops it safely on a state limit where this machine lost
    # the loop's time (tests/_runs.py says what counts as evidence); every count below holds for both.
    completed_or_stopped_by_the_machine(code, s, rate, host.stderr_text())
    return s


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
    completed = s["exit_reason"] == "duration"
    assert tm["ticks"] > 0
    if completed:
        assert tm["ticks"] + tm["missed"] == expected, tm   # every period flown or counted missed
        assert s["faults"] == []
    else:   # stopped in the period after the last flown (its ticks flown and periods lost before it)
        assert tm["ticks"] + tm["missed"] < expected, tm
    # every tick accounted for, on the rig's clock: one MotorCommand at the rig a tick flown, and the safe
    # stop's 0 V
    with open(tmp_path / "rig" / "rig_rx.csv", newline="") as fh:
        rx = [r for r in csv.DictReader(fh) if r["frame"] == "MotorCommand"]
    cmds = [float(r["t"]) for r in rx]
    # (a send the transport reported failed may still have reached the wire: python-can's slcan times
    # out after its bytes went out, under load; such frames are counted as tx_errors)
    assert tm["ticks"] + 1 <= len(cmds) <= tm["ticks"] + 1 + s["frames"]["tx_errors"], (len(cmds), tm, s["frames"])
    with open(tmp_path / "host" / "timing.csv", newline="") as fh:
        trows = list(csv.DictReader(fh))
    assert len(trows) == tm["ticks"]
    if s["frames"]["tx_errors"] == 0:   # then rig command i is tick i's
        # ... and where the host says it flew them (the periods it flew and skipped), by causality alone on
        # one clock (CLOCK_MONOTONIC; each process's origin cancels in differences).  Tick i starts at
        # now_i = t0 + k_i T + late_i (timing.csv), reads the rig's newest sample s_i, sends before tick
        # i+1 starts; the rig produced s_i at s_i T_rig (rig_log.csv) and received the command at rx_i
        # (rig_rx.csv), after it was sent.  So s_i T_rig < now_i+1 and now_i <= rx_i, whence for every i:
        #     s_i T_rig - rx_0 < now_i+1 - now_0     and     now_i - now_1 < rx_i - s_0 T_rig.
        # A host that flew a period it counted skipped (or skipped one it counted flown) is off by a
        # period on one side; how late the loop, the line and the rig were only widens the brackets.
        with open(tmp_path / "rig" / "rig_log.csv", newline="") as fh:
            sample_t = {int(r["sample"]) & 0xFFFF: float(r["t"]) for r in csv.DictReader(fh)}
        now = [int(r["tick"]) * period + float(r["lateness_us"]) * 1e-6 for r in trows]
        st = [sample_t[int(r["d"]) & 0xFFFF] for r in rx[:len(now)]]
        eps = 5e-6                                             # both logs at 1 us or finer
        for i in range(1, len(now) - 1):
            assert st[i] - cmds[0] < now[i + 1] - now[0] + eps, (i, st[i] - cmds[0], now[i + 1] - now[0])
            assert now[i] - now[1] < cmds[i] - st[0] + eps, (i, now[i] - now[1], cmds[i] - st[0])
    # overruns: recounted from the host's per-tick log (a tick after skipped periods, or late + compute past
    # the period; the log rounds to 0.1 us)
    recount = borderline = 0
    prev = -1
    for r in trows:
        k, lc = int(r["tick"]), float(r["lateness_us"]) + float(r["compute_us"])
        recount += k - prev > 1 or lc > period * 1e6
        borderline += abs(lc - period * 1e6) <= 0.2
        prev = k
    assert abs(recount - tm["overruns"]) <= borderline, (recount, tm["overruns"])
    # (no count of the gaps the rig saw between commands against the overruns: a gap at the rig is the
    # host's send gap plus how late the line delivered and the rig read, which no code bounds; the
    # brackets above place every command)
    assert all(tm["lateness_us"][k] is not None for k in ("p50", "p99", "p999", "max"))
    assert tm["clock"] == "realtime" and tm["scheduler"]
    rows = telemetry(tmp_path / "host")
    assert len(rows) == tm["ticks"]                            # one telemetry row per tick flown

    # The references commanded: elevation from the table (-27.5 deg) to 0.2 rad, pitch 0.1 rad from t = 1 s,
    # what the loop asked for over the last second.  How closely the beam followed them here is not
    # asserted: it is the controller's when the loop keeps time (the lockstep and closed-loop suites hold
    # it within 2 %, deterministically), and in real time it is also how many periods this machine lost
    # and how stale the hub's bunched samples were (measured: pitch out of 2 % over a loaded hub).
    tail = [r for r in rows if r["t"] >= duration - 1.0]
    # (the shaped references: within 1 mrad of the steps by then, 0.19994 at 4 s; a flight stopped safely
    # before then has its own test of what a stop leaves: the counts above, the rig's side below)
    assert tail or not completed
    assert all(r["ref_elevation"] == pytest.approx(0.2, abs=1e-3)
               and r["ref_pitch"] == pytest.approx(0.1, abs=1e-3) for r in tail)
    if tail:
        print(f"{kind} {rate:g} Hz: {tm['ticks']} of {expected} ticks, {tm['missed']} missed; over the last "
              f"second elevation within {max(abs(r['elevation'] - 0.2) for r in tail):.4f} rad of 0.2, pitch "
              f"within {max(abs(r['pitch'] - 0.1) for r in tail):.4f} rad of 0.1")

    # frames counted on both sides equal: nothing lost unnoticed
    fr, rc = s["frames"], rs["counters"]
    assert fr["rejected"] == 0 and rc["rejected"] == 0
    # every frame the host sent reached the rig; a send the transport reported failed may have reached it
    # too (python-can's slcan times out after its bytes went out, under load: counted in tx_errors, as above)
    assert fr["tx"] <= rc["rx"] <= fr["tx"] + fr["tx_errors"], (rc["rx"], fr)
    # every rig sample from the host's first to its last arrived or was counted missed, as the rig logged them
    with open(tmp_path / "rig" / "rig_log.csv", newline="") as fh:
        rig_samples = sum(1 for r in csv.DictReader(fh) if fr["encoder_first"] <= int(r["sample"]) <= fr["encoder_last"])
    assert fr["encoder"] + fr["missed"] == rig_samples, (fr, rig_samples)
    assert fr["encoder"] > 0    # (how many per tick follows the machine's timing; that none is lost, above)
    if kind != "hub":                                          # a hub relays; a point-to-point line drops nothing
        assert fr["missed"] == 0
    assert rc["replayed"] == 0 and rc["watchdog_trips"] == 0
    if kind in ("hub", "slcan"):
        assert (tmp_path / "host" / "frames.asc").stat().st_size > 0   # raw frames through python-can's logger
    # the host's stop (the end of the flight, or the supervisor's safe stop) disarmed the rig, and nothing
    # it applied came after that
    with open(tmp_path / "rig" / "rig_rx.csv", newline="") as fh:
        every = list(csv.DictReader(fh))
    disarms = [i for i, r in enumerate(every) if r["frame"] == "Enable" and r["a"] == str(P.CMD_DISARM)]
    assert disarms and not any(r["verdict"] == "applied" for r in every[disarms[-1] + 1:])
    assert any(r["verdict"] == "applied" for r in every[:disarms[-1]])   # ... and it had flown before
