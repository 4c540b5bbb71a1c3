"""The README's performance table, made from one ``heli-hil bench`` run (its JSON, or the run itself).

One row per figure a user asks about: what, the figure measured, the target.  Each section that
the run holds adds its rows; a section it does not hold (``--only``) or whose run failed adds a
row saying so, so the table never shows a figure that was not measured in this run.

    python -m heli_hil.bench.report bench.json        # the markdown table on stdout
"""
from __future__ import annotations

import json
import sys
from typing import Callable

Row = tuple[str, str, str]


def _g(v, unit: str = "", digits: int = 2) -> str:
    if v is None or v == "":
        return "-"
    if isinstance(v, float):
        s = f"{v:.{digits}g}" if abs(v) < 10 ** digits else f"{v:.0f}"
    else:
        s = str(v)
    return f"{s} {unit}".rstrip()


def _span(vals, unit: str) -> str:
    vals = [v for v in vals if isinstance(v, (int, float))]
    if not vals:
        return "-"
    lo, hi = min(vals), max(vals)
    return _g(lo, unit) if _g(lo) == _g(hi) else f"{_g(lo)}-{_g(hi, unit)}"


def _controllers(rows) -> list[Row]:
    steps = [r for r in rows if str(r.get("what", "")).endswith(" step") and "pyadrc" not in r["what"]]
    return [("controller step (adrc, fuzzy wide/narrow, backstepping, lqr, pid)",
             f"{_span([r.get('median_us') for r in steps], 'us')} median", "<= 5 us")]


def _tick(rows) -> list[Row]:
    return [("tick compute, lockstep (decode, estimate, reference, control, safety, encode, log)",
             f"p50 {_span([r.get('compute_p50_us') for r in rows], 'us')}, "
             f"p99 {_span([r.get('compute_p99_us') for r in rows], 'us')}", "p50 <= 40 us")]


def _codec(rows) -> list[Row]:
    by = {r.get("case"): r.get("median_us") for r in rows}
    return [("CAN frame encode + decode, struct codec (cantools)",
             f"{_span([by.get('CAN MotorCommand encode+decode (struct)'), by.get('CAN Encoders encode+decode (struct)')], 'us')}"
             f" ({_g(by.get('CAN MotorCommand encode+decode (cantools, strict=False)'), 'us')})", "<= 2 us"),
            ("serial frame encode + decode (COBS + CRC-16)",
             _g(by.get("serial frame encode+decode (encode_frame + FrameDecoder.feed)"), "us"), "<= 5 us")]


def _plant(rows) -> list[Row]:
    def step(core):
        return next((r for r in rows if str(r.get("case", "")).startswith("full step, 1 sub-step")
                     and r.get("plant", "python") == core), {}).get("median_us")
    batches = [r for r in rows if "per_state_ns" in r]
    batch = batches[0] if batches else {}
    others = "; ".join(_g(r.get("per_state_ns"), "ns") for r in batches[1:])
    build = next((r for r in rows if "build_s" in r), {})
    return [("`full` plant, one 1 kHz period, RK4 1 sub-step: compiled (Python reference)",
             f"{_g(step('c'), 'us')} ({_g(step('python'), 'us')})", "<= 1 us"),
            (f"`full` plant, a batch of 1,000 states one period, {batch.get('lanes', '?')} lanes: the default rig "
             "(with Coulomb friction; identification's batch, 1,000 trials a row; before: the single path a "
             "state-step in C; the lanes on libm, without libmvec)",
             _g(batch.get("per_state_ns"), "ns a state") + (f" ({others})" if others else ""), "<= 50 ns"),
            ("compiled plant, first build (empty cache)", _g(build.get("build_s"), "s"), "<= 20 s")]


def _replay(rows) -> list[Row]:
    full = next((r for r in rows if r.get("model") == "full"), rows[0] if rows else {})
    return [("`heli-rig replay`, 60 s at 1 kHz, `full`", _g(full.get("replay_60s_est_s"), "s"), "<= 2 s")]


