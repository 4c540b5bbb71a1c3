"""The flying process's side of the scope: bind, create the ring, start the server, tee the sinks.

``start_scope(cfg, out)`` runs before the flight and raises ConfigError (exit 2, no flight) when
the scope cannot come up: a port in use, an address not of this machine, a server that dies or
stays silent.  Then the runner wraps its telemetry and timing sinks (``tee``), tells the scope
its loop (``attach``: the phase becomes ``arming``, and the loop's and link's counters are
published every STATUS_EVERY records), and after the flight ``finish`` writes the end (exit
reason, faults), gives the server a moment to read the rest and show it, stops the server and
returns what goes into summary.json under ``scope``.
"""
from __future__ import annotations

import errno
import os
import secrets
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from ..schema import ConfigError
from .config import DEFAULT_HOST, ScopeConfig
from .ring import (ARMING, ENDED, W_FINAL_ACK, W_FINAL_SEQ, W_HEARTBEAT, W_LOST, W_READ, W_STOPS, Ring,
                   make_tees)

#: how long the server has to come up before the flight is refused: a liveness limit, not a speed one (the
#: server is a Python process importing its HTTP stack: seconds on a quiet machine, over 15 s on a loaded one)
READY_TIMEOUT_S = 60.0
#: after the flight, how long the server has to read the last records and show the end
DRAIN_TIMEOUT_S = 1.0


def _url_host(host: str) -> str:
    return f"[{host}]" if ":" in host else host


def _bind(scfg: ScopeConfig) -> socket.socket:
    fam = socket.AF_INET6 if ":" in scfg.host else socket.AF_INET
    sock = socket.socket(fam, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)   # a rerun at once: TIME_WAIT is no conflict
    where = f"scope {_url_host(scfg.host)}:{scfg.port}"
    try:
        sock.bind((scfg.host, scfg.port))
        sock.listen(16)
    except OSError as exc:
        sock.close()
        if exc.errno == errno.EADDRINUSE:
            why = "address already in use (another scope or server is there: --scope HOST:PORT picks another)"
        elif exc.errno == errno.EADDRNOTAVAIL:
            why = "not an address of this machine"
        elif exc.errno == errno.EACCES:
            why = "permission denied (ports below 1024 need privileges)"
        else:
            why = exc.strerror or str(exc)
        raise ConfigError(f"{where}: {why}") from None
    return sock


class Scope:
    def __init__(self, scfg: ScopeConfig, ring: Ring, proc: subprocess.Popen, host: str, port: int,
                 token: str | None, log_path: Path | None) -> None:
        self.cfg = scfg
        self.ring = ring
        self.proc = proc
        self.host = host
        self.port = port
        self.token = token
        self.log_path = log_path
        self.url = f"http://{_url_host(host)}:{port}/"
        self._loop = None
        self._closed = False
        self._result: dict | None = None

    # -- before the flight ---------------------------------------------------------------------
    def tee(self, telemetry, timing_log):
        """The sinks to hand the loop: each row goes to its log, then into the ring."""
        return make_tees(self.ring, telemetry, timing_log, self._status)

    def attach(self, loop) -> None:
        self._loop = loop
        self.ring.write_status(self._status())
        self.ring.set_phase(ARMING)

    def _status(self):
        loop = self._loop
        if loop is None:
            return (0,) * 16
        link = loop.link
        st = getattr(link.transport, "stats", None)
        sup = loop.sup
        return (loop.ticks, loop.missed, loop.overruns, getattr(st, "rx", 0), getattr(st, "rejected", 0),
                getattr(st, "tx_errors", 0), link.missed, link.superseded, link.status_flags, link.status_fault,
                getattr(sup, "clamped_ticks", 0), getattr(sup, "slewed_ticks", 0),
                getattr(link, "foreign_frames", 0), getattr(link, "commands_sent", 0), loop.flight_time,
                link.status_age)

    # -- after it -----------------------------------------------------------------------------
    def finish(self, exit_reason: str, faults: list) -> dict:
        """Show the end, let the server catch up, stop it; return the summary's ``scope`` entry."""
        if self._result is not None:
            return self._result
        ring = self.ring
        result: dict = {"url": self.url}
        alive = False
        try:
            if self._loop is not None:
                ring.write_status(self._status())
            ring.write_final({"exit_reason": exit_reason, "faults": faults})
            ring.set_phase(ENDED)
            end = time.monotonic() + DRAIN_TIMEOUT_S
            fseq = ring.q[W_FINAL_SEQ]
            while time.monotonic() < end and self.proc.poll() is None:
                if ring.q[W_FINAL_ACK] == fseq and ring.q[W_READ] >= ring.written:
                    break
                time.sleep(0.01)
            written = ring.written
            read, lost = int(ring.q[W_READ]), int(ring.q[W_LOST])
            taken = read - lost
            alive = self.proc.poll() is None
            result = {"url": self.url, "token_required": self.token is not None,
                      "records": written, "taken": taken, "missed": written - taken,
                      "overwritten_before_read": lost, "unread_at_end": written - read,
                      "stop_requests": int(ring.q[W_STOPS]),
                      "ring_capacity": ring.capacity}
        finally:
            code = self.close()
        if alive:
            result["server"] = "ran to the end"
        elif code is not None and code < 0:
            result["server"] = f"ended early (killed by {signal.Signals(-code).name})"
        else:
            result["server"] = f"ended early (exit {code})"
        if self.log_path is not None:
            result["log"] = str(self.log_path)
        self._result = result
        return result

    def close(self) -> int | None:
        """Stop the server (SIGTERM, then SIGKILL) and remove the ring; returns the server's exit code."""
        if self._closed:
            return self.proc.returncode
        self._closed = True
        alive = self.proc.poll() is None
        if alive:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5.0)
        code = self.proc.returncode if not alive else 0
        self.ring.close()
        return code


