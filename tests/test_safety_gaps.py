"""Safety paths no test took before (issue 10, "the suite's own gaps"), on the embedded rig in lockstep.

Each is a real flight through the runner (exit code, the fault in summary.json) with the fault put
into the rig, its transport or the controller, and each checks the embedded rig's own log: 0 V and
disarmed at its last sample.  The same paths against a rig in another process, with real signals,
are tests/test_fault_suite.py's.
"""
from __future__ import annotations

import errno
import json
import math
import os

import pytest

from drivers import protocol as P
from drivers.transport import TransportError, TransportStats
from firmware_sim.firmware import RigFirmware
from firmware_sim.injection import Injection
from heli_plant.models import make_plant
from heli_plant.params import RigParams
from firmware_sim.rig_config import FirmwareConfig
from heli_hil import runner
from heli_hil.cli import main
from heli_hil.config import load_config
from heli_hil.rig_link import RigLink
from tests._runs import RIGS, SCENARIOS, rig_log, summary, telemetry, write_config
from tests.test_one_sender import _FlightClock, _patch_sim
from tests.test_runtime_safety import (NanAfter, _assert_rig_left_safe, _assert_safe_stop,
                                       _fly_with_controller_double)

#: every test here runs on both firmware cores, the Python and the C one (tests/conftest.py)
pytestmark = pytest.mark.usefixtures("firmware_core")


def _run(tmp_path, extra: str = "", rig=None, duration: float = 6.0, **kw) -> int:
    cfg = load_config(write_config(tmp_path, extra=extra, duration=duration, **({"rig": rig} if rig else {})),
                      log_dir=str(tmp_path / "l"), **kw)
    return runner.run(cfg)


def _rig_file(tmp_path, text: str):
    p = tmp_path / "rig.toml"
    p.write_text((RIGS / "quanser.toml").read_text() + "\n" + text)
    return p


# --- the supervisor's limits ---------------------------------------------------------------------

class ClimbAfter(NanAfter):
    """From tick ``n`` on, both motors 3 V above hover whatever the beam does: a slow climb to the top."""

    def update(self, *a):
        self.k += 1
        vf, vb = self.inner.update(*a)
        v = self.lin.v_op + 3.0
        return (v, v) if self.k >= self.n else (vf, vb)


class PitchAfter(NanAfter):
    """From tick ``n`` on, front motor 3 V over the back: the beam pitches over, gently."""

    def update(self, *a):
        self.k += 1
        vf, vb = self.inner.update(*a)
        v = self.lin.v_op
        return (v + 1.5, v - 1.5) if self.k >= self.n else (vf, vb)


def test_elevation_soft_limit_trips_before_the_top_stop(tmp_path, monkeypatch):
    _fly_with_controller_double(monkeypatch, ClimbAfter, 1500)
    assert _run(tmp_path, duration=20.0) == 1
    s = _assert_safe_stop(tmp_path / "l", "elevation_limit")
    assert "outside [-29.5, 34.0]" in s["faults"][0]["detail"]
    rows = rig_log(tmp_path / "l")
    assert max(r["elevation"] for r in rows) < math.radians(36.0 - 0.5)   # never reached the rig's stop zone
    assert not any(int(r["flags"]) & P.FLAG_ELEVATION_LIMIT and r["elevation"] > 0 for r in rows)
    _assert_rig_left_safe(tmp_path / "l")


def test_pitch_rate_limit_trips(tmp_path, monkeypatch):
    _fly_with_controller_double(monkeypatch, PitchAfter, 1500)
    assert _run(tmp_path, extra="[safety]\npitch_rate_limit_deg_s = 20.0\n") == 1
    s = _assert_safe_stop(tmp_path / "l", "pitch_rate_limit")
    assert "beyond +-20" in s["faults"][0]["detail"] and s["faults"][0]["t"] > 3.0
    _assert_rig_left_safe(tmp_path / "l")


def test_travel_rate_limit_trips(tmp_path):
    """The short scenario holds 0.1 rad of pitch from t = 1 s: the beam starts turning on travel."""
    assert _run(tmp_path, extra="[safety]\ntravel_rate_limit_deg_s = 3.0\n") == 1
    s = _assert_safe_stop(tmp_path / "l", "travel_rate_limit")
    assert "beyond +-3" in s["faults"][0]["detail"] and s["faults"][0]["t"] > 1.0
    rows = telemetry(tmp_path / "l")
    assert abs(math.degrees(rows[-1]["travel_rate"])) > 2.0       # it was turning when it stopped
    _assert_rig_left_safe(tmp_path / "l")


