"""Where a real-time tick's time goes: a per-stage breakdown over a pty against heli-rig in another process.

``python -m heli_hil.bench.stages [--quick]`` (and a section of ``heli-hil bench``).

The host is ``heli-hil run`` itself, in a process of its own, with timers wrapped around the
stages of the tick at class level *in that process only* (nothing of this is imported by a
normal run, so the normal loop pays nothing): read (the ``os.read`` of the transport), decode
(COBS framing and the protocol frames: the rest of ``RigLink.poll``), estimate, control
(``update`` + ``applied``), safety (the supervisor's checks and command limits), encode (the
command and heartbeat frames), write (the ``os.write``), log (telemetry row and tracking
accumulators, inside the tick's compute time; the timing row, just after it).  ``rest`` is
compute minus the stages: the reference shapers, the loop's own bookkeeping and the timers.
Each wrapper costs ~0.15 us, so the instrumented compute is a little above the plain one.

Each tick also records what happened in it (a heartbeat sent, a RigStatus received, a log
flushed to the kernel, the frames read), so that the late ticks can be laid against the
hypotheses of issue 12: the logs' flush (once a second before, every 50 ms now), the 50 Hz heartbeat and status
frames, the scheduler tick (CONFIG_HZ) -- ``phases`` gives where in a 20 ms cycle the late
ticks fall (20 ms: a multiple of the heartbeat's, the status frame's and a 250 Hz or 100 Hz
scheduler tick's periods).  The rig's own log (flushed every 1000 rows) is off in these
runs, as in ``heli-hil bench realtime``; ``rig_log=True`` turns it on for the comparison.
Reported, never asserted.
"""
from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .rig_procs import CONFIGS, bench_env, placement, start_rig, stop_all
from .timing import print_table

STAGES = ("read", "decode", "estimate", "control", "safety", "encode", "write", "log")
#: the raw accumulators a tick fills (see _instrument); the stages are computed from them
_RAW = ("poll", "read_avail", "feed", "estimate", "control", "safety", "send_link", "send_tr", "enc_frame",
        "log", "timing_log")
COLUMNS = ["case", "rate_hz", "ticks", "overrun_pct", "late_p99_us", "compute_p50_us", "compute_p99_us",
           *[f"{s}_p50" for s in STAGES], "rest_p50", "log_timing_p50", "late_top_phases", "note"]


