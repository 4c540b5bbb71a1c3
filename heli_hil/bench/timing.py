"""The one timing helper every benchmark uses: repeated calls, per-call percentiles in microseconds
(``heli_hil.metrics.percentiles_us``, the runtime's own, so a bench figure and a summary.json figure
are computed the same way).

Figures from these machines are noisy: a benchmark reports medians and
percentiles measured in one run, never a single absolute time, and no test
asserts on them.
"""
from __future__ import annotations

import gc
import time
from typing import Callable

import numpy as np

from heli_hil.metrics import percentiles_us  # the runtime's own: summary.json's figures are the same kind


def time_call(fn: Callable[[], object], n: int = 20000, batch: int = 10, warmup: int = 1000) -> dict[str, float]:
    """Per-call cost of ``fn()`` in microseconds: median and p99 over ``n // batch`` batches.

    Calls are timed in batches of ``batch`` so that the clock read (~0.05 us)
    does not dominate sub-microsecond calls; the collector is off meanwhile.
    """
    for _ in range(warmup):
        fn()
    rounds = max(1, n // batch)
    samples = np.empty(rounds)
    clock = time.perf_counter
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        for i in range(rounds):
            t0 = clock()
            for _ in range(batch):
                fn()
            samples[i] = (clock() - t0) / batch
    finally:
        if was_enabled:
            gc.enable()
    pct = percentiles_us(samples)
    return {"median_us": pct["p50"], "p99_us": pct["p99"], "calls": rounds * batch}


def print_table(rows: list[dict], columns: list[str], title: str = "") -> None:
    """A plain fixed-width table on stdout."""
    if title:
        print(title)
    widths = [max(len(c), *(len(_fmt(r.get(c))) for r in rows)) if rows else len(c) for c in columns]
    print("  ".join(c.ljust(w) for c, w in zip(columns, widths)))
    print("  ".join("-" * w for w in widths))
    for r in rows:
        print("  ".join(_fmt(r.get(c)).ljust(w) for c, w in zip(columns, widths)))


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
    return str(v)
