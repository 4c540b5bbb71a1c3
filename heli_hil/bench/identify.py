"""Benchmark of ``heli-rig identify``: 60 s of 500 Hz telemetry, the ``full`` model, from the nominal file.

Target: identification of 60 s of 500 Hz data with the ``full`` model in <= 5 s (the first goal was 30 s).

The data are a real lockstep flight (not timed): the embedded rig flies a rig file 10-25 % off
``quanser.toml`` (the same kind of rig as tests/test_identify.py) on the shipped ``identification``
scenario, extended to 60 s (its tones run on), with ADRC designed from the nominal file; the
host's telemetry.csv (30,000 rows, quantised encoder angles) is the input.  ``heli-rig identify``
then runs as its own process, as a user runs it, from the nominal file with the default free
parameters and a held-out run; the figure is its wall time, start-up and the report's plots
included, beside the time identify reports for itself and how close it came.

    python -m heli_hil.bench.identify [--quick]     (--quick: a 20 s flight)
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from heli_plant.params import CONFIG_DIR

REPO = Path(__file__).resolve().parents[2]
TARGET_S = 5.0
COLUMNS = ["what", "rows", "recorded_s", "segments", "evaluations", "identify_s", "wall_s", "target_s",
           "kf_front_err_pct", "t_g_err_pct", "j_e_err_pct", "unidentifiable", "exit"]

BENCH_RIG = (CONFIG_DIR / "rigs" / "off-nominal.toml").read_text()   # the rig identify is tested on


def _physical(path: Path) -> dict:
    from heli_plant.params import load_rig_file

    p = load_rig_file(path)
    M = p.m_f + p.m_b
    return {"kf_front": p.kf * p.kf_front_scale, "t_g": p.g * (p.l_w * p.m_w - p.l_a * M),
            "j_e": p.m_w * p.l_w ** 2 + M * p.l_a ** 2}


def _fly(d: Path, cfg: Path, name: str, args: list[str], env: dict) -> Path:
    p = subprocess.run([sys.executable, "-m", "heli_hil", "run", str(cfg), *args, "--log-dir", str(d / name)],
                       capture_output=True, text=True, env=env, cwd=REPO)
    if p.returncode != 0:
        raise RuntimeError(f"flight {name} failed: {p.stderr.strip().splitlines()[-1:]}")
    return d / name / "telemetry.csv"


def measure(quick: bool = False) -> list[dict]:
    duration = 20.0 if quick else 60.0
    nominal = REPO / "configs" / "rigs" / "quanser.toml"
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    with tempfile.TemporaryDirectory(prefix="heli-bench-identify-") as tmp:
        d = Path(tmp)
        true_rig = d / "true.toml"
        true_rig.write_text(BENCH_RIG)
        cfg = d / "run.toml"
        cfg.write_text(f'[controller]\nname = "adrc"\n\n[rig]\nconfig = "{nominal}"\nsim_config = "{true_rig}"\n\n'
                       '[scenario]\nfile = "' + str(REPO / "configs" / "scenarios" / "identification.toml") + '"\n\n'
                       '[loop]\nstatus_line = "off"\n')
        run = _fly(d, cfg, "id", ["--duration", f"{duration:g}"], env)
        held = _fly(d, cfg, "held-out", ["--scenario", "quanser-travel-square", "--duration", "20"], env)
        out = d / "identified.toml"
        t0 = time.perf_counter()
        p = subprocess.run([sys.executable, "-m", "firmware_sim", "identify", "--input", str(run), "--validate",
                            str(held), "--config", str(nominal), "--out", str(out), "--report", str(d / "report")],
                           capture_output=True, text=True, env=env, cwd=REPO)
        wall = time.perf_counter() - t0
        row = {"what": f"{duration:g} s identification flight, 500 Hz, full, from quanser.toml",
               "recorded_s": duration, "wall_s": round(wall, 2), "target_s": TARGET_S, "exit": p.returncode}
        rep_path = d / "report" / "report.json"
        if p.returncode == 0 and rep_path.is_file():
            rep = json.loads(rep_path.read_text())
            truth, got = _physical(true_rig), _physical(out)
            row.update(rows=rep["inputs"][0]["rows"], segments=rep["segments"],
                       evaluations=sum(ps["nfev"] for ps in rep["passes"]), identify_s=rep["seconds"],
                       unidentifiable=",".join(rep["unidentifiable"]) or "none",
                       **{f"{k}_err_pct": round(100 * (got[k] / truth[k] - 1.0), 3) for k in truth})
        else:
            row["unidentifiable"] = (p.stderr.strip().splitlines() or ["?"])[-1][:80]
    return [row]


def main(argv: list[str] | None = None) -> int:
    from .timing import print_table

    argv = sys.argv[1:] if argv is None else argv
    rows = measure(quick="--quick" in argv)
    print_table(rows, COLUMNS, title="heli-rig identify as its own process (target: 60 s at 500 Hz, full, <= 5 s)")
    return 0 if all(r["exit"] == 0 and not math.isnan(r["wall_s"]) for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
