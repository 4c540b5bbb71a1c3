"""``heli-rig identify``'s command line: arguments, the run, and one line for any bad input (exit 2)."""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import sys
from pathlib import Path

from heli_plant.params import MODELS, RigConfigError, read_toml

from ..files import write_whole
from ..rig_config import load_rig_config
from .procedure import identify
from .report import header_lines, plot_report, print_summary, report_dict, rig_toml
from .runs import IdentifyError, read_run
from .specs import parse_free, spec_for
from .uncertainty import unidentifiable_text


def _check_out(path: str) -> None:
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise IdentifyError(f"--out {path}: is a directory, not a rig file")
    if not parent.is_dir():
        raise IdentifyError(f"--out {path}: directory {parent} does not exist")
    if (p.exists() and not os.access(p, os.W_OK)) or (not p.exists() and not os.access(parent, os.W_OK)):
        raise IdentifyError(f"--out {path}: cannot write there (permission denied)")


def _positive_seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (math.isfinite(v) and 0.05 <= v <= 60.0):
        raise argparse.ArgumentTypeError(f"{text!r}: must be from 0.05 to 60 s")
    return v


def add_arguments(r: argparse.ArgumentParser) -> None:
    r.add_argument("--input", action="append", required=True, metavar="RUN.csv",
                   help="a recorded run (telemetry.csv); give several to fit them together")
    r.add_argument("--model", choices=MODELS, help="model to fit (default: the start file's; full or brentari)")
    r.add_argument("--config", dest="identify_config", metavar="START.toml",
                   help="rig file to start from (default: the Quanser rig); held values come from it")
    r.add_argument("--free", metavar="PARAM,...", help="parameters to fit (default: the model's physical ones); "
                   "+name,-name change the default set")
    r.add_argument("--validate", action="append", default=[], metavar="HELD_OUT.csv",
                   help="a run the fit never sees, replayed before and after")
    r.add_argument("--out", required=True, metavar="RIG.toml", help="where to write the identified rig file")
    r.add_argument("--report", metavar="DIR", help="write report.json and predicted-vs-measured PNGs here")
    r.add_argument("--segment", type=_positive_seconds, default=2.0, metavar="S",
                   help="segment length in s (default 2)")


def run_cli(args: argparse.Namespace, prog: str = "heli-rig identify") -> int:
    """The ``identify`` subcommand: 0 written, 2 bad input (one line on stderr), 130 interrupted (nothing
    written: the rig file is written whole at the end, or not at all)."""
    try:
        return _run(args, prog)
    except (IdentifyError, RigConfigError) as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; {args.out} not written", file=sys.stderr)
        return 130


def _run(args, prog) -> int:
    start_path = args.identify_config
    _check_out(args.out)
    try:
        setup = load_rig_config(start_path)
    except OSError as exc:
        raise IdentifyError(f"{start_path}: cannot read: {exc.strerror or exc}") from None
    start = setup.params
    if args.model:
        start = start.with_(model=args.model)
    spec = spec_for(start.model)
    free = parse_free(spec, args.free)
    if args.report:
        rp = Path(args.report)
        if rp.exists() and not rp.is_dir():
            raise IdentifyError(f"--report {args.report}: exists and is not a directory")
        try:
            rp.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise IdentifyError(f"--report {args.report}: cannot create: {exc.strerror or exc}") from None
    out = Path(args.out).resolve()
    for flag, paths in (("--input", args.input), ("--validate", args.validate)):
        if any(Path(p).resolve() == out for p in paths):
            raise IdentifyError(f"--out {args.out}: is a {flag} file (it would be overwritten)")
    inputs = [read_run(p) for p in args.input]
    validate = [read_run(p) for p in args.validate]
    for r in (*inputs, *validate):
        if r.note is not None:
            print(f"{prog}: {r.note}", file=sys.stderr)
    o = identify(inputs, start, setup.firmware.v_limit, free, validate, args.segment,
                 log=lambda s: print(f"{prog}: {s}", file=sys.stderr))
    when = _dt.datetime.now().isoformat(timespec="seconds")
    doc = read_toml(start_path, RigConfigError, "rig file") if start_path else {}
    firmware = doc.get("firmware")
    rig = o.rig.with_(name=Path(args.out).stem)
    text = rig_toml(rig, header_lines(o, start_path, when), firmware)
    try:   # whole or not at all (firmware_sim.files)
        write_whole(args.out, text)
    except OSError as exc:
        raise IdentifyError(f"--out {args.out}: cannot write: {exc.strerror or exc}") from None
    print_summary(o, sys.stdout)
    if o.unidentifiable:
        names = "; ".join(unidentifiable_text(n, u) for n, u in o.unidentifiable.items())
        print(f"{prog}: not identifiable from these runs, held at the start file's values: {names}",
              file=sys.stderr)
    for w in o.warnings:
        print(f"{prog}: warning: {w}", file=sys.stderr)
    if args.report:
        rp = Path(args.report)
        (rp / "report.json").write_text(json.dumps(report_dict(o, start_path, args.out), indent=2) + "\n")
        plots = plot_report(o, rp)
        print(f"  report: {rp / 'report.json'}, {len(plots)} plot(s)", file=sys.stdout)
    print(f"  wrote {args.out}", file=sys.stdout)
    return 0
