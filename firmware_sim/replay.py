"""``heli-rig replay``: drive a plant model open-loop with a recorded run's voltages.

How a user checks a model against a real rig: record a run (``telemetry.csv``
of ``heli-hil run``), replay its voltages through any model from the run's
first measured angles at rest, and compare the predicted angles with the
measured ones.  The voltages are held over each row's interval (row ``i``'s
command acts from ``t[i]`` to ``t[i+1]``, the rig's zero-order hold) and
clamped to the firmware's ``v_limit`` as the rig clamps them.

Parsing and writing go through numpy and one ``%``-format a row; the
integration is the model's own ``step`` on plain floats, so the model's cost
is the whole cost (``heli_hil.bench.replay`` measures it).
"""
from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import TextIO

import numpy as np

from heli_plant.cbuild import BuildError
from heli_plant.models import PlantError, make_plant
from heli_plant.recorded import MAX_MODEL_STEP_S, read_columns
from .files import write_whole
from .rig_config import RigSetup

REQUIRED = ("t", "ref_elevation", "ref_pitch", "ref_travel", "elevation", "pitch", "travel",
            "v_front", "v_back")
AXES = ("elevation", "pitch", "travel")
OUT_HEADER = "t,pred_elevation,pred_pitch,pred_travel,elevation,pitch,travel"
_ROW = "%.6f,%.7f,%.7f,%.7f,%.7f,%.7f,%.7f"


class ReplayError(ValueError):
    """A telemetry file or model that cannot be replayed (message names the file, column or row)."""


def read_telemetry(path: str | Path, notes: list | None = None) -> dict[str, np.ndarray]:
    """The required columns of a telemetry CSV as float arrays; extra columns are ignored.  A last row
    cut short (a flight killed mid-write) is left out, said in ``notes``."""
    cols = read_columns(path, REQUIRED, columns=REQUIRED, min_rows=2, finite=True, bounded=True, increasing=True,
                        max_step_s=MAX_MODEL_STEP_S, cut_last=True, error=ReplayError)
    if cols.note is not None and notes is not None:
        notes.append(cols.note)
    return cols.data


def replay_arrays(plant, t: np.ndarray, v_front: np.ndarray, v_back: np.ndarray,
                  initial: tuple[float, float, float], v_limit: float) -> np.ndarray:
    """Predicted (elevation, pitch, travel) at every ``t``, from ``initial`` at rest: an (n, 3) array."""
    n = len(t)
    vf = np.clip(v_front, -v_limit, v_limit).tolist()
    vb = np.clip(v_back, -v_limit, v_limit).tolist()
    dt = np.diff(t).tolist()
    plant.reset(*initial)
    if hasattr(plant, "run"):   # the compiled plant: the whole run in one call
        return plant.run(vf[:-1], vb[:-1], dt)
    e = [0.0] * n
    r = [0.0] * n
    lam = [0.0] * n
    x = plant.state
    e[0], r[0], lam[0] = x[0], x[1], x[2]
    step = plant.step
    for i in range(n - 1):
        step(vf[i], vb[i], dt[i])
        x = plant.state
        j = i + 1
        e[j] = x[0]
        r[j] = x[1]
        lam[j] = x[2]
    return np.array((e, r, lam)).T


def error_summary(pred: np.ndarray, meas: np.ndarray) -> dict[str, dict[str, float]]:
    """Per axis: RMSE and largest absolute error of prediction against measurement (rad)."""
    err = pred - meas
    return {ax: {"rmse": float(math.sqrt(float(np.mean(err[:, i] ** 2)))),
                 "max_abs": float(np.max(np.abs(err[:, i])))} for i, ax in enumerate(AXES)}


def write_prediction(path: str | Path, t: np.ndarray, pred: np.ndarray, meas: np.ndarray) -> None:
    rows = np.column_stack((t, pred, meas)).tolist()
    fmt = _ROW.__mod__
    try:   # whole or not at all (firmware_sim.files)
        write_whole(path, OUT_HEADER + "\n" + "\n".join(map(fmt, map(tuple, rows))) + "\n")
    except OSError as exc:
        raise ReplayError(f"{path}: cannot write: {exc.strerror or exc}") from None


def replay_file(input_path: str | Path, out_path: str | Path, setup: RigSetup, model: str | None = None,
                out: TextIO | None = sys.stdout) -> dict:
    """Replay ``input_path`` through the rig's model (or ``model``); write ``out_path``; return the summary."""
    if Path(out_path).resolve() == Path(input_path).resolve():
        raise ReplayError(f"--out {out_path}: is the --input file (it would be overwritten)")
    notes: list[str] = []
    tel = read_telemetry(input_path, notes)
    for n in notes:
        print(f"heli-rig replay: {n}", file=sys.stderr)
    params = setup.params if model is None else setup.params.with_(model=model)
    try:
        plant = make_plant(params)
    except PlantError as exc:
        raise ReplayError(f"model: {exc}") from None
    except BuildError as exc:   # [rig] plant = "c" where the compiled plant cannot be built
        raise ReplayError(f'[rig] plant: "c": {exc}') from None
    meas = np.column_stack([tel[a] for a in AXES])
    # A real log may start a count or two outside the model's end stops (the table is not exactly at
    # -27.5 deg): start the model on its stop rather than refuse the run.
    p = params
    initial = (min(max(float(meas[0, 0]), p.elevation_min), p.elevation_max),
               min(max(float(meas[0, 1]), -p.pitch_limit), p.pitch_limit), float(meas[0, 2]))
    try:
        pred = replay_arrays(plant, tel["t"], tel["v_front"], tel["v_back"], initial, setup.firmware.v_limit)
    except PlantError as exc:
        raise ReplayError(f"{input_path}: the {params.model} model diverged on this run: {exc}") from None
    write_prediction(out_path, tel["t"], pred, meas)
    summary = {"model": params.model, "rows": int(len(pred)),
               "duration_s": float(tel["t"][-1] - tel["t"][0]), "errors": error_summary(pred, meas)}
    if out is not None:
        print(f"heli-rig replay: {summary['rows']} rows, {summary['duration_s']:.3f} s, model {params.model}",
              file=out)
        print(f"{'axis':<10} {'rmse_deg':>10} {'max_abs_deg':>12}", file=out)
        for ax, e in summary["errors"].items():
            print(f"{ax:<10} {math.degrees(e['rmse']):>10.4f} {math.degrees(e['max_abs']):>12.4f}", file=out)
    return summary
