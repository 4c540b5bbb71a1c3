"""A relay between two ptys: host <-> relay <-> heli-rig, one more process in the path, losing what it is told.

    python -m heli_hil.bench.relay --rig /dev/pts/N [--loss P | --loss-to-host P --loss-to-rig P]
                                   [--garbage HZ] [--hold-to-host S,D] [--seed S] [--log-dir DIR]

It opens the rig's end (the slave ``heli-rig --bus serial:pty`` printed), makes a
pty of its own for the host, prints ``relay: serial port /dev/pts/M`` and
``relay: ready``, and forwards frames both ways in the project's serial framing
(drivers.serial_framing): each frame is decoded, then dropped with the given
probability (a seeded random stream: the same seed, the same decisions frame by
frame) or re-encoded and written whole.  ``--garbage HZ`` writes that many chunks
of random bytes a second each way, each a complete 0x00-delimited chunk between
two frames that the framing is certain to reject (checked before it goes out), so
that it corrupts no frame and every chunk is one rejected frame at the receiver.
``--hold-to-host S,D`` holds every frame to the host D seconds before it goes, for the first S
seconds after the host's first frame (a host or link held off the CPU, then prompt again: what
skews a rate measured from the arrivals).

Nothing goes to the host before the host's first frame (a backlog is not what is
measured), and no garbage goes either way once the host has sent its safe stop's
disarm (``Enable`` disarm): from then on the host may stop reading at any moment,
and garbage it never read would make the counts disagree for no fault of theirs.

The relay's own log is the independent count the fault suite checks the host's
and the rig's counters against: ``relay_log.csv`` has one row a frame or chunk
(``t`` on time.monotonic, ``dir`` to_host|to_rig, frame id and name,
``verdict`` forwarded|dropped|before_host|overflow|garbage, ``key``: the Encoders
sample or MotorCommand seq, or the chunk's length), and on exit (SIGTERM/SIGINT,
or a side hanging up) ``relay_summary.json`` the totals.  Exit 0 on a signal,
1 when a side hung up.

Used by tests/test_fault_suite.py and, as the extra hop of issue 12, by benchmarks.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import select
import signal
import sys
import termios
import time
import tty
from collections import Counter, deque
from pathlib import Path

from drivers import protocol as P
from drivers.serial_framing import FrameDecoder, encode_frame
from drivers.transport import PtyPort

GARBAGE_MAX = 48
#: s a write may wait for room before the frame is counted as overflow (the receiver is not reading)
WRITE_TIMEOUT_S = 0.05


class _Stop:
    def __init__(self) -> None:
        self.sig = None

    def __call__(self, signum, _frame) -> None:
        self.sig = signum


def garbage_chunk(rng: random.Random) -> bytes:
    """Random non-zero bytes and a delimiter that the framing rejects as exactly one frame."""
    while True:
        body = bytes(rng.randrange(1, 256) for _ in range(rng.randrange(1, GARBAGE_MAX + 1)))
        chunk = body + b"\x00"
        dec = FrameDecoder()
        if not dec.feed(chunk) and dec.stats.rejected_frames == 1:
            return chunk


def _write_all(fd: int, data: bytes, timeout: float) -> bool:
    """All of ``data`` to ``fd`` (non-blocking), waiting up to ``timeout`` for room; False if it did not fit."""
    view = memoryview(data)
    deadline = None
    while view:
        try:
            n = os.write(fd, view)
        except BlockingIOError:
            n = 0
        view = view[n:]
        if view:
            if deadline is None:
                deadline = time.monotonic() + timeout
            left = deadline - time.monotonic()
            if left <= 0 or not select.select((), (fd,), (), left)[1]:
                if len(view) != len(data):
                    # half a frame went out: finish it with a delimiter so the rest of the stream stays framed
                    try:
                        os.write(fd, b"\x00")
                    except OSError:
                        pass
                return False
    return True


def _key(fid: int, payload: bytes) -> str:
    if fid == P.ENCODERS:
        return str(P.decode_encoders(payload)[3])
    if fid == P.MOTOR_COMMAND:
        return str(P.decode_motor_command(payload)[2])
    if fid == P.ENABLE:
        return f"cmd{P.decode_enable(payload)[0]}"
    return ""


def run(rig_path: str, loss_to_host: float, loss_to_rig: float, garbage_hz: float, seed: int,
        log_dir: Path | None, out=sys.stdout, hold_to_host: tuple[float, float] = (0.0, 0.0)) -> int:
    rig_fd = os.open(rig_path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(rig_fd, termios.TCSANOW)
    termios.tcflush(rig_fd, termios.TCIFLUSH)       # what the rig sent before the relay was there
    host = PtyPort(write_timeout=WRITE_TIMEOUT_S)
    host_fd = host.fileno()
    rng_loss = random.Random(seed)                   # one stream per purpose: the loss decisions do not
    rng_garbage = random.Random(seed + 1)            # depend on how much garbage went out
    counts: dict[str, Counter] = {"to_host": Counter(), "to_rig": Counter()}
    by_frame: dict[str, Counter] = {"to_host": Counter(), "to_rig": Counter()}
    log = None
    if log_dir is not None:
        log_dir.mkdir(parents=True, exist_ok=True)
        log = open(log_dir / "relay_log.csv", "w", buffering=1 << 16)
        log.write("t,dir,frame_id,frame,verdict,key\n")
    dec = {"to_host": FrameDecoder(), "to_rig": FrameDecoder()}
    target = {"to_host": host_fd, "to_rig": rig_fd}
    loss = {"to_host": loss_to_host, "to_rig": loss_to_rig}
    stop = _Stop()
    old = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    host_seen = False
    host_t0 = 0.0
    hold_s, hold_d = hold_to_host
    held: deque = deque()       # (when it goes, frame id, payload): frames to the host, held
    garbage_on = garbage_hz > 0
    next_garbage = {"to_host": 0.0, "to_rig": 0.0}
    poll = select.poll()
    poll.register(rig_fd, select.POLLIN)
    poll.register(host_fd, select.POLLIN)
    src = {rig_fd: "to_host", host_fd: "to_rig"}
    code, reason = 0, "signal"
    mono = time.monotonic

    def row(t, d, fid, verdict, key):
        counts[d][verdict] += 1
        if fid is not None:
            by_frame[d][f"{P.FRAME_NAMES.get(fid, hex(fid))}:{verdict}"] += 1
        if log is not None:
            log.write(f"{t:.6f},{d},{'' if fid is None else fid},"
                      f"{'' if fid is None else P.FRAME_NAMES.get(fid, 'unknown')},{verdict},{key}\n")

    print(f"relay: serial port {host.slave_path}", file=out, flush=True)
    print("relay: ready", file=out, flush=True)
    try:
        while stop.sig is None:
            now = mono()
            wait_ms = 10.0
            if garbage_on and host_seen:
                wait_ms = max(0.0, min(wait_ms, (min(next_garbage.values()) - now) * 1e3))
            if held:
                wait_ms = max(0.0, min(wait_ms, (held[0][0] - now) * 1e3))
            for fd, ev in poll.poll(wait_ms):
                d = src[fd]
                if ev & (select.POLLHUP | select.POLLERR | select.POLLNVAL) and not ev & select.POLLIN:
                    raise EOFError(f"{'the rig' if d == 'to_host' else 'the host'} side hung up")
                try:
                    data = os.read(fd, 65536)
                except BlockingIOError:
                    continue
                except OSError as exc:   # EIO: the other end is gone
                    raise EOFError(f"{'the rig' if d == 'to_host' else 'the host'} side: {exc}") from None
                if not data:
                    if ev & (select.POLLHUP | select.POLLERR):
                        # a pty slave whose master closed polls POLLIN|POLLHUP and reads b"" for ever:
                        # gone, not empty (else the relay spins at 100 % of a core, orphaned)
                        raise EOFError(f"{'the rig' if d == 'to_host' else 'the host'} side hung up")
                    continue
                t = mono()
                for fid, payload in dec[d].feed(data):
                    if d == "to_rig":
                        if not host_seen:
                            host_seen = True
                            host_t0 = t
                            next_garbage = {k: t + rng_garbage.expovariate(garbage_hz) if garbage_on else 0.0
                                            for k in next_garbage}
                        if fid == P.ENABLE and P.decode_enable(payload)[0] == P.CMD_DISARM:
                            garbage_on = False    # the host's safe stop: it may stop reading at any moment
                    elif not host_seen:
                        row(t, d, fid, "before_host", _key(fid, payload))
                        continue
                    if rng_loss.random() < loss[d]:
                        row(t, d, fid, "dropped", _key(fid, payload))
                        continue
                    if d == "to_host" and (held or t - host_t0 < hold_s):
                        held.append((t + hold_d if t - host_t0 < hold_s else t, fid, payload))
                        continue
                    ok = _write_all(target[d], encode_frame(fid, payload), WRITE_TIMEOUT_S)
                    row(t, d, fid, "forwarded" if ok else "overflow", _key(fid, payload))
            now = mono()
            while held and held[0][0] <= now:   # the held frames whose time has come, in order
                _, fid, payload = held.popleft()
                ok = _write_all(host_fd, encode_frame(fid, payload), WRITE_TIMEOUT_S)
                row(now, "to_host", fid, "forwarded" if ok else "overflow", _key(fid, payload))
            if garbage_on and host_seen:
                now = mono()
                for d, t_next in next_garbage.items():
                    if now >= t_next:
                        chunk = garbage_chunk(rng_garbage)
                        if _write_all(target[d], chunk, WRITE_TIMEOUT_S):
                            row(now, d, None, "garbage", len(chunk))
                        else:
                            row(now, d, None, "garbage_overflow", len(chunk))
                        next_garbage[d] = now + rng_garbage.expovariate(garbage_hz)
    except EOFError as exc:
        code, reason = 1, str(exc)
        print(f"relay: {exc}", file=sys.stderr, flush=True)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if log is not None:
            log.close()
            summary = {"reason": reason, "seed": seed, "loss_to_host": loss_to_host, "loss_to_rig": loss_to_rig,
                       "garbage_hz": garbage_hz, "counts": {d: dict(c) for d, c in counts.items()},
                       "frames": {d: dict(c) for d, c in by_frame.items()},
                       "rejected_in": {d: dec[d].stats.rejected_frames for d in dec}}
            (log_dir / "relay_summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
        os.close(rig_fd)
        host.close()
    return code


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m heli_hil.bench.relay", description=__doc__.splitlines()[0])
    ap.add_argument("--rig", required=True, help="the rig's pty (the path heli-rig --bus serial:pty printed)")
    ap.add_argument("--loss", type=float, default=0.0, help="probability each frame is dropped, both ways")
    ap.add_argument("--loss-to-host", type=float, help="rig -> host only (default --loss)")
    ap.add_argument("--loss-to-rig", type=float, help="host -> rig only (default --loss)")
    ap.add_argument("--garbage", type=float, default=0.0, metavar="HZ", help="garbage chunks a second, each way")
    ap.add_argument("--hold-to-host", metavar="S,D", default="0,0",
                    help="for the first S seconds after the host's first frame, hold each frame to it D seconds")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--log-dir", type=Path)
    a = ap.parse_args(argv)
    try:
        hold_s, hold_d = (float(v) for v in a.hold_to_host.split(","))
    except ValueError:
        ap.error(f"--hold-to-host: {a.hold_to_host!r} is not S,D (two numbers of seconds)")
    if not (hold_s >= 0.0 and hold_d >= 0.0):
        ap.error(f"--hold-to-host: {a.hold_to_host!r}: both must be >= 0")
    lh = a.loss if a.loss_to_host is None else a.loss_to_host
    lr = a.loss if a.loss_to_rig is None else a.loss_to_rig
    for name, v in (("loss to host", lh), ("loss to rig", lr)):
        if not 0.0 <= v < 1.0:
            ap.error(f"{name}: {v} is not a probability below 1")
    return run(a.rig, lh, lr, a.garbage, a.seed, a.log_dir, hold_to_host=(hold_s, hold_d))


if __name__ == "__main__":
    sys.exit(main())
