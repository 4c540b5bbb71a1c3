"""The firmware core's integer rules at their edges, on both cores (the Python and the C one).

What test_firmware.py tests through the whole virtual rig, here the thresholds a microcontroller
decides on: the encoder jump in counts, the limit flags at their counts, the overcurrent at its mA and
its time, the new encoder_silent latch, the output queue's bound, the watchdog across the 32-bit us
wrap; and how a rig file or heli-rig picks the core, and says so when the C one cannot run.
"""
from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from drivers import protocol as P
from firmware_sim.firmware import RigFirmware, make_core
from firmware_sim.injection import Injection
from heli_plant.models import make_plant
from heli_plant.params import RigConfigError, RigParams
from firmware_sim.rig_config import FirmwareConfig, load_rig_config
from firmware_sim.rules import OUT_QUEUE, CoreConfig, V_APPLIED, V_ARM_REFUSED, VERDICTS

CFG = CoreConfig(watchdog_us=50_000, status_period_us=20_000, heartbeat_period_us=100_000, v_limit_mv=24_000,
                 limit_lo=(-100, -500), limit_hi=(900, 500), enc_step=(35, 35, 70), overcurrent_ma=5000,
                 overcurrent_us=20_000, silent_samples=20)
REST = (0, 0, 0)
MOTOR = struct.Struct("<hhHH")   # the wire's mV, seq, sample_ref
ROOT = Path(__file__).resolve().parent.parent


def core(firmware_core: str, **kw):
    return make_core(firmware_core, CoreConfig(**{**CFG.__dict__, **kw}))


def sample(c, t_us, counts=REST, fresh=True, current=(0, 0)):
    c.on_sample(t_us, counts, fresh, current, t_us)
    return c.take()


def arm_and_fly(c, t_us=0, mv=(5000, 5000)):
    sample(c, t_us)
    c.on_frame(P.ENABLE, P.encode_enable(P.CMD_ARM, 0), t_us)
    assert VERDICTS[c.on_frame(P.MOTOR_COMMAND, MOTOR.pack(mv[0], mv[1], 1, c.k - 1), t_us)] == "applied"
    c.take()


def test_an_encoder_move_of_enc_step_counts_is_allowed_one_more_latches(firmware_core):
    for axis in range(3):
        c = core(firmware_core)
        arm_and_fly(c)
        step = CFG.enc_step[axis]
        moved = [0, 0, 0]
        moved[axis] = step
        sample(c, 1000, tuple(moved))
        assert c.fault == P.FAULT_NONE and c.armed
        moved[axis] = -1       # step + 1 back
        sample(c, 2000, tuple(moved))
        assert c.fault == P.FAULT_ENCODER and not c.armed and c.motor_mv == (0, 0)
        assert c.counters.encoder_faults == 1


@pytest.mark.parametrize("stale", [1, 5, 19])
def test_after_stale_samples_the_move_of_every_sample_elapsed_is_allowed_one_more_latches(firmware_core, stale):
    """A reading after ``stale`` samples without one is compared with the last fresh reading against
    the move of the stale + 1 samples between them: a beam turning at the largest rate the rule allows
    is no jump however long the encoder was silent, one count further is (silent_samples = 20: the
    silence alone latches nothing below it)."""
    for axis in range(3):
        for over, latched in ((0, False), (1, True)):
            c = core(firmware_core)
            arm_and_fly(c)
            t = 1000
            for _ in range(stale):
                sample(c, t, fresh=False)
                t += 1000
            moved = [0, 0, 0]
            moved[axis] = -(CFG.enc_step[axis] * (stale + 1) + over)
            sample(c, t, tuple(moved))
            assert (c.fault == P.FAULT_ENCODER) is latched, (axis, stale, over, c.fault)
            assert c.armed is not latched


def test_a_limit_past_32_bits_allows_every_move(firmware_core):
    """enc_step times a long silence past INT32_MAX: the limit is past what a 32-bit difference can
    show, so the C core's saturation and Python's integers agree (no wrap to a small limit)."""
    c = core(firmware_core, enc_step=(2**30, 35, 70), silent_samples=0)
    sample(c, 0)
    sample(c, 1000, fresh=False)
    sample(c, 2000, fresh=False)       # elapsed 3: 3 * 2**30 > INT32_MAX
    sample(c, 3000, (-(2**31) + 1, 0, 0))
    assert c.fault == P.FAULT_NONE


def test_a_32_bit_counter_wrapping_is_no_jump(firmware_core):
    c = core(firmware_core)
    sample(c, 0, (0, 0, 2**31 - 10))
    sample(c, 1000, (0, 0, -(2**31) + 10))     # 20 counts on, through the register's wrap
    assert c.fault == P.FAULT_NONE


