"""Round trip of each transport: send -> echo in another process -> receive, through the project's transports.

What the runtime sees on the bus, per backend: one MotorCommand-sized frame
(8 bytes) sent with ``Transport.send``, answered by an echo peer
(``python -m heli_hil.bench._echo SPEC``, a second process) with an Encoders
frame of the same 8 bytes, received with ``Transport.recv``; one at a time,
after a warm-up.  A round trip with no answer within 0.5 s is counted lost.

- ``serial`` over a pty: this process holds the master (``open_pty_master``),
  the echo opens ``serial:<slave path>`` (COBS framing both ways).
- ``can:virtual``: python-can's virtual bus works inside one process only, so
  its echo runs on a thread here (the GIL is shared; said in the row).
- ``can:slcan`` over a pty: python-can's slcan interface here
  (``can:slcan:<slave path>``, opened with ``sleep_after_open=0`` by
  ``open_can_bus``), the rig's SLCAN adapter emulation (drivers.slcan_device) in the echo.
- ``can:remote``: a python-can-remote hub on 127.0.0.1 (a free port, a virtual
  channel); this process and the echo are both its clients.

A transport that cannot be measured gets a row with ``error`` instead of
figures.  Every child (echo, hub) is stopped on the way out, error or not.
Figures are one run on a noisy VM: medians and percentiles, not absolutes.
Run as ``python -m heli_hil.bench.transports [--quick] [-n N]``.
"""
from __future__ import annotations

import contextlib

import gc
import os
import select
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Optional

from drivers import protocol
from drivers.transport import Transport, open_pty_master, open_transport
from heli_hil.bench.timing import percentiles_us, print_table

REPO = Path(__file__).resolve().parents[2]
REPLY_ID = protocol.ENCODERS  # what the echo answers with (see _echo.py)
LOST_AFTER_S = 0.5
MAX_CONSECUTIVE_LOST = 10     # then the peer is taken for dead: an error row, not 1000 s of timeouts
READY_TIMEOUT_S = 15.0

COLUMNS = ["transport", "median_us", "p99_us", "max_us", "round_trips", "lost", "ref_us", "note", "error"]

#: median / p99 us measured earlier on these machines (shared/reference/platform-notes.md)
REFERENCE = {"serial (pty)": "25/80", "can:virtual": "34/81", "can:slcan (pty)": "208/329",
             "can:remote": "367/552"}


class BenchError(RuntimeError):
    """One transport cannot be measured (its one-line reason goes in the row)."""


# --- child processes -----------------------------------------------------------

def _child_env() -> dict:
    """This environment without CAN_* (python-can would merge them into bus arguments), repo importable."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env["PYTHONUNBUFFERED"] = "1"
    env["OPENBLAS_NUM_THREADS"] = "1"
    env["PYTHONPATH"] = str(REPO) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


class _Proc:
    """A child process in its own session; stderr kept in a temp file for error messages."""

    def __init__(self, argv: list[str], quiet: bool = False) -> None:
        self.argv = argv
        self._err = None if quiet else tempfile.TemporaryFile()
        self.proc = subprocess.Popen(
            argv, env=_child_env(), cwd=str(REPO), stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL if quiet else subprocess.PIPE,
            stderr=subprocess.DEVNULL if quiet else self._err,
            start_new_session=True)
        self._buf = b""

    def stderr_tail(self) -> str:
        if self._err is None:
            return ""
        try:
            self._err.seek(0)
            lines = self._err.read().decode(errors="replace").strip().splitlines()
        except (OSError, ValueError):
            return ""
        return lines[-1] if lines else ""

    def wait_ready(self, timeout: float = READY_TIMEOUT_S) -> str:
        """What follows ``READY `` on the child's first such stdout line."""
        fd = self.proc.stdout.fileno()
        deadline = time.monotonic() + timeout
        while True:
            while b"\n" in self._buf:
                line, _, self._buf = self._buf.partition(b"\n")
                text = line.decode(errors="replace").strip()
                if text.startswith("READY "):
                    return text[6:]
            left = deadline - time.monotonic()
            if left <= 0:
                raise BenchError(f"echo not ready within {timeout} s ({self.stderr_tail() or 'no stderr'})")
            if select.select((fd,), (), (), min(left, 0.2))[0]:
                data = os.read(fd, 4096)
                if not data:
                    self.proc.wait(timeout=2)
                    raise BenchError(f"echo exited (code {self.proc.returncode}) before ready: "
                                     f"{self.stderr_tail() or 'no stderr'}")
                self._buf += data

    def stop(self, timeout: float = 3.0) -> None:
        """SIGTERM, SIGKILL if still there after ``timeout``; this child only."""
        p = self.proc
        try:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(timeout=timeout)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(timeout=timeout)
        finally:
            if p.stdout is not None:
                p.stdout.close()
            if self._err is not None:
                self._err.close()


