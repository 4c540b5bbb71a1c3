"""The scope ring: a preallocated single-producer ring of float64 records in shared memory.

The flying process writes one record a tick; the scope server (another process,
normal priority) reads them when it likes.  The writer never waits, never
allocates, never makes a system call and takes no lock: it packs the record into
its slot with ``struct.pack_into`` and only then advances the write index (one
aligned 8-byte store).  A reader that is slow, stopped or dead is simply
overwritten; what it took and what it found overwritten are its own counters in
the header, so the flying process can say at the end what the scope missed
(``written - (taken - lost)``) without any work per tick.

Layout (little-endian, 8-byte words; the header is one 4 KiB page)::

    word  0   magic b"HELISCP1"
    word  1   layout version (1)
    word  2   fields per record (len(FIELDS))
    word  3   capacity (records, a power of two)
    word  4   loop rate, Hz (f64)
    word  5   write index: records published                         [writer, advanced last]
    word  6   phase: 0 starting, 1 arming, 2 flight, 3 ended           [runner, never per tick]
    word  7   read index: records the reader has gone past             [reader]
    word  8   lost: records the reader found overwritten before reading [reader]
    word  9   reader heartbeat, time.monotonic() (f64)                 [reader]
    word 10   writer pid
    word 11   stop requests the reader sent (SIGINT to the writer)     [reader]
    word 12   final seq: bumped when the final text is written         [runner]
    word 13   final ack: the final seq the reader has shown            [reader]
    word 14   final text length (bytes)
    word 15   status seq (odd while the status block is being written) [writer]
    words 16..31  status block (f64), STATUS fields                    [writer, every STATUS_EVERY records]
    bytes 512..4095  final text: JSON (exit reason, faults, scope counts)
    bytes 4096..     capacity x fields x 8 bytes of records

A record is FIELDS: ``seq`` (the record's own index, so that a torn or
overwritten slot is recognised), the telemetry row exactly as telemetry.csv has
it, then the tick's lateness, compute time, latency and the loop's missed-tick
count.  On x86 (total store order) a reader that sees the write index advanced
sees the record before it; the reader also re-reads the write index after
copying and drops what may have been overwritten meanwhile, and checks ``seq``.
"""
from __future__ import annotations

import json
import os
import struct
import time
from multiprocessing import resource_tracker, shared_memory

from ..telemetry import TELEMETRY_COLUMNS

MAGIC = b"HELISCP1"
VERSION = 1
HEADER_BYTES = 4096
FINAL_OFFSET = 512
FINAL_MAX = HEADER_BYTES - FINAL_OFFSET

#: a record: its index, the telemetry row (as telemetry.csv), then the timing sink's figures
FIELDS = ("seq",) + TELEMETRY_COLUMNS + ("lateness_s", "compute_s", "latency_s", "missed_total")
N_FIELDS = len(FIELDS)
RECORD_BYTES = 8 * N_FIELDS
_TEL_N = 1 + len(TELEMETRY_COLUMNS)          # seq + the telemetry row: the first pack
_TIMING_OFFSET = 8 * _TEL_N                  # then the timing sink's four figures

(W_MAGIC, W_VERSION, W_FIELDS, W_CAPACITY, W_RATE, W_WRITE, W_PHASE, W_READ, W_LOST, W_HEARTBEAT,
 W_PID, W_STOPS, W_FINAL_SEQ, W_FINAL_ACK, W_FINAL_LEN, W_STATUS_SEQ) = range(16)
W_STATUS = 16

PHASES = ("starting", "arming", "flight", "ended")
STARTING, ARMING, FLIGHT, ENDED = range(4)

#: the loop's state and the link's quality, published every STATUS_EVERY records (and at attach/end)
STATUS = ("ticks", "missed_ticks", "overruns", "frames_rx", "frames_rejected", "tx_errors",
          "encoder_missed", "encoder_superseded", "rig_flags", "rig_fault", "clamped_ticks", "slewed_ticks",
          "foreign_frames", "commands_sent", "flight_time", "status_age")
STATUS_EVERY = 128
_STATUS_PACK = struct.Struct("<%dd" % len(STATUS)).pack_into


def capacity_for(rate_hz: float, seconds: float = 4.0) -> int:
    """A power of two holding at least ``seconds`` of records at ``rate_hz`` (at least 1024)."""
    need = max(1024, int(rate_hz * seconds))
    return 1 << (need - 1).bit_length()