def start_scope(cfg, out=None) -> Scope:
    """Start the scope of ``cfg.scope`` for this run; ConfigError when it cannot come up."""
    scfg: ScopeConfig = cfg.scope
    out = sys.stdout if out is None else out
    token = scfg.token
    operate = getattr(cfg, "operate", None)
    operating = operate is not None and operate.enabled
    # Off 127.0.0.1 a token always; on it too when the page can steer the flight (--operate): any local
    # user can reach 127.0.0.1, and the control socket's 0600 is the flight's user alone
    if token is None and (scfg.host != DEFAULT_HOST or operating):
        token = secrets.token_urlsafe(18)
    sock = _bind(scfg)
    host, port = sock.getsockname()[:2]
    ring = None
    proc = None
    log_path = None
    try:
        ring = Ring.create(cfg.rate_hz)
        env = {k: v for k, v in os.environ.items() if k != "HELI_SCOPE_TOKEN"}
        if token:
            env["HELI_SCOPE_TOKEN"] = token      # not on the command line, where ps shows it
        pkg_root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = pkg_root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        stderr = subprocess.DEVNULL
        log_dir = getattr(cfg, "log_dir", None)
        if log_dir is not None:
            log_path = Path(log_dir) / "scope.log"
            stderr = open(log_path, "w")
        clock = cfg.effective_clock() if hasattr(cfg, "effective_clock") else ""
        control = ["--control", str(Path(log_dir) / "control.sock")] if operating and log_dir is not None else []
        try:
            proc = subprocess.Popen(
                [sys.executable, "-m", "heli_hil.scope.server", "--shm", ring.name, "--fd", str(sock.fileno()),
                 "--parent", str(os.getpid()), "--window", f"{scfg.window_s:g}", "--clock", clock, *control],
                pass_fds=(sock.fileno(),), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=stderr,
                env=env, close_fds=True)
        finally:
            if stderr is not subprocess.DEVNULL:
                stderr.close()
        end = time.monotonic() + READY_TIMEOUT_S
        while ring.d[W_HEARTBEAT] == 0.0:
            if proc.poll() is not None:
                tail = ""
                if log_path is not None and log_path.exists():
                    lines = log_path.read_text(errors="replace").strip().splitlines()
                    tail = f": {lines[-1]}" if lines else ""
                raise ConfigError(f"scope {_url_host(host)}:{port}: the scope server exited "
                                  f"(code {proc.returncode}) before it came up{tail}")
            if time.monotonic() > end:
                raise ConfigError(f"scope {_url_host(host)}:{port}: the scope server did not come up "
                                  f"within {READY_TIMEOUT_S:g} s")
            time.sleep(0.01)
    except BaseException as exc:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        if ring is not None:
            ring.close()
        if isinstance(exc, OSError):   # no shared memory, no process: still one line, no flight
            raise ConfigError(f"scope {_url_host(host)}:{port}: cannot start the scope server: {exc}") from None
        raise
    finally:
        sock.close()   # the server has its own copy
    scope = Scope(scfg, ring, proc, host, port, token, log_path)
    shown = scope.url + (f"?token={token}" if token else "")
    print(f"heli-hil: scope at {shown}  (pid {proc.pid}; its Stop button is the safe stop, as Ctrl-C)",
          file=out, flush=True)
    return scope
