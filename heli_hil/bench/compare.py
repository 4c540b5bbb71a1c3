"""Benchmark of ``heli-hil compare``: the whole default comparison, wall time, as a user runs it.

Target: 6 controllers x 2 experiments x 2 rigs in <= 10 s wall on a 2-core machine (the first goal was 20 s),
plots and reports included.  Run as its own process (``python -m heli_hil compare``), so the
figure includes start-up, planning (every config validated, the fuzzy maps tabulated) and the
worker pool.  ``--quick`` flies a small comparison instead (2 controllers, one experiment, 5 s).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGET_S = 10.0


def measure(quick: bool = False) -> list[dict]:
    args = ["--controller", "adrc", "--controller", "lqr", "--experiment", "paper-attitude",
            "--rig", "quanser", "--duration", "12"] if quick else []
    with tempfile.TemporaryDirectory(prefix="heli-bench-compare-") as d:
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
        t0 = time.perf_counter()
        p = subprocess.run([sys.executable, "-m", "heli_hil", "compare", "--out", d, *args],
                           capture_output=True, text=True, env=env)
        wall = time.perf_counter() - t0
        runs = failed = 0
        inner = None
        js = Path(d) / "comparison.json"
        if js.is_file():
            doc = json.loads(js.read_text())
            runs = len(doc["runs"])
            failed = sum(1 for r in doc["runs"] if r["failed"])
            inner = doc["wall_s"]
    return [{"what": "quick comparison" if quick else "default comparison (6 controllers x 2 experiments x 2 rigs)",
             "runs": runs, "failed": failed, "wall_s": round(wall, 2),
             "flights_and_figures_s": None if inner is None else round(inner, 2),
             "target_s": TARGET_S, "jobs": os.cpu_count(), "exit": p.returncode}]


if __name__ == "__main__":
    from .timing import print_table
    print_table(measure("--quick" in sys.argv), ["what", "runs", "failed", "wall_s", "flights_and_figures_s",
                                                  "target_s", "jobs", "exit"])
