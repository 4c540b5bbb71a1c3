"""A recorded run read back: a flight's CSV log (telemetry.csv, timing.csv) as checked float columns.

What reads a flight's logs (``heli-hil plot`` and ``compare`` on the host, ``heli-rig replay`` and
identification on the rig's side) reads them here, so every one of them says what is wrong with a
file in the same one line naming it, the row and the column: a directory, a file that cannot be
read or is not text, a missing header or column, a value that is not a number, too few rows, a
time that does not increase.  A last row cut short (a flight's process killed mid-write, a disk
full: the logs end every row with its line end, and it has none) is left out where the caller
allows it (``cut_last``), and said in ``Columns.note``.
"""
from __future__ import annotations

import hashlib
import io
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .params import PLAUSIBLE

#: s: the longest interval between two rows that replay and identification take: beyond it the log has a
#: gap (rows missing), which a model fed each row's voltages would cross as one step (a loaded machine's
#: lost periods are milliseconds)
MAX_MODEL_STEP_S = 1.0


class LogFileError(ValueError):
    """A log file that cannot be read as its columns: one line naming the file and the row or column."""


@dataclass
class Columns:
    path: str
    names: list[str]              # the file's header
    data: dict[str, np.ndarray]   # the columns read, by name (float64; empty for a header-only file)
    sha256: str                   # of the file's bytes (read_columns(digest=True)), else ""
    note: str | None = None       # what was left out (a cut last row), else None
    rows: int = 0

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[name]

    def __contains__(self, name: object) -> bool:
        return name in self.data

    def get(self, name: str, default=None):
        return self.data.get(name, default)


def _row_problem(path, body: str, names, cols, error) -> None:
    """The first field of ``cols`` that is not a number, raised as ``error`` naming its row (its line in the
    file, the header line 1) and column.  Only on the way to an error: it splits the rows one by one."""
    for k, line in enumerate(body.splitlines()):
        if not line.strip():
            continue
        fields = line.split(",")
        for c in cols:
            if c >= len(fields):
                raise error(f"{path}: row {k + 2}: {len(fields)} fields, the header has {len(names)}")
            try:
                float(fields[c])
            except ValueError:
                text = fields[c].strip()
                shown = text if len(text) <= 40 else text[:40] + "..."
                raise error(f"{path}: row {k + 2}: column {names[c]!r}: {shown!r} is not a number") from None
    raise error(f"{path}: rows that cannot be read as numbers")    # not reached for what loadtxt refuses


def _tail_start(fh, size: int) -> int:
    """Where the file's last line starts (just after its last line end; 0 for a file of one line)."""
    pos, chunk = size, 1 << 16
    while pos > 0:
        step = min(chunk, pos)
        fh.seek(pos - step)
        at = fh.read(step).rfind(b"\n")
        if at >= 0:
            return pos - step + at + 1
        pos -= step
    return 0


