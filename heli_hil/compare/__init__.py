"""``heli-hil compare``: every controller on the seed paper's experiments and rigs, beside its Table 4.

A room above the runtime: each job is a lockstep ``run`` through the same path as
``heli-hil run`` (``runs.py``), flown in parallel worker processes; the report (``report.py``),
the paper's table and its units (``table4.py``), step figures (``steps.py``) and plots
(``plots.py``) are built from what the runs wrote.  Exit 0 when every run flew and held its
references, 1 when one failed (after writing everything), 2 for bad usage.
"""
from __future__ import annotations

import json
import os
import signal
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from ..output_dir import OutputDir
from ..schema import ConfigError
from . import plots
from .report import DEFINITIONS, markdown
from .runs import MAX_BATCH_DURATION_S, Job, index_axes, load_job_config, plan, run_job
from .table4 import TABLE4, consistency, conventions


#: one comparison a directory (heli_hil.output_dir): an earlier one's report, figures and runs go first
OUT = OutputDir("compare", ("comparison.json", "comparison.md"), ("figures", "runs"))
#: in a worker: the stop flag of every run it flies (heli_hil.runner.StopFlag), set by a SIGINT or SIGTERM
#: there at any moment, between flights too: once set, the runs still queued to it are not flown (the
#: parent has stopped waiting for them), and one about to start stops at once
_STOP = None


def _worker_init() -> None:
    global _STOP
    from ..runner import StopFlag
    _STOP = StopFlag()
    for sig in (signal.SIGINT, signal.SIGTERM):   # (a flight installs the same flag as its own handler)
        if signal.getsignal(sig) is not signal.SIG_IGN:   # (ignored by the comparison, as by a background job)
            signal.signal(sig, _STOP)


def _work(job: Job, fig_path: str) -> dict:
    if _STOP is not None and _STOP.signame is not None:
        return {"interrupted": True}
    res = run_job(job, stop=_STOP)
    if res.get("interrupted"):
        return res
    try:
        plots.run_figure(res, Path(fig_path))
    except Exception as exc:   # a figure that cannot be drawn loses the figure, never the run
        res["plot_error"] = f"{type(exc).__name__}: {exc}"
    return res


def _error_record(j: Job, exc: BaseException) -> dict:
    """A run whose worker died: a failed row in every table, with the axes its experiment is judged on."""
    try:
        axes = index_axes(load_job_config(j).scenario)
    except Exception:
        axes = ["elevation"]
    return {"job": j.__dict__ | {"key": j.key}, "exit_code": None,
            "failed": [f"worker error: {type(exc).__name__}: {exc}"], "summary": {}, "steps": {}, "held": {},
            "voltages": {}, "index_axes": axes, "trace": {}, "scenario": {}, "shaper_lag": {}}


def _verdict(res: dict) -> str:
    """A finished run in a few words: its failures, "ok", or "flown, not judged" (why: no axis held long
    enough at the end to say whether it holds; the flight may not have held anything)."""
    if res["failed"]:
        return "; ".join(res["failed"])
    held = res.get("held") or {}
    if held and all(v.get("held") is None for v in held.values()):
        return f"flown, not judged ({next(iter(held.values())).get('why')})"
    return "ok"


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def _progress(total: int):
    """A bar on a terminal (tqdm); otherwise one line per finished run."""
    if sys.stderr.isatty():
        from tqdm import tqdm
        bar = tqdm(total=total, unit="run", file=sys.stderr)
        return lambda line: (bar.set_postfix_str(line[-40:]), bar.update(1)), bar.close
    return lambda line: print(line, flush=True), lambda: None


def main(args) -> int:
    out = Path(args.out)
    try:
        if args.jobs is not None and args.jobs < 1:
            raise ConfigError(f"--jobs: must be at least 1, got {args.jobs}")
        if args.duration is not None and not 0 < args.duration <= MAX_BATCH_DURATION_S:
            raise ConfigError(f"--duration: must be > 0 s and at most {MAX_BATCH_DURATION_S:g} s, got "
                              f"{args.duration!r}")
        OUT.check(out)
        jobs = plan(args.experiment, args.rig, args.controller, out, args.duration)
        held = OUT.prepare(out)
    except ConfigError as exc:
        print(f"heli-hil compare: {exc}", file=sys.stderr)
        return 2
    try:   # DIR held to the end: another comparison into it would empty it under this one
        return _compare(args, out, jobs)
    finally:
        held.__exit__()


