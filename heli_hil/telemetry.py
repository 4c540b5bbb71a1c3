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

Beside a long lockstep flight (``heli_hil.log_beside``) a row is not formatted in
the loop at all: its values are packed as float64 into a preallocated block
(``binary=True``), the block goes to a hidden ``.<log>.rows`` file at each flush,
and a child process on the other CPU formats the CSV rows from it with the same
format (``format_rows``): the same bytes, ~3 us a tick off the flight's CPU.  A
value a ``%d`` column takes is an integer below 2**53 (a sample counter, flags, a
tick), exact as a float64, and ``%d`` of it gives the same digits.
"""
from __future__ import annotations

import struct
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

TELEMETRY_FORMAT = "%.6f," + ",".join(["%.7g"] * 8) + ",%.6g,%.6g,%.6g,%d,%d,%.7g,%.7g,%.7g\n"
TIMING_FORMAT = "%d,%.1f,%.1f,%.1f,%.0f,%d\n"


def rows_path(csv_path: Path) -> Path:
    """Where a log written ``binary`` keeps its packed rows until they are formatted: ``.<name>.rows``."""
    csv_path = Path(csv_path)
    return csv_path.with_name(f".{csv_path.name}.rows")


def format_rows(fmt: str, n_columns: int, data) -> list[str]:
    """The CSV lines (each with its newline) of the whole float64 records in ``data``."""
    return [fmt % r for r in struct.iter_unpack("<%dd" % n_columns, data)]


class CsvLog:
    def __init__(self, path: Path, columns: tuple[str, ...], fmt: str, flush_every: int, phase: int = 0,
                 binary: bool = False) -> None:
        """``flush_every`` rows between flushes; ``phase``: rows by which this log's flushes are shifted
        (two logs of one loop flush on different ticks); ``binary``: rows packed for a formatter beside the
        flight (``rows_path``), the CSV holding its header only until it has formatted them."""
        self.path = path
        self.columns = columns
        self.fmt = fmt
        for old in (Path(path), rows_path(path)):   # new files, not the old ones truncated: a writer of an
            old.unlink(missing_ok=True)             # earlier flight here may still hold those open
        self._fh = open(path, "w", buffering=1 << 20, newline="")
        self._fh.write(",".join(columns) + "\n")
        self._fh.flush()
        self._flush_every = max(1, flush_every)
        self._n = phase % self._flush_every
        self._due = False
        self.binary = binary
        if binary:
            self._fh.close()
            self._fh = open(rows_path(path), "wb", buffering=0)
            self._rec = 8 * len(columns)
            # two flushes' worth: a due flush the loop has not taken yet, and the rows after it
            self._buf = bytearray(2 * self._rec * self._flush_every)
            self._off = 0
            self._pack = struct.Struct("<%dd" % len(columns)).pack_into
            self._write = self._write_packed

    def _write(self, values: tuple) -> None:
        self._fh.write(self.fmt % values)
        self._n += 1
        if self._n % self._flush_every == 0:
            if self._due:            # the last one was never taken: nobody calls flush_due()
                self._fh.flush()
            self._due = True

    def _write_packed(self, values: tuple) -> None:
        if self._off == len(self._buf):   # both flushes' worth in: nobody calls flush_due()
            self._flush_packed()
        self._pack(self._buf, self._off, *values)
        self._off += self._rec
        self._n += 1
        if self._n % self._flush_every == 0:
            self._due = True

    def _flush_packed(self) -> None:
        done, end = 0, self._off
        try:
            while done < end:     # a regular file takes it whole; a short write is finished, not lost
                done += self._fh.write(memoryview(self._buf)[done:end])
        finally:                  # what went out stays out (ENOSPC after a short write: no row twice)
            if done:
                self._buf[:end - done] = self._buf[done:end]
                self._off = end - done

    def flush_due(self) -> None:
        """Hand the buffered rows to the kernel if a flush is due (the loop calls it after each tick)."""
        if self._due:
            self._due = False
            if self.binary:
                self._flush_packed()
            else:
                self._fh.flush()

    def close(self) -> None:
        if not self._fh.closed:
            if self.binary:
                try:
                    self._flush_packed()
                finally:
                    self._fh.close()
                return
            self._fh.flush()
            self._fh.close()

    def format_now(self) -> None:
        """A closed ``binary`` log's CSV finished here from its rows file (no writer beside the flight did
        it all): after the whole lines already there, read and written a block at a time; the rows file
        then removed.  A record cut short (a write interrupted) is no row."""
        rows = rows_path(self.path)
        rec = 8 * len(self.columns)
        header = (",".join(self.columns) + "\n").encode()
        with open(self.path, "a+b") as fh, open(rows, "rb") as src:   # a+: every write at the end
            fh.seek(0)
            if fh.read(len(header)) != header:
                done, end = 0, 0
            else:
                fh.seek(0)
                lines, end, pos = 0, 0, 0
                while chunk := fh.read(1 << 20):
                    lines += chunk.count(b"\n")
                    if (i := chunk.rfind(b"\n")) >= 0:
                        end = pos + i + 1
                    pos += len(chunk)
                done = lines - 1
            fh.truncate(end)
            if end == 0:
                fh.write(header)
            src.seek(done * rec)
            while block := src.read(rec * 4096):
                block = block[:len(block) - len(block) % rec]
                fh.write("".join(format_rows(self.fmt, len(self.columns), block)).encode())
        rows.unlink()


class TelemetryLog(CsvLog):
    def __init__(self, path: Path, rate_hz: float, binary: bool = False) -> None:
        super().__init__(path, TELEMETRY_COLUMNS, TELEMETRY_FORMAT, int(rate_hz * FLUSH_S), binary=binary)

    def row(self, *values) -> None:
        self._write(values)


class TimingLog(CsvLog):
    def __init__(self, path: Path, rate_hz: float, binary: bool = False) -> None:
        every = int(rate_hz * FLUSH_S)
        super().__init__(path, TIMING_COLUMNS, TIMING_FORMAT, every, phase=every // 2, binary=binary)

    def row(self, tick: int, late_s: float, compute_s: float, latency_s: float, rig_latency_s: float,
            missed: int) -> None:
        self._write((tick, late_s * 1e6, compute_s * 1e6, latency_s * 1e6, rig_latency_s * 1e6, missed))
