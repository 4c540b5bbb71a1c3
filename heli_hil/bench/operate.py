"""The control channel's cost to the loop (heli_hil.operate).  ``python -m heli_hil.bench.operate [--quick]``.

- idle, the branch: what the loop adds a tick when the channel is on and has nothing for it (the slot's
  one attribute read and the two checks around the control step), timed alone (target <= 0.5 us at 1 kHz);
- idle, the flight: lockstep flights of the embedded rig at 1 kHz in this process, channel off and on
  (listening, idle), interleaved; the loop's compute p50 each, and the spread of the runs with the same
  setting beside the difference (the difference is read against that noise);
- the switch tick: per shipped config, what taking a controller adds to its tick (reset, seed, the
  rate filters' handover, take_over; the design is done before, in the channel's thread), target <= 20 us;
- request -> applied: ``heli-hil run --operate`` in real time on the embedded rig at 500 Hz, set-point
  requests through the socket one after another: ticks from the tick the channel had the request to the
  tick that applied it (target <= 2), the client's round trip, and the same request from the live
  scope's page (an HTTP POST to the scope server, which passes it to the channel) to its answer
  (target <= 50 ms).
Reported, never asserted.
"""
from __future__ import annotations

import csv
import re
import statistics
import subprocess
import sys
import tempfile
import time
import timeit
from pathlib import Path

from .rig_procs import bench_env
from .timing import print_table

REPO = Path(__file__).resolve().parents[2]
COLUMNS = ["what", "unit", "median", "max", "noise", "n", "target"]


def branch_cost(quick: bool) -> dict:
    """The idle channel's branch, as the loop runs it (locals, the slot empty)."""
    from heli_hil.handover import ChangeSlot
    setup = "slot = ChangeSlot(); incoming = None"
    stmt = ("if slot is not None and slot.pending is not None: pass\n"
            "if incoming is not None: pass\n"
            "if incoming is not None: pass")
    number = 200_000 if quick else 1_000_000
    runs = [t / number * 1e6 for t in timeit.repeat(stmt, setup, repeat=7, number=number,
                                                     globals={"ChangeSlot": ChangeSlot})]
    base = [t / number * 1e6 for t in timeit.repeat("pass", repeat=7, number=number)]
    added = [r - min(base) for r in runs]
    return {"what": "idle: the loop's branch alone", "unit": "us", "median": statistics.median(added), "max": max(added),
            "noise": max(base) - min(base), "n": 7 * number, "target": "<= 0.5"}


def _lockstep(operate: bool, duration: float, log_dir: Path) -> float:
    from heli_hil.config import load_config
    from heli_hil.operate.config import OperateConfig
    from heli_hil.runner import run
    import io
    import json
    cfg = load_config(REPO / "configs" / "adrc.toml", rate_hz=1000.0, duration_s=duration, clock="lockstep",
                      log_dir=str(log_dir))
    cfg.operate = OperateConfig(enabled=operate)
    cfg.mcap = False
    code = run(cfg, stdout=io.StringIO(), stderr=io.StringIO())
    s = json.loads((log_dir / "summary.json").read_text())
    if code != 0:
        raise RuntimeError(f"lockstep flight exit {code}: {s['faults']}")
    return s["timing"]["compute_us"]["p50"]


def idle_flight(quick: bool) -> dict:
    pairs = 2 if quick else 4
    duration = 5.0 if quick else 20.0
    off, on = [], []
    with tempfile.TemporaryDirectory() as tmpd:
        for i in range(pairs):
            for flag in ((False, True) if i % 2 == 0 else (True, False)):
                (on if flag else off).append(_lockstep(flag, duration, Path(tmpd) / f"{i}-{flag}"))
    noise = max(max(off) - min(off), max(on) - min(on))
    return {"what": f"idle: lockstep flight at 1 kHz, compute p50 on - off ({pairs} each)", "unit": "us",
            "median": statistics.median(on) - statistics.median(off), "max": max(on) - min(off),
            "noise": noise, "n": 2 * pairs, "target": "<= 0.5"}