# --- the rig's own faults: FAULT_BAD_COMMAND, FAULT_ENCODER, FAULT_OVERCURRENT ---------------------

def _fw(**kw) -> RigFirmware:
    return RigFirmware(make_plant(RigParams(model="full")), FirmwareConfig(**kw.pop("fw", {})), **kw)


def test_firmware_latches_a_command_computed_from_a_sample_it_never_published():
    fw = _fw()
    fw.receive(P.ENABLE, P.encode_enable(P.CMD_ARM, 1), 0.010)
    fw.receive(P.MOTOR_COMMAND, P.encode_motor_command(5.0, 5.0, 1, 8), 0.011)      # sample 8: published
    assert fw.voltages == (5.0, 5.0) and fw.armed
    fw.receive(P.MOTOR_COMMAND, P.encode_motor_command(6.0, 6.0, 2, 500), 0.012)    # sample 500: not yet
    assert fw.voltages == (0.0, 0.0) and not fw.armed and fw.fault == P.FAULT_BAD_COMMAND
    fw.receive(P.ENABLE, P.encode_enable(P.CMD_ARM, 2), 0.013)
    assert not fw.armed and fw.counters.arm_refused == 1                              # latched
    fw.receive(P.ENABLE, P.encode_enable(P.CMD_RESET, 3), 0.014)
    fw.receive(P.ENABLE, P.encode_enable(P.CMD_ARM, 4), 0.015)
    assert fw.armed and fw.fault == P.FAULT_NONE and fw.counters.bad_commands == 1


def test_firmware_latches_an_encoder_that_jumps_not_one_that_moves():
    inj = Injection.from_tables([], [{"kind": "encoder_bias", "axis": "pitch", "bias_deg": 5.0, "start": 0.5}], "t")
    fw = _fw(injection=inj)
    fw.receive(P.ENABLE, P.encode_enable(P.CMD_ARM, 1), 0.010)
    for k in range(2, 520):                                  # 13 V on the front motor: the beam pitches over
        fw.receive(P.MOTOR_COMMAND, P.encode_motor_command(13.0, 0.0, k, 0), k * 0.001)
        if k == 499:
            assert fw.armed and fw.fault == P.FAULT_NONE     # fast, but nothing like 3000 deg/s
    assert fw.fault == P.FAULT_ENCODER and not fw.armed and fw.voltages == (0.0, 0.0)
    assert fw.counters.encoder_faults == 1 and fw.counters.applied == 498


def test_firmware_latches_overcurrent_on_a_stalled_rotor():
    inj = Injection.from_tables([], [{"kind": "rotor_stall", "rotor": "back", "start": 0.2}], "t")
    fw = _fw(injection=inj)
    fw.receive(P.ENABLE, P.encode_enable(P.CMD_ARM, 1), 0.010)
    for k in range(2, 500):      # 12 V both: 6 A into a stalled 2 ohm winding, over the 5 A limit
        fw.receive(P.MOTOR_COMMAND, P.encode_motor_command(12.0, 12.0, k, 0), k * 0.001)
        if not fw.armed:
            break
    assert fw.fault == P.FAULT_OVERCURRENT and fw.counters.overcurrents == 1
    # the stall began at 0.2 s; over the limit from the sample after, for the configured 20 ms
    assert 0.2 + 0.020 <= fw.now <= 0.2 + 0.020 + 0.003, fw.now
    assert fw.plant.thrust_back == 0.0 and fw.voltages == (0.0, 0.0)


@pytest.mark.parametrize("how,code", [("bad_command", "bad_command"), ("encoder", "encoder"),
                                      ("overcurrent", "overcurrent")])
