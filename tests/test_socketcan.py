"""SocketCAN for real: heli-rig and heli-hil as two processes on vcan0, candump as an independent observer.

Runs where a vcan0 exists: inside the guest kernel that ``scripts/socketcan-guest`` boots (the machines
this project is built on have no CAN in their own kernel), or on a user's Linux machine after
``modprobe vcan; ip link add dev vcan0 type vcan; ip link set up vcan0``.  Elsewhere every test here is
skipped with that reason.

What is checked is correctness of the SocketCAN path, never timing (the guest is software-emulated):
- a 10 s flight (at 100 Hz in the guest: see RATE): every tick accounted for, the references reached, and the three views of
  the bus agree -- what candump captured (decoded with the project's DBC by cantools), what the host
  logged and counted, what the rig counted: no frame lost unnoticed;
- python-can's own ``can.logger`` records a rig session and ``can.player`` replays it: the replayed
  Encoders frames decode to what was recorded, in order;
- a rogue node on vcan0 (can-utils' ``cansend``, issue 10): the host stops on it (second_sender) before
  sending more than the one command of the tick it was in, the rig holds the rogue's voltage no longer
  than the host's next frame takes, and ends at 0 V, disarmed.
"""
from __future__ import annotations

import csv
import json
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
from tests._runs import RIGS, summary, telemetry, write_config
from tests._socketcan import (BUS, CHANNEL, Candump, backlog_drops, load_dbc, read_log, vcan_present,
                              wait_for_frame_in)

pytestmark = [
    pytest.mark.socketcan,
    pytest.mark.skipif(not vcan_present(), reason="needs a real SocketCAN vcan0: run scripts/socketcan-guest"),
]

DURATION = 10.0
# The host flies at 100 Hz here, not the 500 Hz of the issue: in the emulated guest a 500 Hz tick costs
# 1.2 ms of its 2 ms (median), the guest's vCPUs are held off for up to 0.2 s on a shared machine, and
# measured 500 Hz flights lost two ticks of three and faulted on rate estimates taken across the lost
# periods (see below).  At 100 Hz the same checks hold; 500 Hz against a rig in another process is
# test_runtime_realtime's (pty, CAN hub), on the real machine.
RATE = 100.0
# Python starts slowly in a software-emulated guest (numpy, scipy: 10-20 s): generous waits, never asserted.
START_TIMEOUT = 180.0


# The guest is software-emulated, about 26x slower than the machine (a CPU-bound Python loop: 0.20 s
# here, 5.2 s in the guest; its two vCPUs do run in parallel), so a 500 Hz host tick costs most of its
# 2 ms period there and ticks are lost (counted, never asserted on).  So that these tests are about
# the bus and the accounting, not about the emulation:
# - the rig samples at 200 Hz instead of its 1 kHz default (at 500 Hz it fell behind 382 times in
#   5,611 samples in the guest and then stalled for seconds); the host's rate filter wants a new
#   sample every tick, which 200 Hz still gives a 100 Hz host;
# - the host is started first and the rig only once the host is polling the bus: a host that opens
#   the bus while the rig publishes finds a backlog it drains no faster than frames arrive (measured:
#   stuck in its first drain for 10 s), which no real machine sees;
# - the rig's watchdog waits 1 s (50 ms by default; how it trips is test_runtime_safety's business);
#   the host waits up to 120 s for the rig to start and arm, calls the encoders stale after 100 ticks
#   (1 s), and its rate guards are widened: its rate filter takes one sample a tick, so a tick that
#   comes after lost periods sees several periods' motion as one period's and over-estimates the rate
#   by that factor (measured: 152 deg/s "seen" at an actual 35).
RIG_FIRMWARE = "\n[firmware]\nsample_rate_hz = 200.0\nwatchdog_ms = 1000.0\n"
HOST_EXTRA = ('[safety]\nstale_ticks = 100\narm_timeout_s = 120.0\nelevation_rate_limit_deg_s = 1000.0\n'
              'pitch_rate_limit_deg_s = 2000.0\ntravel_rate_limit_deg_s = 2000.0\n\n[bus]\ncan_log = "log"\n')


