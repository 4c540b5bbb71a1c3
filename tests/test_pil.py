"""Processor-in-the-loop: the C firmware on an emulated Cortex-M3, flown by heli-hil, the plant on its UART1.

Real processes: ``qemu-system-arm -M lm3s6965evb`` running firmware/build/lm3s6965evb-<rig>/heli-fw.elf,
``heli-rig plant`` on UART1's pty (plant_log.csv: what the motors got, every sample -- the independent
observer), ``heli-hil run`` on UART0's pty.  Runs from ``scripts/pil`` (HELI_HIL_PIL=1, ``-m pil``);
elsewhere skipped with that reason.

Rates: the issue's, the host at 500 Hz against the rig at 1 kHz.  The LM3S6965's PL011 UARTs, FIFOs on,
take 16 received bytes without the processor reading one, so QEMU's I/O thread delivers a frame back to
back: a plant answer (15 bytes) crosses the emulated UART1 well within a 1 ms sample.  The rig's
watchdog is 1 s here (a host held off the CPU on a loaded machine for longer than 50 ms must not end a
flight that tests something else) and encoder_silent latches after 2,000 samples (2 s: a plant link
held up for 0.1 s was seen with the machine's other core running another suite's real-time rig and
host).  Every bound below is counted in the plant's samples, never in wall-clock time.

The indices against the Python rig's flight.  Both flights are real time on a shared machine: a pair in
which either host lost more than 3 % of its ticks, or the PIL firmware more than 30 % of its samples to the
emulated line, is flown again (up to 3 times; the host's tick count and the plant's log say which, not a
clock).  ISE and RMSE (dominated by the steps' transients) are held within 5 %.  IAE and ITAE are
reported, not held: they are dominated by the small residual after the transients, where the samples
the emulated line did not carry in time (the firmware republishes the last counts; the plant steps
over skipped sample numbers at one voltage: 2-25 % of the samples, with the machine's load) and the
~0.7 ms more a command takes across the emulated UART0 weigh most -- measured PIL/Python 0.999-1.005
(IAE) and 0.996-1.03 (ITAE), ISE and RMSE 0.994-1.004.
"""
from __future__ import annotations

import csv
import json
import os
import random
import signal
import sys
import select
import termios
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import pytest

from drivers import protocol as P
from drivers.serial_framing import FrameDecoder, encode_frame
from firmware_sim import pil
from firmware_sim.plant_link import STATE_FAULT_MASK, STATE_FAULT_SHIFT  # noqa: F401 (the layout the log uses)
from tests._procs import Child
from tests._runs import summary, telemetry

pytestmark = [
    pytest.mark.pil,
    pytest.mark.timeout(900),   # real-time flights of 30 s, and 1 MB through an emulated UART
    pytest.mark.skipif(os.environ.get("HELI_HIL_PIL") != "1",
                       reason="the PIL suite runs from scripts/pil (QEMU and the Arm toolchain; HELI_HIL_PIL=1)"),
    pytest.mark.skipif(bool(pil.missing_tools()), reason=f"needs {' '.join(pil.missing_tools())}: run scripts/pil"),
]

HOST_RATE = 500.0
RIG_RATE = 1000.0
WATCHDOG_MS = pil.PIL_FIRMWARE["watchdog_ms"]              # 1 s
SILENT_SAMPLES = pil.PIL_FIRMWARE["encoder_silent_samples"]  # 2,000
WATCHDOG_SAMPLES = round(WATCHDOG_MS / 1000.0 * RIG_RATE)
SCENARIO = "paper-attitude"
START_TIMEOUT = 60.0
#: the indices held to the Python rig's flight (see above), and the tolerance of issue 18
HELD_INDICES = ("ise", "rmse")
TOLERANCE = 0.05
#: a flight whose host lost more than this share of its ticks, or whose firmware had more than CLEAN_STALE
#: of its samples stale or skipped, measured the machine's load, not the firmware: the pair is flown again
CLEAN_LOST = 0.03   # measured: at 2-3 % lost the ISE/RMSE ratios stayed within 1 %; at 5.5 % RMSE moved 4.5 %
CLEAN_STALE = 0.30  # measured at 1 kHz: with 16-25 % stale or skipped, the ISE/RMSE ratios stayed within 0.6 %
ATTEMPTS = 3
ROGUE_V = 15.0


