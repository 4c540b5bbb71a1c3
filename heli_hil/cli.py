"""``heli-hil``: run, check-config, compare, bench.  Exit 0 done, 1 fault, 2 usage or configuration."""
from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage mistake in one line and exits 2."""

    def error(self, message: str) -> None:  # noqa: D401
        self.exit(EXIT_USAGE, f"{self.prog}: {message} (see {self.prog.split()[0]} --help)\n")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="heli-hil", description="HIL runtime for the 3-DOF laboratory helicopter")
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    r = sub.add_parser("run", help="fly the configured controller against the rig")
    r.add_argument("config")
    r.add_argument("--bus", help="bus spec: sim, can:<interface>:<channel>, serial:<port>[@baud]")
    r.add_argument("--rate", type=float, help="loop rate in Hz (default: the config's, 500)")
    r.add_argument("--duration", type=float, help="flight time in s (default: the scenario's)")
    r.add_argument("--clock", choices=("lockstep", "realtime"))
    r.add_argument("--log-dir")
    r.add_argument("--cpu", type=int, metavar="N", help="pin the loop to CPU N (default: the config's [loop] cpu, "
                                                         "else not pinned)")
    r.add_argument("--cpu-latency-us", metavar="N|off",
                   help="hold the kernel's CPU wake-up latency bound at N us while flying in real time (PM QoS; "
                        "default: the config's [loop] cpu_latency_us, 0), or off (docs/realtime.md)")
    r.add_argument("--trigger", choices=("deadline", "sample"),
                   help="start each tick at its deadline, or at the arrival of the rig's encoder sample with the "
                        "deadline as a timeout (default: the config's [loop] trigger, deadline; docs/realtime.md)")
    r.add_argument("--rig", help="rig file (or a name in configs/rigs) for both the design and the embedded rig")
    r.add_argument("--scenario", help="scenario file (or a name in configs/scenarios) instead of the config's")
    r.add_argument("--sim-rig", help="rig file the embedded rig flies instead of [rig] sim_config (the design "
                                     "keeps its rig)")
    r.add_argument("--disturbances-on", choices=("rig", "none"),
                   help="off the sim bus: the scenario's disturbances are injected by the rig process "
                        "(heli-rig --scenario FILE), or not flown (default: refused; see docs/safety.md)")
    r.add_argument("--scope", nargs="?", const="", metavar="HOST:PORT",
                   help="live scopes in a browser while it flies (default 127.0.0.1:8765; see docs/scope.md)")
    r.add_argument("--operate", action="store_true",
                   help="take set-points, gains and controller switches while flying, from heli-hil ctl on "
                        "<log-dir>/control.sock (see docs/operate.md)")
    o = sub.add_parser("ctl", help="one request to a running flight: status, set, switch, resume, stop")
    o.add_argument("target", metavar="LOG_DIR_OR_SOCKET")
    o.add_argument("request", nargs=argparse.REMAINDER,
                   help="status | set reference AXIS=ANGLE... | set gain NAME=VALUE... | switch CONFIG | "
                        "resume [AXIS...] | stop")
    o.add_argument("--json", action="store_true", help="print the answer as JSON")
    c = sub.add_parser("check-config", help="validate a configuration without touching a bus")
    c.add_argument("config")
    m = sub.add_parser("compare", help="every controller on the seed paper's experiments, beside its Table 4")
    m.add_argument("--experiment", action="append", metavar="NAME",
                   help="scenario name or file (repeatable; default: paper-attitude and paper-travel)")
    m.add_argument("--rig", action="append", metavar="RIG.toml",
                   help="rig file or name (repeatable; default: quanser-linear (paper-linear) and quanser (full))")
    m.add_argument("--controller", action="append", metavar="NAME",
                   help="controller config name or file (repeatable; default: adrc fuzzy fuzzy-narrow "
                        "backstepping lqr pid)")
    m.add_argument("--out", default="runs/compare", help="output directory (default: runs/compare)")
    m.add_argument("--jobs", type=int, help="runs in parallel (default: one per core)")
    m.add_argument("--duration", type=float, metavar="S", help="flight time in s (default: each experiment's)")
    pl = sub.add_parser("plot", help="draw a finished run (references, outputs, voltages, lateness, faults)")
    pl.add_argument("log_dir")
    pl.add_argument("--out", help="FILE.png or FILE.html (default: <log-dir>/plot.png)")
    sw = sub.add_parser("sweep", help="robustness and tuning sweeps of lockstep runs, on Dask")
    sw.add_argument("sweep", nargs="?", metavar="SWEEP.toml",
                    help="sweep file or a name in configs/sweeps (default: a robustness sweep of the six controllers compare flies)")
    sw.add_argument("--controller", action="extend", nargs="+", metavar="NAME",
                    help="controller config names or files, instead of the sweep file's (put SWEEP.toml first)")
    sw.add_argument("--draws", type=int, metavar="N", help="rigs drawn around the nominal one (0: nominal only)")
    sw.add_argument("--spread", type=float, metavar="FRAC", help="every relative spread at once (0.05 = 5 %%)")
    sw.add_argument("--seed", type=int, metavar="S", help="seed of the draws (and of random tuning points)")
    sw.add_argument("--experiment", metavar="NAME", help="scenario name or file (default: the sweep file's, else paper-attitude)")
    sw.add_argument("--duration", type=float, metavar="S", help="flight time in s (default: the experiment's)")
    swx = sw.add_mutually_exclusive_group()
    swx.add_argument("--workers", type=int, metavar="N",
                     help="a LocalCluster of N worker processes (default: one per core; 0: no cluster, in this "
                          "process one after another)")
    swx.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="an existing Dask scheduler and its workers")
    sw.add_argument("--out", metavar="DIR", help="output directory (default: runs/sweeps/<name>)")
    sw.add_argument("--keep-logs", action="store_true",
                    help="keep every run's logs in DIR/runs/ (needs DIR on the workers' file system)")
    b = sub.add_parser("bench", help="measure step, tick, loop, latency and simulation costs")
    b.add_argument("--out", help="write the figures as JSON here")
    b.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke run)")
    b.add_argument("--long", action="store_true", help="add the 60 s real-time runs at 1 and 2 kHz")
    b.add_argument("--only", metavar="SECTION[,SECTION]", help="run only these sections (--list names them)")
    b.add_argument("--list", action="store_true", dest="list_sections", help="list the sections and exit")
    b.add_argument("--markdown", action="store_true", help="print the README's performance table of this run")
    return p


def _print_summary(summary: dict, log_dir, out=None, earlier_kept: bool = False) -> None:
    from .run_files import RIG_FILES, run_files
    out = sys.stdout if out is None else out   # looked up now: a caller may have replaced it
    print(f"controller {summary['controller']} on {summary['bus']} ({summary['rig']}), "
          f"scenario {summary['scenario']}: {summary['exit_reason']}", file=out)
    tr = summary.get("tracking") or {}
    if tr:
        print(f"  {'axis':10} {'ISE':>10} {'IAE':>10} {'ITAE':>10} {'RMSE':>10}", file=out)
        for ax, m in tr.items():
            vals = [m.get(k) for k in ("ise", "iae", "itae", "rmse")]
            print(f"  {ax:10} " + " ".join(f"{v:10.4g}" if v is not None else f"{'-':>10}" for v in vals),
                  file=out)
    tm = summary["timing"]
    late = tm.get("lateness_us") or {}
    comp = tm.get("compute_us") or {}
    print(f"  ticks {tm['ticks']} + missed {tm['missed']} of {tm['expected']}, overruns {tm['overruns']}, "
          f"clock {tm['clock']}, {tm['scheduler']}", file=out)
    if comp.get("p50") is not None:
        print(f"  compute p50 {comp['p50']:.1f} us, p99 {comp['p99']:.1f} us; "
              f"lateness p99 {late['p99']:.1f} us", file=out)
    if earlier_kept:
        print(f"  logs: none written: {log_dir} holds an earlier run, left as it was", file=out)
        return
    names = run_files(log_dir)   # this run's: an earlier run's were removed before it wrote (heli_hil.run_files)
    if summary["bus"] != "sim":   # (a rig process sharing the directory writes its own: not this run's)
        names = [n for n in names if n not in RIG_FILES]
    rig = [n for n in names if n in RIG_FILES]
    listed = ", ".join(n for n in names if n not in RIG_FILES) + (f", {', '.join(rig)} (the embedded rig's)"
                                                                   if rig else "")
    print(f"  logs: {log_dir}/ {listed or 'none'}", file=out)
    if "telemetry.csv" in names:
        print(f"  plot: heli-hil plot {log_dir}", file=out)


def main(argv: list[str] | None = None) -> int:
    # numpy's small matrices are slower and erratic with threaded BLAS on two cores; before numpy loads
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    args = _parser().parse_args(argv)
    from .schema import ConfigError

    if args.cmd == "plot":
        from .plot import plot
        notes: list[str] = []
        try:
            written = plot(args.log_dir, args.out, notes)
        except ConfigError as exc:
            print(f"heli-hil plot: {exc}", file=sys.stderr)
            return EXIT_USAGE
        for note in notes:
            print(f"heli-hil plot: {note}", file=sys.stderr)
        print(written)
        return 0

    if args.cmd == "compare":
        from .compare import main as compare_main
        return compare_main(args)

    if args.cmd == "sweep":
        from .sweep import main as sweep_main
        return sweep_main(args)

    if args.cmd == "bench":
        from .bench.run_all import main as bench_main
        return bench_main(out=args.out, quick=args.quick, long=args.long, only=args.only,
                          list_sections=args.list_sections, markdown=args.markdown)

    if args.cmd == "ctl":
        from .operate.ctl import main as ctl_main
        # (REMAINDER takes every word after the target, --json too: it is the option wherever it stands)
        words = [w for w in args.request if w != "--json"]
        return ctl_main(args.target, words, as_json=args.json or len(words) != len(args.request))

    from .config import load_config
    try:
        if args.cmd == "check-config":
            cfg = load_config(args.config)
            print(f"{args.config}: ok (controller {cfg.controller_name}, rig {cfg.rig.params.name} "
                  f"[{cfg.rig.params.model}], scenario {cfg.scenario.name}, bus {cfg.bus}, "
                  f"{cfg.rate_hz:g} Hz, {cfg.effective_duration():g} s)")
            return 0
        for name, v in (("--rate", args.rate), ("--duration", args.duration)):
            if v is not None and not math.isfinite(v):
                raise ConfigError(f"{name}: {v!r} is not a finite number")
        cfg = load_config(args.config, bus=args.bus, rate_hz=args.rate, duration_s=args.duration,
                          clock=args.clock, log_dir=args.log_dir, rig_override=args.rig,
                          scenario_override=args.scenario, sim_rig_override=args.sim_rig,
                          disturbances_on=args.disturbances_on, cpu=args.cpu,
                          trigger=args.trigger, cpu_latency_us=args.cpu_latency_us)
        if args.scope is not None:
            from .scope.config import parse_scope_arg
            cfg.scope = parse_scope_arg(args.scope, cfg.scope)
        if args.operate:
            from .operate.config import OperateConfig
            cfg.operate = OperateConfig(enabled=True)
    except ConfigError as exc:
        print(f"heli-hil: {exc}", file=sys.stderr)
        return EXIT_USAGE

    from .runner import run
    report: dict = {}
    try:
        code = run(cfg, report_to=report)
    except ConfigError as exc:  # found only when the run starts (the log directory cannot be made)
        print(f"heli-hil: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if report:   # (wherever summary.json went: a full disk's run said where on stderr)
        try:
            _print_summary(report["summary"], cfg.log_dir, earlier_kept=report["earlier_kept"])
        except OSError:   # the terminal is gone (a closed ssh session): the run's files say it all
            pass
    return code


if __name__ == "__main__":
    sys.exit(main())
