"""Real child processes for the tests: a clean environment, line-by-line stdout with timeouts, clean shutdown.

Shared by every test that needs a second process (a rig on a pty, a CAN hub, a
client of it).  Children get the parent's environment minus ``CAN_*`` (python-can
merges those into any bus argument not given; a developer's settings must not
leak into a test) and unbuffered output, so that a "ready" line is seen as soon
as it is printed.
"""
from __future__ import annotations

import os
import queue
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path
from typing import Optional, Sequence

REPO = Path(__file__).resolve().parents[1]


def clean_env(extra: Optional[dict] = None) -> dict:
    """The parent's environment without CAN_*, unbuffered, single-threaded BLAS, repo importable."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env["PYTHONUNBUFFERED"] = "1"
    env["OPENBLAS_NUM_THREADS"] = "1"
    env["PYTHONPATH"] = str(REPO) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    if extra:
        env.update(extra)
    return env


class Child:
    """A child process whose stdout is read line by line on a daemon thread.

    ``wait_for_line`` returns the first unread line containing a text, or raises
    AssertionError naming what was expected and what the child printed (and its
    stderr) if it does not come within the timeout or the child exits first.
    """

    def __init__(self, argv: Sequence[str], env: Optional[dict] = None, cwd: Optional[str] = None,
                 stdin=subprocess.DEVNULL, stderr_path: Optional[str] = None) -> None:
        self.argv = list(argv)
        self._stderr_file = open(stderr_path, "wb") if stderr_path else None
        self.proc = subprocess.Popen(
            self.argv, env=clean_env(env), cwd=cwd or str(REPO), stdin=stdin,
            stdout=subprocess.PIPE,
            stderr=self._stderr_file if self._stderr_file else subprocess.PIPE,
            start_new_session=True,  # a signal meant for the child never reaches pytest
        )
        self.lines: list[str] = []   # every stdout line so far
        self._q: "queue.Queue[Optional[str]]" = queue.Queue()
        self._stderr_chunks: list[bytes] = []
        self._pumps = [threading.Thread(target=self._pump_stdout, daemon=True)]
        if not self._stderr_file:
            self._pumps.append(threading.Thread(target=self._pump_stderr, daemon=True))
        for th in self._pumps:
            th.start()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def _pump_stdout(self) -> None:
        for raw in self.proc.stdout:
            line = raw.decode(errors="replace").rstrip("\n")
            self.lines.append(line)
            self._q.put(line)
        self._q.put(None)

    def _pump_stderr(self) -> None:
        for raw in self.proc.stderr:
            self._stderr_chunks.append(raw)

    def stderr_text(self) -> str:
        return b"".join(self._stderr_chunks).decode(errors="replace")

    def wait_for_line(self, contains: str, timeout: float = 10.0) -> str:
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"no line containing {contains!r} from {self.argv} within {timeout} s; "
                                     f"stdout {self.lines[-10:]!r}; stderr {self.stderr_text()[-2000:]!r}")
            try:
                line = self._q.get(timeout=min(left, 0.2))
            except queue.Empty:
                continue
            if line is None:
                self.proc.wait(timeout=5)
                raise AssertionError(f"{self.argv} exited (code {self.proc.returncode}) before printing "
                                     f"{contains!r}; stdout {self.lines[-10:]!r}; "
                                     f"stderr {self.stderr_text()[-2000:]!r}")
            if contains in line:
                return line

    def send_signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)

    def wait(self, timeout: float = 10.0) -> int:
        """The exit code, once the child has exited and its output has been read to its end (else a test
        reading ``lines`` or ``stderr_text()`` at once could find them short: seen, an empty stderr)."""
        code = self.proc.wait(timeout=timeout)
        for th in self._pumps:   # (a grandchild holding the pipes open must not hang the test: bounded)
            th.join(timeout=timeout)
        return code

    def terminate(self, timeout: float = 5.0) -> Optional[int]:
        """SIGTERM, then SIGKILL if it has not exited within ``timeout``; returns the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=timeout)
        for th in self._pumps:   # its output read to its end, as wait() does
            th.join(timeout=timeout)
        if self._stderr_file:
            self._stderr_file.close()
        return self.proc.returncode

    def __enter__(self) -> "Child":
        return self

    def __exit__(self, *exc) -> None:
        self.terminate()


def spawn_python(code: str, *args: str, **kw) -> Child:
    """Run a Python snippet (dedented) as ``python -c code args...`` in a clean environment."""
    return Child([sys.executable, "-c", textwrap.dedent(code), *args], **kw)


def spawn_module(module: str, *args: str, **kw) -> Child:
    """Run ``python -m module args...`` in a clean environment."""
    return Child([sys.executable, "-m", module, *args], **kw)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (the kernel picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_port(port: int, timeout: float = 15.0, host: str = "127.0.0.1", child: Optional[Child] = None) -> None:
    """Block until ``host:port`` accepts a TCP connection; AssertionError if not within ``timeout``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if child is not None and child.proc.poll() is not None:
            raise AssertionError(f"{child.argv} exited (code {child.proc.returncode}) before listening on {port}")
        try:
            with socket.create_connection((host, port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.05)
    raise AssertionError(f"nothing listening on {host}:{port} after {timeout} s")


def listening_addresses(port: int) -> list[str]:
    """Local IPv4/IPv6 addresses in LISTEN state on ``port``, from /proc/net/tcp{,6} (e.g. '127.0.0.1')."""
    out = []
    for path, v6 in (("/proc/net/tcp", False), ("/proc/net/tcp6", True)):
        try:
            rows = Path(path).read_text().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            f = row.split()
            local, state = f[1], f[3]
            addr_hex, port_hex = local.split(":")
            if state != "0A" or int(port_hex, 16) != port:
                continue
            raw = bytes.fromhex(addr_hex)
            if v6:
                # four little-endian 32-bit words
                b = b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4))
                out.append(socket.inet_ntop(socket.AF_INET6, b))
            else:
                out.append(socket.inet_ntop(socket.AF_INET, raw[::-1]))
    return out


def process_state(pid: int) -> str:
    """The state letter /proc gives the process (R, S, T stopped, Z, ...), or "gone"."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return "gone"
