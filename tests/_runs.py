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
[[scenario.elevation]]
kind = "step"
value = 0.2
[[scenario.pitch]]
kind = "step"
start = 1.0
value = 0.1
"""


TIMING_FAULT_OFF = "max_missed_share = 1.0"


def write_config(tmp_path: Path, controller: str = "adrc", *, rig: Path | str = RIGS / "quanser.toml",
                 scenario: str | None = None, duration: float = 6.0, extra: str = "",
                 name: str = "run.toml") -> Path:
    """A run config flying ``controller`` on ``rig``; ``scenario`` is a file path or None for a short inline one."""
    sc = f'[scenario]\nfile = "{scenario}"\n' if scenario else SHORT_SCENARIO.format(duration=duration)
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
