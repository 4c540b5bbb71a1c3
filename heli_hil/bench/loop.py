"""Loop benchmarks: tick compute per controller, lockstep speed per rig model, real time over a pty.

``python -m heli_hil.bench.loop [--quick] [--long]``.

- tick compute: the loop's own per-tick measurement (decode, estimate, reference, control, safety,
  encode, log) in lockstep runs of every shipped controller config on the embedded full rig;
- lockstep speed: simulated seconds per wall second (the best of 3 flights), the host at 1 kHz, per rig model;
- real time: ``heli-hil run`` against ``heli-rig`` in another process over a pty, at 500 Hz, 1 kHz
  and 2 kHz, and at 1 kHz through one relay process (heli_hil.bench.relay: the extra hop of a
  USB-serial driver or a relay), both triggers (deadline, sample), pinned and not, and once
  without the CPU wake-up latency bound: lateness percentiles, overruns, missed ticks,
  arrival-to-command latency (host clock), sample-to-applied latency (the rig's clock), and the
  scheduling the process obtained.  ``--long`` adds 60 s at 1 kHz and 2 kHz, pinned.
Reported, never asserted.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from .rig_procs import CONFIGS, bench_env, placement, start_rig, stop_all
from .timing import print_table


def _run_inprocess(cfg_path: Path, log_dir: Path, beside: bool = True, **overrides) -> tuple[dict, float]:
    """One run in this process: its summary and wall time.  ``beside=False``: a long lockstep flight's logs
    written in the flight's own process, as before heli_hil.log_beside (the figure it is measured against)."""
    from heli_hil import log_beside
    from heli_hil.config import load_config
    from heli_hil.runner import run

    mcap = overrides.pop("mcap", None)
    cfg = load_config(cfg_path, log_dir=str(log_dir), **overrides)
    if mcap is not None:
        cfg.mcap = mcap
    min_rows = log_beside.FOLLOW_MIN_ROWS
    if not beside:
        log_beside.FOLLOW_MIN_ROWS = float("inf")
    try:
        t0 = time.perf_counter()
        run(cfg, stderr=open(os.devnull, "w"))
        wall = time.perf_counter() - t0
    finally:
        log_beside.FOLLOW_MIN_ROWS = min_rows
    return json.loads((log_dir / "summary.json").read_text()), wall


def tick_compute(quick: bool = False) -> list[dict]:
    rows = []
    dur = 3.0 if quick else 10.0
    with tempfile.TemporaryDirectory() as tmp:
        for cfg in sorted(CONFIGS.glob("*.toml")):
            s, _ = _run_inprocess(cfg, Path(tmp) / cfg.stem, duration_s=dur)
            c = s["timing"]["compute_us"]
            rows.append({"controller config": cfg.stem, "ticks": s["timing"]["ticks"], "compute_p50_us": c["p50"],
                         "compute_p99_us": c["p99"], "compute_max_us": c["max"]})
    return rows


#: (rig file, host rate, plant implementation, firmware core): every model at 1 kHz as a rig file flies by
#: default (the compiled plant, the C core with its samples in C: firmware_sim.c_rig); the full rig also with
#: the Python core and with both in Python (the figures before the plant and the rig's side were compiled)
LOCKSTEP_PLAN = [("quanser", 1000.0, "python", "python"), ("quanser", 1000.0, "c", "python"),
                 ("quanser", 1000.0, "c", "c"), ("quanser", 500.0, "python", "python"),
                 ("quanser", 500.0, "c", "python"), ("quanser", 500.0, "c", "c"),
                 ("quanser-linear", 1000.0, "c", "c"), ("quanser-simple", 1000.0, "c", "c"),
                 ("brentari", 1000.0, "c", "c")]
#: flights a row, its figure the fastest
LOCKSTEP_REPEATS = 3
#: the default's rows again without telemetry.mcap ([log] mcap = false): the flight and its CSV logs alone
LOCKSTEP_NO_MCAP = [("quanser", 1000.0, "c", "c"), ("quanser", 500.0, "c", "c")]
#: and with the logs (CSV and MCAP) written in the flight's own process: before heli_hil.log_beside
LOCKSTEP_OWN_LOGS = [("quanser", 1000.0, "c", "c"), ("quanser", 500.0, "c", "c")]