def _compare(args, out: Path, jobs: list) -> int:
    t_start = time.monotonic()
    fig_dir = out / "figures"
    n_workers = args.jobs or os.cpu_count() or 1
    tick, close = _progress(len(jobs))
    results: dict[str, dict] = {}
    pool = ProcessPoolExecutor(max_workers=min(n_workers, len(jobs)), initializer=_worker_init)
    futs = {pool.submit(_work, j, str(fig_dir / j.rig / j.experiment / f"{j.controller}.png")): j for j in jobs}
    # after the workers exist (they keep the default): SIGTERM ends a comparison as Ctrl-C does
    old_term = signal.signal(signal.SIGTERM, _interrupt)
    # each (rig, experiment) group's overlays, a task on the same workers as soon as its runs are in (the
    # workers busy to the end, not idle while the last group's runs finish and the overlays wait)
    group_jobs: dict[tuple[str, str], list[Job]] = {}
    for j in jobs:
        group_jobs.setdefault((j.rig, j.experiment), []).append(j)
    overlay_futs = []
    # Fig. 4, the first experiment's with disturbances (a scenario's, the same in each of its runs), drawn on a
    # worker once one of its runs is in
    first_of: dict[str, Job] = {}
    for j in jobs:
        first_of.setdefault(j.experiment, j)
    dist_exp = next((e for e, j in first_of.items() if load_job_config(j).scenario.disturbances), None)
    dist_fut = dist_drawn = None
    try:
        for fut in as_completed(futs):
            j = futs[fut]
            try:
                res = fut.result()
            except Exception as exc:   # a worker that died is a failed run, never a lost one
                res = _error_record(j, exc)
            if res.get("interrupted"):   # a signal reached the workers, not this process (it ignores SIGINT)
                raise KeyboardInterrupt
            results[j.key] = res
            tick(f"{j.key}: {_verdict(res)}")
            if dist_fut is None and j.experiment == dist_exp and res["trace"]:
                dist_drawn = res["scenario"]
                dist_fut = pool.submit(plots.disturbance_figure, dist_drawn, fig_dir / "fig04-disturbance.png")
            group = group_jobs[(j.rig, j.experiment)]
            if all(g.key in results for g in group):
                done = [results[g.key] for g in group if results[g.key]["trace"]]
                if done:
                    overlay_futs.append(pool.submit(plots.overlay_figures, done, fig_dir))
        written = [p for f in overlay_futs for p in f.result()]
        if dist_fut is not None:
            dist_fut.result()
        pool.shutdown()
    except KeyboardInterrupt:
        # a second Ctrl-C (or SIGTERM) while the workers are stopped, or on the way out, must not cut the stop
        # short: ignored from here on (the comparison is over; so is the process, soon)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)
        close()
        # no worker outlives the comparison: cancel what is queued, stop what is flying (SIGTERM: a safe
        # stop, its summary written; the runs queued to a worker after it are not flown: _STOP), and
        # wait for them, so that nothing is written into DIR after this says what is there
        procs = list(getattr(pool, "_processes", {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            proc.terminate()
        for proc in procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.kill()
                proc.join()
        print(f"heli-hil compare: interrupted; no comparison written ({len(results)} of {len(jobs)} runs had "
              f"finished; what was flown is in {out / 'runs'})", file=sys.stderr)
        return 130
    finally:
        if signal.getsignal(signal.SIGTERM) is _interrupt:   # (left ignored on the way out of an interrupt)
            signal.signal(signal.SIGTERM, old_term)
    close()
    ordered = [results[j.key] for j in jobs]
    rigs = list(dict.fromkeys(j.rig for j in jobs))
    exps = list(dict.fromkeys(j.experiment for j in jobs))
    complete = [r for r in ordered if r["trace"]]
    written += [fig_dir / j.rig / j.experiment / f"{j.controller}.png" for j, r in zip(jobs, ordered)
                if r["trace"] and "plot_error" not in r]
    dist = next((r["scenario"] for r in complete if r["scenario"].get("disturbances")), None)
    if dist is not None and dist != dist_drawn:   # (its runs failed: the next experiment's, drawn here)
        plots.disturbance_figure(dist, fig_dir / "fig04-disturbance.png")
    fig_paths = {}   # only what this invocation drew: an --out reused by another comparison links no stale figure
    for p in sorted(written):
        rel = p.relative_to(out)
        fig_paths.setdefault((rel.parts[1], rel.parts[2]), []).append(str(rel))
    (out / "comparison.md").write_text(markdown(ordered, rigs, exps, fig_paths))
    doc = {"definitions": DEFINITIONS, "paper_table4": TABLE4, "table4_consistency": consistency(),
           "table4_conventions": {rig: conventions(_ours(ordered, rig)) for rig in rigs},
           "runs": [{k: v for k, v in r.items() if k != "trace"} for r in ordered],
           "wall_s": time.monotonic() - t_start}
    (out / "comparison.json").write_text(json.dumps(doc, indent=1, allow_nan=False, default=str) + "\n")
    failed = [r for r in ordered if r["failed"]]
    print(f"heli-hil compare: {len(ordered)} runs ({len(failed)} failed) in {doc['wall_s']:.1f} s; "
          f"{out}/comparison.md, comparison.json, figures/")
    for r in failed:
        print(f"heli-hil compare: FAILED {r['job']['key']}: {'; '.join(r['failed'])}", file=sys.stderr)
    for r in ordered:   # the run flew and is in the report; its figure is missing from it
        if "plot_error" in r:
            print(f"heli-hil compare: {r['job']['key']}: its figure was not drawn: {r['plot_error']}", file=sys.stderr)
    return 1 if failed else 0


def _ours(results, rig):
    from .report import ours_for_table4
    return ours_for_table4(results, rig)
