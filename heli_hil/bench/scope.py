"""The live scope's cost to the loop: scope on vs off.  ``python -m heli_hil.bench.scope [--quick]``.

- sinks per tick: the two calls the loop makes each tick (``telemetry.row``, ``timing_log.row``)
  on the real CSV logs, bare and teed into the ring, with a real scope server reading the ring
  (its own process, as in a flight); each tick timed on its own, off and on interleaved in
  batches so that drift of the machine falls on both.  The difference of the medians is the
  loop's added cost per tick (target <= 2 us at 1 kHz).
- lockstep: a run at 1 kHz in simulated time in this process, the wall time of the loop's
  ``fly()`` per tick, off and on interleaved (start-up and the scope server's start and end
  are outside ``fly()``).
- real time: ``heli-hil run --clock realtime --rate 1000`` on the embedded rig, off, on, off, on
  (on: a stream client reading the page's events the whole flight, as a browser would): the
  loop's compute p50, lateness p99 and overruns per run, and the spread of the runs with the same
  setting beside the difference, so that the difference can be read against the noise.
Reported, never asserted.
"""
from __future__ import annotations

import http.client
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from types import SimpleNamespace

from .rig_procs import bench_env
from .timing import print_table

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs" / "adrc.toml"
COLUMNS = ["what", "off", "on", "added", "noise", "target"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]


# -- the sinks, bare and teed -------------------------------------------------------------------
def sink_cost(quick: bool = False) -> dict:
    from drivers.realtime import release_realtime, request_realtime
    from heli_hil.scope.host import start_scope
    from heli_hil.scope.config import ScopeConfig
    from heli_hil.telemetry import TelemetryLog, TimingLog

    rate = 1000.0
    batches = 6 if quick else 20
    per_batch = 5000 if quick else 20000
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        cfg = SimpleNamespace(scope=ScopeConfig(enabled=True, port=0), rate_hz=rate, log_dir=tmp,
                              effective_clock=lambda: "realtime")
        scope = start_scope(cfg, out=open(os.devnull, "w"))
        try:
            bare = (TelemetryLog(tmp / "off.csv", rate), TimingLog(tmp / "off_t.csv", rate))
            tel, tim = scope.tee(TelemetryLog(tmp / "on.csv", rate), TimingLog(tmp / "on_t.csv", rate))
            teed = (tel, tim)
            n = batches * per_batch
            samples = {"off": [0] * n, "on": [0] * n}
            perf = time.perf_counter_ns
            k = 0
            fill = {"off": 0, "on": 0}
            # as the loop runs: SCHED_FIFO where it may be had, the collector frozen
            rt = request_realtime(priority=80, lock_memory=False)
            try:
                for b in range(batches):
                    for name in (("off", "on") if b % 2 == 0 else ("on", "off")):
                        t_row, g_row = (bare if name == "off" else teed)[0].row, (bare if name == "off" else teed)[1].row
                        out = samples[name]
                        i = fill[name]
                        for _ in range(per_batch):
                            t0 = perf()
                            t_row(k * 1e-3, 0.2, 0.01, 0.5, 0.199, 0.011, 0.49, 7.1, 7.2, 0.01, 0.02, 0.03, k, 33,
                                  0.2, 0.01, 0.5)
                            g_row(k, 2.1e-6, 4.4e-5, 1.2e-4, 9e-5, 0)
                            out[i] = perf() - t0
                            i += 1
                            k += 1
                        fill[name] = i
            finally:
                release_realtime(rt)
            for s in (*bare, *teed):
                s.close()
            result = scope.finish("bench", [])
        finally:
            scope.close()
    off = [x / 1000 for x in samples["off"]]
    on = [x / 1000 for x in samples["on"]]
    return {"off_p50": statistics.median(off), "on_p50": statistics.median(on), "scheduler": rt.scheduler,
            "off_p99": _pct(off, 0.99), "on_p99": _pct(on, 0.99), "ticks": len(on),
            "scope_missed": result["missed"], "scope_records": result["records"]}


# -- whole flights ------------------------------------------------------------------------------
class _StreamClient(threading.Thread):
    """Reads the scope's event stream the whole flight, as a browser does."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.port = port
        self.bytes = 0
        self.error = None

    def run(self) -> None:
        end = time.monotonic() + 30
        while time.monotonic() < end:
            try:
                conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=5)
                conn.request("GET", "/stream")
                resp = conn.getresponse()
                while True:
                    chunk = resp.fp.read1(65536) if hasattr(resp.fp, "read1") else resp.fp.read(4096)
                    if not chunk:
                        return
                    self.bytes += len(chunk)
            except OSError as exc:   # not up yet, or gone at the end of the flight
                self.error = str(exc)
                if self.bytes:
                    return
                time.sleep(0.02)


def _flight(log: Path, clock: str, duration: float, scope: bool) -> tuple[dict, float, int]:
    argv = [sys.executable, "-m", "heli_hil", "run", str(CONFIG), "--clock", clock, "--rate", "1000",
            "--duration", str(duration), "--log-dir", str(log)]
    client = None
    if scope:
        port = _free_port()
        argv.append(f"--scope=127.0.0.1:{port}")
        client = _StreamClient(port)
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, env=bench_env(), stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    if client is not None:
        client.start()
    proc.communicate(timeout=duration * 5 + 120)
    wall = time.perf_counter() - t0
    s = json.loads((log / "summary.json").read_text())
    return s, wall, (client.bytes if client is not None else 0)


def _lockstep_fly_us_per_tick(log: Path, duration: float, scope: bool) -> float:
    """Wall time of the loop's ``fly()`` alone, per tick: a lockstep run in this process at 1 kHz."""
    from heli_hil import loop as loop_mod
    from heli_hil.config import load_config
    from heli_hil.runner import run
    from heli_hil.scope.config import ScopeConfig

    cfg = load_config(CONFIG, log_dir=str(log), duration_s=duration, rate_hz=1000.0, clock="lockstep")
    if scope:
        cfg.scope = ScopeConfig(enabled=True, port=0)
    walls: list[float] = []
    orig = loop_mod.HilLoop.fly

    def timed(self):
        t0 = time.perf_counter()
        try:
            return orig(self)
        finally:
            walls.append(time.perf_counter() - t0)
    loop_mod.HilLoop.fly = timed
    try:
        with open(os.devnull, "w") as null:
            run(cfg, stdout=null, stderr=null)
    finally:
        loop_mod.HilLoop.fly = orig
    s = json.loads((log / "summary.json").read_text())
    return walls[0] * 1e6 / max(1, s["timing"]["ticks"])


