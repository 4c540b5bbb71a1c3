"""What ``compare`` flies: one job per (rig, experiment, controller), each a lockstep ``run``.

Every job goes through exactly what ``heli-hil run CONFIG --rig RIG --scenario EXPERIMENT
--clock lockstep`` does (``config.load_config`` then ``runner.run``), so a comparison's numbers are
those of single runs.  ``run_job`` is what a worker process executes; it returns the run's summary
plus the figures read back from its telemetry (steps, voltages) and a decimated copy of the
traces for the overlay plots.
"""
from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from heli_plant.recorded import read_columns

from ..config import CONFIG_DIR, RIG_DIR, SCENARIO_DIR, load_config, resolve_named_file
from ..schema import ConfigError
from .steps import step_responses, summarise

DEFAULT_EXPERIMENTS = ("paper-attitude", "paper-travel")
DEFAULT_RIGS = ("quanser-linear", "quanser")
DEFAULT_CONTROLLERS = ("adrc", "fuzzy", "fuzzy-narrow", "backstepping", "lqr", "pid")
#: s: the longest flight compare and sweep fly a run (an hour: ~250 MB of logs a run at 500 Hz); 1e9 was taken
#: and filled the disk at gigabytes a minute
MAX_BATCH_DURATION_S = 3600.0
AXES = ("elevation", "pitch", "travel")
#: overlay traces are kept at this rate (the runs log at the loop rate)
TRACE_HZ = 50.0
#: "held": over the run's last second, |input - output| within this share of the largest input
#: step, plus the encoder's resolution and more (the 2 % settling band is reported separately)
HELD_SHARE, HELD_FLOOR_RAD = 0.10, 0.01
#: the held check needs this long after the input's last change (a square wave may end mid-move)
HELD_AFTER_S = 5.0
#: a hold's voltages are judged over the run's last this many seconds, when neither a reference input
#: nor a disturbance changes in them (the encoders' quantisation through the gains is then all that moves them)
HOLD_S = 10.0


@dataclass(frozen=True)
class Job:
    rig: str            # label (the rig file's stem)
    rig_path: str
    experiment: str     # label (the scenario file's stem)
    experiment_path: str
    controller: str     # label (the config file's stem)
    config_path: str
    log_dir: str
    duration_s: float | None = None
    sim_rig_path: str | None = None   # the embedded rig, when it is not rig_path (a sweep's drawn rig)

    @property
    def key(self) -> str:
        return f"{self.rig}/{self.experiment}/{self.controller}"


def resolve(values, defaults, directory: Path, where: str, what: str) -> list[tuple[str, Path]]:
    """Names or paths -> (label, path); labels must be unique (they name the output files)."""
    out: list[tuple[str, Path]] = []
    for v in values or defaults:
        p = resolve_named_file(v, directory, where, what)
        label = p.stem
        if label in (x for x, _ in out):
            raise ConfigError(f"{where}: {v!r} given twice (or two files named {label!r})")
        out.append((label, p))
    return out


def plan(experiments, rigs, controllers, out: Path, duration_s: float | None = None) -> list[Job]:
    """Every job, each configuration validated here (a bad one is a ConfigError before anything flies)."""
    exps = resolve(experiments, DEFAULT_EXPERIMENTS, SCENARIO_DIR, "--experiment", "experiment")
    rig_files = resolve(rigs, DEFAULT_RIGS, RIG_DIR, "--rig", "rig file")
    ctrls = resolve(controllers, DEFAULT_CONTROLLERS, CONFIG_DIR, "--controller", "controller config")
    jobs = []
    for rig, rp in rig_files:
        for exp, ep in exps:
            for ctrl, cp in ctrls:
                job = Job(rig, str(rp), exp, str(ep), ctrl, str(cp), str(out / "runs" / rig / exp / ctrl),
                          duration_s)
                cfg = load_job_config(job)
                if cfg.effective_duration() <= cfg.scenario.index_from_s:
                    raise ConfigError(f"--duration: {cfg.effective_duration():g} s ends before {exp}'s index "
                                      f"window opens ({cfg.scenario.index_from_s:g} s)")
                jobs.append(job)
    return jobs


