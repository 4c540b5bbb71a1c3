"""SocketCAN for real: heli-rig and heli-hil as two processes on vcan0, candump as an independent observer.

Runs where a vcan0 exists: inside the guest kernel that ``scripts/socketcan-guest`` boots (the machines
this project is built on have no CAN in their own kernel), or on a user's Linux machine after
``modprobe vcan; ip link add dev vcan0 type vcan; ip link set up vcan0``.  Elsewhere every test here is
skipped with that reason.

What is checked is correctness of the SocketCAN path, never timing (the guest is software-emulated):
- a 10 s flight (at 50 Hz in the guest: see RATE): every tick accounted for (flown or counted missed,
  and each flown tick's command on the wire inside that tick on the kernel's clock, as the host's own
  timing log places it), a safe stop (at the end, or the supervisor's where the guest lost the loop's
  time and the beam with it: tests/_runs.py), and the three views of the bus agree -- what candump captured
  (decoded with the project's DBC by cantools), what the host logged and counted, what the rig
  counted: no frame lost unnoticed.  How well it tracked is not checked: an emulated CPU that loses
  periods is flying a controller blind, and that is the emulator's speed, not the bus;
- python-can's own ``can.logger`` records a rig session and ``can.player`` replays it: the replayed
  Encoders frames decode to what was recorded, in order;
- a rogue node on vcan0 (can-utils' ``cansend``, issue 10): the host stops on it (second_sender) before
  sending more than the one command of the tick it was in, the rig holds the rogue's voltage only until
  the host's next frame (on no more of its samples than that interval can touch), and ends at 0 V, disarmed.
"""
from __future__ import annotations

import csv
import json
import math
import shutil
import signal
import socket
import subprocess
import sys
import time

import pytest

from drivers import protocol as P
from drivers.transport import open_transport
from tests._procs import Child
from tests._runs import RIGS, completed_or_stopped_by_the_machine, summary, telemetry, write_config
from tests._socketcan import (BUS, CHANNEL, Candump, backlog_drops, load_dbc, read_log, vcan_present,
                              wait_for_frame_in)

pytestmark = [
    pytest.mark.socketcan,
    pytest.mark.skipif(not vcan_present(), reason="needs a real SocketCAN vcan0: run scripts/socketcan-guest"),
]

DURATION = 10.0
# The host flies at 50 Hz here, not the 500 Hz of the issue: in the emulated guest a 500 Hz tick costs
# 1.2 ms of its 2 ms (median), the guest's vCPUs are held off for up to 0.2 s on a shared machine, and
# measured 500 Hz flights lost two ticks of three; at 100 Hz the guest still flew only 762 of 1,000
# ticks (lateness p99 9.3 ms: it is held off for about a period at a time, which a 20 ms period
# absorbs).  The flight test prints what the guest held (ticks, missed, lateness, the worst window's
# missed share): nothing here depends on it.  50 Hz is the lowest round rate the controllers and the
# estimator are configured for (the rate filter's 20 Hz must be under Nyquist; --rate's floor is 40).
# 500 Hz against a rig in another process is test_runtime_realtime's (pty, CAN hub), on the real machine.
RATE = 50.0
# Python starts slowly in a software-emulated guest (numpy, scipy: 10-20 s quiet, minutes when the
# machine under it is busy): generous waits, never asserted.
START_TIMEOUT = 300.0


