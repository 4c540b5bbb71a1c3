"""Processor-in-the-loop: the rig's firmware on an emulated Cortex-M, its plant link served by ``heli-rig plant``.

    python -m firmware_sim.pil [--rate HZ] [--rig RIG.toml] [--scenario NAME] [--duration S] [--out DIR]
                               [--no-compare]

(``./dev pil``.)  Builds the image (firmware/board/lm3s6965evb, ``make``), boots it in
``qemu-system-arm -M lm3s6965evb`` held at reset (``-S``) with UART0 (the host link) and UART1 (the
plant link) on ptys, starts ``heli-rig plant`` on UART1's pty (the plant is the board's hardware: it
is there before the firmware's first sample, or the firmware would latch encoder_silent at power-on)
and ``heli-hil run configs/adrc.toml --bus serial:<UART0's pty>`` on UART0's, lets the processor run
once the host has started, and prints the host port; then the same flight against the Python
``heli-rig --bus serial:pty`` on the same rig file, and the two flights' tracking indices side by side.  Exit 0 when
the PIL flight flew (ran to its end), 1 when it did not, 3 when the toolchain or QEMU is missing
(one line saying what and how to install it), 2 bad usage.

The helpers (``build_image``, ``Qemu``, ``start_plant``, ``fly``) are what tests/test_pil.py and
heli_hil/bench/pil.py run too.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import select
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
#: the PIL board: its folder under firmware/board/ (and its build folder's name) and QEMU's machine
BOARD = "lm3s6965evb"
MACHINE = "lm3s6965evb"
BOARD_DIR = REPO / "firmware" / "board" / BOARD
#: the deepest-stack tool every board's ``make size`` runs (firmware/board/common/)
STACK_DEPTH = REPO / "firmware" / "board" / "common" / "stack_depth.py"
BUILD_ROOT = REPO / "firmware" / "build"
DEFAULT_IMAGE = BUILD_ROOT / BOARD / "heli-fw.elf"
TOOLS = {"arm-none-eabi-gcc": "gcc-arm-none-eabi", "qemu-system-arm": "qemu-system-arm"}
APT_PACKAGES = ("gcc-arm-none-eabi", "libnewlib-arm-none-eabi", "qemu-system-arm")
INDICES = ("ise", "iae", "itae", "rmse")
#: s: QEMU's pty chardev polls for a connected peer once a second; a little more than that
PTY_POLL_S = 1.3


class PilError(RuntimeError):
    """The PIL could not be set up (a build that failed, QEMU that did not start)."""


def missing_tools() -> list[str]:
    """The Debian packages whose programs are not on PATH."""
    return [pkg for tool, pkg in TOOLS.items() if shutil.which(tool) is None]


def child_env() -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env.update(PYTHONUNBUFFERED="1", OPENBLAS_NUM_THREADS="1")
    env["PYTHONPATH"] = str(REPO) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def build_image(rig: str | Path | None = None) -> Path:
    """``make`` the image: the committed default configuration, or one generated from ``rig``.

    Returns the ELF (firmware/build/lm3s6965evb[-<rig name>]/heli-fw.elf)."""
    args = ["make", "-s", "-C", str(REPO / "firmware" / "board" / BOARD), f"PYTHON={sys.executable}"]
    out = BUILD_ROOT / BOARD
    if rig is not None:
        rig = Path(rig).resolve()
        out = BUILD_ROOT / f"{BOARD}-{rig.stem}"
        args += [f"RIG={rig}", f"OUT={out}"]
    r = subprocess.run(args, cwd=REPO, env=child_env(), capture_output=True, text=True)
    if r.returncode != 0:
        raise PilError(f"building the image failed (make exit {r.returncode}): {(r.stdout + r.stderr)[-1500:]}")
    return out / "heli-fw.elf"


#: SCHED_FIFO priority the emulator gets when the system allows it (asked for, never required; the virtual
#: rig's, below the host's 80).  QEMU's I/O thread reads each received byte into the PL011's FIFO in a pass
#: of its own, and the vCPU thread takes the interrupts: on a busy machine, whether those threads get a core
#: is what the emulated lines' delays are made of (docs/firmware.md, "Processor-in-the-loop timing").
QEMU_PRIORITY = 70


def _may_fifo(priority: int) -> bool:
    """True when this process may start a SCHED_FIFO child at ``priority`` (root, or an rtprio limit)."""
    try:
        import resource
        soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
    except (ImportError, OSError, AttributeError):
        return False
    return os.geteuid() == 0 or soft >= priority


class Qemu:
    """``qemu-system-arm -M lm3s6965evb`` with UART0, UART1 and its monitor on ptys, held at reset until ``run``."""

    def __init__(self, elf: str | Path, log_path: str | Path | None = None, timeout: float = 30.0,
                 extra: tuple[str, ...] = (), priority: int | None = QEMU_PRIORITY) -> None:
        self.argv = ["qemu-system-arm", "-M", MACHINE, "-nographic", "-S", "-monitor", "pty",
                     "-kernel", str(elf), "-serial", "pty", "-serial", "pty", *extra]
        self._log = open(log_path, "w") if log_path else None
        self.scheduler = "SCHED_OTHER"
        if priority is not None and _may_fifo(priority):
            self.scheduler = f"SCHED_FIFO {priority}"
        pre = (lambda: os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))) \
            if self.scheduler != "SCHED_OTHER" else None
        self.proc = subprocess.Popen(self.argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, start_new_session=True, preexec_fn=pre)
        labels: dict[str, str] = {}
        deadline = time.monotonic() + timeout
        lines = []
        while len(labels) < 3:
            if time.monotonic() > deadline or self.proc.poll() is not None:
                self.kill()
                raise PilError(f"qemu-system-arm did not start: {' '.join(lines)[-500:]}")
            line = self.proc.stdout.readline().decode(errors="replace")
            lines.append(line.strip())
            if self._log:
                self._log.write(line)
            m = re.search(r"redirected to (/dev/pts/\d+) \(label (\w+)\)", line)
            if m:
                labels[m.group(2)] = m.group(1)
        self.host_pty, self.plant_pty = labels["serial0"], labels["serial1"]
        self.monitor_pty = labels["compat_monitor0"]
        self.pid = self.proc.pid

    def run(self, timeout: float = 10.0) -> None:
        """Let the processor out of reset: the monitor's ``cont``, once the monitor answers.

        QEMU notices a pty's peer only on its own once-a-second poll: the command is sent after its
        prompt, and the monitor's pty is held open until QEMU goes (closing it would drop the line)."""
        import termios
        import tty
        fd = self._mon = os.open(self.monitor_pty, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(fd)
        termios.tcflush(fd, termios.TCIOFLUSH)
        seen = b""
        deadline = time.monotonic() + timeout
        sent = False
        while time.monotonic() < deadline:
            r, _, _ = select.select([fd], [], [], 0.2)
            if r:
                seen += os.read(fd, 4096)
            if not sent and b"(qemu)" in seen:
                os.write(fd, b"cont\n")
                sent, seen = True, b""
            elif sent and b"(qemu)" in seen:   # the prompt after the command: done
                return
            elif not r and not sent:
                os.write(fd, b"\n")          # ask for a prompt (QEMU may have drawn it before we read)
        raise PilError(f"the QEMU monitor did not answer on {self.monitor_pty}: {seen[-200:]!r}")

    def cpu_seconds(self) -> float | None:
        """CPU time (user + system) QEMU has used so far, all its threads."""
        try:
            f = Path(f"/proc/{self.pid}/stat").read_text().rsplit(")", 1)[1].split()
            return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, ValueError, IndexError):
            return None

    def kill(self) -> None:
        if getattr(self, "_mon", None) is not None:
            os.close(self._mon)
            self._mon = None
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)
        if self._log:
            self._log.close()
            self._log = None