def read_columns(path: str | Path, required=(), *, columns=None, min_rows: int = 0, finite: bool = False,
                 bounded: bool = False, increasing: bool = False, max_step_s: float | None = None,
                 cut_last: bool = False, digest: bool = False, error: type[Exception] = LogFileError) -> Columns:
    """``path``'s columns ``columns`` (None: every column of its header), each of ``required`` there, as
    float arrays (views of one (rows, columns) array); ``error`` (one line) for a file that cannot be read
    so.  ``min_rows``: fewer data rows refused; ``finite``: a required column's nan/inf refused;
    ``bounded``: a required column's value (but ``t``'s) beyond PLAUSIBLE refused (an angle or a voltage no
    rig has: a damaged row, which would overflow a model's arithmetic); ``increasing``: column ``t`` must
    increase row by row, and by at most ``max_step_s`` (a gap: rows missing, which a model fed the row's
    voltages would cross as one step); ``cut_last``: a last row without its line end is left out (said in
    ``note``); ``digest``: the file's sha256 in ``Columns.sha256`` (else "").

    numpy parses the rows straight from the file (an hour's log at 1 kHz is millions of rows: no Python
    object a row, nor the file's bytes held); only a file numpy refuses is split into lines, to name the
    row."""
    path = Path(path)
    try:
        fh = open(path, "rb")
    except IsADirectoryError:
        raise error(f"{path}: is a directory, not a log file") from None
    except OSError as exc:
        raise error(f"{path}: cannot read: {exc.strerror or exc}") from None
    with fh:
        try:
            first = fh.readline()
            size = fh.seek(0, 2)
            header_end = len(first)
            try:
                header = first.decode("utf-8-sig")   # (a byte-order mark, as spreadsheets save UTF-8, dropped)
            except UnicodeDecodeError:
                raise error(f"{path}: not a text file") from None
            if not header.strip():
                raise error(f"{path}: empty (no header)" + (f": need {', '.join(required)}" if required else ""))
            names = [h.strip().strip('"') for h in header.strip().split(",")]
            missing = [c for c in required if c not in names]
            if missing:
                raise error(f"{path}: header: column {missing[0]!r} missing (need {', '.join(required)})")
            wanted = list(names) if columns is None else [c for c in columns if c in names]
            cols = [names.index(c) for c in wanted]
            end, note = size, None
            fh.seek(max(size - 1, 0))
            if cut_last and first.endswith(b"\n") and size > header_end and fh.read(1) not in (b"\n", b"\r"):
                # the logs end every row with its line end: a last row without one was being written when
                # the writer stopped, and any of its fields may be a number's first digits
                start = max(_tail_start(fh, size), header_end)
                fh.seek(start)
                last = fh.read().decode(errors="replace")
                if last.strip():
                    fh.seek(0)
                    row = fh.read(start).count(b"\n") + 1
                    note = (f"{path}: row {row} cut short ({last.count(',') + 1} of {len(names)} fields, "
                            "no line end): left out")
                    end = start
            fh.seek(header_end)
            source = fh if end == size else io.BytesIO(fh.read(end - header_end))
            try:
                with warnings.catch_warnings():     # a header-only file: numpy warns, the columns are empty
                    warnings.simplefilter("ignore", UserWarning)
                    data = np.loadtxt(source, delimiter=",", usecols=cols, ndmin=2, dtype=float, comments=None,
                                      encoding="utf-8")
            except UnicodeDecodeError:
                raise error(f"{path}: not a text file") from None
            except (ValueError, IndexError):
                fh.seek(header_end)
                _row_problem(path, fh.read(end - header_end).decode(), names, cols, error)
            sha = ""
            if digest:
                fh.seek(0)
                sha = hashlib.file_digest(fh, "sha256").hexdigest()
        except OSError as exc:
            raise error(f"{path}: cannot read: {exc.strerror or exc}") from None
    if data.shape[0] == 0 or data.shape[1] != len(cols):
        data = np.zeros((0, len(cols)))          # no rows: numpy's empty is (0, 1)
    if data.shape[0] < min_rows:
        raise error(f"{path}: {data.shape[0]} data rows: too few (need at least {min_rows})")
    out = {c: data[:, i] for i, c in enumerate(wanted)}
    if finite:
        for c in required:
            bad = ~np.isfinite(out[c])
            if bad.any():
                raise error(f"{path}: row {int(np.argmax(bad)) + 2}: column {c!r} is not finite")
    if bounded:
        for c in required:
            if c == "t":
                continue
            big = np.abs(out[c]) > PLAUSIBLE
            if big.any():
                i = int(np.argmax(big))
                raise error(f"{path}: row {i + 2}: column {c!r}: {out[c][i]:g} is beyond any rig "
                            f"(|value| <= {PLAUSIBLE:g})")
    if increasing and "t" in out:
        dt = np.diff(out["t"])
        if not (dt > 0).all():
            row = int(np.argmax(~(dt > 0))) + 3  # +1 header, +1 one-based, +1 the later row of the pair
            raise error(f"{path}: row {row}: column 't' does not increase")
        if max_step_s is not None and dt.size and dt.max() > max_step_s:
            i = int(np.argmax(dt > max_step_s))
            raise error(f"{path}: row {i + 3}: column 't' jumps {dt[i]:.6g} s after the row before (at most "
                        f"{max_step_s:g} s): a gap in the log, which the model would cross as one step of "
                        f"that row's voltages")
    return Columns(str(path), names, out, sha, note, data.shape[0])