# The guest is software-emulated, about 26x slower than the machine (a CPU-bound Python loop: 0.20 s
# here, 5.2 s in the guest; its two vCPUs do run in parallel), so a 500 Hz host tick costs most of its
# 2 ms period there and ticks are lost (counted, never asserted on).  So that these tests are about
# the bus and the accounting, not about the emulation:
# - the rig samples at 100 Hz instead of its 1 kHz default (at 500 Hz it fell behind 382 times in
#   5,611 samples in the guest and then stalled for seconds); the host's rate filter wants a new
#   sample every tick, which 100 Hz still gives a 50 Hz host;
# - the host is started first and the rig only once the host is polling the bus: a host that opens
#   the bus while the rig publishes finds a backlog it drains no faster than frames arrive (measured:
#   stuck in its first drain for 10 s), which no real machine sees;
# - the rig's watchdog waits 1 s (50 ms by default; how it trips is test_runtime_safety's business);
#   the host waits up to START_TIMEOUT for the rig to start and arm, calls the encoders stale after 100
#   ticks (2 s), and its rate guards are widened: a host or rig held off the CPU sees the motion of
#   several periods arrive at once (measured: 152 deg/s "seen" at an actual 35);
# - the timing fault is off (max_missed_share = 1.0, as write_config sets it for every test flight;
#   said here because it matters most here): the guest loses periods when the machine under it is
#   busy, and a loop stopped for that would make this a test of the emulator's speed.  The timing
#   fault is tests/test_timing_fault.py's, on the real machine;
# - the flight hovers at -0.1 rad, not the short scenario's 0.2: a host that loses periods overshoots
#   its take-off, and one guest run at 100 Hz reached the beam's top stop (rig_limit) from 0.2 rad;
#   -0.1 rad leaves 42 deg below the stop (0.63 rad).  (Any reference would do: tracking is not checked.)
# - the host flies the LQR, not ADRC: tracking is not checked, and of the shipped controllers the LQR is
#   among those that still fly with half their periods lost (heli-hil bench, section missed), where ADRC's
#   observer diverges past ~30 %: a guest run at 50 Hz lost 55 of 309 ticks and stopped ADRC on
#   pitch_limit 6.2 s in.  A flight still stopped safely by the supervisor on a state limit passes only
#   with the guest's lost time on record (completed_or_stopped_by_the_machine), and every count holds.
# - a flight the guest stalled (the rig's 1 s watchdog, the longest the rig takes, tripped: seen once while
#   the host armed, a process held off the CPU) is started afresh, rig, host and candump, up to
#   AIRBORNE_ATTEMPTS times, and only with the stall on the wire (_stalled_by_the_guest).
RIG_HZ = 100.0
RIG_WATCHDOG_S = 1.0
RIG_FIRMWARE = f"\n[firmware]\nsample_rate_hz = {RIG_HZ}\nwatchdog_ms = {RIG_WATCHDOG_S * 1e3:g}\n"
CONTROLLER = "lqr"
AIRBORNE_ATTEMPTS = 3
HOST_EXTRA = (f'[safety]\nmax_missed_share = 1.0\nstale_ticks = 100\narm_timeout_s = {START_TIMEOUT}\n'
              'elevation_rate_limit_deg_s = 1000.0\npitch_rate_limit_deg_s = 2000.0\ntravel_rate_limit_deg_s = 2000.0\n'
              '\n[bus]\ncan_log = "log"\n')
SCENARIO = """[scenario]
name = "guest"
duration_s = {duration}
travel_from_s = 1e9
[[scenario.elevation]]
kind = "step"
value = -0.1
[[scenario.pitch]]
kind = "step"
start = 1.0
value = 0.1
"""


def _host_config(tmp_path, duration: float):
    sc = tmp_path / "guest_scenario.toml"
    sc.write_text(SCENARIO.format(duration=duration))
    return write_config(tmp_path, CONTROLLER, scenario=str(sc), extra=HOST_EXTRA)


def _rig(tmp_path, wait: bool = True) -> Child:
    cfg = tmp_path / "rig.toml"
    cfg.write_text((RIGS / "quanser.toml").read_text() + RIG_FIRMWARE)
    rig = Child([sys.executable, "-m", "firmware_sim", "--config", str(cfg), "--bus", BUS,
                 "--log-dir", str(tmp_path / "rig")])
    if wait:
        rig.wait_for_line("heli-rig: ready", timeout=START_TIMEOUT)
    return rig


def _wait_host_on_the_bus(host: Child, dump: Candump) -> None:
    """Until the host's first heartbeat is on vcan0 (it sends them while arming, once it polls the bus)."""
    try:
        wait_for_frame_in(dump.path, P.HOST_HEARTBEAT, START_TIMEOUT, dump.proc, resend=False)
    except AssertionError as exc:
        raise AssertionError(f"{exc}; heli-hil {'running' if host.proc.poll() is None else 'exited'}, "
                             f"stdout {host.lines[-5:]}, stderr {host.stderr_text()[-2000:]}") from None


def _stop_rig(rig: Child) -> dict:
    code = rig.terminate(timeout=START_TIMEOUT)
    assert code == 0, f"heli-rig exited {code} on SIGTERM: {rig.stderr_text()[-2000:]}"
    return rig