@pytest.mark.parametrize("axis,flag", [(0, P.FLAG_ELEVATION_LIMIT), (1, P.FLAG_PITCH_LIMIT)])
def test_limit_flags_at_their_counts(firmware_core, axis, flag):
    c = core(firmware_core, enc_step=(10**6, 10**6, 10**6))
    for value, on in ((CFG.limit_lo[axis], True), (CFG.limit_lo[axis] + 1, False), (CFG.limit_hi[axis] - 1, False),
                      (CFG.limit_hi[axis], True)):
        counts = [0, 0, 0]
        counts[axis] = value
        sample(c, 1000 * c.k, tuple(counts))
        assert bool(c.flags & flag) == on, value


def test_overcurrent_over_its_ma_for_its_time_latches_at_or_below_never(firmware_core):
    c = core(firmware_core, watchdog_us=1_000_000)
    arm_and_fly(c)
    for k in range(1, 40):
        sample(c, k * 1000, current=(CFG.overcurrent_ma, 0))     # at the limit: not over it
    assert c.fault == P.FAULT_NONE
    for k in range(40, 60):
        sample(c, k * 1000, current=(0, CFG.overcurrent_ma + 1))  # over it from 40 ms: trips at 60 ms
        assert c.fault == P.FAULT_NONE, k
    sample(c, 60_000, current=(0, CFG.overcurrent_ma + 1))
    assert c.fault == P.FAULT_OVERCURRENT and c.counters.overcurrents == 1 and not c.armed


def test_encoder_silent_for_its_samples_latches_the_last_reading_published_meanwhile(firmware_core):
    c = core(firmware_core)
    arm_and_fly(c)
    sample(c, 1000, (7, 8, 9))
    for k in range(2, 2 + CFG.silent_samples - 1):
        out = sample(c, k * 1000, (1234, 1234, 1234), fresh=False)
        enc = [P.decode_encoders(p) for i, p in out if i == P.ENCODERS]
        assert enc[0][:3] == (7, 8, 9)     # what a silent interface leaves: the last reading again
        assert c.fault == P.FAULT_NONE and c.armed
    out = sample(c, (2 + CFG.silent_samples) * 1000, fresh=False)
    assert c.fault == P.FAULT_ENCODER_SILENT and not c.armed and c.motor_mv == (0, 0)
    status = [P.decode_rig_status(p) for i, p in out if i == P.RIG_STATUS]
    assert status and status[-1][1] == P.FAULT_ENCODER_SILENT
    assert VERDICTS[c.on_frame(P.ENABLE, P.encode_enable(P.CMD_ARM, 0), 60_000)] == "arm_refused"
    assert VERDICTS[c.on_frame(P.ENABLE, P.encode_enable(P.CMD_RESET, 0), 60_000)] == "reset"
    assert c.fault == P.FAULT_NONE
    assert c.on_frame(P.ENABLE, P.encode_enable(P.CMD_ARM, 0), 60_000) != V_ARM_REFUSED


def test_a_fresh_reading_restarts_the_silence_count_and_zero_samples_is_never(firmware_core):
    c = core(firmware_core)
    for k in range(200):
        sample(c, k * 1000, fresh=k % CFG.silent_samples != 0)   # 19 silent, one fresh, ...
    assert c.fault == P.FAULT_NONE
    c = core(firmware_core, silent_samples=0)
    for k in range(200):
        sample(c, k * 1000, fresh=False)
    assert c.fault == P.FAULT_NONE


def test_the_output_queue_holds_16_frames_and_counts_what_it_drops(firmware_core):
    c = core(firmware_core, status_period_us=1000, heartbeat_period_us=1000)
    for k in range(10):                     # 3 frames a sample, never taken
        c.on_sample(k * 1000, REST, True, (0, 0), k * 1000)
    frames = c.take()
    assert len(frames) == OUT_QUEUE and c.counters.tx == OUT_QUEUE and c.counters.tx_dropped == 30 - OUT_QUEUE
    assert [i for i, _ in frames[:3]] == [P.ENCODERS, P.RIG_STATUS, P.RIG_HEARTBEAT]


@pytest.mark.parametrize("t0", [2**32 - 30_000, 2**31 - 30_000])
def test_the_watchdog_trips_after_its_time_across_the_us_wrap(firmware_core, t0):
    c = core(firmware_core)
    arm_and_fly(c, t0)
    for k in range(1, 50):
        sample(c, (t0 + k * 1000) & 0xFFFFFFFF)
        assert c.armed, k
    sample(c, (t0 + 50_000) & 0xFFFFFFFF)
    assert c.watchdog_tripped and not c.armed