def _spread(xs: list[float]) -> float:
    return max(xs) - min(xs) if len(xs) > 1 else float("nan")


def flights(quick: bool = False) -> tuple[list[dict], list[dict]]:
    rt_dur = 3.0 if quick else 10.0
    ls_dur = 3.0 if quick else 10.0
    pairs = 1 if quick else 2
    per_run: list[dict] = []
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        ls = {"off": [], "on": []}
        for i, on in enumerate((False, True) * (pairs + 1)):
            ls["on" if on else "off"].append(_lockstep_fly_us_per_tick(tmp / f"ls{i}", ls_dur, on))
        rt = {"off": [], "on": []}
        for i, on in enumerate((False, True) * pairs):
            s, wall, streamed = _flight(tmp / f"rt{i}", "realtime", rt_dur, on)
            tm = s["timing"]
            row = {"run": i + 1, "scope": "on" if on else "off", "ticks": tm["ticks"], "missed": tm["missed"],
                   "overruns": tm["overruns"], "compute_p50_us": tm["compute_us"]["p50"],
                   "late_p50_us": tm["lateness_us"]["p50"], "late_p99_us": tm["lateness_us"]["p99"],
                   "late_max_us": tm["lateness_us"]["max"], "scheduler": tm["scheduler"],
                   "scope_missed": (s.get("scope") or {}).get("missed"), "streamed_kb": streamed / 1024,
                   "exit": s["exit_reason"]}
            per_run.append(row)
            rt[row["scope"]].append(row)
    rows = []
    m = statistics.mean
    med = statistics.median
    rows.append({"what": "lockstep 1 kHz, fly() wall per tick, median of runs (us)", "off": med(ls["off"]),
                 "on": med(ls["on"]), "added": med(ls["on"]) - med(ls["off"]), "noise": max(_spread(ls["off"]), _spread(ls["on"])),
                 "target": ""})
    for key, what in (("compute_p50_us", "real time 1 kHz, compute p50 (us)"),
                      ("late_p99_us", "real time 1 kHz, lateness p99 (us)"),
                      ("overruns", "real time 1 kHz, overruns"), ("missed", "real time 1 kHz, missed ticks")):
        off = [r[key] for r in rt["off"]]
        on = [r[key] for r in rt["on"]]
        rows.append({"what": what, "off": m(off), "on": m(on), "added": m(on) - m(off),
                     "noise": max(_spread(off), _spread(on)), "target": "within the noise"})
    rows.append({"what": "real time 1 kHz, records the scope missed", "off": "", "on": m(
        [r["scope_missed"] for r in rt["on"]]), "added": "", "noise": "", "target": "0 with a reader"})
    return rows, per_run


def _sink_rows(sc: dict) -> list[dict]:
    return [{"what": f"sinks per tick, median (us), {sc['ticks']} ticks, {sc['scheduler']}", "off": sc["off_p50"], "on": sc["on_p50"],
             "added": sc["on_p50"] - sc["off_p50"], "noise": "", "target": "added <= 2"},
            {"what": "sinks per tick, p99 (us)", "off": sc["off_p99"], "on": sc["on_p99"],
             "added": sc["on_p99"] - sc["off_p99"], "noise": "", "target": ""}]


def measure(quick: bool = False) -> list[dict]:
    """The section's rows for ``heli-hil bench``."""
    return _sink_rows(sink_cost(quick)) + flights(quick)[0]


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    quick = "--quick" in argv
    rows = _sink_rows(sink_cost(quick))
    fl, per_run = flights(quick)
    print_table(rows + fl, COLUMNS, title="live scope: the loop's cost, scope on vs off")
    print()
    print_table(per_run, ["run", "scope", "ticks", "missed", "overruns", "compute_p50_us", "late_p50_us",
                          "late_p99_us", "late_max_us", "scope_missed", "streamed_kb", "scheduler", "exit"],
                title="real-time runs at 1 kHz on the embedded rig, in the order flown")
    return 0


if __name__ == "__main__":
    sys.exit(main())