# -- the host side: runs in its own process -----------------------------------------------------------
def _instrument(n_ticks: int, rate_hz: float):
    """Wrap the tick's stages at class level; return the arrays the flight fills."""
    from drivers import transport as T
    from drivers.serial_framing import FrameDecoder
    from heli_hil import runner
    from heli_hil.estimator import Estimator
    from heli_hil.loop import HilLoop
    from heli_hil import loop as loop_module
    from heli_hil.metrics import TimingRecorder
    from heli_hil.rig_link import RigLink
    from heli_hil.safety import Supervisor
    from heli_hil.telemetry import TelemetryLog, TimingLog

    perf = time.perf_counter
    acc = [0.0] * len(_RAW)
    idx = {name: i for i, name in enumerate(_RAW)}
    cap = n_ticks + 16
    out = {name: np.zeros(cap) for name in _RAW}
    out.update(late=np.zeros(cap), compute=np.zeros(cap), latency=np.zeros(cap), flush_after=np.zeros(cap),
               hb=np.zeros(cap, dtype=bool), status=np.zeros(cap, dtype=bool), flush=np.zeros(cap, dtype=bool),
               frames=np.zeros(cap, dtype=np.int32))
    state = {"n": 0, "link": None, "rx": 0, "tel": None}

    def wrap(cls, name, key):
        orig = getattr(cls, name)
        i = idx[key]

        def timed(*a, **kw):
            t = perf()
            r = orig(*a, **kw)
            acc[i] += perf() - t
            return r
        setattr(cls, name, timed)

    wrap(RigLink, "poll", "poll")
    wrap(T.SerialTransport, "_read_available", "read_avail")
    wrap(FrameDecoder, "feed", "feed")
    wrap(Estimator, "update", "estimate")
    for m in ("check_link", "check_state", "command"):
        wrap(Supervisor, m, "safety")
    for m in ("send_motor", "send_heartbeat"):
        wrap(RigLink, m, "send_link")
    for m in ("send", "send_frames"):
        if hasattr(T.SerialTransport, m):
            wrap(T.SerialTransport, m, "send_tr")
    wrap(TelemetryLog, "row", "log")
    make_tracking = loop_module.make_tracking   # the tracker's add: the C function (or Tracking's), per flight

    def tracking_timed(window):
        tracker, note = make_tracking(window)
        add, i = tracker.add, idx["log"]

        def timed(*a):
            t = perf()
            add(*a)
            acc[i] += perf() - t
        tracker.add = timed
        return tracker, note
    loop_module.make_tracking = tracking_timed
    wrap(TimingLog, "row", "timing_log")
    enc = T.encode_frame
    i_enc = idx["enc_frame"]

    def enc_timed(*a):
        t = perf()
        r = enc(*a)
        acc[i_enc] += perf() - t
        return r
    T.encode_frame = enc_timed

    build = runner.build_controller

    def build_timed(cfg):
        ctrl, diffs = build(cfg)
        for m in ("update", "applied"):
            wrap(type(ctrl), m, "control")
        return ctrl, diffs
    runner.build_controller = build_timed

    init = HilLoop.__init__

    def init_keep(self, *a, **kw):
        init(self, *a, **kw)
        state["link"] = self.link
        state["tel"] = self.telemetry
    HilLoop.__init__ = init_keep
    fly = HilLoop.fly

    def fly_zeroed(self):
        for j in range(len(acc)):
            acc[j] = 0.0
        state["rx"] = self.link.transport.stats.rx
        return fly(self)
    HilLoop.fly = fly_zeroed

    add = TimingRecorder.add
    i_tl = idx["timing_log"]

    def commit(self, late, compute, latency, rig_latency=0.0):
        add(self, late, compute, latency, rig_latency)
        n = state["n"]
        if n >= cap:
            return
        for j, name in enumerate(_RAW):
            if j != i_tl:
                out[name][n] = acc[j]
                acc[j] = 0.0
        link = state["link"]
        out["late"][n], out["compute"][n], out["latency"][n] = late, compute, latency
        out["status"][n] = link.status_age == 0
        rx = link.transport.stats.rx
        out["frames"][n] = rx - state["rx"]
        state["rx"] = rx
        tel = state["tel"]
        out["flush"][n] = tel is not None and tel._n % tel._flush_every == 0   # due in this tick
        state["n"] = n + 1
    TimingRecorder.add = commit
    tl_row = TimingLog.row   # the timed one

    def tl_commit(self, *a):
        t = perf()
        tl_row(self, *a)
        n = state["n"] - 1
        if 0 <= n < cap:
            out["timing_log"][n] = perf() - t
            acc[i_tl] = 0.0
    TimingLog.row = tl_commit
    from heli_hil.telemetry import CsvLog
    if hasattr(CsvLog, "flush_due"):   # the logs' flushes done after the tick (since issue 12)
        due = CsvLog.flush_due

        def flush_timed(self):
            t = perf()
            due(self)
            n = state["n"] - 1
            if 0 <= n < cap:
                out["flush_after"][n] += perf() - t
        CsvLog.flush_due = flush_timed
    return out, state, idx


def host_main(argv: list[str]) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m heli_hil.bench.stages host")
    ap.add_argument("--port", required=True)
    ap.add_argument("--rate", type=float, required=True)
    ap.add_argument("--duration", type=float, required=True)
    ap.add_argument("--log-dir", required=True)
    ap.add_argument("--config", default=str(CONFIGS / "adrc.toml"))
    ap.add_argument("--cpu", type=int)
    a = ap.parse_args(argv)
    from heli_hil.config import load_config
    from heli_hil.runner import run

    out, state, _ = _instrument(int(a.rate * a.duration), a.rate)
    cfg = load_config(a.config, bus=f"serial:{a.port}", rate_hz=a.rate, duration_s=a.duration,
                      log_dir=a.log_dir, disturbances_on="rig", cpu=a.cpu)
    code = run(cfg, stderr=sys.stderr)
    n = state["n"]
    hb_every = max(1, int(round(0.02 * a.rate)))
    arrays = {k: v[:n] for k, v in out.items()}
    arrays["hb"] = (np.arange(n) % hb_every) == 0
    np.savez(Path(a.log_dir) / "stages.npz", **arrays)
    return code