def test_a_fault_the_rig_latches_stops_the_host_as_rig_fault(tmp_path, monkeypatch, how, code):
    rig = None
    if how == "encoder":
        rig = _rig_file(tmp_path, '[[faults]]\nkind = "encoder_bias"\naxis = "travel"\nbias_deg = 10.0\nstart = 2.0\n')
    elif how == "overcurrent":
        rig = _rig_file(tmp_path, '[[faults]]\nkind = "rotor_stall"\nrotor = "front"\nstart = 2.0\n')
    else:
        def wrap(sim, _clock):      # from t = 2 s the host's commands name a sample 5000 ahead of theirs
            fc, real_send = _FlightClock(sim), sim.send

            def send(fid, payload):
                t = fc.seen(fid)
                if fid == P.MOTOR_COMMAND and t is not None and t >= 2.0:
                    vf, vb, seq, ref = P.decode_motor_command(payload)
                    payload = P.encode_motor_command(vf, vb, seq, (ref + 5000) & 0xFFFF)
                real_send(fid, payload)
            sim.send = send
        _patch_sim(monkeypatch, wrap)
    assert _run(tmp_path, rig=rig) == 1
    s = _assert_safe_stop(tmp_path / "l", "rig_fault")
    # (the rig file's faults run on the rig's clock, which starts with the host's arming: ~10 ms early)
    assert f"fault {code}" in s["faults"][0]["detail"] and 1.95 <= s["faults"][0]["t"] < 2.2
    rs = json.loads((tmp_path / "l" / "rig_summary.json").read_text())
    assert rs["latched_fault"] == code
    _assert_rig_left_safe(tmp_path / "l")


def test_a_latched_rig_fault_is_named_while_arming_not_a_timeout(tmp_path, monkeypatch):
    _patch_sim(monkeypatch, lambda sim, _c: setattr(sim.firmware, "latched_fault", P.FAULT_OVERCURRENT))
    assert _run(tmp_path) == 1
    s = _assert_safe_stop(tmp_path / "l", "rig_fault")
    assert s["faults"][0]["phase"] == "arming" and "overcurrent latched" in s["faults"][0]["detail"]
    assert s["timing"]["ticks"] == 0
    _assert_rig_left_safe(tmp_path / "l")


def test_the_embedded_plant_diverging_is_a_named_safe_stop(tmp_path, monkeypatch):
    """The plant model's state going non-finite at t = 2 s (a simulator fault): rig_plant, not 'internal'."""
    def wrap(sim, _clock):
        # the state set before the rig runs the samples due: on either sample path (firmware_sim.c_rig
        # steps the plant in C, past any Python wrapper of plant.step)
        fw = sim.firmware
        real_advance = fw.advance

        def advance(now):
            if fw.plant.t >= 2.0:
                fw.plant.state[4] = math.inf
            return real_advance(now)
        fw.advance = advance
    _patch_sim(monkeypatch, wrap)
    assert _run(tmp_path) == 1
    s = _assert_safe_stop(tmp_path / "l", "rig_plant")
    assert "not finite" in s["faults"][0]["detail"]
    _assert_rig_left_safe(tmp_path / "l")


def test_a_loop_that_diverges_is_stopped_off_the_stops(tmp_path):
    """A wrong pitch sign in the calibration: the pitch loop feeds back positively and runs away."""
    assert _run(tmp_path, extra="[calibration]\npitch_sign = -1\n") == 1
    s = summary(tmp_path / "l")
    assert [f["kind"] for f in s["faults"]] in (["pitch_limit"], ["pitch_rate_limit"])
    assert max(abs(r["pitch"]) for r in rig_log(tmp_path / "l")) < math.radians(32.0 - 0.5)
    _assert_rig_left_safe(tmp_path / "l")


# --- arming ------------------------------------------------------------------------------------------

def test_arming_a_rig_whose_estop_is_latched_is_refused_by_name(tmp_path, monkeypatch):
    _patch_sim(monkeypatch, lambda sim, _c: setattr(sim.firmware, "estop_latched", True))
    assert _run(tmp_path) == 1
    s = _assert_safe_stop(tmp_path / "l", "rig_estop")
    assert s["faults"][0]["phase"] == "arming" and "reset it on the rig" in s["faults"][0]["detail"]
    assert s["timing"]["ticks"] == 0
    rx = (tmp_path / "l" / "rig_rx.csv").read_text()
    assert ",reset," not in rx and ",armed," not in rx       # a latched e-stop is a person's to reset
    _assert_rig_left_safe(tmp_path / "l")