def switch_tick(quick: bool) -> list[dict]:
    from heli_hil.config import build_controller, load_config
    from heli_hil.controllers.base import Reference
    from heli_hil.handover import HANDOVER_TAU_S, hand_over_differentiators
    rows = []
    reps = 200 if quick else 2000
    for path in sorted((REPO / "configs").glob("*.toml")):
        cfg = load_config(path)
        flying, diffs = build_controller(cfg)
        ref = Reference(elevation=0.15, pitch=0.05)
        state = (0.15, 0.05, 0.0, 0.01, -0.02, 0.0)
        v = (flying.lin.v_op + 1.0, flying.lin.v_op - 1.0)
        perf = time.perf_counter_ns
        with_switch, plain = [], []
        for _ in range(reps):
            new, new_diffs = build_controller(cfg)          # designed before the tick, as the channel does
            t0 = perf()
            hand_over_differentiators(diffs, new_diffs, state[:3])
            new.reset()
            new.seed(*state, ref, *v)
            new.update(*state, ref)
            new.take_over(*v, HANDOVER_TAU_S)
            t1 = perf()
            new.update(*state, ref)
            t2 = perf()
            with_switch.append((t1 - t0) * 1e-3)
            plain.append((t2 - t1) * 1e-3)
        added = statistics.median(with_switch) - statistics.median(plain)
        rows.append({"what": f"switch tick: {path.stem}", "unit": "us", "median": added,
                     "max": max(with_switch) - statistics.median(plain),
                     "noise": statistics.pstdev(plain), "n": reps, "target": "<= 20"})
    return rows


def request_to_applied(quick: bool) -> list[dict]:
    n = 50 if quick else 300
    from heli_hil.operate.ctl import send
    with tempfile.TemporaryDirectory() as tmpd:
        log = Path(tmpd) / "l"
        import socket as _socket
        with _socket.socket() as probe:
            probe.bind(("127.0.0.1", 0))
            port = probe.getsockname()[1]
        said = Path(tmpd) / "stdout"
        with open(said, "w") as out:
            proc = subprocess.Popen([sys.executable, "-m", "heli_hil", "run", str(REPO / "configs" / "adrc.toml"),
                                     "--operate", "--clock", "realtime", "--duration", "600", "--log-dir", str(log),
                                     f"--scope=127.0.0.1:{port}"],
                                    env=bench_env(), stdout=out, stderr=subprocess.DEVNULL)
        try:
            sock = log / "control.sock"
            end = time.monotonic() + 30
            while True:
                try:
                    st = send(sock, {"op": "status"})
                    if st["phase"] == "flight" and st["t"] > 12.0:
                        break
                except OSError:
                    pass
                if time.monotonic() > end + 30 or proc.poll() is not None:
                    raise RuntimeError("the flight did not start")
                time.sleep(0.05)
            rtt = []
            for i in range(n):
                t0 = time.perf_counter()
                a = send(sock, {"op": "set_reference", "args": {"elevation": 0.2 if i % 2 else 0.19}})
                rtt.append((time.perf_counter() - t0) * 1e3)
                if not a["ok"]:
                    raise RuntimeError(f"refused: {a}")
            import http.client
            import json
            # with --operate the page needs the scope's token, on 127.0.0.1 too: it is in the URL printed at start
            token = re.search(r"[?&]token=([^&\s]+)", said.read_text())
            headers = {"X-Heli-Scope": "operate", "Content-Type": "application/json"}
            if token:
                headers["X-Scope-Token"] = token.group(1)
            page = []
            for i in range(n):
                conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
                body = json.dumps({"op": "set_reference", "args": {"elevation": 0.2 if i % 2 else 0.19}})
                t0 = time.perf_counter()
                conn.request("POST", "/api/operate", body=body, headers=headers)
                a = json.loads(conn.getresponse().read())
                page.append((time.perf_counter() - t0) * 1e3)
                conn.close()
                if not a.get("ok"):
                    raise RuntimeError(f"refused through the scope: {a}")
            send(sock, {"op": "stop"})
            proc.wait(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        waits = []
        with open(log / "events.csv", newline="") as fh:
            for e in csv.DictReader(fh):
                m = re.search(r"asked at tick (\d+)", e["detail"])
                if e["outcome"] == "applied" and m:
                    waits.append(int(e["tick"]) - int(m.group(1)))
    return [{"what": "request -> applied (real time, embedded rig, 500 Hz)", "unit": "ticks",
             "median": statistics.median(waits), "max": max(waits), "noise": None, "n": len(waits),
             "target": "<= 2 ticks"},
            {"what": "request -> answer, the client's round trip", "unit": "ms", "median": statistics.median(rtt),
             "max": max(rtt), "noise": None, "n": len(rtt), "target": "-"},
            {"what": "scope page -> applied, the page's POST to its answer", "unit": "ms",
             "median": statistics.median(page), "max": max(page), "noise": None, "n": len(page),
             "target": "<= 50"}]


def measure(quick: bool = False) -> list[dict]:
    rows = [branch_cost(quick), idle_flight(quick)]
    rows += switch_tick(quick)
    rows += request_to_applied(quick)
    return rows


if __name__ == "__main__":
    print_table(measure("--quick" in sys.argv), COLUMNS)
