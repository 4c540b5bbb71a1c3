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

Used for a lockstep run of FOLLOW_MIN_ROWS ticks or more on two CPUs or more (``follower_for``): a
child's start (an interpreter and the mcap package, ~0.1 s) costs what ~5,000 rows do.
"""
from __future__ import annotations

import json
import os
import select
import subprocess
import sys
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


def follow(log_dir: str | Path, control, mcap: bool = True) -> int:
    """Write the flight's CSV logs (and telemetry.mcap) from its rows files until ``control`` ends (the
    module's docstring).  Exit status 0 when the flight ended it with its faults, 1 when it was gone."""
    log_dir = Path(log_dir)
    part = log_dir / ".telemetry.mcap.part"
    tel_csv, tim_csv = log_dir / "telemetry.csv", log_dir / "timing.csv"
    tel = _Records(rows_path(tel_csv), TELEMETRY_FORMAT, len(TELEMETRY_COLUMNS))
    tim = _Records(rows_path(tim_csv), TIMING_FORMAT, len(TIMING_COLUMNS))
    got: list[bytes] = []
    out = [open(tel_csv, "a", buffering=1 << 20, newline=""), open(tim_csv, "a", buffering=1 << 20, newline="")]
    mfh = open(part, "wb") if mcap else None
    try:
        m = _Messages(mfh, list(TELEMETRY_COLUMNS), list(TIMING_COLUMNS)) if mfh is not None else None
        rows: list[str] = []
        trows: list[str] = []
        done = False
        while True:
            lines, tlines = tel.take(), tim.take()
            if lines:
                out[0].write("".join(lines))
                out[0].flush()
            if tlines:
                out[1].write("".join(tlines))
                out[1].flush()
            if m is not None:
                rows += lines
                trows += tlines
                if done:   # the logs are closed: every row is in; a row without its timing row has none
                    m.lines(rows, trows[:len(rows)] + [None] * max(0, len(rows) - len(trows)))
                else:
                    n = min(len(rows), len(trows))
                    if n:
                        m.lines(rows[:n], trows[:n])
                        del rows[:n], trows[:n]
            if done:
                break
            readable, _, _ = select.select([control], [], [], FOLLOW_POLL_S)
            if readable:
                chunk = os.read(control.fileno(), 1 << 16)
                if chunk:
                    got.append(chunk)
                else:
                    done = True   # end of the control pipe: read the rows to their end, once more
        for fh in out:
            fh.close()
        if not got:   # the flight's process gone: the CSVs are what there is, and nobody is left to clean up
            for path in (tel_csv, tim_csv):
                rows_path(path).unlink(missing_ok=True)
            if mfh is not None:
                mfh.close()
                part.unlink()
            return 1
        if m is not None:
            m.finish(json.loads(b"".join(got)), read_events(log_dir))
            mfh.close()
            os.replace(part, log_dir / "telemetry.mcap")
        return 0
    except BaseException:
        if mfh is not None:
            mfh.close()
            part.unlink(missing_ok=True)
        raise
    finally:
        for fh in out:
            fh.close()
        tel.close()
        tim.close()


class Follower:
    """The child writing a lockstep flight's logs beside it (``follow``).  ``finish(faults)`` once the
    flight's logs are closed: True when it wrote them; False (said in one line on ``stderr``) when the
    caller should write them itself (``finish_logs``)."""

    def __init__(self, log_dir: Path, mcap: bool = True) -> None:
        log_dir = Path(log_dir).resolve()   # the child's working directory is not the caller's to rely on
        self._part = log_dir / ".telemetry.mcap.part"
        self.mcap = mcap
        root = str(Path(__file__).resolve().parents[1])
        env = dict(os.environ, PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))
        # a session of its own: a Ctrl-C or a SIGTERM to the flight's process group is the flight's to
        # handle (it stops safely, then finishes this child through its pipe), not the child's
        self._proc = subprocess.Popen([sys.executable, "-m", "heli_hil.log_beside", "--follow", str(log_dir)]
                                      + ([] if mcap else ["--no-mcap"]),
                                      stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                      env=env, start_new_session=True)

    def finish(self, faults: list[dict], stderr, timeout_s: float = 120.0) -> bool:
        p = self._proc
        what = "telemetry.csv, timing.csv" + (" and telemetry.mcap" if self.mcap else "")
        try:
            _, err = p.communicate(json.dumps(faults, default=str).encode(), timeout=timeout_s)
        except (OSError, ValueError, subprocess.TimeoutExpired) as exc:
            self.abandon()
            print(f"heli-hil: the logs' writer beside the flight failed ({type(exc).__name__}); "
                  f"writing {what} after the flight", file=stderr)
            return False
        if p.returncode != 0:
            self._part.unlink(missing_ok=True)
            lines = err.decode(errors="replace").strip().splitlines()
            print(f"heli-hil: the logs' writer beside the flight failed (exit {p.returncode}: "
                  f"{lines[-1] if lines else 'no message'}); writing {what} after the flight", file=stderr)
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


def follower_for(cfg, log_dir: Path) -> Follower | None:
    """A Follower for a run whose logs are written beside it (``beside_wanted``), None otherwise or when it
    cannot start (the flight then formats its rows files itself once it is over)."""
    if not beside_wanted(cfg):
        return None
    try:
        return Follower(log_dir, mcap=cfg.mcap)
    except OSError:
        return None


def finish_logs(logs, follower: Follower | None, faults: list[dict], mcap: bool, stderr) -> bool:
    """After the flight, its logs closed: the Follower's work taken, or done here.  ``logs``: the flight's
    CsvLogs.  Returns whether telemetry.mcap is written (False: the caller writes it, from the CSVs)."""
    binary = [log for log in logs if log.binary]
    ok = follower is not None and follower.finish(faults, stderr)
    for log in binary:
        if ok:
            rows_path(log.path).unlink(missing_ok=True)
        else:
            log.format_now()
    return ok and follower.mcap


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
