"""Real time: heli-rig in another process over a pty and over a python-can-remote hub on 127.0.0.1.

5 s flights at 500 Hz and 1 kHz.  Checked: every tick accounted for (ticks + missed = expected),
overruns reported, frames counted, the rig armed and flew.  How late the ticks were is a
benchmark's business (`heli-hil bench`), never asserted here: these machines are noisy.
"""
from __future__ import annotations

import json
import sys

import pytest

from tests._procs import Child
from tests._runs import RIGS, summary, telemetry, write_config

DURATION = 5.0


def _fly(tmp_path, bus: str, rate: float) -> dict:
    # This test is about accounting, not about how long a rig may fall silent: a loaded 2-core
    # machine can hold the rig process off the CPU for tens of ms, so be generous (0.1-0.2 s).
    cfg = write_config(tmp_path, duration=DURATION, extra="[safety]\nstale_ticks = 100\n")
    host = Child([sys.executable, "-m", "heli_hil", "run", str(cfg), "--bus", bus, "--rate", str(rate),
                  "--log-dir", str(tmp_path / "host")])
    assert host.proc.wait(timeout=60) == 0, host.stderr_text()
    return summary(tmp_path / "host")


def _check_accounting(s: dict, rate: float, tmp_path) -> None:
    tm = s["timing"]
    expected = round(DURATION * rate)
    assert tm["expected"] == expected
    assert tm["ticks"] + tm["missed"] == expected            # no tick unaccounted for
    assert tm["ticks"] > 0.5 * expected                        # it did fly (a starved run is a failure)
    assert isinstance(tm["overruns"], int) and 0 <= tm["overruns"] <= tm["ticks"]
    for key in ("p50", "p99", "p999", "max"):
        assert tm["lateness_us"][key] is not None
    assert tm["clock"] == "realtime" and tm["scheduler"]
    assert s["exit_reason"] == "duration" and s["faults"] == []
    rows = telemetry(tmp_path / "host")
    assert len(rows) == tm["ticks"]                            # one telemetry row per tick flown
    fr = s["frames"]
    assert fr["tx"] >= tm["ticks"]                             # a motor command every tick (plus heartbeats)
    assert fr["rejected"] == 0
    # the elevation step was flown: from the table (-27.5 deg) to near the 0.2 rad reference
    assert rows[-1]["elevation"] > 0.1


def _rig(bus: str, tmp_path) -> Child:
    # The watchdog has its own tests (test_runtime_safety, test_rig_process); here a loaded machine
    # stalling either process for 50 ms must not turn an accounting test into a watchdog test.
    rig_cfg = tmp_path / "rig.toml"
    rig_cfg.write_text((RIGS / "quanser.toml").read_text() + "\n[firmware]\nwatchdog_ms = 1000.0\n")
    return Child([sys.executable, "-m", "firmware_sim", "--config", str(rig_cfg), "--bus", bus,
                  "--log-dir", str(tmp_path / "rig")])


def _rig_counters(tmp_path) -> dict:
    return json.loads((tmp_path / "rig" / "rig_summary.json").read_text())["counters"]


@pytest.mark.parametrize("rate", [500.0, 1000.0])
def test_pty_every_tick_accounted(tmp_path, rate):
    rig = _rig("serial:pty", tmp_path)
    port = rig.wait_for_line("serial port", timeout=20).split()[-1]
    rig.wait_for_line("ready", timeout=20)
    try:
        s = _fly(tmp_path, f"serial:{port}", rate)
    finally:
        rig.terminate()
    _check_accounting(s, rate, tmp_path)
    rc = _rig_counters(tmp_path)
    # on a pty nothing is lost: what the host sent, the rig received (and the other way round)
    assert rc["rx"] == s["frames"]["tx"]
    assert rc["tx"] >= s["frames"]["rx"]    # the rig keeps publishing after the host has gone


@pytest.mark.parametrize("rate", [500.0, 1000.0])
def test_can_hub_every_tick_accounted(tmp_path, can_hub, rate):
    bus = f"can:remote:{can_hub}"
    rig = _rig(bus, tmp_path)
    rig.wait_for_line("ready", timeout=20)
    try:
        s = _fly(tmp_path, bus, rate)
    finally:
        rig.terminate()
    _check_accounting(s, rate, tmp_path)
    assert (tmp_path / "host" / "frames.asc").stat().st_size > 0   # raw frames through python-can's logger