def plant_argv(bus: str, log_dir: str | Path, rig: str | Path | None = None,
               scenario: str | None = None) -> list[str]:
    argv = [sys.executable, "-m", "firmware_sim", "plant", "--bus", bus, "--log-dir", str(log_dir)]
    if rig:
        argv += ["--config", str(rig)]
    if scenario:
        argv += ["--scenario", scenario]
    return argv


#: the firmware's guards widened for an emulated rig (the rig file of ``./dev pil`` without ``--rig``, of the
#: bench and of the suite): the watchdog at 1 s and encoder_silent after 2 s of samples at 1 kHz, where the
#: default rig has 50 ms and 20 samples.  The emulated links are ptys, whose bytes the kernel moves in a
#: worker thread of ordinary priority: with another suite's processes busy on both cores, the plant link
#: was held up past 20 ms before arming in one of four 1 kHz flights, and the firmware latched
#: encoder_silent (the rule working, on a loaded machine, not a fault of the firmware's)
PIL_FIRMWARE = {"watchdog_ms": 1000.0, "encoder_silent_samples": 2000}


def pil_rig_file(out: Path, sample_rate_hz: float | None = None, base: Path = REPO / "configs" / "rigs" / "quanser.toml",
                 firmware: dict | None = None) -> Path:
    """``base`` (the Quanser rig, the default rig's file) with PIL_FIRMWARE (and ``firmware``) as its
    ``[firmware]`` table, written into ``out``: the configuration compiled into the image and the plant's."""
    fw = dict(PIL_FIRMWARE, **({"sample_rate_hz": sample_rate_hz} if sample_rate_hz else {}), **(firmware or {}))
    out.mkdir(parents=True, exist_ok=True)
    p = out / f"pil-rig-{fw.get('sample_rate_hz', 1000.0):g}.toml"
    p.write_text(base.read_text() + "\n[firmware]\n" + "".join(f"{k} = {v!r}\n" for k, v in fw.items()))
    return p


