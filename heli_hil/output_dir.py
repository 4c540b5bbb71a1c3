"""The output directory of a batch command (``heli-hil compare``, ``heli-hil sweep``): one directory, one
result.

A run of the command into a directory that holds an earlier one's removes that one's files first (by the
names the command writes, nothing else), so that no earlier run's figure or log stands beside the new
ones and a report never links what this run did not make; a directory that holds anything else is
refused (a mistyped ``--out`` must not empty a user's directory).  A marker written first says whose the
directory is, so that one whose run was interrupted is still taken back.
"""
from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from .run_files import LogDirLock
from .schema import ConfigError


@dataclass(frozen=True)
class OutputDir:
    command: str              # "sweep", "compare"
    files: tuple[str, ...]    # what it writes at the top (the first is its report: a directory holding it is its)
    dirs: tuple[str, ...]     # the directories it fills

    @property
    def marker(self) -> str:
        return f".heli-hil-{self.command}"

    def check(self, out: Path) -> None:
        """A ConfigError (exit 2) for a directory this command must not write into; nothing touched."""
        out = Path(out)
        if out.exists() and not out.is_dir():
            raise ConfigError(f"--out: {str(out)!r} exists and is not a directory")
        if out.is_dir() and any(out.iterdir()) and not ((out / self.files[0]).is_file() or
                                                        (out / self.marker).is_file()):
            raise ConfigError(f"--out: {str(out)!r} holds other files than a {self.command}'s (no {self.files[0]}): "
                              f"name a new or empty directory")
        probe = out
        while not probe.exists() and probe.parent != probe:
            probe = probe.parent
        if not probe.is_dir():
            raise ConfigError(f"--out: {str(out)!r} cannot be made: {str(probe)!r} is not a directory")
        if not os.access(probe, os.W_OK):
            raise ConfigError(f"--out: {str(out)!r} cannot be written (no write permission on {str(probe)!r})")

    def prepare(self, out: Path) -> LogDirLock:
        """The directory made, held (returned: held until it is closed, or the process ends), marked as this
        command's and emptied of an earlier run's files; a ConfigError when it cannot be (os.access says yes
        to root everywhere: a read-only or virtual file system says no here), or while another run of a
        batch command holds it (it would have emptied that one's directory under it)."""
        out = Path(out)
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"--out: {str(out)!r} cannot be written: {exc.strerror or exc}") from None
        held = LogDirLock(out, busy=f"--out: {str(out)!r}: another {self.command} is writing there (its results "
                                    f"would be lost under it): give this one another --out, or wait for it to end")
        held.__enter__()
        try:
            (out / self.marker).write_text(f"heli-hil {self.command} output directory (its files are replaced "
                                           f"by the next {self.command} here)\n")
            for name in self.files:
                (out / name).unlink(missing_ok=True)
            for name in self.dirs:
                if (out / name).is_dir():
                    shutil.rmtree(out / name)
        except OSError as exc:
            held.__exit__()
            raise ConfigError(f"--out: {str(out)!r} cannot be written: {exc.strerror or exc}") from None
        return held
