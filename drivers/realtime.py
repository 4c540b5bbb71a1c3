"""Real-time settings for whichever process drives the wire (the host loop, the rig process).

Asked for, reported, never required: root on these machines gets SCHED_FIFO,
mlockall, a 1 ns timer slack and a CPU wake-up latency bound; an ordinary user
on a lab PC may get none of it, and the loops must still run.  SCHED_FIFO +
mlockall + a frozen collector took 1 kHz p99 lateness from ~580 us to ~50 us
here; the wake-up latency bound (below) took it to under 1 us.

The wake-up latency bound is the kernel's PM QoS request, ``/dev/cpu_dma_latency``
(Documentation/power/pm_qos_interface.rst; what cyclictest and LinuxCNC ask for):
while the file is held open with a value written, no idle CPU goes into an idle
state that takes longer than that to leave.  With 0 an idle CPU polls instead of
halting.  On a virtual machine a halted vCPU is given back to the hypervisor and
wakes cold (on these machines: 1 kHz over a pty, tick compute p50 114 -> 38 us,
lateness p99 395 -> 0.4 us, docs/realtime.md).  It is the process's request, not a
setting: the kernel drops it when the file is closed, which it is when the process
ends however it ends, so nothing of it outlives a run.  It costs power (and, on a
VM, the host's CPU time) while the loop runs.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import signal
import struct
import time
from dataclasses import dataclass, field

from .numbers import whole_number

PR_SET_TIMERSLACK = 29
#: the signals whichever process drives the wire takes as "stop safely" (motors to 0 V, the logs and summary
#: written, exit 0): Ctrl-C, a service manager's stop, and the hang-up of the terminal or ssh session it was
#: started from (whose default action would end the process mid-flight, with none of that done)
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def catch_stop_signals(handler) -> dict:
    """``handler`` for each of STOP_SIGNALS; the handlers it replaced, to put back.  A SIGHUP the process was
    started ignoring (``nohup``: the user asked that the session's end not stop it) stays ignored."""
    old = {}
    for s in STOP_SIGNALS:
        if s == signal.SIGHUP and signal.getsignal(s) == signal.SIG_IGN:
            continue
        old[s] = signal.signal(s, handler)
    return old
MCL_CURRENT, MCL_FUTURE = 1, 2
#: the PM QoS CPU latency request's device (a 32-bit binary value in us, held while the file is open)
CPU_LATENCY_DEVICE = "/dev/cpu_dma_latency"


@dataclass
class RealtimeReport:
    scheduler: str = "SCHED_OTHER"
    memory_locked: bool = False
    timer_slack_ns: int | None = None
    gc_frozen: bool = False
    #: the cyclic collector was off while the loop ran (freeze_gc); what it found once back on: objects
    #: in reference cycles made while it was off (a loop that makes none leaves 0; None: not yet)
    gc_disabled: bool = False
    gc_cycles_after: int | None = None
    cpu_requested: int | None = None
    #: the CPUs the process may run on after the request (all of them when none was asked)
    cpus: list[int] = field(default_factory=list)
    #: the CPU wake-up latency bound held (us; None: none asked for, or refused -- see notes)
    cpu_latency_us: int | None = None
    notes: list[str] = field(default_factory=list)
    _latency_fd: int | None = field(default=None, repr=False)

    def to_dict(self) -> dict:
        return {"scheduler": self.scheduler, "memory_locked": self.memory_locked,
                "timer_slack_ns": self.timer_slack_ns, "gc_frozen": self.gc_frozen,
                "gc_disabled": self.gc_disabled, "gc_cycles_after": self.gc_cycles_after,
                "cpu_requested": self.cpu_requested, "cpus": list(self.cpus),
                "cpu_latency_us": self.cpu_latency_us, "notes": list(self.notes)}


def available_cpus() -> list[int]:
    """The CPUs this process may be placed on (its affinity mask), or [] where that cannot be read."""
    try:
        return sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return []


def pin_cpu(cpu: int | None, rep: RealtimeReport) -> None:
    """Pin this process (its calling thread and the threads it starts later) to ``cpu``; say what came of it."""
    rep.cpu_requested = cpu
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {int(cpu)})
        except (AttributeError, OSError, ValueError) as exc:
            rep.notes.append(f"cpu {cpu} refused: {exc}")
    rep.cpus = available_cpus()


#: us: the largest CPU wake-up latency bound taken (the kernel's PM QoS takes an int32)
MAX_CPU_LATENCY_US = 2_000_000_000


def parse_cpu_latency(text: str) -> int | None:
    """``--cpu-latency-us``'s value: a whole number of us from 0 to MAX_CPU_LATENCY_US (ASCII digits
    only: not ``1_000``, ``+5`` nor ``٣``, which int() takes), or ``off`` (None); ValueError saying what
    is wrong otherwise."""
    text = str(text).strip()
    if text == "off":
        return None
    us = whole_number(text, MAX_CPU_LATENCY_US)
    if us is not None:
        return us
    raise ValueError(f"expected a whole number of us from 0 to {MAX_CPU_LATENCY_US}, or off, got {text!r}")