class Ring:
    """The shared segment, created by the flying process (``create``) or attached by a reader."""

    def __init__(self, shm: shared_memory.SharedMemory, owner: bool) -> None:
        self.shm = shm
        self.owner = owner
        self.name = shm.name
        buf = shm.buf
        self.buf = buf
        self.q = buf[:FINAL_OFFSET].cast("Q")     # header words as unsigned 64-bit
        self.d = buf[:FINAL_OFFSET].cast("d")     # the same words as float64
        if bytes(buf[:8]) != MAGIC:
            self._release()
            raise ValueError(f"shared memory {shm.name!r} is not a heli-hil scope ring")
        self.capacity = int(self.q[W_CAPACITY])
        self.n_fields = int(self.q[W_FIELDS])
        self.record_bytes = 8 * self.n_fields
        self.rate_hz = float(self.d[W_RATE])

    @classmethod
    def create(cls, rate_hz: float, capacity: int | None = None) -> "Ring":
        capacity = capacity or capacity_for(rate_hz)
        if capacity & (capacity - 1):
            raise ValueError(f"ring capacity must be a power of two, got {capacity}")
        size = HEADER_BYTES + capacity * RECORD_BYTES
        shm = shared_memory.SharedMemory(create=True, size=size)
        buf = shm.buf
        buf[:size] = bytes(size)   # touch every page now: no page fault on the hot path later
        buf[:8] = MAGIC
        q = buf[:FINAL_OFFSET].cast("Q")
        d = buf[:FINAL_OFFSET].cast("d")
        q[W_VERSION], q[W_FIELDS], q[W_CAPACITY] = VERSION, N_FIELDS, capacity
        d[W_RATE] = float(rate_hz)
        q[W_PID] = os.getpid()
        q[W_PHASE] = STARTING
        q.release()
        d.release()
        return cls(shm, owner=True)

    @classmethod
    def attach(cls, name: str) -> "Ring":
        shm = shared_memory.SharedMemory(name=name)
        # Python 3.11 registers an attached segment with this process's resource tracker, which would
        # unlink it when the reader exits: the segment is the writer's to remove.
        try:
            resource_tracker.unregister(shm._name, "shared_memory")  # noqa: SLF001
        except Exception:
            pass
        return cls(shm, owner=False)

    # -- fields anyone may read --------------------------------------------------------------
    @property
    def written(self) -> int:
        return int(self.q[W_WRITE])

    @property
    def phase(self) -> int:
        return int(self.q[W_PHASE])

    def set_phase(self, phase: int) -> None:
        self.q[W_PHASE] = phase

    def status(self) -> dict:
        """The last status block (a consistent copy: retried while the writer is inside it)."""
        q, d = self.q, self.d
        for _ in range(100):
            s1 = q[W_STATUS_SEQ]
            vals = [d[W_STATUS + i] for i in range(len(STATUS))]
            if not s1 & 1 and q[W_STATUS_SEQ] == s1:
                return dict(zip(STATUS, vals))
        return dict(zip(STATUS, vals))

    def write_status(self, values) -> None:
        q = self.q
        q[W_STATUS_SEQ] += 1                          # odd: being written
        _STATUS_PACK(self.buf, 8 * W_STATUS, *values)
        q[W_STATUS_SEQ] += 1

    def write_final(self, obj: dict) -> None:
        raw = json.dumps(obj, default=str).encode()
        if len(raw) > FINAL_MAX:   # keep it valid JSON: the essentials only
            raw = json.dumps({"exit_reason": obj.get("exit_reason"), "truncated": True}).encode()
        self.buf[FINAL_OFFSET:FINAL_OFFSET + len(raw)] = raw
        self.q[W_FINAL_LEN] = len(raw)
        self.q[W_FINAL_SEQ] += 1

    def final(self) -> dict | None:
        if not self.q[W_FINAL_SEQ]:
            return None
        n = int(self.q[W_FINAL_LEN])
        try:
            return json.loads(bytes(self.buf[FINAL_OFFSET:FINAL_OFFSET + n]))
        except ValueError:
            return None

    def _release(self) -> None:
        for v in ("q", "d"):
            mv = getattr(self, v, None)
            if mv is not None:
                mv.release()
        self.buf = None

    def close(self) -> None:
        self._release()
        try:
            self.shm.close()
        except BufferError:  # a view still exported somewhere: the mapping goes with the process
            pass
        if self.owner:
            try:
                self.shm.unlink()
            except FileNotFoundError:
                pass


_TEE_SOURCE = """
def telemetry_row({args}):
    tel_row({args})
    pack_tel(buf, off, w, {args})

def timing_row(tick, late_s, compute_s, latency_s, rig_latency_s, missed):
    global w, off
    tim_row(tick, late_s, compute_s, latency_s, rig_latency_s, missed)
    pack_tim(buf, off + TIMING_OFFSET, late_s, compute_s, latency_s, missed)
    w += 1
    q[W_WRITE] = w                      # publish: the record is complete
    off = base + (w & mask) * rec
    if not (w & every) and status_source is not None:
        write_status(status_source())
"""


