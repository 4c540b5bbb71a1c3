"""A long lockstep flight's logs written beside it, by a child process on another CPU.

In lockstep nothing waits for the loop but the wall clock, so what the loop does not have to do is
time a run saves.  Beside such a flight the loop packs each row's values into a block
(``heli_hil.telemetry``, ``binary``) and hands the block to a hidden ``.<log>.rows`` file at each
flush; this child follows the rows files as they grow and writes from them

* ``telemetry.csv`` and ``timing.csv``, formatted with the loop's own formats: the same bytes;
* ``telemetry.mcap``, from those lines, the messages ``write_mcap`` writes after a flight from the
  CSV files (unless ``[log] mcap = false``): the same file.

The flight ends it through its pipe (``Follower.finish``): the faults as JSON, then the pipe's end.
It then formats the rest, finishes the MCAP (renamed from a part file when complete) and exits 0; the
flight removes the rows files.  A pipe that ends with nothing in it is the flight's process gone
(killed): the CSVs get every row that reached the rows files (all but the last 50 ms, as a killed
flight's own writer leaves them), the rows files go, and no MCAP is left, not even a part.  A child
that fails leaves the rows files to the flight, which formats them itself (``CsvLog.format_now``) and
writes the MCAP after the flight, said in one line.

Used for a lockstep run of FOLLOW_MIN_ROWS ticks or more on two CPUs or more (``follower_for``).  The
child is a fork of the flight's process when it has no other thread, C threads included (the usual
lockstep run: no scope, no control channel; heli_hil keeps OpenBLAS to one thread): it starts at once, with
nearly every module it needs already imported.  Otherwise it is a new
interpreter (``python -m heli_hil.log_beside --follow``), whose start (the interpreter and the mcap
package, ~0.1 s, ~5,000 rows' worth) it spends behind the flight and catches up on.  ``Follower.start``
says which, and summary.json's ``log_writer_start``.
"""
from __future__ import annotations

import gc
import json
import os
import select
import signal
import subprocess
import sys
import time
import traceback
from pathlib import Path

from .mcap_log import _Messages, read_events
from .telemetry import TELEMETRY_COLUMNS, TELEMETRY_FORMAT, TIMING_COLUMNS, TIMING_FORMAT, format_rows, rows_path

#: s between two reads of the growing rows files
FOLLOW_POLL_S = 0.005
#: rows of telemetry below which the logs are written in the flight's own process
FOLLOW_MIN_ROWS = 10_000


class _Records:
    """The whole float64 records a growing rows file has had appended since the last ``take``, formatted."""

    def __init__(self, path: Path, fmt: str, n_columns: int) -> None:
        self._fh = open(path, "rb")
        self.ino = os.fstat(self._fh.fileno()).st_ino   # the file this child follows, whatever the path is later
        self._fmt = fmt
        self._n = n_columns
        self._rec = 8 * n_columns
        self._rest = b""

    def take(self) -> list[str]:
        data = self._fh.read()
        if not data:
            return []
        data = self._rest + data
        cut = len(data) - len(data) % self._rec
        self._rest = data[cut:]
        return format_rows(self._fmt, self._n, data[:cut])

    def close(self) -> None:
        self._fh.close()


class _Lines:
    """The complete lines (without their newline) a growing file has had appended since the last ``take``,
    at most about ``limit`` bytes of them a take: the MCAP's queue is the CSV on disk, not this process's
    memory, however far the MCAP's writing falls behind the flight."""

    def __init__(self, path: Path) -> None:
        self._fh = open(path, "rb")
        self._rest = b""

    def take(self, limit: int = -1) -> list[str]:
        data = self._fh.read(limit)
        if not data:
            return []
        data = self._rest + data
        cut = data.rfind(b"\n") + 1
        self._rest = data[cut:]
        return data[:cut].decode().split("\n")[:-1]

    def close(self) -> None:
        self._fh.close()


#: bytes of each CSV the MCAP takes between two looks at the rows files (~1,500 telemetry rows)
MCAP_TAKE_BYTES = 1 << 18


def _unlink_if(path: Path, ino: int) -> None:
    """Remove ``path`` if it is still the file of inode ``ino`` (a later flight in the same directory has
    files of its own under the same names)."""
    try:
        if os.stat(path).st_ino == ino:
            path.unlink()
    except FileNotFoundError:
        pass


def part_path(log_dir: Path, pid: int) -> Path:
    """The MCAP of the child ``pid`` until it is complete: one a child, so that two never share one."""
    return Path(log_dir) / f".telemetry.mcap.{pid}.part"


