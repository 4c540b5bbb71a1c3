"""What the controllers tolerate of lost periods: the figures behind the timing fault's defaults.

Each controller config flies ``paper-attitude`` on the full rig in lockstep while the loop's
clock stalls: at random periods (seeded) the wait for a deadline returns ``burst`` periods late,
so those periods are lost and skipped exactly as a real-time loop skips them (the rig goes on
with the last voltages held; the estimator steps through the periods on the held sample).  The
share of periods lost is set by how often a stall starts.  The timing fault itself is off
(``max_missed_share = 1.0``) so that the flight shows what the controller does; each row is one
flight: did it finish, the fault that stopped it, and its elevation and pitch ISE against the
shaped reference as a ratio to the same flight with nothing lost.

``[safety] max_missed_share`` (docs/safety.md) is chosen below the smallest share at which some
controller stops flying or loses the reference.  Run: ``python -m heli_hil.bench.missed``.
"""
from __future__ import annotations

import dataclasses
import json
import random
import sys
import tempfile
from pathlib import Path

from .timing import print_table

COLUMNS = ["controller", "asked_share", "burst_ms", "lost_measured", "exit", "fault", "ise_elev_x", "ise_pitch_x"]
TITLE = ("lost periods each controller tolerates: paper-attitude on the full rig, lockstep, the clock "
         "stalling at random (timing fault off; ISE against the shaped reference, x the flight with none lost)")
ROOT = Path(__file__).resolve().parents[2]
CONTROLLERS = ("adrc", "fuzzy", "fuzzy-narrow", "backstepping", "lqr", "pid")


def _fly(name: str, share: float, burst: int, seed: int, log_dir: Path) -> dict:
    from heli_hil import runner
    from heli_hil.config import load_config

    cfg = load_config(ROOT / "configs" / f"{name}.toml", log_dir=str(log_dir), scenario_override="paper-attitude")
    cfg.safety = dataclasses.replace(cfg.safety, max_missed_share=1.0)
    rng = random.Random(seed)
    period = 1.0 / cfg.rate_hz
    # a stall of `burst` periods starts at a period with probability q: lost share = q b / (1 + q b)
    q = share / (burst * (1.0 - share)) if share > 0 else 0.0
    real_open = runner._open_sim

    def open_sim(c, clock, d):
        sim = real_open(c, clock, d)
        real_wait = clock.wait_until

        def wait_until(t):
            # half a period more than the burst: the loop finds itself burst + 0.5 periods behind and
            # skips exactly `burst` (float rounding never turns a whole period into none)
            return real_wait(t + (burst + 0.5) * period if rng.random() < q else t)
        clock.wait_until = wait_until
        return sim
    runner._open_sim = open_sim
    try:
        code = runner.run(cfg, stdout=open("/dev/null", "w"), stderr=open("/dev/null", "w"))
    finally:
        runner._open_sim = real_open
    s = json.loads((log_dir / "summary.json").read_text())
    tr = s.get("tracking", {})
    lost = s["timing"].get("missed", 0) / max(1, s["timing"].get("missed", 0) + s["timing"]["ticks"])
    return {"period": period, "exit": code, "fault": s["faults"][0]["kind"] if s["faults"] else "",
            "lost": lost, "ise_e": tr.get("elevation", {}).get("shaped", {}).get("ise"),
            "ise_p": tr.get("pitch", {}).get("shaped", {}).get("ise")}


def measure(quick: bool = False) -> list[dict]:
    shares = (0.1, 0.3) if quick else (0.05, 0.1, 0.2, 0.3, 0.5)
    bursts = (5,) if quick else (1, 10)          # periods a stall loses: 2 ms and 20 ms at 500 Hz
    names = CONTROLLERS[:2] if quick else CONTROLLERS
    rows = []
    with tempfile.TemporaryDirectory(prefix="heli-bench-missed-") as d:
        for name in names:
            base = _fly(name, 0.0, 1, 0, Path(d) / f"{name}-0")
            for burst in bursts:
                for share in shares:
                    r = _fly(name, share, burst, 1, Path(d) / f"{name}-{share}-{burst}")
                    ratio = (lambda a, b: round(a / b, 2) if a is not None and b else None)
                    rows.append({"controller": name, "asked_share": share, "burst_ms": round(burst * 1e3 * r["period"], 3),
                                 "lost_measured": round(r["lost"], 3), "exit": r["exit"], "fault": r["fault"],
                                 "ise_elev_x": ratio(r["ise_e"], base["ise_e"]),
                                 "ise_pitch_x": ratio(r["ise_p"], base["ise_p"])})
    return rows


if __name__ == "__main__":
    rows = measure("--quick" in sys.argv)
    print_table(rows, COLUMNS, TITLE)
