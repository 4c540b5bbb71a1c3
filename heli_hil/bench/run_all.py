"""``heli-hil bench``: every figure the project reports, measured on the machine it runs on.

The sections are named (``--list``); ``--only a,b`` runs those alone.  Each prints its table
and, with ``--out``, all of them go to one JSON file with the machine they were measured on;
``--markdown`` prints the README's performance table from the run (``bench.report`` makes the
same from a JSON file, so the README's figures are regenerated, never retyped).  A section
that cannot run here (a peer that cannot start) reports an error row instead of stopping the
rest.  The whole default run takes about 25 minutes on a quiet 2-core machine (the README
names the figure of its last run); ``--quick`` is a smoke run of every section.
"""
from __future__ import annotations

import importlib
import json
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from .timing import print_table


@dataclass(frozen=True)
class Section:
    name: str
    module: str                  # heli_hil.bench.<module>
    title: str
    columns: tuple[str, ...] | str  # or the name of the module's attribute holding them
    call: Callable | None = None    # (module, quick, long) -> rows; default module.measure(quick)

    def run(self, quick: bool, long: bool) -> tuple[list[dict], list[str]]:
        mod = importlib.import_module(f"heli_hil.bench.{self.module}")
        cols = list(getattr(mod, self.columns) if isinstance(self.columns, str) else self.columns)
        rows = self.call(mod, quick, long) if self.call else mod.measure(quick)
        return rows, cols


SECTIONS: tuple[Section, ...] = (
    Section("controllers", "controllers", "controller step cost (target <= 5 us median)",
            ("what", "travel_loop", "median_us", "p99_us", "calls")),
    Section("tick_compute", "loop", "tick compute: decode, estimate, control, safety, encode, log "
            "(target <= 40 us median)",
            ("controller config", "ticks", "compute_p50_us", "compute_p99_us", "compute_max_us"),
            lambda m, q, lg: m.tick_compute(q)),
    Section("codec", "codec", "codec cost per frame", ("case", "median_us", "p99_us", "target_us")),
    Section("plant", "plant", "plant step, one 1 kHz period, compiled and reference (target full/1 sub-step <= 1 us "
            "compiled), a batch of 1,000 states (<= 50 ns a state), the first build (<= 20 s)",
            ("case", "plant", "median_us", "p99_us", "per_state_ns", "x_realtime", "build_s"),
            lambda m, q, lg: m.measure(q)),
    Section("replay", "replay", "heli-rig replay of a recorded run (target: 60 s at 1 kHz through full in <= 2 s)",
            ("model", "rows", "recorded_s", "replay_s", "us_per_row", "x_realtime", "replay_60s_est_s")),
    Section("identify", "identify", "heli-rig identify, a flight's telemetry from the nominal file "
            "(target: 60 s at 500 Hz, full, <= 5 s)", "COLUMNS"),
    Section("compare", "compare", "heli-hil compare, the whole comparison as its own process (target <= 10 s wall)",
            ("what", "runs", "failed", "wall_s", "flights_and_figures_s", "target_s", "jobs", "exit")),
    Section("sweep", "sweep", "heli-hil sweep, 10 s flights on a LocalCluster: 2 workers vs 1 "
            "(target >= 1.8x, overhead <= 5 %)", "COLUMNS"),
    Section("lockstep", "loop", "lockstep speed per plant and firmware core, a whole run (its logs and telemetry.mcap "
            "written; mcap False: without it; logs: who formatted them, beside the flight or the flight's process), the best "
            "of 3 (targets with the full rig: >= 50x at 1 kHz, >= 80x at 500 Hz)",
            ("rig", "model", "plant", "firmware", "sample_path", "mcap", "logs", "host_hz", "sim_s", "wall_s", "speed_x",
             "exit"),
            lambda m, q, lg: m.lockstep_speed(q)),
    Section("realtime", "loop", "real time over a pty against heli-rig in another process, direct and through "
            "one relay process, both triggers (targets: compute p50 <= 40 us, p99 <= 100 us; 1 kHz overruns "
            "<= 0.1 %, late p99 <= 50 us; 2 kHz overruns <= 0.1 %; latency p50 <= 100 us; sample trigger: rig "
            "latency p50 <= 300 us)", "REALTIME_COLUMNS", lambda m, q, lg: m.realtime(q, lg)),
    Section("tick_stages", "stages", "per-stage breakdown of a real-time tick over a pty, us p50 (instrumented "
            "host; late_top_phases: tick:count in a 20 ms cycle of the ticks over the p99 of lateness + compute)",
            "COLUMNS"),
    Section("faults", "faults", "host SIGKILLed mid-flight, 100 trials: rig at 0 V within its watchdog + 1 period "
            "of the last frame it read (+ 1 period from the kill)", "COLUMNS"),
    Section("missed", "missed", "lost periods each controller tolerates (the timing fault's default)", "COLUMNS"),
    Section("transports", "transports", "transport round trip, send -> echo in another process -> receive",
            ("transport", "median_us", "p99_us", "max_us", "round_trips", "lost", "note", "error")),
    Section("scope", "scope", "live scope, the loop's cost scope on vs off (target <= 2 us median added at 1 kHz)",
            "COLUMNS"),
    Section("operate", "operate", "the control channel: the idle channel's cost a tick (target <= 0.5 us at 1 kHz), "
            "the switch tick (target <= 20 us added), request -> applied (target <= 2 ticks)", "COLUMNS"),
    Section("firmware", "firmware", "firmware core: cost per sample and per received frame (target <= 1 us), and the "
            "embedded rig's lockstep speed, per core", "COLUMNS"),
    Section("pil", "pil", "processor-in-the-loop: the lm3s6965evb image (targets: flash <= 32 KiB, RAM <= 8 KiB, "
            "stack <= 1 KiB), and ADRC flown against it in qemu-system-arm", "COLUMNS"),
)
BY_NAME = {s.name: s for s in SECTIONS}