def test_a_frame_id_beyond_11_bits_or_a_long_payload_is_rejected_not_truncated(firmware_core):
    c = core(firmware_core)
    arm_and_fly(c)
    assert VERDICTS[c.on_frame(0x10000 | P.MOTOR_COMMAND, MOTOR.pack(9000, 9000, 2, 0), 0)] == "rejected"
    assert VERDICTS[c.on_frame(P.MOTOR_COMMAND, MOTOR.pack(9000, 9000, 2, 0) * 33, 0)] == "rejected"
    assert c.rx_info[0] == 264 and c.motor_mv == (5000, 5000)
    assert c.on_frame(P.MOTOR_COMMAND, MOTOR.pack(9000, 9000, 2, 0), 0) == V_APPLIED


# --- the core a rig runs ------------------------------------------------------------------------

def test_a_rig_file_picks_the_core_and_the_summary_says_which_ran(tmp_path, monkeypatch):
    monkeypatch.setattr(RigFirmware, "default_core", None)
    for core_name in ("python", "c"):
        p = tmp_path / f"{core_name}.toml"
        p.write_text(f'[rig]\nmodel = "paper-linear"\n[firmware]\ncore = "{core_name}"\n')
        setup = load_rig_config(p)
        fw = RigFirmware(make_plant(setup.params), setup.firmware)
        assert fw.summary()["firmware"]["core"] == core_name
        assert type(fw.core).__name__ == ("FirmwareRules" if core_name == "python" else "CCore")


def test_an_unknown_core_or_silence_count_is_one_line_naming_file_and_key(tmp_path):
    for text, key in (('core = "rust"', "core"), ("core = 3", "core"), ("encoder_silent_samples = -1",
                                                                           "encoder_silent_samples")):
        p = tmp_path / "bad.toml"
        p.write_text(f"[firmware]\n{text}\n")
        with pytest.raises(RigConfigError) as e:
            load_rig_config(p)
        msg = str(e.value)
        assert str(p) in msg and key in msg and "\n" not in msg


def test_the_encoder_silent_injection_latches_the_virtual_rig(firmware_core):
    inj = Injection.from_tables([], [{"kind": "encoder_silent", "start": 0.05}], "test")
    fw = RigFirmware(make_plant(RigParams(model="paper-linear")), FirmwareConfig(), inj)
    fw.advance(0.0)
    fw.receive(P.ENABLE, P.encode_enable(P.CMD_ARM, 0), 0.0)
    for k in range(1, 69):
        fw.receive(P.MOTOR_COMMAND, P.encode_motor_command(6.0, 6.0, k, fw.sample), k * 0.001)
    assert fw.armed and fw.core.motor_mv == (6000, 6000)     # 50 ms + 19 silent samples
    fw.receive(P.MOTOR_COMMAND, P.encode_motor_command(6.0, 6.0, 69, fw.sample), 0.069)
    fw.advance(0.070)
    assert fw.fault == P.FAULT_ENCODER_SILENT and not fw.armed and fw.voltages == (0.0, 0.0)
    assert fw.summary()["fault"] == "encoder_silent" and fw.counters.encoder_silences == 1


def _run(args, env_extra=None):
    env = dict(os.environ, **(env_extra or {}))
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env, timeout=120)


def test_heli_rig_firmware_c_runs_the_c_core_and_says_so(tmp_path, firmware_core):
    r = _run(["-m", "firmware_sim", "--bus", "serial:pty", "--firmware", firmware_core, "--duration", "0.2",
              "--log-dir", str(tmp_path)])
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "rig_summary.json").read_text())
    assert s["firmware"]["core"] == firmware_core and s["counters"]["samples"] >= 200


def test_a_c_core_that_cannot_be_built_is_one_line_and_exit_2(tmp_path):
    rig = tmp_path / "rig.toml"
    rig.write_text('[rig]\nmodel = "paper-linear"\n[firmware]\ncore = "c"\n')
    no_cc = {"CC": str(tmp_path / "no-such-cc")}
    for args, names in ((["-m", "firmware_sim", "--bus", "serial:pty", "--firmware", "c"], ["--firmware c"]),
                        (["-m", "firmware_sim", "--bus", "serial:pty", "--config", str(rig)],
                         [str(rig), "[firmware] core"]),
                        (["-m", "heli_hil", "run", str(ROOT / "configs" / "adrc.toml"), "--sim-rig", str(rig), "--duration", "1",
                          "--log-dir", str(tmp_path / "run")], [str(rig), "[firmware] core"])):
        r = _run(args, no_cc)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1, r.stderr
        assert all(n in lines[0] for n in names) and "C compiler" in lines[0] and "Traceback" not in r.stderr