def _print_what_the_guest_held(tm: dict, trows: list[tuple[int, float]]) -> None:
    """The rate the guest held on this flight, for the record (pytest -rA shows it): never asserted."""
    n = round(RATE * 1.0)            # periods in a 1 s window
    ks = [k for k, _ in trows]
    worst = 0
    j = 0
    for i, k in enumerate(ks):       # the most periods lost in any 1 s window ending at a flown tick
        while ks[j] <= k - n:
            j += 1
        if k - n + 1 >= 0:           # a window wholly inside the flight (none of its periods before tick 0)
            worst = max(worst, n - (i - j + 1))
    print(f"guest at {RATE:g} Hz: {tm['ticks']} of {tm['expected']} ticks flown, {tm['missed']} missed "
          f"({100.0 * tm['missed'] / max(1, tm['expected']):.1f} %), worst 1 s window {worst} of {n} missed, "
          f"lateness p50 {tm['lateness_us']['p50']} us p99 {tm['lateness_us']['p99']} us max "
          f"{tm['lateness_us']['max']} us, compute p50 {tm['compute_us']['p50']} us p99 {tm['compute_us']['p99']} us")


def _stalled_by_the_guest(code: int, s: dict, frames) -> str | None:
    """Why the host stopped, when that is the guest stalling, else None.

    The one such stop: the rig's watchdog (RIG_WATCHDOG_S, the longest the rig takes) tripped, while the
    host armed or flew.  The rig arms on the host's Enable and says so at once (RigStatus on a change); a
    host polling sees it within its next period and flies, one command a period, each feeding the watchdog
    as the rig reads it.  For no command to reach the rig's rules for RIG_WATCHDOG_S, the host or the rig
    must have been silent on the wire for at least half of it, less a period of each (both send every
    period: the host a heartbeat or a command, the rig Encoders).  Measured on candump's capture from the
    first Enable on; a trip without such a silence is a bug, and fails.
    """
    kinds = [f["kind"] for f in s["faults"]]
    if not (code == 1 and kinds == ["rig_watchdog"]):
        return None
    first_enable = next((f.t for f in frames if f.frame_id == P.ENABLE), None)
    if first_enable is None:
        return None
    silence = {}
    for side, ids in (("host", P.HOST_TO_RIG), ("rig", {P.ENCODERS})):
        ts = [f.t for f in frames if f.frame_id in ids and f.t >= first_enable]
        silence[side] = max((b - a for a, b in zip(ts, ts[1:])), default=0.0)
    need = (RIG_WATCHDOG_S - 1.0 / RATE - 1.0 / RIG_HZ) / 2.0
    longest = max(silence, key=silence.get)
    if silence[longest] < need:
        return None
    return (f"the rig's watchdog tripped while the host was {'arming' if s['faults'][0]['phase'] == 'arming' else 'flying'}, "
            f"the {longest} silent on the wire {silence[longest]:.2f} s (host {silence['host']:.2f} s, rig "
            f"{silence['rig']:.2f} s; {need:.2f} s or more explains the trip)")


def _rig_summary(tmp_path) -> dict:
    return json.loads((tmp_path / "rig" / "rig_summary.json").read_text())


def _fly_once(d, duration: float):
    """One flight in ``d``: candump, then the host, then the rig once the host polls; until the host exits.
    Returns the host's exit code and stderr, and candump's capture."""
    cfg = _host_config(d, duration)
    dump = Candump(d / "candump.log")
    rig = host = None
    try:
        dump.start(timeout=60)
        host = Child([sys.executable, "-m", "heli_hil", "run", str(cfg), "--bus", BUS, "--duration", str(duration),
                      "--rate", str(RATE), "--log-dir", str(d / "host")])
        # the host is polling the bus once its first heartbeat is on it (it sends them while arming)
        _wait_host_on_the_bus(host, dump)
        rig = _rig(d, wait=False)
        host_code = host.wait(timeout=2 * START_TIMEOUT + 20 * duration)
        _stop_rig(rig)
        rig = None
        cap = dump.stop(timeout=60)
    finally:
        for child in (host, rig):
            if child is not None:
                child.terminate(timeout=START_TIMEOUT)
        dump.close()
    return host_code, host.stderr_text(), cap