def _spawn_echo(spec: str) -> _Proc:
    return _Proc([sys.executable, "-m", "heli_hil.bench._echo", spec])


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start_hub(timeout: float = READY_TIMEOUT_S) -> tuple[_Proc, str]:
    """A python-can-remote hub on 127.0.0.1 (never 0.0.0.0), output to /dev/null: ``(process, url)``."""
    port = _free_port()
    hub = _Proc([sys.executable, "-m", "can_remote", "-i", "virtual", "-c", f"bench-{uuid.uuid4().hex[:8]}",
                 "-H", "127.0.0.1", "-p", str(port)], quiet=True)
    try:
        deadline = time.monotonic() + timeout
        while True:
            if hub.proc.poll() is not None:
                raise BenchError(f"python-can-remote hub exited (code {hub.proc.returncode}) before listening")
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                    break
            except OSError:
                if time.monotonic() > deadline:
                    raise BenchError(f"python-can-remote hub not listening on 127.0.0.1:{port} "
                                     f"after {timeout} s") from None
                time.sleep(0.05)
    except BaseException:
        hub.stop()
        raise
    return hub, f"ws://127.0.0.1:{port}/"


# --- the measurement -----------------------------------------------------------

def round_trips(tr: Transport, n: int, warmup: int, peer: Optional["_Proc"] = None) -> dict:
    """``warmup`` then ``n`` round trips, one at a time: percentiles (us) of the answered ones, and lost count.

    ``peer``, the echo process, is checked on every timeout: a dead echo ends the
    run at once (a pty master sees no hang-up, the slave being held open here).
    """
    enc = protocol.encode_motor_command
    clock = time.perf_counter
    send, recv = tr.send, tr.recv
    cmd = protocol.MOTOR_COMMAND
    samples = []
    lost = consecutive = stale = 0
    gc.collect()
    for i in range(warmup + n):
        payload = enc(1.25, -0.75, i & 0xFFFF, (i * 7) & 0xFFFF)  # unique per trip: a late answer is no answer
        t0 = clock()
        send(cmd, payload)
        deadline = t0 + LOST_AFTER_S
        t1 = t0
        while True:
            f = recv(deadline - t1)
            t1 = clock()
            if f is not None and f[0] == REPLY_ID and f[1] == payload:
                if i >= warmup:
                    samples.append(t1 - t0)
                consecutive = 0
                break
            if f is not None:
                stale += 1  # an answer to an earlier, lost trip (or a foreign frame): keep waiting
            if t1 >= deadline:
                if i >= warmup:
                    lost += 1
                consecutive += 1
                if peer is not None and peer.proc.poll() is not None:
                    raise BenchError(f"echo process exited (code {peer.proc.returncode}) after "
                                     f"{len(samples)} round trips: {peer.stderr_tail() or 'no stderr'}")
                if consecutive >= MAX_CONSECUTIVE_LOST:
                    raise BenchError(f"echo stopped answering: {consecutive} timeouts in a row "
                                     f"after {len(samples)} round trips")
                break
    pct = percentiles_us(samples, qs=(50, 99))
    return {"median_us": pct["p50"], "p99_us": pct["p99"], "max_us": pct["max"],
            "round_trips": len(samples), "lost": lost, "stale": stale, "tx_errors": tr.stats.tx_errors}


def _closing(stack: contextlib.ExitStack, thing, close: str):
    """Register ``thing.<close>()`` to run when the measurement ends, whatever happens; return ``thing``."""
    stack.callback(getattr(thing, close))
    return thing


