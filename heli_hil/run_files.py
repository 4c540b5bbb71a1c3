"""The files a flight leaves in its log directory, so that a directory holds one flight's.

A run into a directory that holds an earlier one rewrites the files it writes; the ones it does not
write would stand beside it and be read as its own: ``events.csv`` of an earlier flight flown with the
control channel (``heli-hil plot`` draws its requests, ``write_mcap`` puts them in telemetry.mcap), an
earlier telemetry.mcap when ``[log] mcap`` is off, the embedded rig's files after a flight off bus sim
(``heli-hil compare`` reads rig_summary.json's injection), a CAN log in another format, the earlier
flight's plot.  So the earlier run's files are removed before the new run writes its first, by these
names only: nothing else in the directory is touched.

A bus that cannot be opened (a mistyped device, an adapter unplugged) is found before that: the
earlier run is then left as it was, and the attempt's summary goes elsewhere (heli_hil.runner).

A directory another flight is writing to is refused (LogDirLock): clearing it, or rewriting its files,
would lose that flight's logs under it.
"""
from __future__ import annotations

import fcntl
import os
from pathlib import Path

from .config import CAN_LOG_FORMATS
from .schema import ConfigError

#: every file ``heli-hil run`` writes in its log directory, in the order it lists them; the embedded
#: rig's are last
RUN_FILES = ("summary.json", "telemetry.csv", "timing.csv", "telemetry.mcap", "events.csv",
             *(f"frames.{fmt}" for fmt in CAN_LOG_FORMATS if fmt != "none"),
             "rig_log.csv", "rig_rx.csv", "rig_summary.json")
#: what clearing an earlier run removes: its files and its plot (``heli-hil plot``'s default)
EARLIER_RUN_FILES = (*RUN_FILES, "plot.png")
#: the embedded rig's (bus sim) among them
RIG_FILES = ("rig_log.csv", "rig_rx.csv", "rig_summary.json")


def run_files(log_dir: Path) -> list[str]:
    """The names of RUN_FILES present in ``log_dir``, in RUN_FILES' order."""
    return [name for name in RUN_FILES if (Path(log_dir) / name).is_file()]


def holds_a_run(log_dir: Path) -> bool:
    """Whether ``log_dir`` holds an earlier run: its telemetry.csv, which every run that reached its bus
    writes (a directory with only, say, a plot.png of the user's own is not a run's, nor one with only the
    summary.json of an attempt whose bus could not be opened: the next attempt's replaces it)."""
    return (Path(log_dir) / "telemetry.csv").is_file()


def clear_earlier_run(log_dir: Path) -> None:
    """Remove an earlier run's files from ``log_dir`` (EARLIER_RUN_FILES, nothing else), when it holds one.
    A file that cannot be removed raises its OSError: the run is then not flown into a directory it
    cannot make its own."""
    if not holds_a_run(log_dir):
        return
    live_rig = _rig_writing(Path(log_dir))
    for name in EARLIER_RUN_FILES:
        if live_rig and name in RIG_FILES:   # a heli-rig sharing the directory is writing them: its own
            continue
        path = Path(log_dir) / name
        if path.is_file() or path.is_symlink():
            try:
                path.unlink()
            except FileNotFoundError:
                pass
            except OSError as exc:
                raise OSError(exc.errno, f"the earlier run's {name} cannot be removed: {exc.strerror}",
                              str(path)) from None


def _rig_writing(log_dir: Path) -> bool:
    """Whether a rig process holds ``log_dir``'s rig_log.csv (firmware_sim.firmware: a rig writing its log
    holds an exclusive flock on it)."""
    try:
        fd = os.open(log_dir / "rig_log.csv", os.O_RDONLY | os.O_CLOEXEC | os.O_NONBLOCK)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return False
    finally:
        os.close(fd)   # (and the lock just taken with it)
    return False


class LogDirLock:
    """The log directory held by this run while it flies and writes: an exclusive ``flock`` on the
    directory itself (no lock file left behind; the kernel lets go when the process ends, however it
    ends).  Another run into the same directory meanwhile is a ConfigError (exit 2) before it touches
    anything.  A file system that has no such locks (some network mounts) flies unlocked."""

    def __init__(self, log_dir: Path, busy: str | None = None) -> None:
        self.log_dir = Path(log_dir)
        #: the refusal when another holds it
        self.busy = busy or (f"log directory {str(self.log_dir)!r}: another flight is writing to it (its logs "
                             f"would be lost under it): give this one another --log-dir, or wait for it to end")
        self._fd: int | None = None

    def __enter__(self) -> "LogDirLock":
        try:
            fd = os.open(self.log_dir, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
        except OSError as exc:
            raise ConfigError(f"log directory {str(self.log_dir)!r}: cannot be opened: {exc.strerror or exc}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise ConfigError(self.busy) from None
        except OSError:   # no flock here (ENOLCK, EINVAL on some network file systems): unlocked
            pass
        self._fd = fd
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            os.close(self._fd)   # (the lock goes with it)
            self._fd = None

    __del__ = __exit__   # (a holder that goes out of scope lets go too)
