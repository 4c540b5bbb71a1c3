"""Benchmark: cost of one control period of each plant model, and a 60 s simulation of the full model.

``python -m heli_hil.bench.plant [--quick]``.  Per-call cost of ``Plant.step``
at 1 kHz (RK4 with 1 and 4 sub-steps) while the beam flies near hover with a
small, changing input (so that stops and saturation do not short-cut the
physics), plus the wall time of 60 s of simulated flight at 1 kHz with the
full model, the figure that bounds the lockstep runs.  Numbers are reported,
never asserted.
"""
from __future__ import annotations

import math
import sys
import time

from firmware_sim.injection import Injection
from firmware_sim.models import MODEL_CLASSES, make_plant
from firmware_sim.params import RigParams, linear_coefficients
from heli_hil.bench.timing import print_table, time_call

DT = 0.001


def _stepper(model: str, substeps: int):
    params = RigParams(model=model, substeps=substeps)
    pl = make_plant(params)
    v_op = linear_coefficients(params).v_op
    if model == "brentari":
        v_op = 5.0   # its pendulum rests near 5 deg here: flying, not lying
    pl.reset(elevation=0.0)
    k = [0]

    def call() -> None:
        # a slow +-0.5 V wobble about hover keeps the state moving; resets before any stop is reached
        i = k[0] = k[0] + 1
        if i % 2000 == 0:
            pl.reset(elevation=0.0)
        w = 0.5 if (i // 250) % 2 else -0.5
        pl.step(v_op + w, v_op - 0.5 * w, DT)

    return call


def _sixty_seconds(quick: bool) -> dict:
    params = RigParams(model="full")
    pl = make_plant(params)
    inj = Injection.none()
    v_op = linear_coefficients(params).v_op
    n = 10_000 if quick else 60_000
    # a crude elevation-holding PD so the beam flies for the whole minute (not a controller under test)
    t0 = time.perf_counter()
    for i in range(n):
        t = i * DT
        inj.apply_plant_faults(pl, t)
        de, dr = inj.disturbance(t)
        eps, rho, _ = pl.angles
        deps, drho, _ = pl.rates
        vs = 2 * v_op - 20.0 * eps - 12.0 * deps
        vd = -10.0 * rho - 2.0 * drho
        pl.step(0.5 * (vs + vd), 0.5 * (vs - vd), DT, de, dr)
    wall = time.perf_counter() - t0
    return {"case": f"full, {n * DT:.0f} s sim @1 kHz", "wall_s": wall,
            "x_realtime": n * DT / wall, "per_step_us": wall / n * 1e6,
            "final_eps_deg": math.degrees(pl.angles[0])}


def measure(quick: bool = False) -> list[dict]:
    """Rows: per-model step cost (median, p99 in us) for 1 and 4 sub-steps, then the 60 s wall time."""
    n = 4000 if quick else 40000
    rows: list[dict] = []
    for model in MODEL_CLASSES:
        for sub in (1, 4):
            r = time_call(_stepper(model, sub), n=n, batch=10, warmup=500)
            rows.append({"case": f"{model} step, {sub} sub-step{'s' if sub > 1 else ''}",
                         "median_us": r["median_us"], "p99_us": r["p99_us"], "calls": r["calls"]})
    rows.append(_sixty_seconds(quick))
    return rows


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    quick = "--quick" in argv
    rows = measure(quick=quick)
    print_table([r for r in rows if "median_us" in r], ["case", "median_us", "p99_us", "calls"],
                title="Plant.step, one 1 kHz control period (RK4); target full/1 sub-step <= 30 us median")
    print()
    print_table([r for r in rows if "wall_s" in r], ["case", "wall_s", "x_realtime", "per_step_us", "final_eps_deg"],
                title="Simulation wall time")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
