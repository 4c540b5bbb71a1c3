"""``heli-hil bench``: every figure the issues ask for, measured on the machine it runs on.

Prints one table per section and, with ``--out``, writes them all as JSON with
the machine they were measured on.  The default run takes about a minute and
a half; ``--quick`` is a smoke run of a few seconds per section.  Sections that
cannot run here (a transport whose peer cannot start) report an error row
instead of stopping the rest.
"""
from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path

from .timing import print_table


def machine() -> dict:
    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "kernel": platform.release(),
            "python": platform.python_version(), "machine": platform.machine(),
            "date": time.strftime("%Y-%m-%d %H:%M:%S %Z")}


def _section(name: str, fn, columns: list[str], title: str, results: dict) -> None:
    t0 = time.perf_counter()
    try:
        rows = fn()
    except Exception as exc:  # one section failing must not hide the others
        rows = [{"error": f"{type(exc).__name__}: {exc}"}]
        columns = ["error"]
    results[name] = {"rows": rows, "seconds": time.perf_counter() - t0}
    print_table(rows, columns, title=f"{title}  [{results[name]['seconds']:.0f} s]")
    print()
    sys.stdout.flush()


def main(out: str | None = None, quick: bool = False, long: bool = False) -> int:
    from . import codec, compare, controllers, loop, plant, replay, transports

    results: dict = {"machine": machine(), "quick": quick}
    print(f"heli-hil bench on {results['machine']['cpu']} ({results['machine']['cores']} cores), "
          f"Python {results['machine']['python']}, kernel {results['machine']['kernel']}\n")
    t0 = time.perf_counter()
    _section("controllers", lambda: controllers.measure(quick),
             ["what", "travel_loop", "median_us", "p99_us", "calls"],
             "controller step cost (target <= 5 us median)", results)
    _section("tick_compute", lambda: loop.tick_compute(quick),
             ["controller config", "ticks", "compute_p50_us", "compute_p99_us", "compute_max_us"],
             "tick compute: decode, estimate, control, safety, encode, log (target <= 40 us median)", results)
    _section("codec", lambda: codec.measure(quick), ["case", "median_us", "p99_us", "target_us"],
             "codec cost per frame", results)
    _section("plant", lambda: [r for r in plant.measure(quick) if "median_us" in r],
             ["case", "median_us", "p99_us"], "plant step, one 1 kHz period (target full/1 sub-step <= 30 us)",
             results)
    _section("replay", lambda: replay.measure(quick),
             ["model", "rows", "recorded_s", "replay_s", "us_per_row", "x_realtime", "replay_60s_est_s"],
             "heli-rig replay of a recorded run (target: 60 s at 1 kHz through full in <= 2 s)", results)
    from . import identify as identify_bench
    _section("identify", lambda: identify_bench.measure(quick), identify_bench.COLUMNS,
             "heli-rig identify, a flight's telemetry from the nominal file (target: 60 s at 500 Hz, full, <= 30 s)",
             results)
    _section("compare", lambda: compare.measure(quick),
             ["what", "runs", "failed", "wall_s", "flights_and_figures_s", "target_s", "jobs", "exit"],
             "heli-hil compare, the whole comparison as its own process (target <= 20 s wall)", results)
    from . import sweep as sweep_bench
    _section("sweep", lambda: sweep_bench.measure(quick), sweep_bench.COLUMNS,
             "heli-hil sweep, 10 s flights on a LocalCluster: 2 workers vs 1 (target >= 1.8x, overhead <= 5 %)", results)
    _section("lockstep", lambda: loop.lockstep_speed(quick),
             ["rig", "model", "host_hz", "sim_s", "wall_s", "speed_x", "exit"],
             "lockstep speed, host at 1 kHz (target >= 50x with the full rig)", results)
    _section("realtime", lambda: loop.realtime(quick, long), loop.REALTIME_COLUMNS,
             "real time over a pty against heli-rig in another process, direct and through one relay process, "
             "both triggers (targets: compute p50 <= 40 us, p99 <= 100 us; 1 kHz overruns <= 0.1 %, late p99 "
             "<= 50 us; 2 kHz overruns <= 0.1 %; latency p50 <= 100 us; sample trigger: rig latency p50 <= 300 us)",
             results)
    from . import stages as stages_bench
    _section("tick_stages", lambda: stages_bench.measure(quick), stages_bench.COLUMNS,
             "per-stage breakdown of a real-time tick over a pty, us p50 (instrumented host; late_top_phases: "
             "tick:count in a 20 ms cycle of the ticks over the p99 of lateness + compute)", results)
    from . import faults as faults_bench
    _section("faults", lambda: faults_bench.measure(quick), faults_bench.COLUMNS,
             "host SIGKILLed mid-flight, 100 trials: rig at 0 V within its watchdog + 1 period of the last "
             "frame it read (+ 1 period from the kill)", results)
    _section("transports", lambda: transports.measure(quick),
             ["transport", "median_us", "p99_us", "max_us", "round_trips", "lost", "note", "error"],
             "transport round trip, send -> echo in another process -> receive", results)
    from . import scope as scope_bench
    _section("scope", lambda: scope_bench.measure(quick), scope_bench.COLUMNS,
             "live scope, the loop's cost scope on vs off (target <= 2 us median added at 1 kHz)", results)
    results["total_seconds"] = time.perf_counter() - t0
    print(f"bench: {results['total_seconds']:.0f} s in all")
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(results, indent=2, default=str) + "\n")
        print(f"bench: figures written to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(out=next((a.split("=", 1)[1] for a in sys.argv[1:] if a.startswith("--out=")), None),
                  quick="--quick" in sys.argv, long="--long" in sys.argv))