# -- the analysis -----------------------------------------------------------------------------------
def _p(a, q) -> float:
    return float(np.percentile(a, q) * 1e6) if len(a) else float("nan")


def analyse(npz: Path, rate_hz: float) -> dict:
    d = dict(np.load(npz))
    n = len(d["late"])
    d.setdefault("flush_after", np.zeros(n))   # a host from before issue 12 flushed inside the tick
    st = {
        "read": d["read_avail"] - d["feed"],
        "decode": d["poll"] - d["read_avail"] + d["feed"],
        "estimate": d["estimate"], "control": d["control"], "safety": d["safety"],
        "encode": d["send_link"] - d["send_tr"] + d["enc_frame"],
        "write": d["send_tr"] - d["enc_frame"],
        "log": d["log"],
    }
    rest = d["compute"] - sum(st.values())
    period = 1.0 / rate_hz
    busy = d["late"] + d["compute"]
    late_mask = busy > np.percentile(busy, 99) if n else np.zeros(0, bool)
    cycle = max(1, int(round(0.02 * rate_hz)))   # ticks in 20 ms
    phase = np.arange(n) % cycle
    counts = np.bincount(phase[late_mask], minlength=cycle)
    top = np.argsort(counts)[::-1][:3]
    res = {"ticks": n,
           "compute_us": {"p50": _p(d["compute"], 50), "p99": _p(d["compute"], 99), "max": _p(d["compute"], 100)},
           "late_us": {"p50": _p(d["late"], 50), "p99": _p(d["late"], 99), "max": _p(d["late"], 100)},
           "over_period": int(np.sum(busy > period)),
           "stages_us": {k: {"p50": _p(v, 50), "p99": _p(v, 99), "max": _p(v, 100)} for k, v in st.items()},
           "rest_us": {"p50": _p(rest, 50), "p99": _p(rest, 99)},
           "log_timing_us": {"p50": _p(d["timing_log"], 50), "p99": _p(d["timing_log"], 99),
                             "max": _p(d["timing_log"], 100)},
           # the logs' flushes done after the tick's work (none before issue 12: they were in the log stage)
           "flush_after_tick_us": {"p50": _p(d["flush_after"][d["flush_after"] > 2e-6], 50),
                                   "max": _p(d["flush_after"], 100)},
           "phases": {"cycle_ticks": cycle, "late_ticks": int(late_mask.sum()),
                      "top": [[int(k), int(counts[k])] for k in top],
                      "share_top2_pct": 100.0 * float(counts[top[:2]].sum()) / max(1, int(late_mask.sum())),
                      "uniform_share_top2_pct": 200.0 / cycle}}
    # each hypothesis: the tick's lateness + compute (us) when the event is in the tick, and when not,
    # and how many of the late ticks (over the p99 of lateness + compute) it is in
    hyp = {}
    for name, mask in (("heartbeat_sent", d["hb"]), ("status_received", d["status"]),
                       ("log_flushed", d["flush"] | np.roll(d["flush"], 1)),
                       ("frames_ge_3", d["frames"] >= 3)):
        mask = mask.astype(bool)
        hyp[name] = {"ticks": int(mask.sum()),
                     "busy_p50_with_us": _p(busy[mask], 50), "busy_p50_without_us": _p(busy[~mask], 50),
                     "busy_p99_with_us": _p(busy[mask], 99), "busy_p99_without_us": _p(busy[~mask], 99),
                     "of_late_ticks_pct": 100.0 * float((mask & late_mask).sum()) / max(1, int(late_mask.sum()))}
    hyp["log_flushed"]["write_us_at_flush"] = {"p50": _p(d["log"][d["flush"]], 50),
                                               "max": _p(d["log"][d["flush"]], 100)}
    hyp["log_flushed"]["timing_row_us_at_flush"] = {"p50": _p(d["timing_log"][d["flush"]], 50),
                                                    "max": _p(d["timing_log"][d["flush"]], 100)}
    res["hypotheses"] = hyp
    return res