def lockstep_speed(quick: bool = False) -> list[dict]:
    rows = []
    dur = 5.0 if quick else 20.0
    with tempfile.TemporaryDirectory() as tmp:
        plan = ([(*p, True, True) for p in LOCKSTEP_PLAN] + [(*p, False, True) for p in LOCKSTEP_NO_MCAP]
                + [(*p, True, False) for p in LOCKSTEP_OWN_LOGS])
        for rig, hz, plant, fw_core, mcap, beside in plan:
            rig_file = CONFIGS / "rigs" / f"{rig}.toml"
            text = rig_file.read_text().replace("[rig]\n", f'[rig]\nplant = "{plant}"\n', 1)
            text = text.replace("[firmware]\n", f'[firmware]\ncore = "{fw_core}"\n', 1) if "[firmware]\n" in text \
                else text + f'\n[firmware]\ncore = "{fw_core}"\n'
            rig_file = Path(tmp) / f"{rig}-{plant}-{fw_core}.toml"
            rig_file.write_text(text)
            log = Path(tmp) / f"{rig}-{hz:g}-{plant}-{fw_core}-{mcap}-{beside}"
            # the best of LOCKSTEP_REPEATS: this VM has spells of a third slower, seconds long, that a
            # single flight of one second may fall into
            walls = []
            for _ in range(LOCKSTEP_REPEATS):
                s, wall = _run_inprocess(CONFIGS / "adrc.toml", log, beside, duration_s=dur, rate_hz=hz,
                                         rig_override=str(rig_file), mcap=mcap)
                walls.append(wall)
            wall = min(walls)
            rs = json.loads((log / "rig_summary.json").read_text())
            rows.append({"rig": rig, "model": s["rig_model"], "plant": rs.get("plant"),
                         "firmware": rs.get("firmware", {}).get("core"), "sample_path": rs.get("sample_path"),
                         "mcap": mcap, "logs": s.get("log_writer"),
                         "host_hz": int(hz), "sim_s": dur, "wall_s": wall, "speed_x": dur / wall,
                         "exit": s["exit_reason"]})
    return rows


#: (rate, through the relay, pinned, trigger, CPU wake-up latency bound held): the relay is one more
#: process in the path (heli_hil.bench.relay); pinned: the host on one CPU (--cpu), the rig (and relay)
#: on another; the latency bound (PM QoS, drivers.realtime) off in one case on each side, to show it
REALTIME_PLAN = [
    (500.0, False, False, "deadline", True),
    (1000.0, False, False, "deadline", False),
    (1000.0, False, False, "deadline", True),
    (1000.0, False, False, "sample", True),
    (1000.0, True, False, "deadline", True),
    (1000.0, True, False, "sample", True),
    (2000.0, False, False, "deadline", True),
    (2000.0, False, False, "sample", True),
    (1000.0, False, True, "deadline", True),
    (1000.0, False, True, "sample", True),
    (1000.0, True, True, "sample", True),
    (2000.0, False, True, "sample", True),
]
REALTIME_COLUMNS = ["rate_hz", "path", "trigger", "cpu_latency", "duration_s", "ticks", "missed", "overruns",
                    "overrun_pct", "late_p50_us", "late_p99_us", "late_max_us", "compute_p50_us", "compute_p99_us",
                    "latency_p50_us", "latency_p99_us", "rig_latency_p50_us", "rig_latency_p99_us", "timed_out",
                    "host_cpu_pct", "gc_cycles_after", "steal_ms", "exit"]


def cpu_steal_ms() -> dict[int, float]:
    """Each CPU's steal time so far (ms; /proc/stat, in USER_HZ = 100 units): the time the hypervisor
    ran something else while this VM's vCPU wanted to run, which no setting in the guest prevents."""
    out = {}
    try:
        with open("/proc/stat") as f:
            for line in f:
                if line.startswith("cpu") and line[3].isdigit():
                    parts = line.split()
                    out[int(parts[0][3:])] = int(parts[8]) * 10.0 if len(parts) > 8 else 0.0
    except OSError:
        pass
    return out