def _identify(rows) -> list[Row]:
    r = rows[0] if rows else {}
    return [("`heli-rig identify`, 60 s of 500 Hz telemetry", _g(r.get("wall_s") or r.get("identify_s"), "s"),
             "<= 5 s")]


def _compare(rows) -> list[Row]:
    r = rows[0] if rows else {}
    return [(f"`heli-hil compare`, the whole default comparison ({r.get('runs', '?')} runs, reports, figures)",
             _g(r.get("wall_s"), "s wall", 3), "<= 10 s")]


def _sweep(rows) -> list[Row]:
    two = next((r for r in rows if r.get("workers") == 2), {})
    return [("`heli-hil sweep`, 2 workers against 1: speed-up, scheduler overhead",
             f"{_g(two.get('speedup'), 'x', 3)}, {_g(two.get('overhead_pct'), '%')}", ">= 1.8x, <= 5 %")]


def _lockstep(rows) -> list[Row]:
    def x(rig, hz, plant, fw, mcap=True, logs="beside"):
        return next((r.get("speed_x") for r in rows if r.get("rig") == rig and r.get("host_hz", 1000) == hz
                     and r.get("plant", "python") == plant and r.get("firmware", "python") == fw
                     and r.get("mcap", True) == mcap and r.get("logs", "beside") == logs), None)
    out = []
    for hz, target in ((1000, ">= 50x"), (500, ">= 80x")):
        out.append((f"lockstep speed (best of 3), `full` rig, host at {hz} Hz, a whole run as a rig file flies by default "
                    "(compiled plant, C firmware core and its samples in C; the CSV rows formatted and telemetry.mcap "
                    "written beside the flight) (without telemetry.mcap; before: the logs in the flight's process; "
                    "the Python core; the plant in Python too)",
                    f"{_g(x('quanser', hz, 'c', 'c'), 'x', 3)} ({_g(x('quanser', hz, 'c', 'c', False), 'x', 3)}; "
                    f"{_g(x('quanser', hz, 'c', 'c', True, 'flight'), 'x', 3)}; "
                    f"{_g(x('quanser', hz, 'c', 'python'), 'x', 3)}; {_g(x('quanser', hz, 'python', 'python'), 'x', 3)})",
                    target))
    return out


def _realtime(rows) -> list[Row]:
    def pick(rate, trig, direct=True, qos="0 us"):
        return [r for r in rows if r.get("rate_hz") == rate and r.get("trigger") == trig
                and (r.get("path", "").startswith("direct") == direct) and r.get("cpu_latency") == qos
                and "ticks" in r]
    out = []
    d1 = pick(1000.0, "deadline")
    s1 = pick(1000.0, "sample")
    if d1:
        r = d1[0]
        out.append(("real time over a pty, 1 kHz, deadline trigger: overruns, lateness p99",
                    f"{_g(r['overrun_pct'], '%')}, {_g(r['late_p99_us'], 'us')}", "<= 0.1 %, <= 50 us"))
    if s1:
        r = s1[0]
        out.append(("same, sample trigger: tick compute p50 / p99; arrival to command sent p50",
                    f"{_g(r['compute_p50_us'], 'us')} / {_g(r['compute_p99_us'], 'us')}; {_g(r['latency_p50_us'], 'us')}",
                    "<= 40 / 100 us; <= 100 us"))
        out.append(("same: rig sample to command applied (the rig's clock) p50", _g(r["rig_latency_p50_us"], "us"),
                    "<= 300 us"))
    two = [r for r in rows if r.get("rate_hz") == 2000.0 and "ticks" in r]
    if two:
        out.append(("real time, 2 kHz: overruns", _span([r["overrun_pct"] for r in two], "%"), "<= 0.1 %"))
    off = pick(1000.0, "deadline", qos="off")
    if off and d1:
        out.append(("1 kHz, the CPU wake-up latency bound off against held: overruns",
                    f"{_g(off[0]['overrun_pct'], '%')} against {_g(d1[0]['overrun_pct'], '%')}", ""))
    return out or [("real time over a pty", "no run completed", "")]


