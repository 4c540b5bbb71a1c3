"""The C firmware core's cost on this machine, and the embedded rig's lockstep speed on either core.

``python -m heli_hil.bench.firmware [--quick]``.

- per sample and per received frame (a MotorCommand of the armed sequence, applied): the C core in a
  C loop (firmware/core/bench_main.c, built as the host library is, with the same flags), the C core
  through cffi (``c_core.CCore``: what the virtual rig pays), and the Python core (``rules.FirmwareRules``)
  beside them; the issue's target is 1 us for the C core;
- lockstep speed (simulated s per wall s) of ADRC against the embedded rig (``sim``, the full Quanser
  model, the host at 1 kHz) with ``[firmware] core = "c"`` beside ``"python"``.
Reported, never asserted.
"""
from __future__ import annotations

import json
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

from drivers import protocol as P

from .timing import print_table, time_call

COLUMNS = ["case", "core", "path", "median_us", "p99_us", "target_us", "calls", "sim_s", "wall_s", "speed_x"]
TITLE = "firmware core: cost per sample and per received frame, and the embedded rig's lockstep speed, per core"
TARGET_US = 1.0


def _cores():
    from firmware_sim.c_core import CCore
    from firmware_sim.firmware import FirmwareConfig
    from heli_plant.models import make_plant
    from heli_plant.params import RigParams
    from firmware_sim.rules import FirmwareRules, core_config
    p = RigParams()
    cfg = core_config(FirmwareConfig(), p, make_plant(p).angles[0])
    return FirmwareRules(cfg), CCore(cfg)


def _per_call(core, n: int) -> tuple[dict, dict]:
    """(per sample, per applied MotorCommand) through ``core``'s Python interface, frames taken each call."""
    state = {"t": 0, "seq": 0}
    counts = [-600, 0, 0]
    on_sample, on_frame, take = core.on_sample, core.on_frame, core.take

    def one_sample():
        t = state["t"] = state["t"] + 1000
        counts[0] = -600 + (t >> 10) % 16
        on_sample(t, counts, True, (0, 0), t)
        take()

    sample = time_call(one_sample, n=n, batch=10, warmup=200)
    on_frame(P.ENABLE, P.encode_enable(P.CMD_ARM, 0), state["t"])
    take()
    pack = struct.Struct("<hhHH").pack   # the wire's mV, seq, sample_ref
    ref = (core.k - 1) & 0xFFFF

    def one_frame():
        seq = state["seq"] = (state["seq"] + 1) & 0xFFFF
        on_frame(P.MOTOR_COMMAND, pack(5000 + (seq & 1023), 4000, seq, ref), state["t"])
        take()

    frame = time_call(one_frame, n=n, batch=10, warmup=200)
    return sample, frame


def _c_loop(n: int) -> dict:
    from firmware_sim.c_build import build_bench
    out = subprocess.run([str(build_bench()), str(n)], capture_output=True, text=True, check=True).stdout
    return json.loads(out)


def _lockstep(core: str, duration_s: float, tmp: Path) -> tuple[float, str]:
    from .loop import CONFIGS, _run_inprocess
    rig = tmp / f"quanser-{core}.toml"
    rig.write_text((CONFIGS / "rigs" / "quanser.toml").read_text() + f'\n[firmware]\ncore = "{core}"\n')
    s, wall = _run_inprocess(CONFIGS / "adrc.toml", tmp / core, duration_s=duration_s, rate_hz=1000.0,
                             sim_rig_override=str(rig))
    ran = json.loads((tmp / core / "rig_summary.json").read_text())["firmware"]["core"]
    if ran != core:
        raise RuntimeError(f"asked for the {core} core, the rig ran {ran}")
    return wall, s["exit_reason"]


def measure(quick: bool = False) -> list[dict]:
    n = 20_000 if quick else 200_000
    rows = []
    c_loop = _c_loop(200_000 if quick else 2_000_000)
    rows.append({"case": "per sample", "core": "c", "path": "C loop", "median_us": c_loop["sample_ns"] / 1000.0,
                 "target_us": TARGET_US, "calls": c_loop["n"]})
    rows.append({"case": "per frame (MotorCommand applied)", "core": "c", "path": "C loop",
                 "median_us": c_loop["frame_ns"] / 1000.0, "target_us": TARGET_US, "calls": c_loop["n"]})
    py, c = _cores()
    from firmware_sim import c_build
    for name, core, path in (("c", c, f"cffi ({c_build.LOAD_MODE} mode)"), ("python", py, "Python")):
        sample, frame = _per_call(core, n)
        for case, r in (("per sample", sample), ("per frame (MotorCommand applied)", frame)):
            rows.append({"case": case, "core": name, "path": path, "median_us": r["median_us"],
                         "p99_us": r["p99_us"], "target_us": TARGET_US if name == "c" else None,
                         "calls": r["calls"]})
    dur = 5.0 if quick else 20.0
    with tempfile.TemporaryDirectory() as tmp:
        for core in ("python", "c"):
            wall, _exit = _lockstep(core, dur, Path(tmp))
            rows.append({"case": "lockstep, ADRC on sim (full rig), host 1 kHz, rig 1 kHz", "core": core,
                         "path": "heli-hil run", "sim_s": dur, "wall_s": wall, "speed_x": dur / wall})
    return rows


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    print_table(measure(quick="--quick" in argv), COLUMNS, title=TITLE)
    return 0


if __name__ == "__main__":
    sys.exit(main())
