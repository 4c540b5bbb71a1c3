"""SocketCAN for real: heli-rig and heli-hil as two processes on vcan0, candump as an independent observer.

Runs where a vcan0 exists: inside the guest kernel that ``scripts/socketcan-guest`` boots (the machines
this project is built on have no CAN in their own kernel), or on a user's Linux machine after
``modprobe vcan; ip link add dev vcan0 type vcan; ip link set up vcan0``.  Elsewhere every test here is
skipped with that reason.

What is checked is correctness of the SocketCAN path, never timing (the guest is software-emulated):
- a 10 s flight at 500 Hz: every tick accounted for, the references reached, and the three views of
  the bus agree -- what candump captured (decoded with the project's DBC by cantools), what the host
  logged and counted, what the rig counted: no frame lost unnoticed;
- python-can's own ``can.logger`` records a rig session and ``can.player`` replays it: the replayed
  Encoders frames decode to what was recorded, in order.
"""
from __future__ import annotations

import json
import signal
import socket
import sys
import time

import pytest

from drivers import protocol as P
from drivers.transport import open_transport
from tests._procs import Child
from tests._runs import summary, telemetry, write_config
from tests._socketcan import BUS, CHANNEL, Candump, load_dbc, read_log, vcan_present

pytestmark = [
    pytest.mark.socketcan,
    pytest.mark.skipif(not vcan_present(), reason="needs a real SocketCAN vcan0: run scripts/socketcan-guest"),
]

DURATION = 10.0
RATE = 500.0
# Python starts slowly in a software-emulated guest (numpy, scipy: 10-20 s): generous waits, never asserted.
START_TIMEOUT = 180.0


def _rig(tmp_path) -> Child:
    rig = Child([sys.executable, "-m", "firmware_sim", "--bus", BUS, "--log-dir", str(tmp_path / "rig")])
    rig.wait_for_line("heli-rig: ready", timeout=START_TIMEOUT)
    return rig


def _stop_rig(rig: Child) -> dict:
    code = rig.terminate(timeout=60)
    assert code == 0, f"heli-rig exited {code} on SIGTERM: {rig.stderr_text()[-2000:]}"
    return rig


def _rig_summary(tmp_path) -> dict:
    return json.loads((tmp_path / "rig" / "rig_summary.json").read_text())


@pytest.mark.timeout(900)
def test_flight_500hz_candump_agrees_with_host_and_rig(tmp_path):
    # The rig watchdog and the host's stale-encoder limit stay at their defaults but for stale_ticks:
    # as in test_runtime_realtime, this test is about accounting, and a loaded machine (here an
    # emulated one) may hold the rig off the CPU for tens of ms.
    cfg = write_config(tmp_path, duration=DURATION,
                       extra='[safety]\nstale_ticks = 100\n\n[bus]\ncan_log = "log"\n')
    dump = Candump(tmp_path / "candump.log")
    rig = None
    try:
        dump.start(timeout=60)
        rig = _rig(tmp_path)
        host = Child([sys.executable, "-m", "heli_hil", "run", str(cfg), "--bus", BUS, "--duration", str(DURATION),
                      "--rate", str(RATE), "--log-dir", str(tmp_path / "host")])
        host_code = host.wait(timeout=START_TIMEOUT + 10 * DURATION)
        assert host_code == 0, f"heli-hil exited {host_code}: {host.stderr_text()[-3000:]}"
        _stop_rig(rig)
        rig = None
        cap = dump.stop(timeout=60)
    finally:
        if rig is not None:
            rig.terminate()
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
    assert tm["ticks"] + tm["missed"] == tm["expected"]           # no tick unaccounted for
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
    assert not [ln for ln in cap.other_lines if "DROP" in ln.upper()], cap.other_lines   # candump -d
    frames = cap.between_markers()
    assert frames, "candump captured no frame between its markers"
    assert {f.channel for f in frames} == {CHANNEL}
    assert {f.frame_id for f in frames} <= set(P.FRAME_LENGTHS), "a frame not of the protocol on the bus"
    ts = [f.t for f in frames]
    assert ts == sorted(ts), "candump's kernel timestamps went backwards"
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
    seqs = [m["seq"] for m in motor]
    assert all((b - a) & 0xFFFF == 1 for a, b in zip(seqs, seqs[1:])), "a MotorCommand seq gap on the wire"

    # Counted on both sides and seen on the wire: the same.
    fr = s["frames"]
    assert fr["tx"] == len(host_frames) == rc["rx"], (fr["tx"], len(host_frames), rc["rx"])
    assert rc["rejected"] == 0 and rc["foreign"] == 0 and rc["replayed"] == 0
    assert rc["applied"] + rc["ignored_disarmed"] == len(motor)
    assert rc["heartbeats"] == sum(1 for f in host_frames if f.frame_id == P.HOST_HEARTBEAT)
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
    rig = _rig(tmp_path)
    try:
        logger = Child([sys.executable, "-m", "can.logger", "-i", "socketcan", "-c", CHANNEL, "-f", str(log)])
        try:
            logger.wait_for_line("Can Logger (Started", timeout=START_TIMEOUT)
            time.sleep(2.0)   # the length of the recording, not a timing check
        finally:
            logger.send_signal(signal.SIGINT)     # can.logger stops (and flushes its file) on Ctrl-C
            code = logger.wait(timeout=60)
            logger.terminate()
        assert code == 0, f"can.logger exited {code}: {logger.stderr_text()[-2000:]}"
    finally:
        _stop_rig(rig)

    recorded = read_log(log).frames
    assert {f.channel for f in recorded} == {CHANNEL}
    assert {f.frame_id for f in recorded} <= P.RIG_TO_HOST, "not only the rig's frames in the recording"
    rec_ts = [f.t for f in recorded]
    assert rec_ts == sorted(rec_ts)    # python-can's socketcan timestamps (kernel SO_TIMESTAMPNS) in order
    rec_enc = [P.decode_encoders(f.data) for f in recorded if f.frame_id == P.ENCODERS]
    # 2 s of a 1 kHz rig is about 2,000 samples; in an emulated guest fewer: a few dozen at the least.
    assert len(rec_enc) >= 50, len(rec_enc)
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