def _stages(rows) -> list[Row]:
    r = next((r for r in rows if "compute_p50_us" in r), None)
    if r is None:
        return [("real-time tick, per stage", "no run completed", "")]
    parts = ", ".join(f"{k[:-4]} {_g(r[k])}" for k in r if k.endswith("_p50") and k != "log_timing_p50"
                      and isinstance(r[k], (int, float)))
    return [(f"real-time tick, per stage p50 (us), {r.get('case')} {_g(r.get('rate_hz'))} Hz", parts, "")]


def _faults(rows) -> list[Row]:
    r = rows[0] if rows else {}
    return [(f"host SIGKILLed mid-flight, {r.get('trials', '?')} trials: the rig at 0 V after the kill, max",
             f"{_g(r.get('kill_to_0V_max_ms'), 'ms', 3)} (bound {_g(r.get('bound_ms'), 'ms', 3)})",
             "watchdog + 1 period")]


def _missed(rows) -> list[Row]:
    """The smallest share of lost periods at which some controller stopped or lost 1.5x in ISE."""
    def bad(r):
        return r.get("exit") != 0 or max(r.get("ise_elev_x") or 0, r.get("ise_pitch_x") or 0) > 1.5
    worst = [r for r in rows if bad(r)]
    if not worst:
        return [("lost periods the controllers fly through (paper-attitude, full rig, ISE within 1.5x)",
                 "every share tried", "")]
    w = min(worst, key=lambda r: r["lost_measured"])
    ok = max((r["lost_measured"] for r in rows if r["lost_measured"] < w["lost_measured"]), default=0.0)
    return [("lost periods the controllers fly through (paper-attitude, full rig, ISE within 1.5x)",
             f"all up to {ok:.0%}; {w['controller']} x{max(w['ise_elev_x'] or 0, w['ise_pitch_x'] or 0):.3g} "
             f"at {w['lost_measured']:.0%}", "the timing fault's share below it")]


def _transports(rows) -> list[Row]:
    ok = [r for r in rows if isinstance(r.get("median_us"), (int, float))]
    return [("round trip send -> echo in another process -> receive (median)",
             ", ".join(f"{r['transport']} {_g(r['median_us'], 'us', 3)}" for r in ok) or "-", "")]


def _scope(rows) -> list[Row]:
    r = next((r for r in rows if str(r.get("what", "")).startswith("sinks per tick, median")), None)
    return [("live scope on, added per tick at 1 kHz", _g(r.get("added") if r else None, "us"), "<= 2 us")]


def _operate(rows) -> list[Row]:
    def row(start):
        return next((r for r in rows if str(r.get("what", "")).startswith(start)), {})
    sw = [r["median"] for r in rows if str(r.get("what", "")).startswith("switch tick") and r.get("median") is not None]
    req = row("request -> applied")
    return [("control channel on and idle, added per tick (the loop's branch)", _g(row("idle: the loop").get("median"), "us"),
             "<= 0.5 us"),
            ("the tick that takes a controller switch, added (median, the slowest config)",
             _g(max(sw) if sw else None, "us"), "<= 20 us"),
            ("request -> applied at 500 Hz (median / max)", f"{_g(req.get('median'))} / {_g(req.get('max'))} ticks",
             "<= 2 ticks"),
            ("the scope page's change -> its answer (median / max)",
             f"{_g(row('scope page').get('median'), 'ms')} / {_g(row('scope page').get('max'), 'ms')}", "<= 50 ms")]