#: the host's guards widened for an emulated rig, as the SocketCAN guest's suite does: QEMU's clock follows
#: the host's, and a QEMU held off the CPU (measured: up to 0.25 s on a loaded 2-vCPU machine) loses those
#: ticks and then delivers the samples queued behind its UART in a burst: the rate filter sees several
#: periods' motion as one, and the stale and status guards would stop a flight the firmware kept safe
#: (a burst after a stall of n periods reads as n times the rate: 1,248 deg/s was seen at take-off)
RELAXED_SAFETY = {"stale_ticks": "100", "arm_timeout_s": "20.0", "elevation_rate_limit_deg_s": "10000.0",
                  "pitch_rate_limit_deg_s": "10000.0", "travel_rate_limit_deg_s": "10000.0",
                  "max_missed_share": "1.0"}


def host_config(out: Path, base: Path = REPO / "configs" / "adrc.toml", relaxed: bool = True) -> Path:
    """``base`` (configs/adrc.toml) written into ``out`` with its paths made absolute and, when ``relaxed``,
    the guards of RELAXED_SAFETY; the flight's config."""
    text = base.read_text()
    text = re.sub(r'^(config|sim_config|file)\s*=\s*"([^"/][^"]*)"',
                  lambda m: f'{m.group(1)} = "{(base.parent / m.group(2)).resolve()}"', text, flags=re.M)
    if relaxed:
        for key, value in RELAXED_SAFETY.items():
            text, n = re.subn(rf"^{key}\s*=.*$", f"{key} = {value}", text, flags=re.M)
            if not n:
                text = text.replace("[safety]\n", f"[safety]\n{key} = {value}\n", 1)
    out.mkdir(parents=True, exist_ok=True)
    p = out / "host.toml"
    p.write_text(text)
    return p


def host_argv(bus: str, log_dir: str | Path, rate: float, scenario: str, duration: float | None = None,
              config: str | Path = REPO / "configs" / "adrc.toml", extra: tuple[str, ...] = ()) -> list[str]:
    argv = [sys.executable, "-m", "heli_hil", "run", str(config), "--bus", bus, "--rate", f"{rate:g}",
            "--scenario", scenario, "--disturbances-on", "rig", "--log-dir", str(log_dir), *extra]
    if duration is not None:
        argv += ["--duration", f"{duration:g}"]
    return argv


def _wait_line(proc: subprocess.Popen, text: str, timeout: float) -> str:
    deadline = time.monotonic() + timeout
    seen = []
    while time.monotonic() < deadline:
        line = proc.stdout.readline().decode(errors="replace")
        if not line and proc.poll() is not None:
            break
        seen.append(line.strip())
        if text in line:
            return line
    raise PilError(f"{proc.args[:4]}... never printed {text!r}: {seen[-5:]}")


def _start(argv: list[str], stderr_path: Path) -> subprocess.Popen:
    return subprocess.Popen(argv, cwd=REPO, env=child_env(), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=open(stderr_path, "wb"), start_new_session=True)


def _stop(proc: subprocess.Popen | None, timeout: float = 10.0) -> int | None:
    if proc is None:
        return None
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=timeout)
    return proc.returncode


def _open_files(pid: int) -> set[str]:
    """What a process has open (/proc/PID/fd), skipping descriptors closed while they are read."""
    out = set()
    try:
        for fd in Path(f"/proc/{pid}/fd").iterdir():
            try:
                out.add(os.readlink(fd))
            except OSError:
                pass
    except OSError:
        pass
    return out


