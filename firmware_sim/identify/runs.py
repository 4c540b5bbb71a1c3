"""The runs identification reads: a recorded flight's columns, checked, as arrays."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from heli_plant.recorded import MAX_MODEL_STEP_S, read_columns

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
    note: str | None = None   # a last row cut short and left out (heli_plant.recorded), to be said

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])


def read_run(path: str | Path) -> Run:
    """A recorded run's columns as arrays; one-line IdentifyError naming file, column or row."""
    cols = read_columns(path, REQUIRED, columns=REQUIRED, min_rows=MIN_ROWS, finite=True, bounded=True,
                        increasing=True, max_step_s=MAX_MODEL_STEP_S, cut_last=True, digest=True,
                        error=IdentifyError)
    meas = np.column_stack([cols[a] for a in AXES])
    t, vf, vb = (np.ascontiguousarray(cols[c]) for c in ("t", "v_front", "v_back"))
    return Run(str(path), t, meas, vf, vb, cols.sha256, cols.note)