def load_job_config(job: Job):
    cfg = load_config(job.config_path, bus="sim", clock="lockstep", rig_override=job.rig_path,
                      scenario_override=job.experiment_path, log_dir=job.log_dir, duration_s=job.duration_s,
                      sim_rig_override=job.sim_rig_path)
    cfg.mcap = False   # the comparison reads the CSV logs; an MCAP per run would double its time
    cfg.log_beside = False   # its workers fill the CPUs: a child a run to format the logs would compete
    return cfg


def index_axes(scenario) -> list[str]:
    """The axes an experiment is judged on: elevation always; pitch while tracked directly; travel."""
    axes = ["elevation"]
    travel_flies = bool(scenario.references["travel"].segments) and math.isfinite(scenario.travel_from_s) \
        and scenario.travel_from_s < scenario.duration_s
    if scenario.references["pitch"].segments and not travel_flies:
        axes.append("pitch")
    if travel_flies:
        axes.append("travel")
    return axes


def read_telemetry(log_dir: Path) -> dict[str, np.ndarray]:
    return read_columns(log_dir / "telemetry.csv").data


def run_job(job: Job, stop=None) -> dict:
    """Fly one job (in a worker process); everything the report and the plots need, JSON-able.  ``stop``:
    the worker's StopFlag (heli_hil.runner), already set when a signal came before the flight began."""
    from ..runner import run

    cfg = load_job_config(job)
    err = io.StringIO()
    code = run(cfg, stdout=io.StringIO(), stderr=err, stop=stop)
    log_dir = Path(job.log_dir)
    summary = json.loads((log_dir / "summary.json").read_text())
    if summary["exit_reason"].startswith("stopped by"):   # a signal: the comparison is being interrupted
        return {"interrupted": True}
    tel = read_telemetry(log_dir)
    sc = cfg.scenario
    axes = index_axes(sc)
    breaks = sorted({float(d.get("start", 0.0)) for d in sc.disturbances})
    t = tel.get("t", np.zeros(0))
    w = t >= sc.index_from_s
    steps, verdicts = {}, {}
    for ax in axes:   # not pitch while the travel loop flies: its "input" is that loop's output, no step
        if len(t) and f"input_{ax}" in tel:
            s = [x for x in step_responses(t, tel[f"input_{ax}"], tel[ax], breaks)
                 if x["t"] >= sc.index_from_s - 1e-9]
            steps[ax] = {"steps": s, "summary": summarise(s)}
    failed = []
    if code != 0 or summary["faults"]:
        f = summary["faults"][0] if summary["faults"] else {"kind": summary["exit_reason"], "t": None}
        failed.append(f"fault {f['kind']}" + (f" at {f['t']:.2f} s" if f.get("t") is not None else ""))
    elif len(t):
        # a move on one axis disturbs the others: judge every axis after the last input change of any
        settled_from = max(_last_change(t, tel[f"input_{ax}"], sc.index_from_s) for ax in axes)
        for ax in axes:
            verdicts[ax] = _held(t, tel[f"input_{ax}"], tel[ax], sc.index_from_s, settled_from)
            if verdicts[ax]["held"] is False:
                failed.append(f"{ax} not held ({math.degrees(verdicts[ax]['error_rad']):.1f} deg off at the end)")
    # the floor under the paper's definition: the shaper's own lag behind the input, whatever flies
    lag = {}
    if len(t):
        from ..metrics import tracking_indices
        for ax in axes:
            known = w & np.isfinite(tel[f"input_{ax}"])
            if known.sum() >= 2:
                lag[ax] = tracking_indices(t[known], tel[f"input_{ax}"][known] - tel[f"ref_{ax}"][known])
    vf, vb = tel.get("v_front", np.zeros(0)), tel.get("v_back", np.zeros(0))
    volts = {}
    if len(t):
        vf_w, vb_w = vf[w], vb[w]
        volts = {"peak_v": float(max(np.max(np.abs(vf_w)), np.max(np.abs(vb_w)))) if len(vf_w) else None,
                 "total_variation_v": float(np.sum(np.abs(np.diff(vf_w))) + np.sum(np.abs(np.diff(vb_w)))),
                 "sum_std_v": float(np.std(vf_w + vb_w)) if len(vf_w) else None,
                 "slewed_ticks": summary["timing"].get("supervisor", {}).get("slewed_ticks"),
                 "clamped_ticks": summary["timing"].get("supervisor", {}).get("clamped_ticks")}
        volts["hold"] = None if failed else _hold(t, tel, axes, _quiet_from(log_dir), vf, vb)
    every = max(1, int(round(cfg.rate_hz / TRACE_HZ)))
    trace = {k: _listed(v[::every]) for k, v in tel.items()
             if k in ("t", "v_front", "v_back") or k in AXES or k.startswith(("ref_", "input_"))}
    return {"job": job.__dict__ | {"key": job.key}, "exit_code": code, "failed": failed,
            "stderr": err.getvalue().strip().splitlines()[-3:], "index_axes": axes,
            "summary": summary, "steps": steps, "held": verdicts, "voltages": volts, "shaper_lag": lag,
            "scenario": sc.to_dict(), "trace": trace}