#: the file name the tees' generated code carries (tracebacks, and what tracemalloc attributes to it)
TEE_FILENAME = "<heli_hil.scope.ring tees>"


def make_tees(ring: Ring, telemetry, timing_log, status_source=None):
    """Wrap the loop's telemetry and timing sinks: each call goes to the sink, then into the ring.

    The loop calls ``telemetry.row(...)`` and then ``timing_log.row(...)`` once per flight tick;
    the first packs the record's telemetry part into the next slot, the second its timing part,
    then advances the write index.  ``status_source()`` (optional) returns the STATUS values; it
    is called every STATUS_EVERY records, off the per-tick path.

    The two functions are made with the telemetry row's own parameter names (as namedtuple
    makes its classes): called with positional arguments they build no argument tuple, and
    their state (write index, slot offset) lives in their own namespace, not in an object.
    """
    ns = {"buf": ring.buf, "q": ring.q, "base": HEADER_BYTES, "rec": ring.record_bytes,
          "mask": ring.capacity - 1, "pack_tel": struct.Struct("<%dd" % _TEL_N).pack_into,
          "pack_tim": struct.Struct("<4d").pack_into, "tel_row": telemetry.row, "tim_row": timing_log.row,
          "every": STATUS_EVERY - 1, "status_source": status_source, "write_status": ring.write_status,
          "W_WRITE": W_WRITE, "TIMING_OFFSET": _TIMING_OFFSET, "w": 0, "off": HEADER_BYTES}
    args = ", ".join(f"c{i}_{name}" for i, name in enumerate(TELEMETRY_COLUMNS))
    exec(compile(_TEE_SOURCE.format(args=args), TEE_FILENAME, "exec"), ns)   # noqa: S102 - our own template
    return _Tee(telemetry, ns["telemetry_row"]), _Tee(timing_log, ns["timing_row"])


class _Tee:
    """Looks like the sink it wraps (``row``, ``close``, ``path``, ``flush_due``); ``row`` also feeds the ring."""

    __slots__ = ("inner", "row", "path", "flush_due")

    def __init__(self, inner, row) -> None:
        self.inner = inner
        self.row = row
        self.path = getattr(inner, "path", None)
        self.flush_due = getattr(inner, "flush_due", None)

    def close(self) -> None:
        self.inner.close()


class RingReader:
    """The reader's side: ``take()`` returns the records published since the last call.

    Keeps (and publishes in the header) how far it has read and how many records it found
    overwritten before it could read them.  Records are tuples in FIELDS order.
    """

    #: records of slack kept from the writer's position: the slot being written is never copied
    MARGIN = 8

    def __init__(self, ring: Ring, start_at_oldest: bool = True) -> None:
        self.ring = ring
        self.unpack = struct.Struct("<%dd" % ring.n_fields).iter_unpack
        self.read = 0
        self.lost = 0
        self.taken = 0
        w = ring.written
        if not start_at_oldest:
            self.read = w
        ring.q[W_READ] = self.read

    def heartbeat(self) -> None:
        self.ring.d[W_HEARTBEAT] = time.monotonic()

    def take(self, max_records: int | None = None) -> list[tuple]:
        ring = self.ring
        q = ring.q
        cap = ring.capacity
        rec = ring.record_bytes
        keep = cap - self.MARGIN
        w = int(q[W_WRITE])
        r = self.read
        if w - r > keep:                        # the writer lapped us: those are gone
            self.lost += w - keep - r
            r = w - keep
        if max_records is not None and w - r > max_records:
            w = r + max_records
        out: list[tuple] = []
        if w > r:
            i0, i1 = r % cap, w % cap
            buf = ring.buf
            if i0 < i1:
                chunks = (bytes(buf[HEADER_BYTES + i0 * rec:HEADER_BYTES + i1 * rec]),)
            else:
                chunks = (bytes(buf[HEADER_BYTES + i0 * rec:HEADER_BYTES + cap * rec]),
                          bytes(buf[HEADER_BYTES:HEADER_BYTES + i1 * rec]))
            w2 = int(q[W_WRITE])                # records the writer may have overwritten while we copied
            oldest_safe = w2 - keep
            idx = r
            for chunk in chunks:
                for t in self.unpack(chunk):
                    if idx >= oldest_safe and int(t[0]) == idx:
                        out.append(t)
                    else:
                        self.lost += 1
                    idx += 1
            r = w
        self.read = r
        self.taken += len(out)
        q[W_LOST] = self.lost
        q[W_READ] = r
        return out