def realtime(quick: bool = False, long: bool = False) -> list[dict]:
    """Two processes on a real pty: the rig samples at max(1 kHz, host rate).

    ``latency``: host clock, the encoder frame's arrival to the command sent; ``rig_latency``: the
    rig's clock, the sample to the command applied (RigStatus.latency, what the rig measures).
    """
    d = 3.0 if quick else 10.0
    plan = [(rate, d, relay, pinned, trig, qos) for rate, relay, pinned, trig, qos in REALTIME_PLAN]
    if long:
        plan += [(1000.0, 60.0, False, True, "sample", True), (2000.0, 60.0, False, True, "sample", True),
                 (2000.0, 60.0, False, True, "deadline", True)]
    rows = []
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        for i, (rate, dur, relay, pinned, trig, qos) in enumerate(plan):
            host_cpu, rig_cpu = placement() if pinned else (None, None)
            path = ("relay" if relay else "direct") + (", pinned" if pinned else "")
            head = {"rate_hz": rate, "path": path, "trigger": trig, "cpu_latency": "0 us" if qos else "off",
                    "duration_s": dur}
            # the rig injects the config's scenario disturbances, as the embedded rig would (heli-rig --scenario)
            port, procs = start_rig(tmp, rate, relay, cpu=rig_cpu, cpu_latency=qos)
            try:
                if port is None:
                    rows.append(head | {"exit": "heli-rig (or the relay) did not start on a pty"})
                    continue
                log = tmp / f"host-{i}"
                steal0 = cpu_steal_ms()
                r = subprocess.run([sys.executable, "-m", "heli_hil", "run", str(CONFIGS / "adrc.toml"),
                                    "--bus", f"serial:{port}", "--disturbances-on", "rig",
                                    "--rate", str(rate), "--duration", str(dur), "--trigger", trig,
                                    "--cpu-latency-us", "0" if qos else "off",
                                    "--log-dir", str(log), *([] if host_cpu is None else ["--cpu", str(host_cpu)])],
                                   env=bench_env(), capture_output=True, text=True,
                                   timeout=dur + 60)
                if not (log / "summary.json").exists():
                    rows.append(head | {"exit": (r.stderr.strip().splitlines() or ["no summary"])[-1]})
                    continue
                steal1 = cpu_steal_ms()
                s = json.loads((log / "summary.json").read_text())
                tm = s["timing"]
                steal = {c: steal1[c] - steal0.get(c, 0.0) for c in steal1}
                rows.append(head | {
                    "steal_ms": sum(steal.values()),
                    "steal_host_cpu_ms": steal.get(host_cpu) if host_cpu is not None else None,
                    "cpu": tm.get("cpu", {}).get("requested"), "ticks": tm["ticks"], "missed": tm["missed"],
                    "overruns": tm["overruns"], "overrun_pct": 100.0 * tm["overruns"] / max(1, tm["expected"]),
                    "late_p50_us": tm["lateness_us"]["p50"], "late_p99_us": tm["lateness_us"]["p99"],
                    "late_p999_us": tm["lateness_us"]["p999"], "late_max_us": tm["lateness_us"]["max"],
                    "compute_p50_us": tm["compute_us"]["p50"], "compute_p99_us": tm["compute_us"]["p99"],
                    "latency_p50_us": tm["latency_us"]["p50"], "latency_p99_us": tm["latency_us"]["p99"],
                    "rig_latency_p50_us": tm["rig_latency_us"]["p50"], "rig_latency_p99_us": tm["rig_latency_us"]["p99"],
                    "timed_out": tm["trigger"].get("timed_out"), "trigger_detail": tm["trigger"],
                    "host_cpu_pct": tm.get("flight_cpu_pct"), "gc_cycles_after": tm.get("gc", {}).get("cycles_after"),
                    "scheduler": tm["scheduler"], "cpu_latency_us": tm.get("cpu_latency_us"),
                    "memory_locked": tm["memory_locked"], "exit": s["exit_reason"]})
            finally:
                stop_all(procs)
    return rows


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    quick = "--quick" in argv
    print_table(tick_compute(quick), ["controller config", "ticks", "compute_p50_us", "compute_p99_us",
                                      "compute_max_us"], title="tick compute, lockstep, full rig, 500 Hz")
    print()
    print_table(lockstep_speed(quick), ["rig", "model", "plant", "firmware", "sample_path", "mcap", "logs", "host_hz", "sim_s",
                                        "wall_s", "speed_x",
                                        "exit"],
                title="lockstep speed (simulated s per wall s)")
    print()
    print_table(realtime(quick, "--long" in argv), REALTIME_COLUMNS,
                title="real time over a pty against heli-rig in another process")
    return 0


if __name__ == "__main__":
    sys.exit(main())
