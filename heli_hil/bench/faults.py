"""The host SIGKILLed mid-flight: how long the rig's motors stay driven (issue 10's fault suite, benchmarked).

One ``heli-rig`` on a pty (1 kHz, its default 50 ms watchdog) and, one after the
other, ``trials`` real ``heli-hil run`` processes on it.  Each flies (it says so:
the status line's first row, at its first flight tick), is SIGKILLed at a random
moment 50-250 ms into the flight, and the rig is left to find out on its own.
The next host finds the trip the last one left, resets it once and arms.

Measured on the rig's own logs, after the rig has exited (``rig_log.csv`` one row
a sample, ``rig_rx.csv`` one row a frame received, ``rig_summary.json`` with
``clock_t0_monotonic``, the rig clock's origin on the CLOCK_MONOTONIC all
processes of the machine share):

- ``feed_to_0V_ms``: from the arrival of the last frame that fed the watchdog (an
  applied command, an advancing flying heartbeat) to that sample: the firmware's
  rule, in ``[watchdog, watchdog + one rig period]`` (the trip waits for a sample);
- ``kill_to_0V_ms``: from the SIGKILL (the instant just before ``os.kill``, on
  time.monotonic, put on the rig's clock) to the same sample.  The figure a person
  would ask for.  Its bound is one rig period more (``bound_ms``): the host's last
  command, written before the kill, may sit in the pty until the rig's next read
  (it reads once a period), and the watchdog counts from that read;
- ``over_bound``: trials whose kill_to_0V exceeded that bound, and ``last_read_late_max_ms``: the
  longest the rig took to read the host's last frame after the kill (beyond one period, the rig
  process itself was held off the CPU: a virtual MCU on a shared machine, where a real one reads on
  an interrupt); the rig's ``late_periods`` (periods its process fell behind over the run).  Sample
  times are the rig's nominal ones, the simulated physics' time.

A host that stops on its own before its kill (a loaded machine can trip the 50 ms
watchdog) is counted and its trial flown again.  ``python -m heli_hil.bench.faults
[--quick] [-n N]``.
"""
from __future__ import annotations

import csv
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from drivers import protocol as P
from heli_hil.bench.rig_procs import bench_env
from heli_hil.bench.timing import print_table

REPO = Path(__file__).resolve().parents[2]
RIGS = REPO / "configs" / "rigs"
COLUMNS = ["case", "trials", "retried", "kill_to_0V_p50_ms", "kill_to_0V_p99_ms", "kill_to_0V_max_ms", "bound_ms",
           "over_bound", "last_read_late_max_ms", "feed_to_0V_max_ms", "feed_bound_ms", "feed_within_bound",
           "rig_late_periods", "resets", "wall_s"]

HOST_CONFIG = """[controller]
name = "adrc"

[rig]
config = "{rig}"

[scenario]
name = "kill"
duration_s = 60.0
travel_from_s = 1e9
[[scenario.elevation]]
kind = "step"
value = 0.2

[loop]
status_line = "on"
"""


def _env() -> dict:
    env = bench_env()
    env["PYTHONPATH"] = str(REPO) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _wait_for(stream, text: bytes, timeout: float, proc: subprocess.Popen) -> bool:
    """Read ``stream`` (a pipe) until ``text`` shows; False when the process exits or time runs out."""
    import select
    buf = b""
    end = time.monotonic() + timeout
    fd = stream.fileno()
    while time.monotonic() < end:
        r, _, _ = select.select([fd], [], [], 0.05)
        if r:
            chunk = os.read(fd, 4096)
            if not chunk:
                return False
            buf += chunk
            if text in buf:
                return True
        elif proc.poll() is not None:
            return False
    return False