def _firmware(rows) -> list[Row]:
    def med(case, core, path_start):
        return next((r.get("median_us") for r in rows if r.get("case") == case and r.get("core") == core
                     and str(r.get("path", "")).startswith(path_start)), None)
    smp, frm = "per sample", "per frame (MotorCommand applied)"
    speed = {r.get("core"): r.get("speed_x") for r in rows if str(r.get("case", "")).startswith("lockstep")}
    return [("C firmware core per sample / per applied frame: in a C loop; through cffi (the Python core)",
             f"{_g(med(smp, 'c', 'C loop'), 'us')} / {_g(med(frm, 'c', 'C loop'), 'us')}; "
             f"{_g(med(smp, 'c', 'cffi'), 'us')} / {_g(med(frm, 'c', 'cffi'), 'us')} "
             f"({_g(med(smp, 'python', 'Python'), 'us')} / {_g(med(frm, 'python', 'Python'), 'us')})", "<= 1 us"),
            ("lockstep speed of the embedded rig, C core against the Python core (ADRC, full rig, 1 kHz)",
             f"{_g(speed.get('c'), 'x', 3)} against {_g(speed.get('python'), 'x', 3)}", "")]


def _pil(rows) -> list[Row]:
    img = next((r for r in rows if r.get("case") == "image"), None)
    if img is None:
        return [("processor-in-the-loop (qemu-system-arm)", (rows[0].get("exit") if rows else None) or "-", "")]
    out = [("Cortex-M3 image (lm3s6965evb): flash, RAM, deepest stack",
            f"{img['flash_bytes']} B, {img['ram_bytes']} B, {img['stack_bytes']} B",
            "<= 32 KiB, 8 KiB, 1 KiB")]
    for r in rows:
        if r.get("case") == "flight":
            out.append((f"PIL flight, host {_g(r['host_hz'])} Hz, rig {_g(r['rig_hz'])} Hz: ticks, overruns; "
                        f"stale plant answers of samples; QEMU per sample",
                        f"{r.get('exit')}: {r.get('ticks')}, {r.get('overruns')}; {r.get('stale')} of "
                        f"{r.get('samples')}; {_g(r.get('qemu_cpu_us_per_sample'), 'us')}", ""))
    return out


SUMMARIES: dict[str, Callable[[list], list[Row]]] = {
    "controllers": _controllers, "tick_compute": _tick, "codec": _codec, "plant": _plant, "replay": _replay,
    "identify": _identify, "compare": _compare, "sweep": _sweep, "lockstep": _lockstep, "realtime": _realtime,
    "tick_stages": _stages, "faults": _faults, "missed": _missed, "transports": _transports, "scope": _scope,
    "operate": _operate, "firmware": _firmware, "pil": _pil,
}


def markdown_table(results: dict) -> str:
    m = results.get("machine", {})
    lines = [f"Measured {m.get('date', '?')} by `heli-hil bench{' --long' if results.get('long') else ''}"
             f"{' --quick' if results.get('quick') else ''}` in {results.get('total_seconds', 0) / 60:.0f} min on "
             f"{m.get('cpu', '?')} ({m.get('cores', '?')} cores, kernel {m.get('kernel', '?')}, Python "
             f"{m.get('python', '?')}).", "",
             "| what | measured | target |", "|---|---|---|"]
    for name in results.get("sections", [k for k in SUMMARIES if k in results]):
        sec = results.get(name)
        fn = SUMMARIES.get(name)
        if sec is None or fn is None:
            continue
        rows = sec.get("rows", [])
        if rows and "error" in rows[0]:
            lines.append(f"| {name} | not measured: {rows[0]['error']} | |")
            continue
        try:
            out = fn(rows)
        except (KeyError, TypeError, ValueError) as exc:
            out = [(name, f"not summarised: {type(exc).__name__}: {exc}", "")]
        for what, measured, target in out:
            lines.append(f"| {what} | {measured} | {target} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m heli_hil.bench.report BENCH.json", file=sys.stderr)
        return 2
    try:
        results = json.loads(open(argv[0]).read())
    except (OSError, ValueError) as exc:
        print(f"heli_hil.bench.report: {argv[0]}: {exc}", file=sys.stderr)
        return 2
    print(markdown_table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
