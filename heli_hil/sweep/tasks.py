"""What a worker executes: one run, through compare's ``run_job`` (``load_config`` then ``runner.run``,
the path of ``heli-hil run``), and the record the sweep keeps of it.

The record splits what the run *is* (exit, faults, tracking, every figure of its summary that
lockstep makes the same on any machine) from how it was *executed* (which worker, wall-clock
compute and latency figures, run time): the first is the result, equal run for run whatever the
number of workers; the second goes to ``sweep.json``'s ``execution`` section.  Nothing a run does
escapes as an exception: an error is a failed result naming it.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import socket
import tempfile
import time
from pathlib import Path

_FINGERPRINT: str | None = None


def fingerprint() -> str:
    """sha256 of the code a run executes (drivers, firmware_sim, heli_hil sources), first 16 hex digits."""
    global _FINGERPRINT
    if _FINGERPRINT is None:
        root = Path(__file__).resolve().parents[2]
        h = hashlib.sha256()
        for pkg in ("drivers", "firmware_sim", "heli_hil"):
            for p in sorted((root / pkg).rglob("*.py")):
                h.update(str(p.relative_to(root)).encode())
                h.update(p.read_bytes())
        _FINGERPRINT = h.hexdigest()[:16]
    return _FINGERPRINT


def warm() -> str:
    """Import what a flight needs before the first one is timed; the worker's code fingerprint."""
    import numpy  # noqa: F401
    import scipy.linalg  # noqa: F401

    from .. import runner  # noqa: F401
    from ..compare import runs  # noqa: F401
    from ..controllers import make_controller  # noqa: F401
    return fingerprint()


def _worker_address() -> str:
    try:
        from distributed import get_worker
        return get_worker().address
    except (ImportError, ValueError):
        return "local"


#: summary.timing keys measured on the wall clock (they differ from one execution to the next)
_WALL_KEYS = ("scheduler", "memory_locked", "realtime_notes", "flight_cpu_pct")


def split_summary(summary: dict, config_name: str) -> tuple[dict, dict]:
    """(what the run is, how it was executed) out of a run's summary.json."""
    s = dict(summary)
    timing = dict(s.get("timing") or {})
    wall = {k: timing.pop(k) for k in list(timing) if k.endswith("_us") or k in _WALL_KEYS}
    s["timing"] = timing
    frames = dict(s.get("frames") or {})
    wall.update({f"frames.{k}": frames.pop(k) for k in list(frames) if k.endswith("_us_last")})
    s["frames"] = frames
    s["config"] = config_name          # the canonical file, not the worker's scratch copy
    return s, wall


def fly(task: dict) -> dict:
    """One run of a sweep (in a worker): {"result": ..., "execution": ...}."""
    from ..compare.runs import Job, run_job

    t0 = time.perf_counter()
    scratch = Path(tempfile.mkdtemp(prefix="heli-sweep-"))
    execution = {"worker": _worker_address(), "host": socket.gethostname(), "pid": os.getpid(),
                 "fingerprint": fingerprint()}
    result = {"id": task["id"]}
    try:
        config = task["config_path"]
        if task["config_text"] is not None:
            config = str(scratch / "config.toml")
            Path(config).write_text(task["config_text"])
        sim_rig = None
        if task["sim_rig_text"] is not None:
            sim_rig = str(scratch / "rig.toml")
            Path(sim_rig).write_text(task["sim_rig_text"])
        log_dir = task["log_dir"] or str(scratch / "log")
        job = Job(rig=task["rig_label"], rig_path=task["rig_path"], experiment=task["experiment"],
                  experiment_path=task["experiment_path"], controller=task["label"], config_path=config,
                  log_dir=log_dir, duration_s=task["duration_s"], sim_rig_path=sim_rig)
        try:
            res = run_job(job)
        except Exception as exc:  # noqa: BLE001 - a run's error is its result, never a lost task
            result.update({"exit_code": None, "status": "failed", "failed": [f"error: {type(exc).__name__}: {exc}"],
                           "inside_limits": False, "reached": None, "held": {}, "faults": [],
                           "exit_reason": "error", "tracking": {}, "voltages": {}, "steps": {}, "stderr": [],
                           "summary": {}})
        else:
            summary, wall = split_summary(res["summary"], task["config_name"])
            execution["wall"] = wall
            held = res["held"]
            verdicts = [v.get("held") for v in held.values()]
            inside = res["exit_code"] == 0 and not summary.get("faults")
            reached = None if not inside else (False if False in verdicts else (True if True in verdicts else None))
            result.update({"exit_code": res["exit_code"], "status": "failed" if res["failed"] else "passed",
                           "failed": res["failed"], "inside_limits": inside, "reached": reached, "held": held,
                           "faults": summary.get("faults", []), "exit_reason": summary.get("exit_reason"),
                           "tracking": summary.get("tracking", {}), "voltages": res["voltages"],
                           "steps": {ax: s["summary"] for ax, s in res["steps"].items()},
                           "stderr": res["stderr"], "summary": summary})
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    execution["run_s"] = time.perf_counter() - t0
    return {"result": result, "execution": execution}
