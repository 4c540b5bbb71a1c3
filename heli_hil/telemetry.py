"""Per-tick logs written as the run goes: ``telemetry.csv`` (deterministic) and ``timing.csv`` (wall clock).

A row is formatted and handed to a large userspace buffer each tick (a few
microseconds); the buffer reaches the kernel every ``FLUSH_S`` (50 ms: a few kB),
the two logs on different ticks, and not inside the tick: a row only marks the
flush due, and the loop calls ``flush_due()`` once its tick's work is done (the
command sent, the timing row written), in the time it would sleep.  So no tick's
compute carries a second's worth of rows (~100 kB, 150-250 us measured in
``heli-hil bench``'s tick_stages: the spike that made a tick late once a second),
and a killed run keeps all but its last 50 ms.  A writer whose loop never calls
``flush_due()`` still reaches the kernel: a due flush not taken by the next one
is done by the row itself.  Wall-clock figures (lateness, compute,
latency) go to their own file so that two lockstep runs give byte-identical
telemetry.
"""
from __future__ import annotations

from pathlib import Path

TELEMETRY_COLUMNS = ("t", "ref_elevation", "ref_pitch", "ref_travel", "elevation", "pitch", "travel",
                     "v_front", "v_back", "elevation_rate", "pitch_rate", "travel_rate", "sample", "rig_flags",
                     "input_elevation", "input_pitch", "input_travel")
#: ``ref_*`` are the shaped references the controller followed (``ref_pitch``: the pitch reference it
#: tracked, the travel loop's output while that flies); ``input_*`` the scenario's reference inputs
#: before shaping, what the seed paper's errors are taken against.
TIMING_COLUMNS = ("tick", "lateness_us", "compute_us", "latency_us", "rig_latency_us", "missed_total")


#: s of rows between two writes of a log to the kernel
FLUSH_S = 0.05


class CsvLog:
    def __init__(self, path: Path, columns: tuple[str, ...], fmt: str, flush_every: int, phase: int = 0) -> None:
        """``flush_every`` rows between flushes; ``phase``: rows by which this log's flushes are shifted
        (two logs of one loop flush on different ticks)."""
        self.path = path
        self._fh = open(path, "w", buffering=1 << 20, newline="")
        self._fh.write(",".join(columns) + "\n")
        self._fh.flush()
        self._fmt = fmt
        self._flush_every = max(1, flush_every)
        self._n = phase % self._flush_every
        self._due = False

    def _write(self, values: tuple) -> None:
        self._fh.write(self._fmt % values)
        self._n += 1
        if self._n % self._flush_every == 0:
            if self._due:            # the last one was never taken: nobody calls flush_due()
                self._fh.flush()
            self._due = True

    def flush_due(self) -> None:
        """Hand the buffered rows to the kernel if a flush is due (the loop calls it after each tick)."""
        if self._due:
            self._due = False
            self._fh.flush()

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            self._fh.close()


class TelemetryLog(CsvLog):
    def __init__(self, path: Path, rate_hz: float) -> None:
        fmt = "%.6f," + ",".join(["%.7g"] * 8) + ",%.6g,%.6g,%.6g,%d,%d,%.7g,%.7g,%.7g\n"
        super().__init__(path, TELEMETRY_COLUMNS, fmt, int(rate_hz * FLUSH_S))

    def row(self, *values) -> None:
        self._write(values)


class TimingLog(CsvLog):
    def __init__(self, path: Path, rate_hz: float) -> None:
        every = int(rate_hz * FLUSH_S)
        super().__init__(path, TIMING_COLUMNS, "%d,%.1f,%.1f,%.1f,%.0f,%d\n", every, phase=every // 2)

    def row(self, tick: int, late_s: float, compute_s: float, latency_s: float, rig_latency_s: float,
            missed: int) -> None:
        self._write((tick, late_s * 1e6, compute_s * 1e6, latency_s * 1e6, rig_latency_s * 1e6, missed))
