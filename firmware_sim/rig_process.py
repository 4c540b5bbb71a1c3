"""``heli-rig --bus SPEC``: the virtual rig as its own real-time process on a transport.

Each period, on absolute deadlines: drain the transport into the firmware, run
the samples that are due, send what they produced.  Between samples the process
waits on the transport (``Transport.wait``, with the next sample's deadline as
its timeout) and hands each host frame to the firmware as it arrives, as a
microcontroller's receive interrupt would: a command is applied when it lands,
not at the next sample (RigStatus.latency measures from the sample to that
moment).  A transport that cannot wait is drained once a period.  The firmware
keeps the rig clock (seconds since this process powered the rig on); this loop
only maps ``time.monotonic`` onto it.

Real-time settings are asked for at priority 70, below the host's 80, so a
host and a rig on the same two cores never starve the host's loop; they are
never required.  Frames the transport rejected below the firmware (garbage
bytes, unknown ids) are added to the firmware's ``rejected`` counter, so
RigStatus.rejected counts everything the rig did not understand.
"""
from __future__ import annotations

import signal
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import TextIO

from drivers import realtime
from drivers.busspec import BusSpecError, parse_bus_spec
from drivers.transport import Transport, TransportError, open_pty_master, open_transport

from .firmware import RigFirmware, RigLog
from heli_plant.models import PlantError, make_plant
from heli_plant.params import RigConfigError
from .rig_config import RigSetup

RIG_PRIORITY = 70
#: at most this many frames taken from the bus per period, so a flooding host cannot stall the samples
MAX_DRAIN = 256
#: frames at most taken at a clean stop (a pty's line buffer holds about 300 frames)
FINAL_DRAIN = 64 * MAX_DRAIN
PTY_SPEC = "serial:pty"
#: s the line stays open after the final frames: closing a pty master discards what its reader has not
#: read yet (a UART would drain its FIFO), and the host should see the "motors off" RigStatus
FINAL_LINGER = 0.1


class RigUsageError(ValueError):
    """A bus spec or option the rig process cannot run with (exit 2)."""



def _on_bus(bus: str, exc: Exception) -> str:
    """A transport error naming the bus once (the transports' own messages start with their spec)."""
    return str(exc) if str(exc).startswith(str(bus)) else f"{bus}: {exc}"

def open_rig_transport(spec: str, out: TextIO, slcan: bool = False) -> Transport:
    """The rig's end of ``spec``; ``serial:pty`` makes a new pty and prints its slave path.

    With ``slcan`` the rig stands behind the pty as an SLCAN (LAWICEL) USB-CAN adapter would,
    for a host on python-can's ``slcan`` interface, instead of speaking the COBS framing.
    """
    if spec == PTY_SPEC:
        # no waiting for room on a full line: a rig whose host does not read drops frames, it never stalls
        tr, slave = open_pty_master(write_timeout=0.0)
        print(f"heli-rig: serial port {slave}", file=out, flush=True)
        if slcan:
            from drivers.slcan_device import SlcanDeviceTransport
            return SlcanDeviceTransport(tr.port, f"slcan-device:{slave}")
        return tr
    if slcan:
        raise RigUsageError("--slcan: the SLCAN adapter emulation needs --bus serial:pty")
    try:
        bs = parse_bus_spec(spec)
    except BusSpecError as exc:
        raise RigUsageError(f"--bus: {exc}") from None
    if bs.kind == "sim":
        raise RigUsageError("--bus sim: the embedded rig lives in the host's process; "
                            "heli-rig needs a real bus (serial:pty, serial:<port>, can:<interface>:<channel>)")
    try:
        return open_transport(bs)
    except BusSpecError as exc:
        raise RigUsageError(f"--bus: {exc}") from None


class _Stop:
    """Set by SIGINT/SIGTERM/SIGHUP; the loop looks at it once a period."""

    def __init__(self) -> None:
        self.signal: int | None = None

    def __call__(self, signum, frame) -> None:
        self.signal = signum


