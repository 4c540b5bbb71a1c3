"""``heli-rig``: the virtual rig as its own process, and ``heli-rig replay``.

    heli-rig [--config RIG.toml] --bus SPEC [--log-dir DIR] [--duration S] [--scenario FILE] [--firmware python|c]
    heli-rig replay --input telemetry.csv --out predicted.csv [--config RIG.toml] [--model NAME]
    heli-rig plant --bus serial:PORT [--config RIG.toml] [--log-dir DIR] [--model NAME] [--scenario FILE]
    heli-rig identify --input RUN.csv [--input ...] [--model NAME] [--config START.toml] [--free P,...]
                      [--validate HELD_OUT.csv] --out RIG.toml [--report DIR]

Exit codes as the contract's: 0 done (or stopped by SIGINT/SIGTERM/SIGHUP), 1 the bus
failed, 2 bad usage or configuration -- one line on stderr, never a traceback.
"""
from __future__ import annotations

import argparse
import math
import sys

from drivers.realtime import parse_cpu_latency
from heli_plant.params import MODELS, RigConfigError
from .rig_config import FIRMWARE_CORES, load_rig_config

PROG = "heli-rig"


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error in one line (the contract's exit 2)."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {PROG} --help)\n")


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: must be a positive number of seconds")
    return v


def _latency(text: str) -> int | None:
    try:
        return parse_cpu_latency(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description="The virtual 3-DOF helicopter rig as its own process on a bus.")
    p.add_argument("--config", metavar="RIG.toml", help="rig file ([rig], [firmware], [[disturbances]], "
                   "[[faults]]); default: the Quanser rig")
    p.add_argument("--bus", metavar="SPEC", help="serial:pty (a new pty, its path printed), serial:<port>[@baud] "
                   "or can:<interface>:<channel>")
    p.add_argument("--log-dir", metavar="DIR", help="write rig_log.csv, rig_rx.csv and rig_summary.json here")
    p.add_argument("--duration", metavar="S", type=_seconds, help="stop after S seconds of rig time")
    p.add_argument("--cpu", type=int, metavar="N", help="pin the rig process to CPU N (keep it off the host "
                                                         "loop's: heli-hil run --cpu / [loop] cpu)")
    p.add_argument("--cpu-latency-us", type=_latency, default=0, metavar="N|off",
                   help="hold the kernel's CPU wake-up latency bound at N us while running (PM QoS, "
                        "/dev/cpu_dma_latency; default 0: no idle CPU halts), or off")
    p.add_argument("--firmware", choices=FIRMWARE_CORES, help="which firmware core runs the rig's rules: the "
                   "Python one, the C one (firmware/core, built with the system C compiler) or auto (the C one "
                   "where it builds, else the Python one); default: the rig file's [firmware] core, else auto")
    p.add_argument("--slcan", action="store_true", help="with --bus serial:pty: be an SLCAN (LAWICEL) "
                   "USB-CAN adapter on the pty, for a host on can:slcan:<pty>")
    p.add_argument("--scenario", metavar="FILE", help="inject this scenario's [[scenario.disturbances]] and "
                   "[[scenario.faults]] (instead of the rig file's), timed from each arming: what the embedded "
                   "rig does on bus sim (a scenario file, a name in configs/scenarios, or a run config)")
    sub = p.add_subparsers(dest="command", metavar="{replay,identify,plant}", parser_class=_Parser)
    r = sub.add_parser("replay", help="open-loop replay of a recorded run's voltages through a model")
    r.add_argument("--input", required=True, metavar="telemetry.csv", help="a recorded run's telemetry")
    r.add_argument("--out", required=True, metavar="predicted.csv", help="where to write the predicted angles")
    r.add_argument("--config", dest="replay_config", metavar="RIG.toml", help="rig file (its [rig] model)")
    r.add_argument("--model", choices=MODELS, help="override the rig file's model")
    pl = sub.add_parser("plant", help="the plant alone, serving a microcontroller's timers and PWM over its "
                                      "plant link (processor-in-the-loop: docs/firmware.md)")
    pl.add_argument("--bus", dest="plant_bus", required=True, metavar="serial:PORT",
                    help="the MCU's plant-link UART (serial:/dev/pts/N, or serial:pty to make one)")
    pl.add_argument("--config", dest="plant_config", metavar="RIG.toml", help="rig file ([rig] model and "
                    "parameters, [firmware] sample_rate_hz and encoder wiring, injection); default: the Quanser rig")
    pl.add_argument("--log-dir", dest="plant_log_dir", metavar="DIR", help="write plant_log.csv and plant_summary.json here")
    pl.add_argument("--model", dest="plant_model", choices=MODELS, help="override the rig file's model (default: its "
                    "[rig] model, full for the Quanser rig)")
    pl.add_argument("--scenario", dest="plant_scenario", metavar="FILE", help="inject this scenario's disturbances "
                    "and faults, timed from each arming (as heli-rig --scenario)")
    from .identify import add_arguments as _identify_arguments
    _identify_arguments(sub.add_parser("identify", help="fit a model's parameters to recorded runs; write a rig file"))
    return p


def _with_scenario(setup, path: str, prog: str):
    """``setup`` injecting the scenario file's disturbances and faults; None (the one line said) when the
    file is not a scenario."""
    from dataclasses import replace

    from .scenario_injection import ScenarioError, load_scenario_injection
    try:
        return replace(setup, injection=load_scenario_injection(path))
    except ScenarioError as exc:
        print(f"{prog}: {exc}" if str(exc).startswith("--scenario") else f"{prog}: --scenario {exc}",
              file=sys.stderr)
        return None


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "identify":
        from .identify import run_cli

        return run_cli(args, f"{PROG} identify")
    config = getattr(args, "replay_config", None) or getattr(args, "plant_config", None) or args.config
    try:
        setup = load_rig_config(config)
    except RigConfigError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"{PROG}: {config}: cannot read: {exc.strerror or exc}", file=sys.stderr)
        return 2
    if args.command == "replay":
        from .replay import ReplayError, replay_file

        try:
            replay_file(args.input, args.out, setup, model=args.model, out=sys.stdout)
        except ReplayError as exc:
            print(f"{PROG} replay: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:   # (the prediction is written whole at the end, or not at all)
            print(f"{PROG} replay: interrupted; {args.out} not written", file=sys.stderr)
            return 130
        return 0
    if args.command == "plant":
        from .plant_link import run_plant

        if args.plant_scenario:
            setup = _with_scenario(setup, args.plant_scenario, f"{PROG} plant")
            if setup is None:
                return 2
        return run_plant(setup, args.plant_bus, args.plant_log_dir, args.plant_model,
                         config_name=config or "default rig",
                         injection_clock="arm" if args.plant_scenario else "power_on")
    if args.scenario:
        setup = _with_scenario(setup, args.scenario, PROG)
        if setup is None:
            return 2
    if not args.bus:
        print(f"{PROG}: error: --bus is required: the rig process needs a bus "
              "(serial:pty, serial:<port>, can:<interface>:<channel>)", file=sys.stderr)
        return 2
    core_key = "[firmware] core"
    if args.firmware is not None:
        from dataclasses import replace

        setup = replace(setup, firmware=replace(setup.firmware, core=args.firmware))
        core_key = "--firmware"
    if setup.firmware.core == "c":
        from .c_build import BuildError, load
        try:
            load()
        except BuildError as exc:
            where = "--firmware c" if core_key == "--firmware" else f'{config}: [firmware] core: "c"'
            print(f"{PROG}: {where}: {exc}", file=sys.stderr)
            return 2
    if setup.params.plant == "c":
        from heli_plant.compiled import compiled_available
        why = compiled_available()
        if why is not None:
            print(f'{PROG}: {config}: [rig] plant: "c": {why}', file=sys.stderr)
            return 2
    from .rig_process import run_rig

    return run_rig(setup, args.bus, args.log_dir, args.duration, config_name=config or "default rig",
                   slcan=args.slcan, injection_clock="arm" if args.scenario else "power_on", cpu=args.cpu,
                   cpu_latency_us=args.cpu_latency_us)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
