"""Benchmark: one control period of each plant model, compiled and reference; a batch; the first build.

``python -m heli_hil.bench.plant [--quick]``.  Per-call cost of ``step`` at 1 kHz (RK4 with 1 and 4
sub-steps) while the beam flies near hover with a small, changing input (so that stops and saturation
do not short-cut the physics), for the compiled plant (heli_plant/compiled.py, what the rig
steps) and the Python reference models; a batch of 1,000 states stepped in one call (``PlantBatch``,
on the default rig and on one with Coulomb friction, whose tanh the lanes then call), and
identification's batch (``Trials.replay``: 1,000 trials over a segment);
the wall time of 60 s of simulated flight at 1 kHz with the full model; and the compiled plant's
first build into an empty cache (the system C compiler and the cffi extension module, in a fresh
process).  Numbers are reported, never asserted.
"""
from __future__ import annotations

import math
import subprocess
import sys
import tempfile
import time

import numpy as np

from firmware_sim.injection import Injection
from heli_plant.models import MODEL_CLASSES, make_plant
from heli_plant.params import RigParams, linear_coefficients
from heli_hil.bench.timing import print_table, time_call

DT = 0.001
CORES = ("c", "python")


def _stepper(model: str, substeps: int, core: str):
    params = RigParams(model=model, substeps=substeps)
    pl = make_plant(params, core=core)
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


def _sixty_seconds(quick: bool, core: str) -> dict:
    params = RigParams(model="full")
    pl = make_plant(params, core=core)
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
    return {"case": f"full, {n * DT:.0f} s sim @1 kHz", "plant": pl.core, "wall_s": wall,
            "x_realtime": n * DT / wall, "per_step_us": wall / n * 1e6,
            "final_eps_deg": math.degrees(pl.angles[0])}


def _lanes() -> str:
    """The vector width the batch's lanes ran at, as the row says it."""
    from heli_plant.compiled import lanes_summary
    width = lanes_summary()["width_bits"]
    return {512: "AVX-512", 256: "AVX2", 128: "SSE2"}.get(width, "scalar libm")


def _batch(quick: bool, n_states: int = 1000, coulomb: float = 0.0, on_libm: bool = False) -> dict:
    """``PlantBatch.step`` of ``n_states`` full plants; ``on_libm``: the library as a machine without
    libmvec builds it (its lanes call libm one lane at a time: the single path's cost, the "before")."""
    from heli_plant import compiled
    from heli_plant.compiled import PlantBatch

    params = RigParams(model="full", coulomb_e=coulomb, coulomb_p=coulomb / 3, coulomb_t=coulomb)
    v_op = linear_coefficients(params).v_op
    rng = np.random.default_rng(1)
    if on_libm:
        with tempfile.TemporaryDirectory() as tmp:
            ffi, lib, _mode = compiled.build(tmp, vector=False)
        saved, compiled._LOADED = compiled._LOADED, (ffi, lib)
        try:
            row = _batch(quick, n_states, coulomb)
        finally:
            compiled._LOADED = saved
        row["case"] += ", the lanes on libm (no libmvec)"
        row["lanes"] = "scalar libm"
        return row
    batch = PlantBatch([params] * n_states)
    x = batch.states
    x[:, 0] = rng.uniform(-0.2, 0.2, n_states)
    x[:, 6:8] = v_op
    batch.states = x
    vf = v_op + rng.uniform(-0.5, 0.5, n_states)
    vb = v_op + rng.uniform(-0.5, 0.5, n_states)
    steps = 200 if quick else 2000
    batch.step(vf, vb, DT)
    t0 = time.perf_counter()
    for _ in range(steps):
        batch.step(vf, vb, DT)
    wall = time.perf_counter() - t0
    rig = f"Coulomb friction {coulomb:g} N m" if coulomb else "the default rig (viscous friction only)"
    return {"case": f"full, a batch of {n_states} states one 1 kHz period (PlantBatch.step), {rig}",
            "steps": steps, "per_state_ns": wall / (steps * n_states) * 1e9, "per_call_us": wall / steps * 1e6,
            "lanes": _lanes()}