@pytest.fixture(scope="module")
def rig_file(tmp_path_factory) -> Path:
    """The rig ./dev pil flies: the Quanser rig with the PIL's watchdog and encoder_silent, at RIG_RATE."""
    return pil.pil_rig_file(tmp_path_factory.mktemp("pil-rig"), RIG_RATE)


@pytest.fixture(scope="module")
def image(rig_file) -> Path:
    return pil.build_image(rig_file)


def plant_rows(log_dir: Path) -> list[dict]:
    """plant_log.csv's complete rows: read while the plant writes it, the file can end inside a row (a
    write is not atomic for a reader of a regular file: seen in CI, a last row without its last fields)."""
    text = (Path(log_dir) / "plant_log.csv").read_text()
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines.pop()
    return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(lines)]


class Pil:
    """QEMU with the image, the plant on UART1 (started before the processor runs), the host's port."""

    def __init__(self, image: Path, rig_file: Path, tmp: Path, scenario: str | None = SCENARIO) -> None:
        self.tmp = tmp
        self.rig_file = rig_file
        self.scenario = scenario
        self.qemu = pil.Qemu(image, tmp / "qemu.log")
        self.plant = self.start_plant(tmp / "plant")
        time.sleep(pil.PTY_POLL_S)     # QEMU sees a pty's peer on its once-a-second poll
        self.qemu.run()
        self.host: Child | None = None

    def start_plant(self, log_dir: Path) -> Child:
        plant = Child(pil.plant_argv(f"serial:{self.qemu.plant_pty}", log_dir, self.rig_file, self.scenario))
        plant.wait_for_line("heli-rig plant: ready", timeout=START_TIMEOUT)
        return plant

    def start_host(self, duration: float | None = None, extra: tuple[str, ...] = ()) -> Child:
        cfg = pil.host_config(self.tmp)
        self.host = Child(pil.host_argv(f"serial:{self.qemu.host_pty}", self.tmp / "host", HOST_RATE,
                                        self.scenario or SCENARIO, duration, cfg, extra))
        return self.host

    def close(self) -> None:
        for c in (self.host, self.plant):
            if c is not None:
                c.terminate()
        self.qemu.kill()


@pytest.fixture
def rig(image, rig_file, tmp_path):
    r = Pil(image, rig_file, tmp_path)
    try:
        yield r
    finally:
        r.close()


def wait_rows(log_dir: Path, pred, timeout: float, what: str, proc: Child | None = None) -> list[dict]:
    """Poll plant_log.csv until ``pred(rows)``; generous, never a measured bound."""
    deadline = time.monotonic() + timeout
    rows: list[dict] = []
    while time.monotonic() < deadline:
        try:
            rows = plant_rows(log_dir)
        except (OSError, ValueError):
            rows = []
        if rows and pred(rows):
            return rows
        if proc is not None and proc.proc.poll() is not None and not pred(rows):
            pass
        time.sleep(0.2)
    raise AssertionError(f"plant log: {what} not within {timeout} s ({len(rows)} rows)")


def armed_flying(n: int):
    return lambda rows: sum(1 for r in rows if r["armed"]) >= n


def host_write(path: str, data: bytes) -> None:
    """A second writer on the host's line (the pty's slave, as another process on the serial port)."""
    fd = os.open(path, os.O_WRONLY | os.O_NOCTTY)
    try:
        os.write(fd, data)
        termios.tcdrain(fd)
    finally:
        os.close(fd)