@pytest.mark.timeout(2700)
def test_flight_candump_agrees_with_host_and_rig(tmp_path):
    for attempt in range(1, AIRBORNE_ATTEMPTS + 1):
        d = tmp_path / f"attempt-{attempt}"
        d.mkdir()
        drops0 = backlog_drops()
        host_code, stderr, cap = _fly_once(d, DURATION)
        s = summary(d / "host")
        why = _stalled_by_the_guest(host_code, s, cap.between_markers())
        if why is None:
            break
        print(f"attempt {attempt}: {why}; starting afresh")
    else:
        pytest.fail(f"the guest stalled the flight in all {AIRBORNE_ATTEMPTS} attempts")
    tmp_path = d   # what is checked below: the attempt that got airborne
    completed = completed_or_stopped_by_the_machine(host_code, s, RATE, stderr)
    rs = _rig_summary(tmp_path)
    rc, rtr = rs["counters"], rs["transport"]
    rows = telemetry(tmp_path / "host")

    # -- the flight: every tick accounted for, a safe stop ----------------------------------------
    tm = s["timing"]
    with open(tmp_path / "host" / "timing.csv", newline="") as fh:
        trows = [(int(r["tick"]), float(r["lateness_us"]) * 1e-6) for r in csv.DictReader(fh)]
    _print_what_the_guest_held(tm, trows)
    assert s["bus"] == BUS and tm["clock"] == "realtime"
    assert tm["expected"] == round(DURATION * RATE)
    assert len(rows) == tm["ticks"] == len(trows)                  # one telemetry and timing row per tick flown
    ks = [k for k, _ in trows]
    assert tm["ticks"] > 0 and ks == sorted(set(ks)) and ks[-1] < tm["expected"]   # each period flown once, in order
    lost_before_last = sum(b - a - 1 for a, b in zip(ks, ks[1:])) + ks[0]
    with open(tmp_path / "host" / "timing.csv", newline="") as fh:
        assert [int(r["missed_total"]) for r in csv.DictReader(fh)] == [k - i for i, k in enumerate(ks)]
    if completed:   # every period flown or counted missed, to the end
        assert tm["ticks"] + tm["missed"] == tm["expected"], tm
        assert lost_before_last + (tm["expected"] - 1 - ks[-1]) == tm["missed"]
        last = rows[-1]
        assert last["ref_elevation"] == pytest.approx(-0.1) and last["ref_pitch"] == pytest.approx(0.1, abs=1e-3)
    else:           # stopped in a period after the last flown: the periods lost before it counted too
        assert tm["missed"] >= lost_before_last and tm["ticks"] + tm["missed"] < tm["expected"], tm
    # the safe stop, on the rig's own account: disarmed, no fault, its watchdog never needed, armed once
    assert rs["armed"] is False and rs["fault"] == "none" and rc["watchdog_trips"] == 0 and rc["arms"] == 1
    assert s["rig_confirmed_disarmed"] is True

    # -- the observer: candump saw only the protocol, and dropped nothing ----------------------
    # (a frame the kernel dropped before any socket saw it would make every count below disagree)
    assert backlog_drops() == drops0, "the kernel's receive backlog dropped frames (net.core.netdev_max_backlog)"
    assert not [ln for ln in cap.other_lines if "DROP" in ln.upper()], cap.other_lines   # candump -d
    frames = cap.between_markers()
    assert frames, "candump captured no frame between its markers"
    assert {f.channel for f in frames} == {CHANNEL}
    assert {f.frame_id for f in frames} <= set(P.FRAME_LENGTHS), "a frame not of the protocol on the bus"
    # (no check of the timestamps' order: the kernel stamps a vcan frame on whichever CPU loops it
    # back, and two CPUs' stamps were seen 1 us out of order in the guest)
    host_frames = [f for f in frames if f.frame_id in P.HOST_TO_RIG]
    rig_frames = [f for f in frames if f.frame_id in P.RIG_TO_HOST]
    assert len(host_frames) + len(rig_frames) == len(frames)

    # Every frame on the wire decodes with the DBC (cantools, the reference codec) as with drivers.protocol.
    db = load_dbc()
    decoded = [(f.frame_id, db.decode_message(f.frame_id, f.data, decode_choices=False, scaling=False))
               for f in frames]
    motor = [d for fid, d in decoded if fid == P.MOTOR_COMMAND]
    encoders = [d for fid, d in decoded if fid == P.ENCODERS]
    for f in frames:
        if f.frame_id == P.ENCODERS:
            e = db.decode_message(f.frame_id, f.data, scaling=False)
            assert P.decode_encoders(f.data) == (e["elevation"], e["pitch"], e["travel"], e["sample"])

    # -- host -> rig: the MotorCommand stream on the wire is the telemetry, tick by tick -------
    # One command per tick flown, then the safe stop's 0 V.  Telemetry prints volts with 7 significant
    # digits (5e-6 V at most off), the wire carries millivolts: equal in mV resolution.
    assert len(motor) == len(rows) + 1, (len(motor), len(rows))
    for i, (m, r) in enumerate(zip(motor, rows)):
        assert abs(m["v_front"] - r["v_front"] * 1000.0) <= 0.5 + 0.01, (i, m, r)
        assert abs(m["v_back"] - r["v_back"] * 1000.0) <= 0.5 + 0.01, (i, m, r)
    assert (motor[-1]["v_front"], motor[-1]["v_back"]) == (0, 0)
    # Each flight command on the wire inside its own tick.  Tick i starts at now_i = t0 + k_i T + late_i
    # (the host's timing.csv: its period index k_i and lateness) and sends before tick i+1 starts; vcan
    # loops a frame back, and the kernel stamps it, inside the send.  So stamp_i lies in [now_i, now_i+1)
    # on the kernel's wall clock, which runs at CLOCK_MONOTONIC's rate (the same NTP slew; no step in a
    # 10 s flight); the offset between them cancels in differences from the first command:
    #   now_i - now_1 < stamp_i - stamp_0 < now_i+1 - now_0.
    # A tick the host flew but did not send, sent twice, or placed on the wrong period fails this.
    t_motor = [f.t for f in frames if f.frame_id == P.MOTOR_COMMAND][:-1]   # the flight's (the 0 V after)
    T = 1.0 / RATE
    now = [k * T + late for k, late in trows]                      # less the host's t0, common to all
    # candump prints us, timing.csv 0.1 us, and two CPUs' vcan stamps were seen 1 us out of order in the
    # guest: 20 us in all, a thousandth of the period
    eps = 20e-6
    for i in range(1, len(t_motor)):
        d = t_motor[i] - t_motor[0]
        assert now[i] - now[1] - eps <= d, (i, d, now[i] - now[1])
        if i + 1 < len(now):
            assert d <= now[i + 1] - now[0] + eps, (i, d, now[i + 1] - now[0])
    seqs = [m["seq"] for m in motor]
    assert all((b - a) & 0xFFFF == 1 for a, b in zip(seqs, seqs[1:])), "a MotorCommand seq gap on the wire"

    # Counted on both sides and seen on the wire: the same.  The host heartbeats while it waits for the
    # rig to start: the rig received every host frame on the wire from the first it logged on.
    fr = s["frames"]
    assert fr["tx"] == len(host_frames), (fr["tx"], len(host_frames))
    with open(tmp_path / "rig" / "rig_rx.csv", newline="") as fh:
        rig_rx = list(csv.DictReader(fh))
    assert len(rig_rx) == rc["rx"]
    first = rig_rx[0]
    assert int(first["frame_id"]) == P.HOST_HEARTBEAT, first
    hb_counters = [P.decode_host_heartbeat(f.data)[0] if f.frame_id == P.HOST_HEARTBEAT else None
                   for f in host_frames]
    start_rx = hb_counters.index(int(first["a"]))
    assert [int(r["frame_id"]) for r in rig_rx] == [f.frame_id for f in host_frames[start_rx:]], \
        "the rig did not receive every host frame from its first on, in order"
    rig_seqs = [int(r["c"]) for r in rig_rx if int(r["frame_id"]) == P.MOTOR_COMMAND]
    assert rig_seqs == seqs                                        # every command, in order, at the rig
    assert rc["rejected"] == 0 and rc["foreign"] == 0 and rc["replayed"] == 0
    assert rc["applied"] + rc["ignored_disarmed"] == len(motor)
    assert rc["heartbeats"] == sum(1 for f in host_frames[start_rx:] if f.frame_id == P.HOST_HEARTBEAT)
    # The host's own raw log (python-can's candump-format writer) holds exactly what went out, in order.
    host_log = read_log(tmp_path / "host" / "frames.log").frames
    assert [f.key for f in host_log if f.frame_id in P.HOST_TO_RIG] == [f.key for f in host_frames]

    # -- rig -> host: what the rig sent is on the wire; the host read an unbroken run of it ----
    # vcan has no queue to fill: a refused send would be a bug here, not load.
    assert rtr["tx_errors"] == 0 and rc["tx"] == rtr["tx"]
    assert rtr["tx"] == len(rig_frames), (rtr["tx"], len(rig_frames))
    assert len(encoders) == rc["samples"]                          # one Encoders frame per rig sample
    samples = [e["sample"] for e in encoders]
    assert all((b - a) & 0xFFFF == 1 for a, b in zip(samples, samples[1:])), "an Encoders sample gap on the wire"
    # The rig published before the host opened the bus and after it closed it: the host's rx is the
    # frames of the wire from the first it logged, all of them, none missing, until it stopped reading.
    host_rx = [f.key for f in host_log if f.frame_id in P.RIG_TO_HOST]
    assert fr["rx"] == len(host_rx) and fr["rejected"] == 0
    assert fr["missed"] == 0                                       # no Encoders sample gap seen by the host
    wire = [f.key for f in rig_frames]
    assert host_rx, "the host received nothing"
    start = wire.index(host_rx[0])    # Encoders carry the sample counter: the first frame is unique
    assert wire[start:start + len(host_rx)] == host_rx, "the host's received frames are not an unbroken run"
    assert fr["encoder"] == sum(1 for fid, _ in host_rx if fid == P.ENCODERS)


