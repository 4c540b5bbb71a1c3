"""Run configurations written for a test, and the files a run leaves behind."""
from __future__ import annotations

import csv
import json
from pathlib import Path

from tests._procs import REPO

RIGS = REPO / "configs" / "rigs"
SCENARIOS = REPO / "configs" / "scenarios"

SHORT_SCENARIO = """
[scenario]
name = "short"
duration_s = {duration}
travel_from_s = 1e9
shaper = "{shaper}"
[[scenario.elevation]]
kind = "step"
value = 0.2
[[scenario.pitch]]
kind = "step"
start = 1.0
value = 0.1
"""


TIMING_FAULT_OFF = "max_missed_share = 1.0"

#: the faults of a beam the controller lost (soft limits, the rig's limit flags, the rate limits)
STATE_LIMITS = ("pitch_limit", "elevation_limit", "rig_limit", "elevation_rate_limit", "pitch_rate_limit",
                "travel_rate_limit")
#: periods of loop delay (p99, sample to command applied, as the rig measures it) past which a loaded
#: machine, not the controller, is what lost the beam: the controllers are designed for one
LOOP_DELAY_PERIODS = 10


def completed_or_stopped_by_the_machine(code: int, s: dict, rate: float, stderr: str) -> bool:
    """True when a wall-clock flight completed (exit 0).  Otherwise asserts that its safe stop is the
    machine's, not the controller's or the runtime's, and returns False.

    A flight whose host (or rig, or a hub between them) this machine held off the CPU for so many periods
    that the controller lost the beam (ADRC's observer diverges past ~30 % of its periods lost:
    heli-hil bench, section missed) is stopped by the supervisor on a state limit: a safe stop, exit 1,
    the runtime doing its job.  Such a stop is accepted only with the machine's failure to keep the loop
    on record: periods lost, stale samples, or a loop delay (the rig's own measure, sample published to
    command applied) past LOOP_DELAY_PERIODS at p99 (a hub backlogged on a loaded machine: seen 63 ms at
    p50 at 1 kHz, none lost, the beam lost in take-off; a quiet machine's p99 is 0.3-6 ms, heli-hil bench
    realtime).  A stop without it, or on any other fault, fails.
    """
    if code == 0:
        assert s["exit_reason"] == "duration" and s["faults"] == [], (s["exit_reason"], s["faults"])
        return True
    kinds = [f["kind"] for f in s["faults"]]
    assert code == 1 and len(kinds) == 1 and kinds[0] in STATE_LIMITS, (code, kinds, stderr[-3000:])
    assert s["faults"][0]["phase"] == "flight", s["faults"]
    tm, fr = s["timing"], s["frames"]
    delay_p99 = (tm["rig_latency_us"]["p99"] or 0.0) * 1e-6 * rate
    assert tm["missed"] + fr["stale_samples"] > 0 or delay_p99 > LOOP_DELAY_PERIODS, (tm, fr)
    print(f"stopped safely on {kinds[0]} after {tm['missed']} periods lost, {fr['stale_samples']} stale "
          f"samples, loop delay p99 {delay_p99:.0f} periods: {stderr.strip()}")
    return False


def write_config(tmp_path: Path, controller: str = "adrc", *, rig: Path | str = RIGS / "quanser.toml",
                 scenario: str | None = None, duration: float = 6.0, extra: str = "",
                 name: str = "run.toml", shaper: str = "authority") -> Path:
    """A run config flying ``controller`` on ``rig``; ``scenario`` is a file path or None for a short inline one
    (its references shaped by ``shaper``: "model" is the linear reference model, whose take-off asks for
    more than the rig's authority)."""
    sc = f'[scenario]\nfile = "{scenario}"\n' if scenario else SHORT_SCENARIO.format(duration=duration, shaper=shaper)
    # The timing fault off, unless the test sets it: a flight a test flies is about what the test names,
    # not about this machine keeping time (a stall of the machine is what the timing fault is for, and
    # tests/test_timing_fault.py drives it)
    if "max_missed_share" not in extra:
        extra = (extra.replace("[safety]\n", f"[safety]\n{TIMING_FAULT_OFF}\n", 1) if "[safety]\n" in extra
                 else f"{extra}\n[safety]\n{TIMING_FAULT_OFF}\n")
    text = f'[controller]\nname = "{controller}"\n\n[rig]\nconfig = "{rig}"\n\n{sc}\n[loop]\nstatus_line = "off"\n{extra}\n'
    p = tmp_path / name
    p.write_text(text)
    return p


def summary(log_dir: Path) -> dict:
    return json.loads((Path(log_dir) / "summary.json").read_text())


def telemetry(log_dir: Path) -> list[dict]:
    with open(Path(log_dir) / "telemetry.csv", newline="") as fh:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def rig_log(log_dir: Path) -> list[dict]:
    with open(Path(log_dir) / "rig_log.csv", newline="") as fh:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(fh)]