class UnknownSection(ValueError):
    pass


def select(only: str | None) -> list[Section]:
    """The sections ``--only`` names (comma-separated), in the bench's order; all of them for None."""
    if only is None:
        return list(SECTIONS)
    names = [n.strip() for n in only.split(",") if n.strip()]
    bad = [n for n in names if n not in BY_NAME]
    if bad or not names:
        raise UnknownSection(f"--only: {', '.join(bad) or repr(only)}: no such section "
                             f"(sections: {', '.join(BY_NAME)})")
    return [s for s in SECTIONS if s.name in names]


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


def _run_section(sec: Section, quick: bool, long: bool, results: dict) -> None:
    t0 = time.perf_counter()
    try:
        rows, columns = sec.run(quick, long)
    except Exception as exc:  # one section failing must not hide the others
        rows, columns = [{"error": f"{type(exc).__name__}: {exc}"}], ["error"]
    results[sec.name] = {"rows": rows, "seconds": time.perf_counter() - t0}
    print_table(rows, columns, title=f"{sec.title}  [{results[sec.name]['seconds']:.0f} s]")
    print()
    sys.stdout.flush()


def main(out: str | None = None, quick: bool = False, long: bool = False, only: str | None = None,
         list_sections: bool = False, markdown: bool = False, stderr=None) -> int:
    stderr = stderr or sys.stderr
    if list_sections:
        for s in SECTIONS:
            print(f"{s.name:12s}  {s.title}")
        return 0
    try:
        sections = select(only)
    except UnknownSection as exc:
        print(f"heli-hil bench: {exc}", file=stderr)
        return 2
    results: dict = {"machine": machine(), "quick": quick, "long": long, "sections": [s.name for s in sections]}
    print(f"heli-hil bench on {results['machine']['cpu']} ({results['machine']['cores']} cores), "
          f"Python {results['machine']['python']}, kernel {results['machine']['kernel']}\n")
    t0 = time.perf_counter()
    for sec in sections:
        _run_section(sec, quick, long, results)
    results["total_seconds"] = time.perf_counter() - t0
    print(f"bench: {results['total_seconds']:.0f} s in all")
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(results, indent=2, default=str) + "\n")
        print(f"bench: figures written to {out}")
    if markdown:
        from .report import markdown_table
        print()
        print(markdown_table(results))
    return 0


if __name__ == "__main__":
    import argparse
    ap = argparse.ArgumentParser(prog="python -m heli_hil.bench.run_all")
    ap.add_argument("--out")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--long", action="store_true")
    ap.add_argument("--only")
    ap.add_argument("--list", action="store_true", dest="list_sections")
    ap.add_argument("--markdown", action="store_true")
    a = ap.parse_args()
    sys.exit(main(a.out, a.quick, a.long, a.only, a.list_sections, a.markdown))