def hold_cpu_latency(us: int, rep: RealtimeReport, device: str = CPU_LATENCY_DEVICE) -> None:
    """Ask the kernel to keep every CPU's wake-up latency at or below ``us`` until ``release_realtime``
    (or the process's end) closes the request; say what came of it in ``rep``."""
    try:
        fd = os.open(device, os.O_WRONLY | os.O_CLOEXEC)
    except OSError as exc:
        rep.notes.append(f"cpu latency {us} us refused: {device}: {exc.strerror or exc}")
        return
    try:
        os.write(fd, struct.pack("=i", int(us)))
    except OSError as exc:
        os.close(fd)
        rep.notes.append(f"cpu latency {us} us refused: {device}: {exc.strerror or exc}")
        return
    rep._latency_fd = fd
    rep.cpu_latency_us = int(us)


def current_cpu_latency_us(device: str = CPU_LATENCY_DEVICE) -> int | None:
    """The bound in force now, the tightest of every process's requests (the kernel's default,
    2000 s, when there are none); None where it cannot be read."""
    try:
        fd = os.open(device, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        data = os.read(fd, 4)
    except OSError:
        return None
    finally:
        os.close(fd)
    return struct.unpack("=i", data)[0] if len(data) == 4 else None


def _libc():
    name = ctypes.util.find_library("c") or "libc.so.6"
    return ctypes.CDLL(name, use_errno=True)


def request_realtime(priority: int | None = 80, lock_memory: bool = True,
                     timer_slack_ns: int | None = 1, freeze_gc: bool = True, cpu: int | None = None,
                     cpu_latency_us: int | None = 0) -> RealtimeReport:
    """Ask for what helps a periodic loop; return what was obtained.

    ``freeze_gc``: collect, move what is alive out of the collector's reach (``gc.freeze``) and turn
    the cyclic collector off until ``release_realtime``, which collects once and says how many
    objects in reference cycles the loop left (``gc_cycles_after``).

    ``priority`` None leaves the scheduler alone.  ``cpu``: pin the process to that CPU
    (``os.sched_setaffinity``; None leaves it where the system puts it), so that the loop keeps its
    caches and another real-time process (the rig) can be kept to another core.  SCHED_RESET_ON_FORK keeps
    children (a rig started from a test, a plotting subprocess) off SCHED_FIFO.
    ``cpu_latency_us``: the CPU wake-up latency bound to hold (``hold_cpu_latency``; None asks none).
    Call it from the loop's own thread: the scheduler is per thread.
    """
    rep = RealtimeReport()
    pin_cpu(cpu, rep)
    if cpu_latency_us is not None:
        hold_cpu_latency(cpu_latency_us, rep)
    try:
        libc = _libc()
    except OSError as exc:  # not glibc: nothing to ask
        rep.notes.append(f"libc not loadable: {exc}")
        libc = None
    if priority is not None:
        try:
            policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
            os.sched_setscheduler(0, policy, os.sched_param(int(priority)))
            rep.scheduler = f"SCHED_FIFO {int(priority)}"
        except (PermissionError, OSError, AttributeError) as exc:
            rep.notes.append(f"SCHED_FIFO {priority} refused: {exc}")
    if libc is not None and timer_slack_ns is not None:
        if libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(int(timer_slack_ns)), 0, 0, 0) == 0:
            rep.timer_slack_ns = int(timer_slack_ns)
        else:
            rep.notes.append(f"timer slack refused: errno {ctypes.get_errno()}")
    if libc is not None and lock_memory:
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            rep.memory_locked = True
        else:
            rep.notes.append(f"mlockall refused: errno {ctypes.get_errno()}")
    if freeze_gc:
        gc.collect()
        gc.freeze()
        rep.gc_frozen = True
        # and off: the loop's objects are freed by reference counting, and a collection would be a
        # pause of its own in some tick (a loop that allocates little on a frozen heap rarely gets
        # one; a controller that allocates more would)
        if gc.isenabled():
            gc.disable()
            rep.gc_disabled = True
    return rep


def release_realtime(rep: RealtimeReport) -> None:
    """Back to an ordinary process after the loop (unfreeze, unlock, SCHED_OTHER, latency bound dropped)."""
    if rep._latency_fd is not None:
        try:
            os.close(rep._latency_fd)
        except OSError:
            pass
        rep._latency_fd = None
    if rep.gc_disabled and rep.gc_cycles_after is None:
        rep.gc_cycles_after = gc.collect()
        gc.enable()
    if rep.gc_frozen:
        gc.unfreeze()
    if rep.memory_locked:
        try:
            _libc().munlockall()
        except OSError:
            pass
    if rep.scheduler.startswith("SCHED_FIFO"):
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass


def sleep_until(deadline: float, clock=time.monotonic) -> None:
    """Sleep to an absolute ``time.monotonic`` deadline (never a relative period: that drifts ~8 % at 1 kHz).

    Since 3.11 ``time.sleep`` is clock_nanosleep on an absolute deadline it
    computes at call time, so this is absolute up to the one clock read.
    """
    dt = deadline - clock()
    if dt > 0:
        time.sleep(dt)