def _host_settled(pid: int, port: str, timeout: float = 10.0) -> bool:
    """Wait until a starting ``heli-hil run`` has done its real-time set-up (SCHED_FIFO, memory locked:
    ``VmLck`` in /proc), the second of start-up work that takes a core; without the right to lock (no root,
    no memlock limit) until it has had the port open for twice HOST_SETTLE_S.  False on the timeout or its exit
    (below the relaxed arm_timeout_s: the host is still waiting when the processor runs)."""
    deadline = time.monotonic() + timeout
    opened = None
    while time.monotonic() < deadline:
        try:
            status = Path(f"/proc/{pid}/status").read_text()
        except OSError:
            return False
        if re.search(r"^State:\s+Z", status, flags=re.M):
            return False                    # it has exited (not reaped yet)
        if opened is None and port in _open_files(pid):
            opened = time.monotonic()
        m = re.search(r"^VmLck:\s+(\d+)", status, flags=re.M)
        if m and int(m.group(1)) > 0:
            time.sleep(HOST_SETTLE_S)       # the collector's pass after the lock
            return True
        if opened is not None and time.monotonic() - opened > 2 * HOST_SETTLE_S:
            return True
        time.sleep(0.05)
    return False


#: s: after the host's memory is locked, what its real-time set-up still does (gc.collect and freeze)
HOST_SETTLE_S = 0.5


def fly_pil(elf: Path, out: Path, rate: float, scenario: str, duration: float | None, rig: str | Path | None,
            echo=print) -> dict:
    """One PIL flight into ``out`` (host/, plant/, qemu.log); its host summary, with exit codes.

    The order: QEMU held at reset, the plant on UART1 (the board's hardware: there before the first
    sample), the host on UART0 waiting to arm, then the processor runs.  The host's start-up (imports,
    locking its memory, a collector's pass: a second of a core at SCHED_FIFO 80) comes before the
    firmware's first sample, as a lab PC's would come before a rig's power-on: started after it, that
    second of a busy core held the plant link up for 55 ms, past the default rig's 20-sample
    encoder_silent, and the firmware latched it before the host ever armed."""
    out.mkdir(parents=True, exist_ok=True)
    qemu = Qemu(elf, out / "qemu.log")
    plant = host = None
    code = None
    try:
        plant = _start(plant_argv(f"serial:{qemu.plant_pty}", out / "plant", rig, scenario), out / "plant.err")
        _wait_line(plant, "heli-rig plant: ready", 60.0)
        with open(out / "host.out", "wb") as host_out:
            host = subprocess.Popen(host_argv(f"serial:{qemu.host_pty}", out / "host", rate, scenario, duration,
                                              host_config(out)),
                                    cwd=REPO, env=child_env(), stdin=subprocess.DEVNULL, stdout=host_out,
                                    stderr=subprocess.STDOUT, start_new_session=True)
            t0 = time.monotonic()
            _host_settled(host.pid, qemu.host_pty)
            # QEMU looks for a pty's peer once a second (chardev/char-pty.c's timer) and drops what the
            # guest writes until it has seen one: both ends must be seen before the first sample
            time.sleep(max(0.0, PTY_POLL_S - (time.monotonic() - t0)))
            qemu.run()
            echo(f"pil: firmware running in qemu-system-arm ({MACHINE}, pid {qemu.pid}); host link "
                 f"serial:{qemu.host_pty}, plant link {qemu.plant_pty}")
            code = host.wait()
    finally:
        qemu_cpu = qemu.cpu_seconds()
        _stop(host)
        _stop(plant)
        qemu.kill()
    r = _result(out / "host", code)
    r["qemu_cpu_s"] = qemu_cpu
    try:
        r["plant"] = json.loads((out / "plant" / "plant_summary.json").read_text())
    except (OSError, ValueError):
        r["plant"] = None
    return r