def _quiet_from(log_dir: Path) -> float:
    """From when nothing the rig injected changes (its rig_summary.json: what it flew, the scenario's or
    the rig file's disturbances and faults, or none); inf when that is unknown or never."""
    try:
        inj = json.loads((log_dir / "rig_summary.json").read_text()).get("injection")
    except (OSError, ValueError):
        return math.inf
    if not inj:
        return 0.0
    q = inj.get("quiet_from_s")
    return math.inf if q is None else float(q)


def _hold(t, tel, axes, quiet_from: float, vf, vb) -> dict | None:
    """std of V_f + V_b (elevation's share) and of V_f - V_b (pitch's) over the last HOLD_S of the run, or
    None when an input or anything injected changes in that window (then it is no hold)."""
    start = float(t[-1]) - HOLD_S
    quiet = max([quiet_from] + [_last_change(t, tel[f"input_{ax}"], 0.0) for ax in axes if f"input_{ax}" in tel])
    if start < max(quiet, float(t[0])):
        return None
    m = t >= start
    return {"from_s": start, "to_s": float(t[-1]), "sum_std_v": float(np.std(vf[m] + vb[m])),
            "diff_std_v": float(np.std(vf[m] - vb[m]))}


def _last_change(t, r, t0: float) -> float:
    """When the input last changed (or appeared) in the window; the window's start if never."""
    known = np.isfinite(r) & (t >= t0)
    if not known.any():
        return t0
    tk, rk = t[known], r[known]
    changes = np.nonzero(np.abs(np.diff(rk)) > 1e-9)[0]
    return float(tk[changes[-1] + 1]) if len(changes) else float(tk[0])


def _held(t, r, y, t0: float, last_change: float | None = None) -> dict:
    known = np.isfinite(r) & (t >= t0)
    if not known.any():
        return {"held": None, "why": "no reference input in the window"}
    tk, rk, yk = t[known], r[known], y[known]
    if last_change is None:
        last_change = _last_change(t, r, t0)
    if tk[-1] - last_change < HELD_AFTER_S:
        return {"held": None, "why": f"the input last changed {tk[-1] - last_change:.1f} s before the end"}
    span = max(float(np.max(rk) - np.min(rk)), abs(float(rk[0] - yk[0])))
    last = tk >= tk[-1] - 1.0
    err = float(np.max(np.abs(rk[last] - yk[last])))
    bound = HELD_SHARE * span + HELD_FLOOR_RAD
    return {"held": err <= bound, "error_rad": err, "bound_rad": bound}


def _listed(a: np.ndarray) -> list:
    return [None if not math.isfinite(v) else round(float(v), 6) for v in a]