def _serial(n: int, warmup: int) -> dict:
    with contextlib.ExitStack() as stack:
        tr, slave = open_pty_master()
        _closing(stack, tr, "close")
        echo = _closing(stack, _spawn_echo(f"serial:{slave}"), "stop")
        echo.wait_ready()
        return round_trips(tr, n, warmup, echo)


def _slcan(n: int, warmup: int) -> dict:
    with contextlib.ExitStack() as stack:
        echo = _closing(stack, _spawn_echo("slcan-adapter"), "stop")
        slave = echo.wait_ready()
        tr = _closing(stack, open_transport(f"can:slcan:{slave}"), "close")
        return round_trips(tr, n, warmup, echo)


def _remote(n: int, warmup: int) -> dict:
    with contextlib.ExitStack() as stack:
        hub, url = _start_hub()
        _closing(stack, hub, "stop")
        echo = _closing(stack, _spawn_echo(f"can:remote:{url}"), "stop")
        echo.wait_ready()
        tr = _closing(stack, open_transport(f"can:remote:{url}"), "close")
        return round_trips(tr, n, warmup, echo)


def _virtual(n: int, warmup: int) -> dict:
    spec = f"can:virtual:bench-{uuid.uuid4().hex[:8]}"
    tr = peer = None
    stop = threading.Event()
    thread = None
    try:
        peer = open_transport(spec)
        tr = open_transport(spec)

        def echo() -> None:
            recv, send = peer.recv, peer.send
            while not stop.is_set():
                f = recv(0.1)
                if f is not None and f[0] == protocol.MOTOR_COMMAND:
                    send(REPLY_ID, f[1])

        thread = threading.Thread(target=echo, name="virtual-echo", daemon=True)
        thread.start()
        return round_trips(tr, n, warmup)
    finally:
        stop.set()
        if thread is not None:
            thread.join(timeout=2)
        for t in (tr, peer):
            if t is not None:
                t.close()


CASES = [
    ("serial (pty)", _serial, "echo process on serial:<pty slave>; COBS framing"),
    ("can:virtual", _virtual, "echo on a THREAD in this process (virtual is in-process only)"),
    ("can:slcan (pty)", _slcan, "python-can slcan here; the rig's SLCAN adapter emulation (drivers.slcan_device) in the echo process"),
    ("can:remote", _remote, "hub on 127.0.0.1; bench and echo process both clients"),
]


def measure(quick: bool = False, n: Optional[int] = None, only: Optional[list[str]] = None) -> list[dict]:
    """One row per transport: median, p99 and max round trip in us, round trips, lost; or an ``error``."""
    n = n or (300 if quick else 2000)
    warmup = 30 if quick else 100
    rows = []
    for name, fn, note in CASES:
        if only and not any(o in name for o in only):
            continue
        row = {"transport": name, "ref_us": REFERENCE.get(name), "note": note}
        try:
            r = fn(n, warmup)
        except Exception as exc:  # any failure of one transport is its row, not the end of the run
            row["error"] = " ".join(f"{type(exc).__name__}: {exc}".split())[:200]
        else:
            extra = [f"{k} {r[k]}" for k in ("stale", "tx_errors") if r[k]]
            if extra:
                row["note"] = f"{note}; {', '.join(extra)}"
            row.update({k: r[k] for k in ("median_us", "p99_us", "max_us", "round_trips", "lost")})
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m heli_hil.bench.transports", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="300 round trips per transport instead of 2000")
    ap.add_argument("-n", type=int, default=None, help="round trips per transport")
    ap.add_argument("--only", action="append", help="transports whose name contains this (repeatable)")
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    if threading.current_thread() is threading.main_thread():
        # SIGTERM unwinds through the finally blocks too: the hub, unlike the echo, would outlive us
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(128 + signal.SIGTERM))
    t0 = time.monotonic()
    rows = measure(quick=args.quick, n=args.n, only=args.only)
    columns = COLUMNS if any("error" in r for r in rows) else COLUMNS[:-1]
    print_table(rows, columns, title="transport round trip, send -> echo -> receive, 8-byte frame "
                                     "(one run on this machine; ref_us = platform notes median/p99)")
    print(f"({time.monotonic() - t0:.1f} s)")
    return 1 if any("error" in r for r in rows) else 0


if __name__ == "__main__":
    raise SystemExit(main())