#: Encoders frames the can.logger recording holds at least before it is stopped
RECORDED = 30


def _complete_lines_with(path, tag: str) -> int:
    """Lines of ``path`` (a file being written) that are complete and contain ``tag``."""
    try:
        text = path.read_text(errors="replace")
    except FileNotFoundError:
        return 0
    return sum(1 for line in text.split("\n")[:-1] if tag in line)


@pytest.mark.timeout(900)
def test_can_logger_records_a_rig_session_and_can_player_replays_it(tmp_path):
    """python-can's own tools on the real bus: record the rig (no host: it publishes anyway), replay it."""
    log = tmp_path / "rig.log"
    drops0 = backlog_drops()
    rig = _rig(tmp_path)
    try:
        logger = Child([sys.executable, "-m", "can.logger", "-i", "socketcan", "-c", CHANNEL, "-f", str(log)])
        try:
            logger.wait_for_line("Can Logger (Started", timeout=START_TIMEOUT)
            # It prints that before it opens its writer, which takes seconds in the guest: the recording
            # is stopped once its file holds RECORDED Encoders frames (its writer flushes in blocks, so
            # that is a few hundred in fact), waited for, not a time slept and hoped long enough.
            deadline = time.monotonic() + START_TIMEOUT
            while _complete_lines_with(log, f" {P.ENCODERS:03X}#") < RECORDED:
                assert time.monotonic() < deadline, f"fewer than {RECORDED} Encoders frames in {log}"
                assert logger.proc.poll() is None, f"can.logger exited: {logger.stderr_text()[-2000:]}"
                time.sleep(0.2)
        finally:
            logger.send_signal(signal.SIGINT)     # can.logger stops (and flushes its file) on Ctrl-C
            code = logger.wait(timeout=60)
            logger.terminate()
        assert code == 0, f"can.logger exited {code}: {logger.stderr_text()[-2000:]}"
    finally:
        _stop_rig(rig)

    assert backlog_drops() == drops0, "the kernel's receive backlog dropped frames (net.core.netdev_max_backlog)"
    recorded = read_log(log).frames
    assert {f.channel for f in recorded} == {CHANNEL}
    assert {f.frame_id for f in recorded} <= P.RIG_TO_HOST, "not only the rig's frames in the recording"
    # python-can's socketcan timestamps are the kernel's (SO_TIMESTAMPNS, wall clock): epoch seconds
    assert all(f.t > 1e9 for f in recorded)
    rec_enc = [P.decode_encoders(f.data) for f in recorded if f.frame_id == P.ENCODERS]
    assert len(rec_enc) >= RECORDED, len(rec_enc)       # what was waited for above is in the recording
    assert all((b[3] - a[3]) & 0xFFFF == 1 for a, b in zip(rec_enc, rec_enc[1:])), "the recording has a gap"

    # The replay, received through the project's own CanTransport on vcan0 (the rig is gone: only the
    # player is on the bus).  A large receive buffer: the test process must not be what drops frames.
    tr = open_transport(BUS)
    try:
        try:
            tr.bus.socket.setsockopt(socket.SOL_SOCKET, 32, 8 << 20)       # SO_RCVBUFFORCE (root)
        except OSError:
            tr.bus.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        player = Child([sys.executable, "-m", "can.player", "-i", "socketcan", "-c", CHANNEL, str(log)])
        got = []
        try:
            while player.proc.poll() is None:
                f = tr.recv(0.1)
                if f is not None:
                    got.append(f)
            while (f := tr.recv(2.0)) is not None:     # what was still queued when the player finished
                got.append(f)
        finally:
            code = player.terminate(timeout=30)
        assert code == 0, f"can.player exited {code}: {player.stderr_text()[-2000:]}"
        assert tr.stats.rejected == 0
    finally:
        tr.close()

    assert [(fid, data) for fid, data, _ in got] == [f.key for f in recorded], \
        f"replayed {len(got)} frames, recorded {len(recorded)}: not the same sequence"
    replay_enc = [P.decode_encoders(data) for fid, data, _ in got if fid == P.ENCODERS]
    assert replay_enc == rec_enc