def fly_python_rig(out: Path, rate: float, scenario: str, duration: float | None, rig: str | Path | None) -> dict:
    """The same flight against the Python ``heli-rig --bus serial:pty``."""
    out.mkdir(parents=True, exist_ok=True)
    argv = [sys.executable, "-m", "firmware_sim", "--bus", "serial:pty", "--scenario", scenario,
            "--log-dir", str(out / "rig")]
    if rig:
        argv += ["--config", str(rig)]
    rigp = _start(argv, out / "rig.err")
    host = None
    try:
        port = _wait_line(rigp, "heli-rig: serial port", 60.0).split()[-1]
        _wait_line(rigp, "heli-rig: ready", 60.0)
        host = subprocess.run(host_argv(f"serial:{port}", out / "host", rate, scenario, duration,
                                        host_config(out)),
                              cwd=REPO, env=child_env(), stdin=subprocess.DEVNULL, capture_output=True, text=True)
        (out / "host.out").write_text(host.stdout + host.stderr)
    finally:
        _stop(rigp)
    return _result(out / "host", host.returncode if host else None)


def _result(host_dir: Path, code: int | None) -> dict:
    try:
        s = json.loads((host_dir / "summary.json").read_text())
    except (OSError, ValueError):
        s = {}
    s["exit_code"] = code
    return s


def side_by_side(pil: dict, py: dict) -> str:
    rows = [f"{'':10s} {'index':5s} {'PIL (C on Cortex-M3)':>20s} {'Python heli-rig':>16s} {'ratio':>7s}"]
    for axis in ("elevation", "pitch"):
        a = (pil.get("tracking") or {}).get(axis) or {}
        b = (py.get("tracking") or {}).get(axis) or {}
        for k in INDICES:
            x, y = a.get(k), b.get(k)
            ratio = f"{x / y:.3f}" if isinstance(x, (int, float)) and isinstance(y, (int, float)) and y else "-"
            fx = f"{x:.5g}" if isinstance(x, (int, float)) else "-"
            fy = f"{y:.5g}" if isinstance(y, (int, float)) else "-"
            rows.append(f"{axis:10s} {k:5s} {fx:>20s} {fy:>16s} {ratio:>7s}")
    for name, s in (("PIL", pil), ("Python", py)):
        t = s.get("timing") or {}
        rows.append(f"{name}: exit {s.get('exit_code')}, {s.get('exit_reason', '?')}; ticks {t.get('ticks')}, "
                    f"overruns {t.get('overruns')}, faults {[f.get('kind') for f in s.get('faults', [])]}")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="./dev pil", description="fly ADRC against the firmware on an emulated Cortex-M3")
    ap.add_argument("--rate", type=float, default=500.0, help="the host's loop rate, Hz (default 500)")
    ap.add_argument("--rig", help="rig file: the firmware's configuration (compiled in) and the plant's, as "
                                  "it is (default: the Quanser rig with the PIL's watchdog of 1 s and "
                                  "encoder_silent after 2,000 samples, firmware_sim.pil.PIL_FIRMWARE)")
    ap.add_argument("--scenario", default="paper-attitude")
    ap.add_argument("--duration", type=float, help="stop the flights after S s")
    ap.add_argument("--out", default=str(REPO / "runs" / "pil"))
    ap.add_argument("--no-compare", action="store_true", help="fly only the PIL flight")
    args = ap.parse_args(argv)
    missing = missing_tools()
    if missing:
        print(f"pil: unavailable: missing {' '.join(missing)}: install them (sudo apt-get install "
              f"--no-install-recommends {' '.join(APT_PACKAGES)}) or let ./dev pil do it (PIL_INSTALL=1 ./dev pil)",
              file=sys.stderr)
        return 3
    out = Path(args.out)
    try:
        rig = args.rig if args.rig else pil_rig_file(out)
        if not args.rig:
            print(f"pil: rig: the Quanser rig at 1 kHz, the firmware's guards widened for an emulated rig: "
                  f"{', '.join(f'{k} {v:g}' for k, v in PIL_FIRMWARE.items())} ({rig})")
        elf = build_image(rig)
        print(f"pil: image {elf.relative_to(REPO) if elf.is_relative_to(REPO) else elf}")
        size = subprocess.run(["arm-none-eabi-size", str(elf)], capture_output=True, text=True).stdout
        print(size.rstrip())
        pil = fly_pil(elf, out / "pil", args.rate, args.scenario, args.duration, rig)
    except PilError as exc:
        print(f"pil: {exc}", file=sys.stderr)
        return 1
    flew = pil.get("exit_code") == 0
    print(f"pil: PIL flight {'flew' if flew else 'did not fly'} ({pil.get('exit_reason', 'no summary')}); "
          f"logs {out / 'pil'}")
    if not args.no_compare:
        py = fly_python_rig(out / "python", args.rate, args.scenario, args.duration, rig)
        print(side_by_side(pil, py))
    return 0 if flew else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
