"""The whole identification: a short first pass, the full pass with every segment's state, the
unidentifiable held, the uncertainty at the optimum and the figures of merit."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from heli_plant.params import RigParams

from .batch import Batch, make_batch
from .fit import BIG, Problem, fit, fit_states, jacobians, make_problem, project_states, residuals
from .runs import AXES, COUNT_RAD, IdentifyError, Run
from .specs import ModelSpec, spec_for
from .uncertainty import (identifiability, integrated_autocorrelation, pinv_diag, unidentifiable,
                          unidentifiable_text)

FIRST_SEGMENT_S = 0.5          # the first pass's segments
POOR_RMS = 5 * COUNT_RAD                          # a replay error beyond this after the fit is worth a warning


def segment_rmse(pred: np.ndarray, batch: Batch) -> list[dict[str, float]]:
    """Per column k of ``pred`` (3, nrec, nseg, K): RMSE per axis (rad) over every segment's rows."""
    err = pred - batch.meas[..., None]
    out = []
    for k in range(pred.shape[-1]):
        e = err[..., k]
        out.append({ax: float(np.sqrt(np.mean(np.where(np.isfinite(e[i]), e[i], BIG) ** 2)))
                    for i, ax in enumerate(AXES)})
    return out


def open_loop_rmse(run: Run, p: RigParams, v_limit: float) -> dict[str, float] | str:
    """RMSE per axis of the whole run replayed open loop from its first row (as ``heli-rig replay``)."""
    from heli_plant.models import PlantError, make_plant
    from ..replay import replay_arrays

    off = np.radians([p.elevation_offset_deg, p.pitch_offset_deg, 0.0])
    true0 = run.meas[0] - off
    init = (min(max(float(true0[0]), p.elevation_min), p.elevation_max) if p.model != "brentari" else float(true0[0]),
            min(max(float(true0[1]), -p.pitch_limit), p.pitch_limit) if p.model != "brentari" else float(true0[1]),
            float(true0[2]))
    try:
        pred = replay_arrays(make_plant(p), run.t, run.vf, run.vb, init, v_limit) + off
    except PlantError as exc:
        return f"diverged: {exc}"
    err = pred - run.meas
    return {ax: float(np.sqrt(np.mean(err[:, i] ** 2))) for i, ax in enumerate(AXES)}


# --- the whole identification ---------------------------------------------------------------------

@dataclass
class Outcome:
    spec: ModelSpec
    start: RigParams
    rig: RigParams
    start_values: dict[str, float]
    values: dict[str, float]
    free: list[str]                       # fitted in the end
    unidentifiable: dict[str, dict]       # name -> {"rms_rad": .., "trades_off_with": [...]}
    held: dict[str, str]                  # name -> why
    sigma: dict[str, float]
    sensitivity: dict[str, float]
    segments: int
    segment_s: float
    fit_rmse: list[dict]                  # per input run: {"before":..., "after":...}
    validate_rmse: list[dict]
    open_loop: list[dict]
    seconds: float
    passes: list[dict]
    cost: float
    autocorr_rows: float
    inputs: list[Run]
    validate: list[Run]
    warnings: list[str]
    batches: dict = field(default_factory=dict)


