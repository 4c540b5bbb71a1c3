"""``heli-hil sweep``: robustness and tuning sweeps, each run a lockstep ``heli-hil run``, on Dask.

A room above the runtime, beside ``compare``: the sweep file (``spec.py``) says what to fly; the
plan (``plan.py``) makes every run, draws every rig (``draws.py``) and writes the files that make
each run reproducible with ``heli-hil run``; the runs execute on a Dask ``distributed`` client
(``execute.py``: a LocalCluster of worker processes, or an existing scheduler), each through
compare's ``run_job`` (``tasks.py``); the report (``report.py``) writes ``sweep.json``,
``sweep.csv``, ``sweep.md`` and box plots.  Exit 0 when every run passed (a tuning sweep: when a
best point was found), 1 when one failed (after writing everything), 2 bad usage, 130 Ctrl-C
(after writing what finished).  See docs/sweep.md.
"""
from __future__ import annotations

import signal
import sys
from pathlib import Path

from ..output_dir import OutputDir
from ..schema import ConfigError

#: what a sweep writes into its output directory (and removes from an earlier sweep's there)
OUT = OutputDir("sweep", ("sweep.json", "sweep.csv", "sweep.md", "best.toml"), ("rigs", "configs", "figures", "runs"))


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.4g}"


def main(args) -> int:
    from .execute import Progress, execute, open_session
    from .plan import make_plan
    from .report import build, write_all
    from .spec import load_spec

    try:
        if args.workers is not None and args.workers < 0:
            raise ConfigError(f"--workers: must be >= 0, got {args.workers}")
        if args.scheduler is not None and not args.scheduler.startswith(("tcp://", "tls://", "ws://", "wss://")):
            raise ConfigError(f"--scheduler: {args.scheduler!r} is not a scheduler address (tcp://HOST:PORT)")
        spec = load_spec(args.sweep, controllers=args.controller, draws=args.draws, spread=args.spread,
                         seed=args.seed, experiment=args.experiment, duration=args.duration)
        out = Path(args.out) if args.out else Path("runs") / "sweeps" / spec.name
        OUT.check(out)
        plan = make_plan(spec, out, keep_logs=args.keep_logs)
        session = open_session(args.workers, args.scheduler)
    except ConfigError as exc:
        print(f"heli-hil sweep: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("heli-hil sweep: interrupted before any run; nothing written", file=sys.stderr)
        return 130
    try:
        try:   # (after the cluster is up: an interrupt while it starts leaves an earlier sweep here as it was)
            held = OUT.prepare(out)   # (held until the process ends: another sweep here would empty it)
        except ConfigError as exc:
            print(f"heli-hil sweep: {exc}", file=sys.stderr)
            return 2
        plan.write_files()
        groups = len(spec.controllers) if spec.tuning is None else len(plan.points)
        what = "controllers" if spec.tuning is None else "points"
        print(f"heli-hil sweep {spec.name}: {len(plan.runs)} runs ({groups} {what} x (nominal + "
              f"{len(plan.draws)} draws)) on {session.where}; writing {out}/", flush=True)
        progress = Progress(len(plan.runs))
        old_term = signal.signal(signal.SIGTERM, _interrupt)   # a batch system's SIGTERM is a Ctrl-C
        try:
            outs, info = execute(session, [r.task for r in plan.runs], progress)
        finally:
            signal.signal(signal.SIGTERM, old_term)
            progress.close()
    finally:
        session.close()
    doc = build(plan, outs, info)
    write_all(doc, plan, out)
    failed = sum(1 for r in doc["runs"] if r["status"] == "failed")
    print(f"heli-hil sweep {spec.name}: {len(doc['runs']) - len(doc['missing'])} of {len(doc['runs'])} runs, "
          f"{failed} failed, in {info.get('tasks_wall_s', 0):.1f} s; {out}/sweep.md, sweep.json, sweep.csv"
          + (", best.toml" if doc["best"] else ""))
    if spec.tuning is None:
        for label, g in doc["groups"].items():
            sp = g["index_spread"]
            line = f"  {label}: passed {g['passed']}/{g['done']}"
            if g["failed_on_every_draw"]:
                line += " - FAILED on every draw"
            if sp is not None:
                line += f"; {spec.index} median {_fmt(sp['median'])} [5 % {_fmt(sp['p5'])}, 95 % {_fmt(sp['p95'])}]"
            if g["failures"]["by_reason"]:
                line += "; failed: " + ", ".join(f"{k} x{v}" for k, v in g["failures"]["by_reason"].items())
            print(line)
    elif doc["best"] is not None:
        b = doc["best"]
        print(f"  best {b['point']}: " + ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}"
                                                   for k, v in b["params"].items())
              + f"; {b['by']} {b['index']} {_fmt(b['score'])}")
    else:
        print("  no point passed on every run: no best point")
    if doc["interrupted"]:
        print(f"heli-hil sweep: interrupted; {len(doc['missing'])} runs did not finish (written: what did)",
              file=sys.stderr)
        return 130
    if spec.tuning is not None:
        return 0 if doc["best"] is not None else 1
    return 1 if failed else 0