def test_a_trip_left_by_an_earlier_host_is_reset_once_then_flown(tmp_path, monkeypatch):
    _patch_sim(monkeypatch, lambda sim, _c: setattr(sim.firmware, "watchdog_tripped", True))
    assert _run(tmp_path, duration=2.0) == 0
    rs = json.loads((tmp_path / "l" / "rig_summary.json").read_text())
    assert rs["counters"]["resets"] == 1 and rs["counters"]["arms"] == 1 and rs["counters"]["watchdog_trips"] == 0
    assert summary(tmp_path / "l")["exit_reason"] == "duration"
    _assert_rig_left_safe(tmp_path / "l")


def test_a_watchdog_trip_while_arming_is_named(tmp_path, monkeypatch):
    """Every RigStatus that says 'armed' is lost: the host keeps waiting, sends no command, and the rig's
    watchdog trips 50 ms after the arm; the host says so (not an arming timeout)."""
    def wrap(sim, _clock):
        fw, real = sim.firmware, sim.firmware.advance

        def advance(now):
            return [f for f in real(now) if f[0] != P.RIG_STATUS or not P.decode_rig_status(f[1])[0] & P.FLAG_ARMED]
        fw.advance = advance
    _patch_sim(monkeypatch, wrap)
    assert _run(tmp_path) == 1
    s = _assert_safe_stop(tmp_path / "l", "rig_watchdog")
    assert s["faults"][0]["phase"] == "arming" and "while arming" in s["faults"][0]["detail"]
    rs = json.loads((tmp_path / "l" / "rig_summary.json").read_text())
    assert rs["counters"]["watchdog_trips"] == 1 and rs["counters"]["applied"] == 0
    _assert_rig_left_safe(tmp_path / "l")


@pytest.mark.parametrize("keep,says", [(5, "only 2 encoder frames within 0.5 s"),   # in 2 ticks: 3, then 2
                                       (None, "the rig never reported armed within 0.5 s")])
def test_arming_timeout_says_what_was_missing(tmp_path, monkeypatch, keep, says):
    """Encoders frames arrive in two ticks only (three are needed before arming); or every Enable is lost."""
    def wrap(sim, _clock):
        fw, real_adv, real_send = sim.firmware, sim.firmware.advance, sim.send
        n = {"enc": 0}

        def advance(now):
            out = []
            for f in real_adv(now):
                if f[0] == P.ENCODERS:
                    n["enc"] += 1
                    if keep is not None and n["enc"] > keep:
                        continue
                out.append(f)
            return out

        def send(fid, payload):
            if keep is None and fid == P.ENABLE:
                return
            real_send(fid, payload)
        fw.advance, sim.send = advance, send
    _patch_sim(monkeypatch, wrap)
    assert _run(tmp_path, extra="[safety]\narm_timeout_s = 0.5\n") == 1
    s = _assert_safe_stop(tmp_path / "l", "arming_timeout")
    assert says in s["faults"][0]["detail"] and s["timing"]["ticks"] == 0
    _assert_rig_left_safe(tmp_path / "l")


# --- the safe stop's two other outcomes ---------------------------------------------------------------

def test_a_safe_stop_with_no_confirmation_returns_false_and_the_rig_still_stops(tmp_path, monkeypatch):
    """A NaN at t = 1 s; from then on no RigStatus reaches the host: it disarms, hears nothing (False)."""
    def wrap(sim, _clock):
        fw, real = sim.firmware, sim.firmware.advance
        fc, real_send = _FlightClock(sim), sim.send

        def send(fid, payload):
            fc.seen(fid)
            real_send(fid, payload)

        def advance(now):
            out = real(now)
            return [f for f in out if f[0] != P.RIG_STATUS] if fc.t0 is not None and now - fc.t0 >= 1.0 else out
        fw.advance, sim.send = advance, send
    _patch_sim(monkeypatch, wrap)
    _fly_with_controller_double(monkeypatch, NanAfter, 500)
    assert _run(tmp_path) == 1
    s = _assert_safe_stop(tmp_path / "l", "nonfinite_command")
    assert s["rig_confirmed_disarmed"] is False
    _assert_rig_left_safe(tmp_path / "l")     # the disarm reached the rig; only its word did not come back


