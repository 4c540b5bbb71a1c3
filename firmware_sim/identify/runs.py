"""The runs identification reads: a recorded flight's columns, checked, as arrays."""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REQUIRED = ("t", "elevation", "pitch", "travel", "v_front", "v_back")
AXES = ("elevation", "pitch", "travel")
MIN_ROWS = 50
COUNT_RAD = 2 * math.pi / 4096                   # rad: an elevation/pitch encoder count
QUANT_RMS = COUNT_RAD / math.sqrt(12)             # rad: its quantisation error, RMS


class IdentifyError(ValueError):
    """Bad input, a parameter that is not the model's, a model that diverges: one line, exit 2."""


# --- data ---------------------------------------------------------------------------------------

@dataclass
class Run:
    path: str
    t: np.ndarray          # (n,)
    meas: np.ndarray       # (n, 3) measured elevation, pitch, travel (rad)
    vf: np.ndarray         # (n,) commanded voltages (V), row i acting from t[i] to t[i+1]
    vb: np.ndarray
    sha256: str = ""

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])


def read_run(path: str | Path) -> Run:
    """A recorded run's columns as arrays; one-line IdentifyError naming file, column or row."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except IsADirectoryError:
        raise IdentifyError(f"{path}: is a directory, not a telemetry file") from None
    except OSError as exc:
        raise IdentifyError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        text = raw.decode()
    except UnicodeDecodeError:
        raise IdentifyError(f"{path}: not a text file") from None
    lines = text.splitlines()
    if not lines:
        raise IdentifyError(f"{path}: empty (need a header with {', '.join(REQUIRED)})")
    names = [h.strip().strip('"') for h in lines[0].split(",")]
    missing = [c for c in REQUIRED if c not in names]
    if missing:
        raise IdentifyError(f"{path}: header: column {missing[0]!r} missing (need {', '.join(REQUIRED)})")
    cols = [names.index(c) for c in REQUIRED]
    body = [ln for ln in lines[1:] if ln.strip()]
    if len(body) < MIN_ROWS:
        raise IdentifyError(f"{path}: {len(body)} data rows: too few to identify from (need at least {MIN_ROWS})")
    try:
        data = np.loadtxt(body, delimiter=",", usecols=cols, ndmin=2, dtype=float)
    except (ValueError, IndexError) as exc:
        raise IdentifyError(f"{path}: {str(exc).splitlines()[0]}") from None
    bad = ~np.isfinite(data)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise IdentifyError(f"{path}: row {row + 2}: column {REQUIRED[col]!r} is not finite")
    t = data[:, 0]
    dt = np.diff(t)
    if not (dt > 0).all():
        row = int(np.argmax(~(dt > 0))) + 3
        raise IdentifyError(f"{path}: row {row}: column 't' does not increase")
    return Run(str(path), t, data[:, 1:4].copy(), data[:, 4].copy(), data[:, 5].copy(),
               hashlib.sha256(raw).hexdigest())