def run_rig(setup: RigSetup, bus: str, log_dir: str | None = None, duration: float | None = None,
            out: TextIO = sys.stdout, err: TextIO = sys.stderr, config_name: str = "default rig",
            slcan: bool = False, injection_clock: str = "power_on", cpu: int | None = None,
            cpu_latency_us: int | None = 0) -> int:
    """Run the rig until ``duration`` runs out or a signal; the process exit code (0, 1 or 2).

    ``injection_clock="arm"`` (``heli-rig --scenario``): the injections run from each arming; ``cpu``
    (``--cpu``) pins the process to that CPU, ``cpu_latency_us`` (``--cpu-latency-us``) the CPU wake-up
    latency bound it holds (drivers.realtime.hold_cpu_latency; None: none), both reported in
    rig_summary.json's ``realtime``."""
    if cpu is not None:
        cpus = realtime.available_cpus()
        if cpu < 0 or (cpus and cpu not in cpus):
            print(f"heli-rig: --cpu {cpu}: not a CPU this process may run on "
                  f"(available: {', '.join(map(str, cpus))})", file=err)
            return 2
    try:
        plant = make_plant(setup.params)
    except (PlantError, RigConfigError) as exc:
        print(f"heli-rig: {config_name}: [rig] model: {exc}", file=err)
        return 2
    try:
        tr = open_rig_transport(bus, out, slcan)
    except RigUsageError as exc:
        print(f"heli-rig: {exc}", file=err)
        return 2
    except TransportError as exc:
        print(f"heli-rig: {_on_bus(bus, exc)}", file=err)
        return 1
    try:
        log = RigLog(log_dir, setup.firmware.log_flush_rows) if log_dir else None
    except OSError as exc:
        tr.close()
        print(f"heli-rig: --log-dir {log_dir}: cannot write: {exc.strerror or exc}", file=err)
        return 2

    stop = _Stop()
    old = realtime.catch_stop_signals(stop)
    rt = realtime.request_realtime(priority=RIG_PRIORITY, cpu=cpu, cpu_latency_us=cpu_latency_us)
    mono = time.monotonic
    t0 = mono()
    fw = RigFirmware(plant, setup.firmware, setup.injection, log, injection_clock=injection_clock)
    T = fw.sample_period
    code, reason = 0, "duration"
    late = 0
    send, recv, receive, advance = tr.send, tr.recv, fw.receive, fw.advance
    wait = getattr(tr, "wait", None)
    stats = tr.stats
    seen_rejected = stats.rejected

    def drain(most: int, seen: int) -> int:
        """Hand up to ``most`` frames already on the line to the firmware, and the frames the transport
        rejected since ``seen`` to its counter; the transport's rejected count now."""
        for _ in range(most):
            f = recv(0)
            if f is None:
                break
            receive(f[0], f[1], f[2] - t0)
        if stats.rejected != seen:
            fw.count_rejected(stats.rejected - seen)
        return stats.rejected

    try:
        print("heli-rig: ready", file=out, flush=True)
        k = 0
        while True:
            seen_rejected = drain(MAX_DRAIN, seen_rejected)
            for fid, payload in advance(mono() - t0):
                send(fid, payload)
            if stop.signal is not None:
                reason = signal.Signals(stop.signal).name
                break
            if duration is not None and fw.now >= duration:
                break
            k += 1
            now = mono() - t0
            if now > (k + 1) * T:  # fell more than a period behind: skip ahead (advance catches the physics up)
                late += 1
                k = int(now / T) + 1
            if wait is None:
                realtime.sleep_until(t0 + k * T)
                continue
            due = t0 + k * T
            while True:   # the host's frames as they arrive, until the next sample is due
                left = due - mono()
                if left <= 0.0 or not wait(left):
                    break
                seen_rejected = drain(MAX_DRAIN, seen_rejected)
                if stop.signal is not None:
                    break
    except TransportError as exc:
        print(f"heli-rig: {_on_bus(bus, exc)}", file=err)
        code, reason = 1, f"transport failure: {exc}"
    except PlantError as exc:
        print(f"heli-rig: plant: {exc}", file=err)
        code, reason = 1, f"plant failure: {exc}"
    except OSError as exc:
        if log is not None and log.failed:   # its log could not be written (a full disk): it takes no more rows
            print(f"heli-rig: log: cannot write: {log.failed}: motors to 0 V", file=err)
            code, reason = 1, f"log failure: {log.failed}"
        else:                                # (its stdout closed under it: "ready" refused)
            print(f"heli-rig: {type(exc).__name__}: {exc}: motors to 0 V", file=err)
            code, reason = 1, f"{type(exc).__name__}: {exc}"
    finally:
        if code == 0:
            # a clean stop (a signal, the duration) first takes what already reached the line, so that
            # rig_rx.csv and the counters account for every frame a peer wrote before it went away
            try:
                drain(FINAL_DRAIN, seen_rejected)
            except (TransportError, OSError):   # (an OSError: the log failed now; RigLog takes no more)
                pass
        fw.stop_motors()
        # run (and log) the sample after the stop, whatever ended the run: the rig's own log then ends on
        # the motors at 0 V and disarmed (at most one period past the clock; a failed plant is not stepped)
        try:
            final = advance(max(mono() - t0, (fw.sample + 1) * T))
        except (PlantError, OSError):
            final = []
        if code == 0:
            try:  # tell the host the motors are off, if the line still carries it
                for fid, payload in final:
                    send(fid, payload)
                time.sleep(FINAL_LINGER)
            except TransportError:
                pass
        # clock_t0_monotonic: rig time 0 on time.monotonic (CLOCK_MONOTONIC, shared by the processes of
        # one machine), so that another process can put its own instants on the rig's clock
        realtime.release_realtime(rt)   # first: its report (the collector's count) goes in the summary
        try:
            written = fw.close({"bus": bus, "exit_reason": reason, "late_periods": late, "clock_t0_monotonic": t0,
                                "transport": asdict(tr.stats), "realtime": rt.to_dict()})
        finally:
            tr.close()
        if log is not None and written != Path(log.dir) / "rig_summary.json":
            print(f"heli-rig: rig_summary.json: cannot be written in {log.dir}: "
                  + (f"written to {written} instead" if written else "written nowhere"), file=err)
        for s, h in old.items():
            signal.signal(s, h)
    return code