# -- the driver: rig (and relay) in other processes, the instrumented host in its own -------------------
def run_case(tmp: Path, rate: float, dur: float, relay: bool = False, rig_log: bool = False,
             pinned: bool = False) -> dict:
    host_cpu, rig_cpu = placement() if pinned else (None, None)
    port, procs = start_rig(tmp, rate, relay, rig_log, rig_cpu)
    try:
        if port is None:
            return {"error": "heli-rig (or the relay) did not start on a pty"}
        log = tmp / f"stages-{int(rate)}-{int(relay)}-{int(rig_log)}-{time.monotonic_ns()}"
        r = subprocess.run([sys.executable, "-m", "heli_hil.bench.stages", "host", "--port", port,
                            "--rate", str(rate), "--duration", str(dur), "--log-dir", str(log),
                            *([] if host_cpu is None else ["--cpu", str(host_cpu)])],
                           env=bench_env(), capture_output=True, text=True, timeout=dur + 60)
        if not (log / "stages.npz").exists():
            return {"error": (r.stderr.strip().splitlines() or ["no stages.npz"])[-1]}
        res = analyse(log / "stages.npz", rate)
        s = json.loads((log / "summary.json").read_text())
        res["overrun_pct"] = 100.0 * s["timing"]["overruns"] / max(1, s["timing"]["expected"])
        res["exit"] = s["exit_reason"]
        return res
    finally:
        stop_all(procs)


#: (case, rate, through the relay, rig log on, host and rig pinned to two CPUs)
PLAN = (("pty direct", 1000.0, False, False, False), ("pty + relay", 1000.0, True, False, False),
        ("pty direct", 2000.0, False, False, False), ("pty direct, rig log on", 1000.0, False, True, False),
        ("pty direct, pinned", 1000.0, False, False, True), ("pty + relay, pinned", 1000.0, True, False, True),
        ("pty direct, pinned", 2000.0, False, False, True))


def measure(quick: bool = False, full: dict | None = None) -> list[dict]:
    dur = 3.0 if quick else 10.0
    rows = []
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        for case, rate, relay, rig_log, pinned in PLAN:
            res = run_case(tmp, rate, dur, relay, rig_log, pinned)
            if full is not None:
                full[f"{case} {rate:g} Hz"] = res
            if "error" in res:
                rows.append({"case": case, "rate_hz": rate, "note": res["error"]})
                continue
            row = {"case": case, "rate_hz": rate, "ticks": res["ticks"], "overrun_pct": res["overrun_pct"],
                   "late_p99_us": res["late_us"]["p99"], "compute_p50_us": res["compute_us"]["p50"],
                   "compute_p99_us": res["compute_us"]["p99"],
                   **{f"{k}_p50": v["p50"] for k, v in res["stages_us"].items()},
                   "rest_p50": res["rest_us"]["p50"], "log_timing_p50": res["log_timing_us"]["p50"],
                   "late_top_phases": " ".join(f"{k}:{c}" for k, c in res["phases"]["top"]),
                   "note": res["exit"]}
            rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "host":
        return host_main(argv[1:])
    full: dict = {}
    rows = measure("--quick" in argv, full)
    print_table(rows, COLUMNS, title="per-stage breakdown of a real-time tick (us, p50), pty against heli-rig")
    out = next((x.split("=", 1)[1] for x in argv if x.startswith("--out=")), None)
    if out:
        Path(out).write_text(json.dumps(full, indent=2) + "\n")
    else:
        print(json.dumps({k: {"hypotheses": v.get("hypotheses"), "phases": v.get("phases"),
                              "stages_us": v.get("stages_us")} for k, v in full.items()}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