def follow(log_dir: str | Path, control, mcap: bool = True) -> int:
    """Write the flight's CSV logs (and telemetry.mcap) from its rows files until ``control`` ends (the
    module's docstring).  Exit status 0 when the flight ended it with its faults, 1 when it was gone."""
    log_dir = Path(log_dir)
    part = part_path(log_dir, os.getpid())
    tel_csv, tim_csv = log_dir / "telemetry.csv", log_dir / "timing.csv"
    tel = _Records(rows_path(tel_csv), TELEMETRY_FORMAT, len(TELEMETRY_COLUMNS))
    tim = _Records(rows_path(tim_csv), TIMING_FORMAT, len(TIMING_COLUMNS))
    got: list[bytes] = []
    out = [open(tel_csv, "a", buffering=1 << 20, newline=""), open(tim_csv, "a", buffering=1 << 20, newline="")]
    readers: list = [tel, tim]
    mfh = open(part, "wb") if mcap else None
    try:
        m = None
        if mfh is not None:
            m = _Messages(mfh, list(TELEMETRY_COLUMNS), list(TIMING_COLUMNS))
            mtel, mtim = _Lines(tel_csv), _Lines(tim_csv)   # each CSV as it grows, its header first
            readers += [mtel, mtim]
        rows: list[str] = mtel.take(1 << 12)[1:] if m is not None else []
        trows: list[str] = mtim.take(1 << 12)[1:] if m is not None else []
        done = False
        while True:
            # the CSVs first, all there is: they stay a poll behind the flight whatever the MCAP's pace
            for records, fh in ((tel, out[0]), (tim, out[1])):
                lines = records.take()
                if lines:
                    fh.write("".join(lines))
                    fh.flush()
            behind = False
            while m is not None and not (done and not got):   # no MCAP for a flight that is gone
                new, tnew = mtel.take(MCAP_TAKE_BYTES), mtim.take(MCAP_TAKE_BYTES)
                rows += new
                trows += tnew
                n = min(len(rows), len(trows))
                if n:
                    m.lines(rows[:n], trows[:n])
                    del rows[:n], trows[:n]
                if not done:
                    behind = bool(new or tnew)
                    break
                if not new and not tnew:   # the logs are closed and all in: a row without its timing row has none
                    m.lines(rows, [None] * len(rows))
                    break
            if done:
                break
            readable, _, _ = select.select([control], [], [], 0.0 if behind else FOLLOW_POLL_S)
            if readable:
                chunk = os.read(control.fileno(), 1 << 16)
                if chunk:
                    got.append(chunk)
                else:
                    done = True   # end of the control pipe: read the rows to their end, once more
        for fh in out:
            fh.close()
        if m is not None:
            if got:
                m.finish(json.loads(b"".join(got)), read_events(log_dir))
            mfh.close()
            if got:
                os.replace(part, log_dir / "telemetry.mcap")
            else:
                part.unlink()
        # the CSVs are whole: the rows files go (a flight that is gone has nobody else to remove them)
        _unlink_if(rows_path(tel_csv), tel.ino)
        _unlink_if(rows_path(tim_csv), tim.ino)
        return 0 if got else 1
    except BaseException:
        if mfh is not None:
            mfh.close()
            part.unlink(missing_ok=True)
        raise
    finally:
        for fh in out:
            fh.close()
        for r in readers:
            r.close()


def _one_thread() -> bool:
    """Whether this process has no thread but the calling one, C threads included (/proc/self/task; where
    there is no /proc, never said: the child is then started afresh)."""
    try:
        return len(os.listdir("/proc/self/task")) == 1
    except OSError:
        return False


def _close_inherited(keep_below: int) -> None:
    """Close every descriptor from ``keep_below`` up: those /proc/self/fd lists (one close each, whatever the
    descriptor limit), or, without /proc, os.closerange up to the limit."""
    try:
        fds = [int(n) for n in os.listdir("/proc/self/fd")]
    except OSError:
        os.closerange(keep_below, os.sysconf("SC_OPEN_MAX"))
        return
    for fd in fds:
        if fd >= keep_below:
            try:
                os.close(fd)
            except OSError:   # the listing's own descriptor, closed already
                pass


