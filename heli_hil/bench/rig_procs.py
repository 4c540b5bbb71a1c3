"""The processes a real-time benchmark flies against: heli-rig on a pty (and the relay in front of it),
their placement on the CPUs, the environment they run in.  Shared by ``bench.loop`` (the real-time
section) and ``bench.stages`` (the per-stage breakdown), which import it and not each other.
"""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
CONFIGS = REPO / "configs"


def bench_env() -> dict:
    """The environment of a benchmark's child process: no CAN_* settings, one BLAS thread, unbuffered."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env["OPENBLAS_NUM_THREADS"] = "1"
    env["PYTHONUNBUFFERED"] = "1"
    return env


def rig_file(tmp: Path, sample_hz: float) -> Path:
    """The quanser rig file sampling at ``sample_hz``, written in ``tmp``."""
    src = (CONFIGS / "rigs" / "quanser.toml").read_text()
    p = tmp / f"rig-{int(sample_hz)}.toml"
    p.write_text(src + f"\n[firmware]\nsample_rate_hz = {sample_hz}\n")
    return p


def start_rig(tmp: Path, rate: float, relay: bool = False, rig_log: bool = False, cpu: int | None = None,
              cpu_latency: bool = True):
    """heli-rig on a pty (sampling at max(1 kHz, rate)) and, with ``relay``, the relay in front of it;
    ``cpu``: both pinned to that CPU (heli-rig --cpu; the relay by its affinity); ``cpu_latency``
    False: the rig holds no CPU wake-up latency bound (heli-rig --cpu-latency-us off).

    Returns (port for the host, list of processes to stop)."""
    rig_cfg = rig_file(tmp, max(1000.0, rate))
    cmd = [sys.executable, "-m", "firmware_sim", "--config", str(rig_cfg), "--bus", "serial:pty",
           "--scenario", str(CONFIGS / "adrc.toml")]
    if rig_log:
        cmd += ["--log-dir", str(tmp / f"rig-log-{time.monotonic_ns()}")]
    if cpu is not None:
        cmd += ["--cpu", str(cpu)]
    if not cpu_latency:
        cmd += ["--cpu-latency-us", "off"]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=bench_env(), text=True)]
    port = _wait_port(procs[0])
    if port is not None and relay:
        procs.append(subprocess.Popen([sys.executable, "-m", "heli_hil.bench.relay", "--rig", port],
                                      stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=bench_env(), text=True,
                                      preexec_fn=None if cpu is None else (lambda: os.sched_setaffinity(0, {cpu}))))
        port = _wait_port(procs[1])
    return port, procs


def _wait_port(p) -> str | None:
    port = None
    for line in p.stdout:
        if "serial port" in line:
            port = line.split()[-1]
        if "ready" in line:
            break
    return port


def stop_all(procs) -> None:
    for p in reversed(procs):
        p.terminate()
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()


def placement() -> tuple[int | None, int | None]:
    """(host CPU, rig CPU) for a pinned case: the last two CPUs this process may use; (None, None) on one."""
    from drivers.realtime import available_cpus
    cpus = available_cpus()
    return (cpus[-1], cpus[-2]) if len(cpus) >= 2 else (None, None)