def test_a_safe_stop_with_no_link_returns_none(tmp_path, monkeypatch, capsys):
    """The link fails at t = 1 s (every send raises): a transport fault, and the safe stop cannot reach the
    rig (None).  (In lockstep the rig's time ends with the run, and closing the embedded rig stops its
    motors; the rig's watchdog doing it on its own: test_fault_suite's pty closed under the host.)"""
    def wrap(sim, _clock):
        fc, real_send = _FlightClock(sim), sim.send

        def send(fid, payload):
            t = fc.seen(fid)
            if t is not None and t >= 1.0:
                raise TransportError("sim: write failed: the cable is out")
            real_send(fid, payload)
        sim.send = send
    _patch_sim(monkeypatch, wrap)
    assert _run(tmp_path) == 1
    s = _assert_safe_stop(tmp_path / "l", "transport")
    assert "cable is out" in s["faults"][0]["detail"] and s["rig_confirmed_disarmed"] is None
    assert "safe stop could not reach the rig" in capsys.readouterr().err
    rs = json.loads((tmp_path / "l" / "rig_summary.json").read_text())
    assert rs["counters"]["disarms"] == 1     # the embedded rig's close() (the sim's end), not the host's
    assert rs["armed"] is False and rs["voltages"] == [0.0, 0.0]
    assert ",Enable,disarmed," not in (tmp_path / "l" / "rig_rx.csv").read_text()   # no disarm got through