ROGUE_V = (17.777, 18.333)   # no command of the host's slew ramp


def _rogue_once(d, cansend: str) -> tuple[bool, str]:
    """One try in ``d``: fly (candump, host, rig), send the rogue 2 s into the flight, until the host exits.

    Returns (True, "") once the rogue went out.  (False, why) when the host stopped before it could, for
    the guest's sake alone: a stall of the rig's watchdog (_stalled_by_the_guest), or stopped in flight on a state
    limit with the guest's lost time on record (completed_or_stopped_by_the_machine); anything else fails.
    """
    cfg = _host_config(d, 120.0)
    dump = Candump(d / "candump.log")
    rig = host = None
    sent = False
    try:
        dump.start(timeout=60)
        host = Child([sys.executable, "-m", "heli_hil", "run", str(cfg), "--bus", BUS, "--rate", str(RATE),
                      "--log-dir", str(d / "host")])
        _wait_host_on_the_bus(host, dump)
        rig = _rig(d, wait=False)
        f = None
        with open_transport(BUS) as listener:
            # flying: the host's MotorCommands on the bus; then 2 s more, and the rogue after its latest
            end = time.monotonic() + 2 * START_TIMEOUT
            flying_since = None
            while host.proc.poll() is None and time.monotonic() < end:
                got = listener.recv(0.5)
                if got is None or got[0] != P.MOTOR_COMMAND:
                    continue
                flying_since = flying_since or time.monotonic()
                if time.monotonic() - flying_since >= 2.0:
                    f = got
                    while (nxt := listener.recv(0.0)) is not None:   # the newest command queued, not the first
                        if nxt[0] == P.MOTOR_COMMAND:
                            f = nxt
                    break
        if f is not None and host.proc.poll() is None:
            _, _, seq, ref = P.decode_motor_command(f[1])
            payload = P.encode_motor_command(*ROGUE_V, (seq + 1) & 0xFFFF, ref)
            subprocess.run([cansend, CHANNEL, f"{P.MOTOR_COMMAND:03X}#{payload.hex().upper()}"], check=True,
                           timeout=120)
            sent = True
        code = host.wait(timeout=2 * START_TIMEOUT)
        _stop_rig(rig)
        rig = None
        cap = dump.stop(timeout=60)
    finally:
        for child in (host, rig):
            if child is not None:
                child.terminate(timeout=START_TIMEOUT)
        dump.close()
    s = summary(d / "host")
    kinds = [x["kind"] for x in s["faults"]]
    if sent and kinds == ["second_sender"]:
        assert code == 1, host.stderr_text()[-3000:]
        return True, ""
    # the host stopped before the rogue met it: only for the guest's sake, and then flown afresh
    assert "second_sender" not in kinds and code != 0, (code, kinds, host.stderr_text()[-3000:])
    why = _stalled_by_the_guest(code, s, cap.between_markers())
    if why is None:
        completed_or_stopped_by_the_machine(code, s, RATE, host.stderr_text())
        why = f"the host stopped safely on {kinds[0]}, the guest's lost time on record"
    return False, why


