"""Benchmark of ``heli-hil sweep``: throughput on 2 workers against 1, and the scheduler's overhead.

Targets (issue 13), 10 s flights: 2 workers give >= 1.8x the runs per second of 1 (scaling
efficiency >= 90 %); the scheduler's overhead is <= 5 % of a flight's run time.  Each sweep runs
as its own process (``python -m heli_hil sweep``, a LocalCluster of N worker processes), as a user
runs it; the figures come from its ``sweep.json``:

* ``tasks_wall_s``: first task submitted to last result in (cluster start and the workers' imports
  are before it; they are reported as ``start_s``);
* ``run_s``: each flight's own time in its worker (``load_config`` and ``runner.run`` and reading
  its telemetry back: everything ``heli-hil run`` does plus compare's figures);
* overhead: the time per run that is not a flight, ``(tasks_wall_s x workers - sum run_s) / runs``,
  as a share of the mean ``run_s``: the scheduler, transfers, the client's bookkeeping and, with
  two workers, the tail where one waits for the other's last run.

On a shared 2-core machine two workers also share the cores with the client (which runs the
LocalCluster's scheduler): the figures say what this machine gives, not what Dask can.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

FLIGHT_S = 12.0   # paper-attitude: take-off and hover to 10 s, two seconds of the steps (the window must open)
TARGET_SPEEDUP = 1.8
TARGET_OVERHEAD_PCT = 5.0


def _one(workers: int, draws: int, d: str) -> dict:
    out = Path(d) / f"w{workers}"
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    p = subprocess.run([sys.executable, "-m", "heli_hil", "sweep", "--controller", "adrc", "--draws", str(draws),
                        "--duration", f"{FLIGHT_S:g}", "--workers", str(workers), "--out", str(out)],
                       capture_output=True, text=True, env=env)
    js = out / "sweep.json"
    if not js.is_file():
        return {"workers": workers, "exit": p.returncode, "error": (p.stderr.strip().splitlines() or ["?"])[-1]}
    doc = json.loads(js.read_text())
    ex = doc["execution"]
    run_s = [e["run_s"] for e in ex["runs"].values() if e.get("run_s") is not None]
    n = len(run_s)
    wall = ex["tasks_wall_s"]
    mean = sum(run_s) / n
    overhead = (wall * workers - sum(run_s)) / n
    return {"workers": workers, "runs": n, "flight_s": FLIGHT_S, "start_s": round(ex.get("start_s", 0.0), 2),
            "tasks_wall_s": round(wall, 2), "runs_per_s": round(n / wall, 3), "mean_run_s": round(mean, 3),
            "overhead_ms": round(1e3 * overhead, 1), "overhead_pct": round(100 * overhead / mean, 1),
            "exit": p.returncode}


def measure(quick: bool = False) -> list[dict]:
    """1 worker and 2, in turn (1, 2, 2, 1: a machine that slows down midway hurts both alike); each
    worker count's best round is its row, every round's runs per second beside it."""
    draws = 7 if quick else 39
    rounds = 1 if quick else 2
    seen: dict[int, list[dict]] = {1: [], 2: []}
    with tempfile.TemporaryDirectory(prefix="heli-bench-sweep-") as d:
        for r in range(rounds):
            for w in ((1, 2) if r % 2 == 0 else (2, 1)):
                seen[w].append(_one(w, draws, d))
    rows = []
    for w, rs in seen.items():
        ok = [x for x in rs if "runs_per_s" in x]
        best = max(ok, key=lambda x: x["runs_per_s"]) if ok else rs[0]
        best = dict(best)
        if ok:
            best["rounds_runs_per_s"] = " ".join(f"{x['runs_per_s']:g}" for x in ok)
            best["utilisation_pct"] = round(100 * best["runs"] * best["mean_run_s"] / (best["tasks_wall_s"] * w), 1)
        rows.append(best)
    if all("runs_per_s" in r for r in rows):
        speedup = rows[1]["runs_per_s"] / rows[0]["runs_per_s"]
        rows[1]["speedup"] = round(speedup, 2)
        rows[1]["efficiency_pct"] = round(100 * speedup / 2, 1)
        rows[1]["target"] = f">= {TARGET_SPEEDUP}x, overhead <= {TARGET_OVERHEAD_PCT:g} %"
    return rows


COLUMNS = ["workers", "runs", "flight_s", "start_s", "tasks_wall_s", "runs_per_s", "rounds_runs_per_s", "mean_run_s",
           "overhead_ms", "overhead_pct", "utilisation_pct", "speedup", "efficiency_pct", "target", "exit"]

if __name__ == "__main__":
    from .timing import print_table
    print_table(measure("--quick" in sys.argv), COLUMNS)