class _ForkedChild:
    """``follow`` in a fork of this process, with what Follower takes of a subprocess.Popen: ``pid``,
    ``communicate``, ``returncode``, ``poll``, ``kill``, ``wait``.

    The child is as the exec'd one would be: a session of its own, SIGINT and SIGTERM ignored, the control
    pipe its stdin, /dev/null its stdout, a pipe to this process its stderr, no other file descriptor; the
    objects it inherits frozen out of the collector (no finaliser of one may close a descriptor the child has
    opened since); and it leaves through ``os._exit``: nothing this process had buffered or registered runs
    twice.  Only for a process of one thread (``_one_thread``, checked by Follower): a lock another thread
    held at the fork would stay held in the child.  A failed fork leaves no descriptor open."""

    def __init__(self, log_dir: Path, mcap: bool) -> None:
        fds: list[int] = []
        try:
            ctl_r, ctl_w = os.pipe()
            fds += (ctl_r, ctl_w)
            err_r, err_w = os.pipe()
            fds += (err_r, err_w)
            for stream in (sys.stdout, sys.stderr):   # nothing of this process's own output left to the child
                try:
                    stream.flush()
                except (OSError, ValueError, AttributeError):
                    pass
            pid = os.fork()
        except BaseException:
            for fd in fds:
                os.close(fd)
            raise
        if pid == 0:   # the child: never returns
            code = 1
            try:
                gc.freeze()
                os.setsid()
                for sig in (signal.SIGINT, signal.SIGTERM):
                    signal.signal(sig, signal.SIG_IGN)
                devnull = os.open(os.devnull, os.O_RDWR)
                os.dup2(ctl_r, 0)
                os.dup2(devnull, 1)
                os.dup2(err_w, 2)
                _close_inherited(3)
                sys.stderr = open(2, "w", closefd=False)
                code = follow(log_dir, open(0, "rb", buffering=0, closefd=False), mcap=mcap)
            except BaseException:   # noqa: BLE001 - said on its stderr, as the exec'd child's traceback is
                try:
                    traceback.print_exc()
                    sys.stderr.flush()
                except BaseException:   # noqa: BLE001
                    pass
            finally:
                os._exit(code)
        os.close(ctl_r)
        os.close(err_w)
        os.set_blocking(ctl_w, False)
        self.pid = pid
        self.returncode: int | None = None
        self._ctl, self._err = ctl_w, err_r
        #: where the child is done when its exit status cannot be had (SIGCHLD ignored: reaped for us)
        self._rows = (rows_path(log_dir / "telemetry.csv"), rows_path(log_dir / "timing.csv"))

    def communicate(self, data: bytes, timeout: float) -> tuple[None, bytes]:
        """``data`` down the control pipe and its end (all that a child gone early takes), then the child's
        stderr to its end and its exit status, within ``timeout`` s (subprocess.TimeoutExpired after it)."""
        deadline = time.monotonic() + timeout

        def wait_for(fd: int, event: int) -> None:
            poller = select.poll()
            poller.register(fd, event)
            while True:
                left = deadline - time.monotonic()
                if left <= 0.0:
                    raise subprocess.TimeoutExpired(f"heli_hil.log_beside (pid {self.pid})", timeout)
                if poller.poll(left * 1000.0):
                    return
        try:
            view = memoryview(data)
            while view:
                wait_for(self._ctl, select.POLLOUT)
                try:
                    view = view[os.write(self._ctl, view):]
                except BlockingIOError:
                    continue
                except BrokenPipeError:   # the child has gone: what it said is on its stderr
                    break
        finally:
            os.close(self._ctl)
            self._ctl = -1
        err: list[bytes] = []
        try:
            while True:
                wait_for(self._err, select.POLLIN)
                chunk = os.read(self._err, 1 << 16)
                if not chunk:
                    break
                err.append(chunk)
        finally:
            os.close(self._err)
            self._err = -1
        self.wait()
        return None, b"".join(err)

    def _reaped(self) -> int:
        # SIGCHLD ignored (a parent's setting, inherited): the kernel reaped the child and its status is gone;
        # done is what it leaves when it has finished (its rows files removed), else a failure
        return 0 if not any(p.exists() for p in self._rows) else 1

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:
                self.returncode = self._reaped()
            else:
                if pid:
                    self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def kill(self) -> None:
        if self.returncode is None:
            try:
                os.kill(self.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass

    def wait(self) -> int:
        if self.returncode is None:
            try:
                self.returncode = os.waitstatus_to_exitcode(os.waitpid(self.pid, 0)[1])
            except ChildProcessError:
                self.returncode = self._reaped()
        for fd in (self._ctl, self._err):
            if fd >= 0:
                os.close(fd)
        self._ctl = self._err = -1
        return self.returncode


class Follower:
    """The child writing a lockstep flight's logs beside it (``follow``).  ``finish(faults)`` once the
    flight's logs are closed: True when it wrote them; False when the caller should write them itself
    (``finish_logs``), with ``failure`` saying why.  ``start``: "fork" or "exec" (the module's docstring)."""

    def __init__(self, log_dir: Path, mcap: bool = True) -> None:
        log_dir = Path(log_dir).resolve()   # the child's working directory is not the caller's to rely on
        self.mcap = mcap
        self.failure: str | None = None
        if hasattr(os, "fork") and _one_thread():
            self.start = "fork"
            self._proc = _ForkedChild(log_dir, mcap)
        else:
            self.start = "exec"
            root = str(Path(__file__).resolve().parents[1])
            env = dict(os.environ, PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))
            # a session of its own: a Ctrl-C or a SIGTERM to the flight's process group is the flight's to
            # handle (it stops safely, then finishes this child through its pipe), not the child's
            self._proc = subprocess.Popen([sys.executable, "-m", "heli_hil.log_beside", "--follow", str(log_dir)]
                                          + ([] if mcap else ["--no-mcap"]),
                                          stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.PIPE, env=env, start_new_session=True)
        self._part = part_path(log_dir, self._proc.pid)
        self._rows = (rows_path(log_dir / "telemetry.csv"), rows_path(log_dir / "timing.csv"))

    def finish(self, faults: list[dict], timeout_s: float = 120.0) -> bool:
        p = self._proc
        try:
            _, err = p.communicate(json.dumps(faults, default=str).encode(), timeout=timeout_s)
        except (OSError, ValueError, subprocess.TimeoutExpired) as exc:
            self.abandon()
            self.failure = f"the logs' writer beside the flight failed ({type(exc).__name__})"
            return False
        if p.returncode != 0:
            self._part.unlink(missing_ok=True)
            lines = err.decode(errors="replace").strip().splitlines()
            self.failure = (f"the logs' writer beside the flight failed (exit {p.returncode}: "
                            f"{lines[-1] if lines else 'no message'})")
            return False
        if any(p.exists() for p in self._rows):   # exit 0 as a Popen under SIGCHLD ignored says it, not done
            self._part.unlink(missing_ok=True)
            self.failure = "the logs' writer beside the flight ended without finishing them"
            return False
        return True

    def abandon(self) -> None:
        """The child ended, its MCAP left unwritten (the rows files are the flight's: ``finish_logs``)."""
        p = self._proc
        if p.poll() is None:
            p.kill()
        p.wait()
        self._part.unlink(missing_ok=True)