def test_a_full_disk_is_a_log_io_fault_and_the_summary_goes_elsewhere(tmp_path, monkeypatch, capsys):
    """Anywhere (no root needed; the real file system filling up: test_fault_suite): the telemetry's
    flush fails with ENOSPC at t = 1 s, and so does summary.json: log_io, exit 1, the summary in the
    temp directory, named on stderr."""
    from heli_hil import telemetry as tel
    real_flush = tel.CsvLog._write
    state = {"n": 0}

    def write(self, values):
        state["n"] += 1
        if state["n"] > 1200:
            raise OSError(errno.ENOSPC, "No space left on device")
        real_flush(self, values)
    monkeypatch.setattr(tel.CsvLog, "_write", write)
    real_write_text = type(tmp_path).write_text

    def write_text(self, *a, **kw):
        if self.name.startswith("summary.json") and self.parent == tmp_path / "l":
            real_write_text(self, "{")       # what a full disk leaves: the file begun, cut
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_write_text(self, *a, **kw)
    monkeypatch.setattr(type(tmp_path), "write_text", write_text)
    monkeypatch.setenv("TMPDIR", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    import tempfile
    monkeypatch.setattr(tempfile, "tempdir", None)
    cfg = write_config(tmp_path)
    (tmp_path / "l").mkdir()
    (tmp_path / "l" / "summary.json").write_bytes(b"{}")   # an earlier run's, which must not stand for this one
    assert main(["run", str(cfg), "--log-dir", str(tmp_path / "l")]) == 1
    out, err = capsys.readouterr()
    assert "written to" in err and "instead" in err
    assert not (tmp_path / "l" / "summary.json").exists() and not (tmp_path / "l" / "summary.json.tmp").exists()
    assert "fault: log_io" in out.splitlines()[0]          # the summary printed all the same
    alt = list((tmp_path / "tmp").glob("heli-hil-summary-l-*.json"))
    assert len(alt) == 1
    s = json.loads(alt[0].read_text())
    assert [f["kind"] for f in s["faults"]] == ["log_io"] and "No space left" in s["faults"][0]["detail"]
    assert s["rig_confirmed_disarmed"] is True
    _assert_rig_left_safe(tmp_path / "l")


def test_the_embedded_rigs_summary_sent_elsewhere_is_said(tmp_path, monkeypatch, capsys):
    """The embedded rig's rig_summary.json refused by its log directory (its temporary file a link to
    /dev/full: the kernel's ENOSPC, no root): it goes to the temp directory, and heli-hil run says where."""
    log = tmp_path / "l"
    log.mkdir()
    os.symlink("/dev/full", log / "rig_summary.json.tmp")
    monkeypatch.setenv("TMPDIR", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    import tempfile
    monkeypatch.setattr(tempfile, "tempdir", None)
    assert main(["run", str(write_config(tmp_path, duration=1.0)), "--log-dir", str(log)]) == 0
    out, err = capsys.readouterr()
    alt = list((tmp_path / "tmp").glob("heli-rig-summary-l-*.json"))
    assert len(alt) == 1 and not (log / "rig_summary.json").exists()
    assert (f"heli-hil: the embedded rig's rig_summary.json: cannot be written in {log}: written to {alt[0]} "
            f"instead") in err.splitlines()
    rs = json.loads(alt[0].read_text())
    assert rs["armed"] is False and rs["voltages"] == [0.0, 0.0]
    assert "rig_summary.json" not in next(ln for ln in out.splitlines() if ln.startswith("  logs: "))


# --- the host's rejection of stale or repeated encoder samples -----------------------------------------

class _Inbox:
    spec = "test"

    def __init__(self) -> None:
        self.inbox, self.stats = [], TransportStats()

    def send(self, fid, payload):
        pass

    def recv(self, timeout=0.0):
        return self.inbox.pop(0) if self.inbox else None


def test_the_link_never_takes_a_stale_or_repeated_sample():
    tr = _Inbox()
    link = RigLink(tr)
    enc = lambda k, e=0: (P.ENCODERS, P.encode_encoders(e, 0, 0, k & 0xFFFF), 1.0 + k)   # noqa: E731
    tr.inbox += [enc(10, 1), enc(11, 2)]
    link.poll()
    assert link.sample == 11 and link.counts[0] == 2 and link.sample_rx_time == 12.0 and link.new_sample
    tr.inbox += [enc(11, 99), enc(9, 98)]             # the same sample again (other counts), an older one
    link.poll()
    assert not link.new_sample and link.sample == 11 and link.counts[0] == 2 and link.stale_samples == 2
    tr.inbox += [enc(14, 3)]
    link.poll()
    assert link.sample == 14 and link.missed == 2 and link.encoder_frames == 3 and link.encoder_first == 10
    tr.inbox += [enc(14 + 0x8000, 5)]                 # half the counter away: not ahead
    link.poll()
    assert link.sample == 14 and link.stale_samples == 3


def test_a_rig_replaying_old_samples_is_stale_encoder(tmp_path, monkeypatch):
    """From t = 1.5 s the rig's Encoders frames are old ones replayed (the same counts and counters
    again): none is taken as new, and the stale limit trips 50 ms after the last fresh one."""
    def wrap(sim, _clock):
        fw, real = sim.firmware, sim.firmware.advance
        fc, real_send = _FlightClock(sim), sim.send
        old: list = []

        def send(fid, payload):
            fc.seen(fid)
            real_send(fid, payload)

        def advance(now):
            out = []
            for f in real(now):
                if f[0] == P.ENCODERS:
                    if fc.t0 is not None and now - fc.t0 >= 1.5:
                        f = old[len(out) % len(old)]
                    else:
                        old.append(f)
                        del old[:-20]
                out.append(f)
            return out
        fw.advance, sim.send = advance, send
    _patch_sim(monkeypatch, wrap)
    assert _run(tmp_path) == 1
    s = _assert_safe_stop(tmp_path / "l", "stale_encoder")
    assert 1.5 + 0.050 - 0.003 <= s["faults"][0]["t"] <= 1.5 + 0.050 + 0.005
    assert s["frames"]["stale_samples"] >= 40
    _assert_rig_left_safe(tmp_path / "l")


# --- link quality -------------------------------------------------------------------------------------

def test_link_quality_in_the_summary_and_a_warning_past_the_stated_share(tmp_path, monkeypatch, capsys):
    """One Encoders frame in ten lost on the way: lost_pct 10 in summary.json, and the warning."""
    def wrap(sim, _clock):
        fw, real = sim.firmware, sim.firmware.advance
        n = {"k": 0}

        def advance(now):
            out = []
            for f in real(now):
                if f[0] == P.ENCODERS:
                    n["k"] += 1
                    if n["k"] % 10 == 0:
                        continue
                out.append(f)
            return out
        fw.advance = advance
    _patch_sim(monkeypatch, wrap)
    cfg = write_config(tmp_path, duration=2.0)
    assert main(["run", str(cfg), "--log-dir", str(tmp_path / "l")]) == 0
    fr = summary(tmp_path / "l")["frames"]
    assert fr["lost_pct"] == pytest.approx(100.0 * fr["missed"] / fr["encoder_span"], abs=1e-3)
    assert 9.5 <= fr["lost_pct"] <= 10.5 and fr["missed"] >= 190
    assert fr["encoder_last"] - fr["encoder_first"] + 1 == fr["encoder_span"]
    err = capsys.readouterr().err
    assert f"warning: the link lost {fr['lost_pct']:.1f} % of the rig's encoder frames" in err
    assert f"more than {runner.LOSS_WARN_PCT:g} %" in err


def test_a_clean_flight_warns_of_nothing_and_the_status_line_shows_the_link(tmp_path, capsys):
    cfg = write_config(tmp_path, duration=2.0)
    cfg.write_text(cfg.read_text().replace('status_line = "off"', 'status_line = "on"'))
    assert main(["run", str(cfg), "--log-dir", str(tmp_path / "l")]) == 0
    err = capsys.readouterr().err
    assert "warning" not in err
    assert "lost  0.0 %  rej 0  txerr 0" in err
    assert summary(tmp_path / "l")["frames"]["lost_pct"] == 0.0


# --- disturbances off the sim bus ----------------------------------------------------------------------

def test_a_scenario_with_disturbances_is_refused_where_nothing_injects_them(tmp_path, capsys):
    cfg = write_config(tmp_path, scenario=str(SCENARIOS / "paper.toml"))
    assert main(["run", str(cfg), "--bus", "serial:/dev/null-no-such", "--log-dir", str(tmp_path / "l")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "2 disturbances" in err[0] and "heli-rig --scenario" in err[0]
    assert 'disturbances_on = "rig"' in err[0] and not (tmp_path / "l").exists()
    # acknowledged (the rig process injects them), or flown without: it goes on to the bus
    for how in ("rig", "none"):
        assert main(["run", str(cfg), "--bus", "serial:/dev/null-no-such", "--disturbances-on", how,
                     "--log-dir", str(tmp_path / how)]) == 1
        assert summary(tmp_path / how)["faults"][0]["kind"] == "transport"
    assert summary(tmp_path / "rig")["injection"]["injected_by"].startswith("the rig process")
    with pytest.raises(SystemExit):
        main(["run", str(cfg), "--disturbances-on", "maybe"])


def test_disturbances_on_none_flies_the_scenario_without_them_on_sim(tmp_path):
    sc = tmp_path / "sc.toml"
    sc.write_text((SCENARIOS / "paper.toml").read_text().replace("duration_s = 65.0", "duration_s = 12.0"))
    plain = write_config(tmp_path, scenario=str(sc), name="plain.toml")
    acked = tmp_path / "none.toml"
    acked.write_text(plain.read_text().replace(f'file = "{sc}"', f'file = "{sc}"\ndisturbances_on = "none"'))
    c = load_config(acked, log_dir=str(tmp_path / "none"))
    assert c.disturbances_on == "none"
    assert runner.run(c) == 0
    assert runner.run(load_config(plain, log_dir=str(tmp_path / "with"))) == 0
    e_none = [r["elevation"] for r in telemetry(tmp_path / "none") if 10.0 <= r["t"] < 12.0]
    e_with = [r["elevation"] for r in telemetry(tmp_path / "with") if 10.0 <= r["t"] < 12.0]
    assert max(abs(a - b) for a, b in zip(e_none, e_with)) > 1e-3     # the 10 s elevation pulse: only one had it
    assert summary(tmp_path / "none")["injection"]["injected_by"].startswith("none")
    assert summary(tmp_path / "with")["injection"]["injected_by"] == "the embedded rig"


def test_the_fuzzy_controller_passes_a_nan_measurement_on_while_saturated():
    """Issue 10: it once hid a NaN elevation while saturated (7.46 V from the first take-off tick).  Fixed:
    verified here on the saturated take-off itself, every input the attitude loops read (travel and its
    rate are read only once the travel loop flies)."""
    from heli_hil.controllers import make_controller
    from heli_hil.controllers.base import Reference
    for case in ("wide", "narrow"):
        ctl = make_controller({"name": "fuzzy", "case": case}, RigParams(), 0.002)
        ref = Reference(elevation=0.2)
        table = math.radians(-27.5)
        assert all(math.isfinite(v) for v in ctl.update(table, 0.0, 0.0, 0.0, 0.0, 0.0, ref))
        for i in (0, 1, 3, 4):             # elevation, pitch and their rates
            ctl.reset()
            ctl.update(table, 0.0, 0.0, 0.0, 0.0, 0.0, ref)          # saturated: far below the reference
            x = [table, 0.0, 0.0, 0.0, 0.0, 0.0]
            x[i] = math.nan
            assert all(math.isnan(v) for v in ctl.update(*x, ref)), (case, i)