def _single_path(quick: bool) -> dict:
    """The single path's cost a state-step in C, with no Python between the steps (``CompiledPlant.run``,
    replay's path): what a batch cost a state when it stepped each plant on it, before its lanes."""
    params = RigParams(model="full")
    v_op = linear_coefficients(params).v_op
    rng = np.random.default_rng(3)
    n = 20_000 if quick else 200_000
    pl = make_plant(params, core="c")
    vf = v_op + rng.uniform(-0.5, 0.5, n)
    vb = v_op + rng.uniform(-0.5, 0.5, n)
    dt = np.full(n, DT)
    best = math.inf
    for _ in range(3):
        pl.reset(elevation=0.0)
        t0 = time.perf_counter()
        pl.run(vf, vb, dt)
        best = min(best, time.perf_counter() - t0)
    return {"case": "full, the single path one state-step at a time in C (CompiledPlant.run): a batch's cost "
                    "before its lanes", "steps": n, "per_state_ns": best / n * 1e9, "per_call_us": best * 1e6,
            "lanes": "none"}


def _trials(quick: bool, n_trials: int = 1000) -> dict:
    """Identification's batch (Trials.replay, hp_simulate): ``n_trials`` parameter sets of the full rig
    replayed over a segment of 500 Hz rows, each row one step of every trial's state."""
    from heli_plant.compiled import Trials

    params = RigParams(model="full")
    v_op = linear_coefficients(params).v_op
    rng = np.random.default_rng(2)
    rows = 100 if quick else 400
    trials = Trials(params, n_trials)
    vf = v_op + rng.uniform(-0.5, 0.5, (1, rows))
    vb = v_op + rng.uniform(-0.5, 0.5, (1, rows))
    dt = 0.002 + rng.uniform(-1e-5, 1e-5, (1, rows - 1))   # a log's steps, never quite equal
    x0 = np.zeros((n_trials, 1, 8))
    x0[:, 0, 0] = rng.uniform(-0.2, 0.2, n_trials)
    x0[:, 0, 6:8] = v_op
    rec = np.arange(1, rows)
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        trials.replay(vf, vb, dt, x0, rec)
        best = min(best, time.perf_counter() - t0)
    return {"case": f"full, identification's batch: {n_trials} trials over {rows} rows (Trials.replay)",
            "steps": rows - 1, "per_state_ns": best / ((rows - 1) * n_trials) * 1e9, "per_call_us": best * 1e6,
            "lanes": _lanes()}


def first_build_s() -> float | None:
    """Seconds for a fresh process to build and load the compiled plant into an empty cache (None
    where it cannot be built)."""
    with tempfile.TemporaryDirectory() as tmp:
        code = ("import sys, time; t = time.perf_counter(); from heli_plant import compiled as c; "
                "c.build(sys.argv[1]); print(time.perf_counter() - t)")
        r = subprocess.run([sys.executable, "-c", code, tmp], capture_output=True, text=True)
        return float(r.stdout) if r.returncode == 0 else None


def measure(quick: bool = False) -> list[dict]:
    """Rows: per-model step cost (median, p99 in us) for 1 and 4 sub-steps on each implementation, the
    batch, the 60 s wall time on each, the first build."""
    n = 4000 if quick else 40000
    rows: list[dict] = []
    for core in CORES:
        for model in MODEL_CLASSES:
            for sub in (1, 4):
                r = time_call(_stepper(model, sub, core), n=n, batch=10, warmup=500)
                rows.append({"case": f"{model} step, {sub} sub-step{'s' if sub > 1 else ''}", "plant": core,
                             "median_us": r["median_us"], "p99_us": r["p99_us"], "calls": r["calls"]})
    rows.append(_batch(quick))
    rows.append(_batch(quick, coulomb=0.02))
    rows.append(_trials(quick))
    rows.append(_single_path(quick))
    rows.append(_batch(quick, on_libm=True))
    for core in CORES:
        rows.append(_sixty_seconds(quick, core))
    rows.append({"case": "compiled plant, first build into an empty cache (fresh process)", "build_s": first_build_s()})
    return rows


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    quick = "--quick" in argv
    rows = measure(quick=quick)
    print_table([r for r in rows if "median_us" in r], ["case", "plant", "median_us", "p99_us", "calls"],
                title="plant step, one 1 kHz control period (RK4); target full/1 sub-step <= 1 us median (compiled)")
    print()
    print_table([r for r in rows if "per_state_ns" in r], ["case", "steps", "per_state_ns", "per_call_us", "lanes"],
                title="a batch of states, one step each; target <= 50 ns a state")
    print()
    print_table([r for r in rows if "wall_s" in r], ["case", "plant", "wall_s", "x_realtime", "per_step_us",
                                                      "final_eps_deg"], title="Simulation wall time")
    print()
    print_table([r for r in rows if "build_s" in r], ["case", "build_s"], title="first build; target <= 20 s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