def _rig(tmp_path, wait: bool = True) -> Child:
    cfg = tmp_path / "rig.toml"
    cfg.write_text((RIGS / "quanser.toml").read_text() + RIG_FIRMWARE)
    rig = Child([sys.executable, "-m", "firmware_sim", "--config", str(cfg), "--bus", BUS,
                 "--log-dir", str(tmp_path / "rig")])
    if wait:
        rig.wait_for_line("heli-rig: ready", timeout=START_TIMEOUT)
    return rig


def _stop_rig(rig: Child) -> dict:
    code = rig.terminate(timeout=60)
    assert code == 0, f"heli-rig exited {code} on SIGTERM: {rig.stderr_text()[-2000:]}"
    return rig


def _rig_summary(tmp_path) -> dict:
    return json.loads((tmp_path / "rig" / "rig_summary.json").read_text())


@pytest.mark.timeout(900)
def test_flight_candump_agrees_with_host_and_rig(tmp_path):
    cfg = write_config(tmp_path, duration=DURATION, extra=HOST_EXTRA)
    drops0 = backlog_drops()
    dump = Candump(tmp_path / "candump.log")
    rig = host = None
    try:
        dump.start(timeout=60)
        host = Child([sys.executable, "-m", "heli_hil", "run", str(cfg), "--bus", BUS, "--duration", str(DURATION),
                      "--rate", str(RATE), "--log-dir", str(tmp_path / "host")])
        # the host is polling the bus once its first heartbeat is on it (it sends them while arming)
        wait_for_frame_in(dump.path, P.HOST_HEARTBEAT, START_TIMEOUT, dump.proc, resend=False)
        rig = _rig(tmp_path, wait=False)
        host_code = host.wait(timeout=2 * START_TIMEOUT + 20 * DURATION)
        assert host_code == 0, f"heli-hil exited {host_code}: {host.stderr_text()[-3000:]}"
        _stop_rig(rig)
        rig = None
        cap = dump.stop(timeout=60)
    finally:
        for child in (host, rig):
            if child is not None:
                child.terminate()
        dump.close()

    s = summary(tmp_path / "host")
    rs = _rig_summary(tmp_path)
    rc, rtr = rs["counters"], rs["transport"]
    rows = telemetry(tmp_path / "host")

    # -- the flight: every tick accounted for, the references reached --------------------------
    tm = s["timing"]
    assert s["exit_reason"] == "duration" and s["faults"] == [], (s["exit_reason"], s["faults"])
    assert s["bus"] == BUS and tm["clock"] == "realtime"
    assert tm["expected"] == round(DURATION * RATE)
    # (every tick accounted for: by candump below -- one MotorCommand on the wire a tick flown, and the
    # first and last of them as many periods apart as the host says it flew and skipped)
    assert tm["ticks"] > 0                                         # it flew (how well it kept time: not here)
    assert len(rows) == tm["ticks"]                                # one telemetry row per tick flown
    last = rows[-1]
    # The short scenario steps elevation to 0.2 rad and pitch to 0.1 rad at t = 1 s; 9 s later both are
    # held (the closed-loop suite holds them within 2 %): 5 % of the step here, 0.01 rad on both axes.
    assert last["ref_elevation"] == pytest.approx(0.2) and last["ref_pitch"] == pytest.approx(0.1, abs=1e-3)
    assert abs(last["elevation"] - 0.2) <= 0.01, last
    assert abs(last["pitch"] - last["ref_pitch"]) <= 0.01, last
    assert rs["armed"] is False and rs["fault"] == "none" and rc["watchdog_trips"] == 0 and rc["arms"] == 1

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
    t_motor = [f.t for f in frames if f.frame_id == P.MOTOR_COMMAND]
    span = (t_motor[-2] - t_motor[0]) * RATE          # periods from the first flight command to the last
    assert tm["ticks"] - 2 <= span <= tm["ticks"] + tm["missed"] + 0.5, (span, tm["ticks"], tm["missed"])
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