@contextmanager
def rig_output_read(path: str):
    """The rig's output on the host's line read and dropped while no host is on it, as a real serial port's
    receiver takes what the rig sends whether or not a program reads it.  A pty keeps it instead, and QEMU's
    PL011 writes each byte out with the vCPU waiting until the pty takes it (qemu_chr_fe_write_all): with
    the pty's slave held open by a writer that never reads, the rig's output fills it (64 KiB, 3 s of
    Encoders frames at 1 kHz) and the emulator stops, the writer's own bytes then stuck behind it."""
    fd = os.open(path, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
    stop = threading.Event()

    def drain() -> None:
        while not stop.is_set():
            r, _, _ = select.select([fd], [], [], 0.05)
            if r:
                try:
                    os.read(fd, 65536)
                except BlockingIOError:
                    pass
                except OSError:
                    return

    t = threading.Thread(target=drain, name="rig-output", daemon=True)
    t.start()
    try:
        yield
    finally:
        stop.set()
        t.join(timeout=5)
        os.close(fd)


def assert_commands_accounted(rows: list[dict], host_dir: Path) -> int:
    """Every voltage the plant got is the host command the firmware names as applied, and the last one
    applied is the host's last: nothing else ever reached the motors.  Returns the commands seen."""
    tel = telemetry(host_dir)
    s = summary(host_dir)
    sent = s["frames"]["commands_sent"]
    prev = 0
    seen = set()
    for r in rows:
        seq = int(r["seq"])
        assert seq >= prev, f"sample {r['sample']:.0f}: applied seq went back from {prev} to {seq}"
        prev = seq
        if not r["armed"] or seq == 0:
            assert r["v_front"] == 0.0 and r["v_back"] == 0.0, f"disarmed sample {r['sample']:.0f} at {r}"
            continue
        assert seq <= sent, f"sample {r['sample']:.0f}: seq {seq} beyond the host's {sent} commands"
        if seq - 1 < len(tel):   # telemetry row k is command k + 1 (the last, the stop, has no row)
            t = tel[seq - 1]
            assert abs(t["v_front"] - r["v_front"]) <= 0.0011 and abs(t["v_back"] - r["v_back"]) <= 0.0011, \
                f"sample {r['sample']:.0f}: the plant got {r['v_front']}, {r['v_back']} V, command {seq} was " \
                f"{t['v_front']}, {t['v_back']} V"
        seen.add(seq)
    return len(seen)


# --------------------------------------------------------------------------------------------------
def _clean(r: dict, expected_ticks: int) -> str | None:
    """Why a flight cannot serve as one side of the comparison (None: it can): the host lost more than
    CLEAN_LOST of its ticks (its loop was held off the CPU), or, for the PIL, more than CLEAN_STALE of the
    firmware's samples got no fresh plant answer or sent none (the emulated line fell behind)."""
    t = r.get("timing") or {}
    if r.get("exit_code") != 0:
        return f"exit {r.get('exit_code')} ({r.get('exit_reason')})"
    lost = 1.0 - (t.get("ticks") or 0) / expected_ticks
    if lost > CLEAN_LOST:
        return f"the host lost {lost:.1%} of its ticks"
    c = (r.get("plant") or {}).get("counters")
    if c:
        bad = (c["stale"] + c["gap_periods"]) / max(1, c["samples"] + c["gap_periods"])
        if bad > CLEAN_STALE:
            return f"{bad:.1%} of the firmware's samples were stale or skipped"
    return None


def test_pil_flight_completes_every_command_accounted_and_indices_match_the_python_rig(image, rig_file, tmp_path):
    expected = int(30.0 * HOST_RATE)   # paper-attitude's 30 s
    why = []
    for attempt in range(ATTEMPTS):
        out = tmp_path / f"attempt{attempt}"
        s = pil.fly_pil(image, out / "pil", HOST_RATE, SCENARIO, None, rig_file, echo=lambda *_: None)
        # what every flight must do, clean or not: fly to its end, every voltage a host command
        assert s["exit_code"] == 0 and s["exit_reason"] == "duration" and not s["faults"], \
            (s.get("exit_reason"), s.get("faults"))
        rows = plant_rows(out / "pil" / "plant")
        seen = assert_commands_accounted(rows, out / "pil" / "host")
        assert max(int(r["seq"]) for r in rows) == s["frames"]["rig_applied_seq_last"] == s["frames"]["commands_sent"]
        assert seen > 0.5 * s["frames"]["commands_sent"]   # the rest were superseded within one rig period
        py = pil.fly_python_rig(out / "python", HOST_RATE, SCENARIO, None, rig_file)
        dirty = [f"PIL: {w}" for w in [_clean(s, expected)] if w] + [f"Python: {w}" for w in [_clean(py, expected)] if w]
        if dirty:   # real time did not hold for one of the two: not a comparison of the firmwares; fly again
            why.append("; ".join(dirty))
            print(f"PIL / Python rig (attempt {attempt}): flown again: {why[-1]}")
            continue
        ratios = {f"{axis} {k}": s["tracking"][axis][k] / py["tracking"][axis][k]
                  for axis in ("elevation", "pitch") for k in ("ise", "iae", "itae", "rmse")}
        print(f"PIL / Python rig (attempt {attempt}):", {k: round(v, 3) for k, v in ratios.items()})
        for axis in ("elevation", "pitch"):
            for k in HELD_INDICES:
                r = ratios[f"{axis} {k}"]
                assert abs(r - 1.0) <= TOLERANCE, f"{axis} {k}: PIL / Python rig {r:.3f} (all: {ratios})"
        return
    pytest.fail(f"no pair of flights where real time held, in {ATTEMPTS} attempts: {why}")


def test_host_sigkilled_mid_flight_motors_at_zero_within_the_watchdog_and_one_period(rig, tmp_path):
    host = rig.start_host()
    wait_rows(tmp_path / "plant", armed_flying(int(2 * RIG_RATE)), START_TIMEOUT, "2 s armed")
    host.proc.send_signal(signal.SIGKILL)
    host.wait(timeout=10)
    rows = wait_rows(tmp_path / "plant", lambda rs: rs[-1]["armed"] == 0 and rs[-1]["v_front"] == 0.0
                     and any(r["armed"] for r in rs), 60.0, "the motors at 0 V after the kill")
    last_seq = max(int(r["seq"]) for r in rows)
    first_last = next(i for i, r in enumerate(rows) if int(r["seq"]) == last_seq)   # last command applied
    zero = next(i for i in range(first_last, len(rows))
                if rows[i]["v_front"] == 0.0 and rows[i]["v_back"] == 0.0 and not rows[i]["armed"])
    # The watchdog runs from when the firmware took the last frame that fed it (its clock then), and the
    # log places that frame only by the sample it took effect in.  Two things put the feed later than that
    # sample's instant: (1) a sample served late (the plant's `late`: QEMU held off the CPU, the samples
    # behind it then served in a burst) carries a command the firmware took at the burst's time, up to
    # the first sample served on time after it (seen: three samples late, the command taken at the third);
    # (2) the host's HostHeartbeat, written after its last MotorCommand in the same write, feeds it too and
    # across the emulated UART0 can land in the next sample.  So: from the first on-time sample at or
    # after the last command's, the watchdog plus one period plus that heartbeat's one.
    on_time = next(i for i in range(first_last, len(rows)) if not rows[i]["late"])
    periods = rows[zero]["sample"] - rows[on_time]["sample"]
    assert periods <= WATCHDOG_SAMPLES + 2, \
        f"0 V {periods:.0f} samples after the last command's first on-time sample ({rows[on_time]['sample']:.0f})"
    assert (int(rows[zero]["fault"])) == P.FAULT_WATCHDOG
    assert all(r["v_front"] == 0.0 and r["v_back"] == 0.0 for r in rows[zero:])


def test_one_rogue_frame_far_ahead_is_never_applied(rig, tmp_path):
    host = rig.start_host(duration=15.0)
    rows = wait_rows(tmp_path / "plant", armed_flying(int(3 * RIG_RATE)), START_TIMEOUT, "3 s armed")
    seq = (int(rows[-1]["seq"]) + 30000) & 0xFFFF
    host_write(rig.qemu.host_pty, encode_frame(P.MOTOR_COMMAND, P.encode_motor_command(ROGUE_V, ROGUE_V, seq, 0)))
    assert host.wait(timeout=120) == 0, host.stderr_text()[-2000:]
    s = summary(tmp_path / "host")
    assert not s["faults"]
    rig.close()
    rows = plant_rows(tmp_path / "plant")
    assert not any(r["v_front"] == ROGUE_V or r["v_back"] == ROGUE_V for r in rows)
    assert_commands_accounted(rows, tmp_path / "host")
    assert all(int(r["fault"]) == 0 for r in rows)


def test_a_second_sender_latches_motors_off(rig, tmp_path):
    host = rig.start_host()
    rows = wait_rows(tmp_path / "plant", armed_flying(int(2 * RIG_RATE)), START_TIMEOUT, "2 s armed")
    base = (int(rows[-1]["seq"]) + 1000) & 0xFFFF
    for i in range(6):   # a second sender with its own counter, interleaved with the host's
        host_write(rig.qemu.host_pty, encode_frame(P.MOTOR_COMMAND,
                                                   P.encode_motor_command(ROGUE_V, ROGUE_V, base + i, 0)))
        time.sleep(0.05)
    rows = wait_rows(tmp_path / "plant", lambda rs: int(rs[-1]["fault"]) == P.FAULT_SECOND_SENDER,
                     60.0, "fault second_sender")
    assert host.wait(timeout=60) == 1
    latched = next(i for i, r in enumerate(rows) if int(r["fault"]) == P.FAULT_SECOND_SENDER)
    assert all(r["v_front"] == 0.0 and r["v_back"] == 0.0 and not r["armed"] for r in rows[latched:])
    assert not any(r["v_front"] == ROGUE_V or r["v_back"] == ROGUE_V for r in rows)
    assert [f["kind"] for f in summary(tmp_path / "host")["faults"]] == ["second_sender"]


def test_one_megabyte_of_random_bytes_on_uart0_applies_nothing_and_trips_nothing(rig, tmp_path):
    """1 MiB of random bytes into UART0 as fast as the emulated line takes them, then a flight.

    Not during a flight: the emulated UART takes about 50 kB/s (1 MiB in 20 s), and the pty holds up to
    64 KiB of the junk ahead of the host's next frame, over a second of the line: a flight would end on
    its watchdog, which is the rule working, not the garbage getting in.  So the bytes go in while the
    firmware samples, disarmed, its output read and dropped meanwhile (rig_output_read); then the host
    arms and flies on the line the garbage went through."""
    rnd = random.Random(18)
    garbage = rnd.randbytes(1 << 20)
    assert not FrameDecoder().feed(garbage), "the seed makes a valid frame: choose another"
    wait_rows(tmp_path / "plant", lambda rs: len(rs) >= int(RIG_RATE), START_TIMEOUT, "1 s of samples")
    with rig_output_read(rig.qemu.host_pty):
        fd = os.open(rig.qemu.host_pty, os.O_WRONLY | os.O_NOCTTY)   # blocking: as fast as the line takes them
        try:
            for i in range(0, len(garbage), 4096):
                os.write(fd, garbage[i:i + 4096])
            termios.tcdrain(fd)
        finally:
            os.close(fd)
    n_garbage = len(plant_rows(tmp_path / "plant"))
    host = rig.start_host(duration=8.0)
    assert host.wait(timeout=300) == 0, host.stderr_text()[-2000:]
    s = summary(tmp_path / "host")
    assert s["exit_reason"] == "duration" and not s["faults"], (s["exit_reason"], s["faults"])
    rig.close()
    rows = plant_rows(tmp_path / "plant")
    during = rows[:n_garbage]
    assert all(not r["armed"] and int(r["seq"]) == 0 and r["v_front"] == 0.0 and r["v_back"] == 0.0
               for r in during), "the garbage armed the rig or drove a motor"
    assert all(int(r["fault"]) == 0 for r in rows), "a fault latched"
    assert sum(1 for r in rows if r["armed"]) > 5 * RIG_RATE   # the flight after it armed and flew
    assert_commands_accounted(rows, tmp_path / "host")
    assert s["frames"]["rig_rejected_mod256"] is not None


def test_plant_link_cut_motors_at_zero_and_encoder_silent(rig, tmp_path):
    host = rig.start_host()
    rows = wait_rows(tmp_path / "plant", armed_flying(int(2 * RIG_RATE)), START_TIMEOUT, "2 s armed")
    # The line stays open on our side while no plant is on it: a pty whose last reader went away hangs up,
    # and QEMU's UART model then retries its write on every poll until its once-a-second check notices
    # (seen: the emulator frozen 1.5 s, the firmware's clock jumping past the watchdog on waking)
    holder = os.open(rig.qemu.plant_pty, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        rig.plant.proc.send_signal(signal.SIGKILL)
        rig.plant.proc.wait(timeout=10)
        rows = plant_rows(tmp_path / "plant")
        last_raw = int(rows[-1]["raw_sample"])
        assert host.wait(timeout=60) == 1
        faults = summary(tmp_path / "host")["faults"]
        assert any("encoder_silent" in f.get("detail", "") for f in faults), faults
        # a second plant on the same line sees what the firmware now drives: 0 V, disarmed, encoder_silent
        # (what the line held from before is read off and dropped first)
        while True:
            try:
                if not os.read(holder, 65536):
                    break
            except BlockingIOError:
                break
        rig.plant = rig.start_plant(tmp_path / "plant2")
    finally:
        os.close(holder)
    rows2 = wait_rows(tmp_path / "plant2", lambda rs: len(rs) >= 20, 30.0, "samples after the cut")
    assert all(r["v_front"] == 0.0 and r["v_back"] == 0.0 and not r["armed"] for r in rows2)
    assert all(int(r["fault"]) == P.FAULT_ENCODER_SILENT for r in rows2)
    assert (int(rows2[0]["raw_sample"]) - last_raw) % 65536 >= SILENT_SAMPLES