def beside_wanted(cfg) -> bool:
    """A lockstep run of FOLLOW_MIN_ROWS ticks or more on a machine (a CPU set) of two CPUs or more, unless
    ``[log] beside = false`` (runs that fill the CPUs themselves: compare's and sweep's workers): its logs
    are written beside it.  A real-time flight's never are: nothing may compete with its loop."""
    if not cfg.log_beside or cfg.effective_clock() != "lockstep":
        return False
    if cfg.effective_duration() * cfg.rate_hz < FOLLOW_MIN_ROWS:
        return False
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    return cpus >= 2


def follower_for(cfg, log_dir: Path) -> Follower | str | None:
    """A Follower for a run whose logs are written beside it (``beside_wanted``), None for a run whose are
    not, or, when the child cannot start, why (a str: the flight then formats its rows itself afterwards)."""
    if not beside_wanted(cfg):
        return None
    try:
        return Follower(log_dir, mcap=cfg.mcap)
    except OSError as exc:
        return f"the logs' writer beside the flight could not start ({type(exc).__name__}: {exc})"


def finish_logs(logs, follower: Follower | str | None, faults: list[dict], stderr) -> tuple[bool, str | None]:
    """After the flight, its logs closed: the child's work taken, or done here.  ``logs``: the flight's
    CsvLogs; ``follower``: what ``follower_for`` gave.  Returns whether telemetry.mcap is written (else the
    caller writes it, from the CSVs) and, when the flight wrote the logs itself, why (said in one line)."""
    binary = [log for log in logs if log.binary]
    if isinstance(follower, Follower) and follower.finish(faults):
        for log in binary:
            rows_path(log.path).unlink(missing_ok=True)   # the child's already, unless it was killed after
        return follower.mcap, None
    why = follower.failure if isinstance(follower, Follower) else follower or "no writer beside the flight"
    names = ", ".join(log.path.name for log in binary)
    print(f"heli-hil: {why}; writing {names} after the flight", file=stderr)
    for log in binary:   # each on its own: one that cannot be written keeps its rows, the next is still tried
        try:
            log.format_now()
        except OSError as exc:
            print(f"heli-hil: writing {log.path}: {type(exc).__name__}: {exc}; its rows are kept in "
                  f"{rows_path(log.path)}", file=stderr)
    return False, why


def _main(argv) -> int:
    if argv[:1] == ["--follow"] and len(argv) in (2, 3) and argv[2:] in ([], ["--no-mcap"]):
        import signal
        for sig in (signal.SIGINT, signal.SIGTERM):   # it ends when its pipe does (the flight's process gone)
            signal.signal(sig, signal.SIG_IGN)
        return follow(argv[1], sys.stdin.buffer, mcap=argv[2:] != ["--no-mcap"])
    print("usage: python -m heli_hil.log_beside --follow LOG_DIR [--no-mcap] (the faults as JSON on stdin)",
          file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
