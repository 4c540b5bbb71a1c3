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
from dataclasses import dataclass
from pathlib import Path

import numpy as np


class LogFileError(ValueError):
    """A log file that cannot be read as its columns: one line naming the file and the row or column."""


@dataclass
class Columns:
    path: str
    names: list[str]              # the file's header
    data: dict[str, np.ndarray]   # the columns read, by name (float64; empty for a header-only file)
    sha256: str                   # of the file's bytes
    note: str | None = None       # what was left out (a cut last row), else None
    rows: int = 0

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[name]

    def __contains__(self, name: object) -> bool:
        return name in self.data

    def get(self, name: str, default=None):
        return self.data.get(name, default)


def _row_problem(path, lines, names, cols, error) -> None:
    """The first field of ``cols`` that is not a number, raised as ``error`` naming its row (1-based in the
    file, the header row 1) and column."""
    for k, line in enumerate(lines):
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


def read_columns(path: str | Path, required=(), *, columns=None, min_rows: int = 0, finite: bool = False,
                 increasing: bool = False, cut_last: bool = False, error: type[Exception] = LogFileError) -> Columns:
    """``path``'s columns ``columns`` (None: every column of its header), each of ``required`` there, as
    float arrays; ``error`` (one line) for a file that cannot be read so.  ``min_rows``: fewer data rows
    refused; ``finite``: a required column's nan/inf refused; ``increasing``: column ``t`` must increase
    row by row; ``cut_last``: a last row without its line end is left out (said in ``note``)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except IsADirectoryError:
        raise error(f"{path}: is a directory, not a log file") from None
    except OSError as exc:
        raise error(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        text = raw.decode()
    except UnicodeDecodeError:
        raise error(f"{path}: not a text file") from None
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        raise error(f"{path}: empty (no header)" + (f": need {', '.join(required)}" if required else ""))
    names = [h.strip().strip('"') for h in lines[0].split(",")]
    missing = [c for c in required if c not in names]
    if missing:
        raise error(f"{path}: header: column {missing[0]!r} missing (need {', '.join(required)})")
    wanted = list(names) if columns is None else [c for c in columns if c in names]
    cols = [names.index(c) for c in wanted]
    body = [ln for ln in lines[1:] if ln.strip()]
    note = None
    if cut_last and len(lines) > 1 and not text.endswith(("\n", "\r")) and lines[-1].strip():
        # the logs end every row with its line end: a last row without one was being written when the
        # writer stopped, and any of its fields may be a number's first digits
        note = (f"{path}: row {len(lines)} cut short ({lines[-1].count(',') + 1} of {len(names)} fields, "
                "no line end): left out")
        body.pop()
    if len(body) < min_rows:
        raise error(f"{path}: {len(body)} data rows: too few (need at least {min_rows})")
    if body:
        try:
            data = np.loadtxt(body, delimiter=",", usecols=cols, ndmin=2, dtype=float, comments=None)
        except (ValueError, IndexError):
            _row_problem(path, body, names, cols, error)
        if data.shape[0] != len(body) or data.shape[1] != len(cols):
            _row_problem(path, body, names, cols, error)
    else:
        data = np.zeros((0, len(cols)))
    out = {c: np.ascontiguousarray(data[:, i]) for i, c in enumerate(wanted)}
    if finite:
        for c in required:
            bad = ~np.isfinite(out[c])
            if bad.any():
                raise error(f"{path}: row {int(np.argmax(bad)) + 2}: column {c!r} is not finite")
    if increasing and "t" in out:
        dt = np.diff(out["t"])
        if not (dt > 0).all():
            row = int(np.argmax(~(dt > 0))) + 3  # +1 header, +1 one-based, +1 the later row of the pair
            raise error(f"{path}: row {row}: column 't' does not increase")
    return Columns(str(path), names, out, hashlib.sha256(raw).hexdigest(), note, len(body))
