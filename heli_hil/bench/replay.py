"""Benchmark of ``heli-rig replay``: 60 s of telemetry at 1 kHz through each plant model.

Target (issue 3): the ``full`` model replays 60 s at 1 kHz in <= 2 s, csv
parsing and writing included.  The telemetry is synthetic (hover voltages
plus slow sinusoids, as an open-loop recording would be) and written once;
each replay is timed whole with ``time_call`` (a few rounds, the median).

    python -m heli_hil.bench.replay [--quick]
"""
from __future__ import annotations

import math
import os
import sys
import tempfile

import numpy as np

from heli_plant.models import MODEL_CLASSES
from heli_plant.params import linear_coefficients
from firmware_sim.replay import REQUIRED, replay_file
from firmware_sim.rig_config import load_rig_config
from heli_hil.bench.timing import print_table, time_call

TARGET_S = 2.0   # for 60 s at 1 kHz with the full model
RATE_HZ = 1000.0


def write_synthetic_telemetry(path: str, duration_s: float, rate_hz: float = RATE_HZ) -> int:
    """A telemetry.csv of the contract's columns: hover voltages plus sinusoids; angles a plausible lift-off."""
    v_op = linear_coefficients(load_rig_config(None).params).v_op
    t = np.arange(int(duration_s * rate_hz) + 1) / rate_hz
    vf = v_op + 1.0 + 0.8 * np.sin(2 * math.pi * 0.3 * t)
    vb = v_op + 1.0 - 0.8 * np.sin(2 * math.pi * 0.3 * t + 0.4)
    eps = np.radians(-27.5) + 0.3 * (1 - np.exp(-t / 3.0))
    rho = 0.1 * np.sin(2 * math.pi * 0.3 * t)
    lam = 0.05 * t
    zeros = np.zeros_like(t)
    cols = {"t": t, "ref_elevation": zeros, "ref_pitch": zeros, "ref_travel": zeros, "elevation": eps,
            "pitch": rho, "travel": lam, "v_front": vf, "v_back": vb}
    np.savetxt(path, np.column_stack([cols[c] for c in REQUIRED]), delimiter=",", fmt="%.7f",
               header=",".join(REQUIRED), comments="")
    return len(t)


def measure(quick: bool = False) -> list[dict]:
    duration = 10.0 if quick else 60.0
    rounds = 1 if quick else 3
    setup = load_rig_config(None)
    rows = []
    with tempfile.TemporaryDirectory() as d:
        inp, out = os.path.join(d, "telemetry.csv"), os.path.join(d, "predicted.csv")
        n = write_synthetic_telemetry(inp, duration)
        for model in sorted(MODEL_CLASSES):
            res = time_call(lambda: replay_file(inp, out, setup, model=model, out=None),
                            n=rounds, batch=1, warmup=0)
            s = res["median_us"] / 1e6
            rows.append({"model": model, "rows": n, "recorded_s": duration, "replay_s": s,
                         "us_per_row": res["median_us"] / n, "x_realtime": duration / s,
                         "target_s_60s": TARGET_S if model == "full" else None,
                         "replay_60s_est_s": s * 60.0 / duration})
    return rows


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    rows = measure(quick="--quick" in argv)
    print_table(rows, ["model", "rows", "recorded_s", "replay_s", "us_per_row", "x_realtime",
                       "replay_60s_est_s", "target_s_60s"],
                title="heli-rig replay: recorded run through each model (csv read + integrate + write)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