def identify(inputs: list[Run], start: RigParams, v_limit: float, free: list[str] | None = None,
             validate: Sequence[Run] = (), segment_s: float = 2.0, open_loop: bool = True,
             log: Callable[[str], None] | None = None) -> Outcome:
    """Fit ``start.model``'s parameters to ``inputs``; the method is in the package docstring (firmware_sim.identify)."""
    t_begin = time.perf_counter()
    say = log or (lambda s: None)
    spec = spec_for(start.model)
    spec.prepare(start)
    free = list(spec.default_free if free is None else free)
    if start.model == "full" and "rotor_tau" in free and start.rotor_tau <= 0.0:
        raise IdentifyError("--free rotor_tau: the start rig has no rotor lag (rotor_tau = 0): give the start "
                            "file a rotor_tau > 0 to fit it")
    sv = spec.values(start)
    cur = dict(sv)
    offs = (sv["elevation_offset_deg"], sv["pitch_offset_deg"])
    held_why = {n: spec.anchors.get(n, "not in --free") for n in spec.names() if n not in free}
    if start.model == "full":     # kf and the per-rotor gains are one thing said two ways
        for n in (("kf_front", "kf_back") if "kf" in free else ("kf",)):
            held_why.pop(n, None)
    unident: dict[str, dict] = {}
    passes: list[dict] = []
    fitted = list(free)

    def record(seg, batch, fitted, r0, result, t0, **extra):
        passes.append({"segment_s": seg, "segments": batch.nseg, "free": list(fitted),
                       "cost_start": None if r0 is None else float(0.5 * r0 @ r0), "cost": result.cost,
                       "nfev": result.nfev, "njev": result.njev, "seconds": round(time.perf_counter() - t0, 3),
                       "message": result.status, **extra})
        say(f"pass {len(passes)}: {batch.nseg} segments of {seg:g} s, {len(fitted)} parameters"
            f"{' and the segments initial states' if extra.get('states') else ''}, {result.nfev} evaluations, "
            f"{passes[-1]['seconds']:.1f} s")

    # pass 1: short segments from the measured states bring a start 25 % off near the optimum
    # without any segment wandering off; not judged, not reported as the result
    # (the strong effects only: the measured initial states are noisy, and on quantised angles
    # they would drag the small ones, friction and offsets, into a wrong valley)
    primary = [n for n in fitted if spec.param(n).primary]
    if FIRST_SEGMENT_S < segment_s - 1e-9 and primary:
        batch = make_batch(inputs, start, v_limit, FIRST_SEGMENT_S, offs)
        prob = make_problem(spec, start, primary, cur)
        z = np.array([cur[n] for n in primary]) / prob.scale
        _check_start(prob, batch, z)
        t0 = time.perf_counter()
        r0 = residuals(prob, batch, z[:, None])[:, 0]
        result = fit(prob, batch, z, states=False, max_nfev=12, tol=1e-4)
        cur = spec.resolve({**cur, **prob.values(result.z)}, primary, sv)
        record(FIRST_SEGMENT_S, batch, primary, r0, result, t0, states=False)

    # pass 2: full segments, every segment's initial state a variable too; identifiability judged at
    # its start and at its optimum, the least identifiable parameter held at a time
    batch = make_batch(inputs, start, v_limit, segment_s, offs)
    prob = make_problem(spec, start, fitted, cur)
    z = np.array([cur[n] for n in fitted]) / prob.scale
    if not passes:
        _check_start(prob, batch, z)
    dx = fit_states(spec, batch, prob.columns(z[:, None]), iters=2)[:, :, 0]

    def hold_unidentifiable(prob, J, z, stage, noise=0.0, tau=1.0):
        nonlocal fitted, cur
        found = unidentifiable(prob, J, cur, noise, tau)
        if not found:
            return prob, z, False
        for name, info in found.items():
            unident[name] = {**info, "found_at": stage}
            cur[name] = sv[name]                      # back to the start file's value
        fitted = [n for n in prob.free if n not in found]
        if not fitted:
            raise IdentifyError("nothing is identifiable from these runs: " + "; ".join(
                unidentifiable_text(n, u) for n, u in found.items()) + " (fly the identification scenario)")
        cur = spec.resolve(cur, fitted, sv)
        prob = make_problem(spec, start, fitted, cur)
        return prob, np.array([cur[n] for n in fitted]) / prob.scale, True

    r0, Jp, D = jacobians(prob, batch, z, dx, states=True)
    prob, z, _ = hold_unidentifiable(prob, project_states(Jp, D, batch), z, "start")
    t0 = time.perf_counter()
    result = fit(prob, batch, z, states=True, dx0=dx)
    cur = spec.resolve({**cur, **prob.values(result.z)}, fitted, sv)
    record(segment_s, batch, fitted, r0, result, t0, states=True)
    rms = float(np.sqrt(np.mean(result.r ** 2)))
    prob, z, changed = hold_unidentifiable(prob, result.J, result.z, "optimum", rms,
                                           integrated_autocorrelation(result.r, batch))
    if changed:
        t0 = time.perf_counter()
        result = fit(prob, batch, z, states=True, dx0=result.dx)
        cur = spec.resolve({**cur, **prob.values(result.z)}, fitted, sv)
        record(segment_s, batch, fitted, None, result, t0, states=True, refit_without=sorted(unident))
    for n in unident:
        held_why[n] = "not identifiable from these runs"

    # uncertainty at the optimum
    J = result.J
    r = result.r
    m, P = J.shape
    dof = max(1, m - P - 6 * batch.nseg)
    tau_int = integrated_autocorrelation(r, batch)
    s2 = float(r @ r) / dof
    d, _ = pinv_diag(J)
    sig = np.sqrt(np.where(np.isfinite(d), d, np.inf) * s2 * tau_int) * prob.scale
    sigma = {n: float(sig[j]) for j, n in enumerate(prob.free)}
    sens = identifiability(prob, J, cur, math.sqrt(float(np.mean(r ** 2))), tau_int)
    sensitivity = {n: float(sens[j]) for j, n in enumerate(prob.free)}
    for j, n in enumerate(prob.free):     # 1e-27 N m is a Coulomb friction of 0 that least_squares kept inside
        lo = prob.lower[j] * prob.scale[j]
        if math.isfinite(lo) and abs(cur[n] - lo) < 1e-9 * prob.scale[j]:
            cur[n] = lo
    cur = spec.resolve(cur, prob.free, sv)
    rig = spec.rig(start, cur)

    # figures of merit: segment replays with the start and the identified parameters, each segment's
    # initial state estimated for each (the parameters held), on the fitted and the held-out runs
    def both(runs: Sequence[Run]) -> tuple[list[dict], list]:
        out, kept = [], []
        for run in runs:
            try:
                b = make_batch([run], start, v_limit, segment_s, offs)
            except IdentifyError as exc:
                out.append({"path": run.path, "error": str(exc)})
                kept.append(None)
                continue
            th = {k: np.array([sv[k], cur[k]]) for k in cur}
            dxx = fit_states(spec, b, th)
            pred = spec.simulate(b, th, dxx)
            before, after = segment_rmse(pred, b)
            out.append({"path": run.path, "segments": b.nseg, "before": before, "after": after})
            kept.append((b, pred))
        return out, kept

    fit_rmse, fit_pred = both(inputs)
    val_rmse, val_pred = both(validate)
    warnings = []
    for j, n in enumerate(prob.free):
        for side, bound in (("lower", prob.lower[j]), ("upper", prob.upper[j])):
            b = bound * prob.scale[j]
            if math.isfinite(b) and b != 0.0 and abs(cur[n] - b) <= 1e-6 * prob.scale[j]:
                warnings.append(f"{n} ended on its {side} bound ({b:.6g} {spec.param(n).unit}): the fit wanted "
                                "it further; the model or the free set is missing something")
    worst = max(((f["after"][ax], f["path"], ax) for f in fit_rmse if "after" in f for ax in AXES),
                default=(0.0, "", ""))
    if worst[0] > POOR_RMS:
        warnings.append(f"the identified model does not follow {worst[1]}: {worst[2]} replays to "
                        f"{math.degrees(worst[0]):.3g} deg RMS, the encoders resolve {math.degrees(COUNT_RAD):.3g} "
                        "deg (a structure the model lacks, a parameter held wrong, or a disturbance)")
    ol = []
    if open_loop:
        for run in list(inputs) + list(validate):
            ol.append({"path": run.path, "before": open_loop_rmse(run, start, v_limit),
                       "after": open_loop_rmse(run, rig, v_limit)})
    return Outcome(spec, start, rig, sv, cur, list(prob.free), unident, held_why, sigma, sensitivity,
                   batch.nseg, segment_s, fit_rmse, val_rmse, ol, time.perf_counter() - t_begin, passes,
                   result.cost, tau_int, list(inputs), list(validate), warnings,
                   {"fit": fit_pred, "validate": val_pred, "J": J, "r": r, "batch": batch, "scale": prob.scale})


def _check_start(prob: Problem, batch: Batch, z: np.ndarray) -> None:
    """A start that no segment can be replayed from is bad input, not a fit."""
    pred = prob.spec.simulate(batch, prob.columns(z[:, None]))
    bad = ~np.isfinite(pred).all(axis=(0, 1, 3))
    if bad.any():
        k = int(np.argmax(bad))
        run = batch.runs[int(batch.seg_run[k])]
        t0 = float(run.t[int(batch.seg_start[k])])
        raise IdentifyError(f"{run.path}: the {prob.spec.name} model diverges on this run with the start "
                            f"parameters ({int(bad.sum())} of {batch.nseg} segments, the first at t = {t0:.3f} s): "
                            "start from a rig file that flies")