def kill_trials(trials: int, workdir: Path, seed: int = 0, watchdog_ms: float | None = None,
                rig_hz: float = 1000.0, max_retries: int | None = None) -> dict:
    """Fly and SIGKILL ``trials`` hosts against one heli-rig; the per-trial figures and the rig's own logs."""
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    rig_cfg = workdir / "rig.toml"
    text = (RIGS / "quanser.toml").read_text() + f"\n[firmware]\nsample_rate_hz = {rig_hz}\n"
    if watchdog_ms is not None:
        text += f"watchdog_ms = {watchdog_ms}\n"
    rig_cfg.write_text(text)
    host_cfg = workdir / "host.toml"
    host_cfg.write_text(HOST_CONFIG.format(rig=RIGS / "quanser.toml"))
    rng = random.Random(seed)
    rig = subprocess.Popen([sys.executable, "-m", "firmware_sim", "--config", str(rig_cfg), "--bus", "serial:pty",
                            "--log-dir", str(workdir / "rig")], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           env=_env(), start_new_session=True, text=True)
    kills: list[float] = []
    retried = 0
    max_retries = trials if max_retries is None else max_retries
    t_start = time.monotonic()
    try:
        port = None
        for line in rig.stdout:
            if "serial port" in line:
                port = line.split()[-1]
            if "ready" in line:
                break
        if port is None:
            raise RuntimeError(f"heli-rig did not start on a pty: {rig.stderr.read()[-500:]}")
        i = 0
        while len(kills) < trials:
            host = subprocess.Popen([sys.executable, "-m", "heli_hil", "run", str(host_cfg), "--bus",
                                     f"serial:{port}", "--log-dir", str(workdir / f"host-{i}")],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=_env(),
                                    start_new_session=True)
            i += 1
            try:
                flying = _wait_for(host.stderr, b"\rt ", 30.0, host)
                time.sleep(rng.uniform(0.05, 0.25))
                if not flying or host.poll() is not None:
                    retried += 1
                    if retried > max_retries:
                        raise RuntimeError(f"{retried} hosts stopped on their own before their kill "
                                           f"(see {workdir}/host-*/summary.json)")
                    continue
                k = time.monotonic()
                os.kill(host.pid, signal.SIGKILL)
                kills.append(k)
                host.wait(timeout=10)
            finally:
                if host.poll() is None:
                    host.kill()
                    host.wait(timeout=10)
                host.stderr.close()
            time.sleep(0.3)   # the rig trips on its own; the next host finds the trip latched
    finally:
        rig.send_signal(signal.SIGTERM)
        try:
            rig.wait(timeout=20)
        except subprocess.TimeoutExpired:
            rig.kill()
            rig.wait(timeout=10)
    wall = time.monotonic() - t_start
    return analyse(workdir / "rig", kills) | {"retried": retried, "wall_s": wall}


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def analyse(rig_dir: Path, kills: list[float]) -> dict:
    """Each kill matched to the rig's watchdog trip after it, from the rig's own logs."""
    rs = json.loads((rig_dir / "rig_summary.json").read_text())
    t0 = rs["clock_t0_monotonic"]
    period = 1.0 / rs["sample_rate_hz"]
    watchdog = rs["firmware"]["watchdog_ms"] / 1000.0
    samples = _rows(rig_dir / "rig_log.csv")
    rx = _rows(rig_dir / "rig_rx.csv")
    feeds = [float(r["t"]) for r in rx if r["verdict"] in ("applied", "heartbeat_fed")]
    trips = []       # (t of the first sample at 0 V disarmed after an armed one, its fault code)
    prev = None
    for r in samples:
        armed = r["armed"] == "1"
        if prev is not None and prev and not armed:
            trips.append((float(r["t"]), int(r["fault"]), float(r["v_front"]), float(r["v_back"])))
        prev = armed
    per = []
    for k in kills:
        tk = k - t0
        trip = next((tr for tr in trips if tr[0] >= tk - period), None)
        if trip is None:
            per.append({"kill_rig_t": tk, "error": "no trip after the kill in rig_log.csv"})
            continue
        last_feed = max((f for f in feeds if f < trip[0]), default=None)
        per.append({"kill_rig_t": tk, "trip_t": trip[0], "fault": P.FAULT_NAMES.get(trip[1], trip[1]),
                    "volts_at_trip": (trip[2], trip[3]),
                    "kill_to_0V_s": trip[0] - tk,
                    "feed_to_0V_s": None if last_feed is None else trip[0] - last_feed})
    return {"trials": per, "period_s": period, "watchdog_s": watchdog, "feed_bound_s": watchdog + period,
            "bound_s": watchdog + 2 * period,
            "rig_counters": rs["counters"], "rig_late_periods": rs.get("late_periods"),
            "rig_final": {"armed": rs["armed"], "voltages": rs["voltages"]},
            "last_sample": samples[-1] if samples else None}


def measure(quick: bool = False, trials: int | None = None) -> list[dict]:
    n = trials if trials is not None else (10 if quick else 100)
    with tempfile.TemporaryDirectory() as tmp:
        r = kill_trials(n, Path(tmp), seed=1)
    per = r["trials"]
    bad = [t for t in per if "error" in t]
    k = sorted(t["kill_to_0V_s"] for t in per if "error" not in t)
    f = [t["feed_to_0V_s"] for t in per if t.get("feed_to_0V_s") is not None]
    bound = r["bound_s"]
    ok = (not bad and all(t["fault"] == "watchdog" and t["volts_at_trip"] == (0.0, 0.0) for t in per)
          and f and len(f) == len(per) and max(f) <= r["feed_bound_s"] + 1e-9)
    late_read = [t["kill_to_0V_s"] - t["feed_to_0V_s"] for t in per if t.get("feed_to_0V_s") is not None]
    return [{"case": f"host SIGKILLed, heli-rig on a pty ({1 / r['period_s']:g} Hz, watchdog "
                     f"{r['watchdog_s'] * 1e3:g} ms)",
             "trials": len(per), "retried": r["retried"],
             "kill_to_0V_p50_ms": 1e3 * k[len(k) // 2] if k else None,
             "kill_to_0V_p99_ms": 1e3 * k[min(len(k) - 1, int(0.99 * len(k)))] if k else None,
             "kill_to_0V_max_ms": 1e3 * k[-1] if k else None,
             "over_bound": sum(1 for x in k if x > bound + 1e-9),
             "last_read_late_max_ms": 1e3 * max(late_read) if late_read else None,
             "feed_to_0V_max_ms": 1e3 * max(f) if f else None,
             "bound_ms": 1e3 * bound, "feed_bound_ms": 1e3 * r["feed_bound_s"], "feed_within_bound": bool(ok),
             "rig_late_periods": r["rig_late_periods"], "resets": r["rig_counters"]["resets"],
             "wall_s": r["wall_s"], **({"errors": len(bad)} if bad else {})}]


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    n = int(argv[argv.index("-n") + 1]) if "-n" in argv else None
    print_table(measure("--quick" in argv, n), COLUMNS,
                title="host SIGKILLed mid-flight: rig at 0 V within its watchdog plus one period")
    return 0


if __name__ == "__main__":
    sys.exit(main())