@pytest.mark.timeout(600)
def test_can_logger_records_a_rig_session_and_can_player_replays_it(tmp_path):
    """python-can's own tools on the real bus: record the rig (no host: it publishes anyway), replay it."""
    log = tmp_path / "rig.log"
    drops0 = backlog_drops()
    rig = _rig(tmp_path)
    try:
        logger = Child([sys.executable, "-m", "can.logger", "-i", "socketcan", "-c", CHANNEL, "-f", str(log)])
        try:
            logger.wait_for_line("Can Logger (Started", timeout=START_TIMEOUT)
            # It prints that before it opens its writer, which takes seconds in the guest: record 2 s
            # (the length of the recording, not a timing check) once the file is being written.
            deadline = time.monotonic() + START_TIMEOUT
            while not (log.exists() and log.stat().st_size > 0) and time.monotonic() < deadline:
                assert logger.proc.poll() is None, f"can.logger exited: {logger.stderr_text()[-2000:]}"
                time.sleep(0.2)
            time.sleep(2.0)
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
    # 2 s of a 200 Hz rig is about 400 samples; in an emulated guest maybe fewer: a few dozen at the least.
    assert len(rec_enc) >= 30, len(rec_enc)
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


@pytest.mark.timeout(900)
def test_a_rogue_cansend_on_vcan0_stops_the_host_and_never_flies_the_rig(tmp_path):
    """Issue 10's attack with can-utils: while the host flies, ``cansend`` puts one MotorCommand on vcan0
    with the host's latest sequence number + 1 and about 18 V both motors.  The host sees a frame it did not
    send and stops (second_sender): on the wire, after the rogue frame, at most the one command of the tick
    it was in, then the safe stop's 0 V.  The rig applies the rogue's voltage at most until the host's next
    frame (same sequence, another payload: second_sender latched) or its safe stop, and ends at 0 V."""
    cansend = shutil.which("cansend")
    assert cansend, "cansend not found: apt-get install can-utils (scripts/socketcan-guest does)"
    cfg = write_config(tmp_path, duration=120.0, extra=HOST_EXTRA)
    dump = Candump(tmp_path / "candump.log")
    rig = host = None
    try:
        dump.start(timeout=60)
        host = Child([sys.executable, "-m", "heli_hil", "run", str(cfg), "--bus", BUS, "--rate", str(RATE),
                      "--log-dir", str(tmp_path / "host")])
        wait_for_frame_in(dump.path, P.HOST_HEARTBEAT, START_TIMEOUT, dump.proc, resend=False)
        rig = _rig(tmp_path, wait=False)
        wait_for_frame_in(dump.path, P.MOTOR_COMMAND, 2 * START_TIMEOUT, dump.proc, resend=False)   # flying
        time.sleep(2.0)
        with open_transport(BUS) as listener:
            end = time.monotonic() + 60.0
            while (f := listener.recv(0.5)) is None or f[0] != P.MOTOR_COMMAND:
                assert time.monotonic() < end and host.proc.poll() is None, host.stderr_text()[-2000:]
        _, _, seq, ref = P.decode_motor_command(f[1])
        payload = P.encode_motor_command(*ROGUE_V, (seq + 1) & 0xFFFF, ref)
        subprocess.run([cansend, CHANNEL, f"{P.MOTOR_COMMAND:03X}#{payload.hex().upper()}"], check=True,
                       timeout=120)
        assert host.wait(timeout=2 * START_TIMEOUT) == 1, host.stderr_text()[-3000:]
        _stop_rig(rig)
        rig = None
        cap = dump.stop(timeout=60)
    finally:
        for child in (host, rig):
            if child is not None:
                child.terminate()
        dump.close()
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
    rig_hz = 200.0                            # RIG_FIRMWARE's sample rate
    assert held <= int(rig_hz / RATE), held   # at most until the host's next frame, a host period
    print(f"rogue frame on vcan0: host stopped after {len(after)} more flight commands; "
          f"rig samples at the rogue's voltage {held}")
    last = rows[-1]
    assert float(last["v_front"]) == 0.0 and float(last["v_back"]) == 0.0 and last["armed"] == "0"