@pytest.mark.timeout(2700)
def test_a_rogue_cansend_on_vcan0_stops_the_host_and_never_flies_the_rig(tmp_path):
    """Issue 10's attack with can-utils: while the host flies, ``cansend`` puts one MotorCommand on vcan0
    with the host's latest sequence number + 1 and about 18 V both motors.  The host sees a frame it did not
    send and stops (second_sender): on the wire, after the rogue frame, at most the one command of the tick
    it was in, then the safe stop's 0 V.  The rig applies the rogue's voltage at most until the host's next
    frame (same sequence, another payload: second_sender latched) or its safe stop, and ends at 0 V."""
    cansend = shutil.which("cansend")
    assert cansend, "cansend not found: apt-get install can-utils (scripts/socketcan-guest does)"
    for attempt in range(1, AIRBORNE_ATTEMPTS + 1):
        d = tmp_path / f"attempt-{attempt}"
        d.mkdir()
        sent, why = _rogue_once(d, cansend)
        if sent:
            break
        print(f"attempt {attempt}: no rogue sent, {why}; starting afresh")
    else:
        pytest.fail(f"the host never flew long enough for the rogue in {AIRBORNE_ATTEMPTS} attempts")
    tmp_path = d   # what is checked below: the attempt the rogue was sent in
    cap = read_log(d / "candump.log")
    s = summary(tmp_path / "host")
    assert [f["kind"] for f in s["faults"]] == ["second_sender"] and "MotorCommand" in s["faults"][0]["detail"]
    frames = cap.between_markers()
    motor = [(i, P.decode_motor_command(f.data)) for i, f in enumerate(frames) if f.frame_id == P.MOTOR_COMMAND]
    rogue = [i for i, m in motor if (round(m[0], 3), round(m[1], 3)) == ROGUE_V]
    assert len(rogue) == 1, "the rogue frame is not on the wire once"
    after = [m for i, m in motor if i > rogue[0] and (m[0], m[1]) != (0.0, 0.0)]
    assert len(after) <= 1, after            # the tick in progress, then no flight command
    rows = list(csv.DictReader(open(tmp_path / "rig" / "rig_log.csv", newline="")))
    held = sum(1 for r in rows if (float(r["v_front"]), float(r["v_back"])) == ROGUE_V)
    # The rig's own account (rig_rx.csv, its clock): the rogue frame applied at most once, and what ended
    # it is the host's -- its next command (the rogue's sequence with the host's payload, which latches
    # second_sender) or its safe stop's disarm.  How long that took is the host's period plus however late
    # the emulated host was (printed: a figure, not a bound); the rig's samples show the rogue's voltage
    # on no more of its instants (k / RIG_HZ) than an interval that long can touch: floor(h RIG_HZ) + 1.
    rx = list(csv.DictReader(open(tmp_path / "rig" / "rig_rx.csv", newline="")))
    applied = [i for i, r in enumerate(rx) if r["frame"] == "MotorCommand" and r["verdict"] == "applied"
               and (float(r["a"]), float(r["b"])) == ROGUE_V]
    assert len(applied) <= 1, applied
    h = 0.0
    if applied:
        i = applied[0]
        end = next(q for q in rx[i + 1:] if q["verdict"] in ("applied", "disarmed", "second_sender", "estop"))
        assert end["verdict"] in ("second_sender", "disarmed"), end
        assert end["frame"] == "Enable" or (float(end["a"]), float(end["b"])) != ROGUE_V, end
        h = float(end["t"]) - float(rx[i]["t"])
        assert held <= math.floor(h * RIG_HZ + 1e-3) + 1, (held, h)   # (times logged to 1 us)
    else:
        assert held == 0
    print(f"rogue frame on vcan0: host stopped after {len(after)} more flight commands; the rig held the "
          f"rogue's voltage {h * 1e3:.1f} ms, on {held} of its samples")
    last = rows[-1]
    assert float(last["v_front"]) == 0.0 and float(last["v_back"]) == 0.0 and last["armed"] == "0"
