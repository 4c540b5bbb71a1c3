"""The control channel of a running flight: ``<log-dir>/control.sock``, one thread, one answer a request.

The thread accepts any number of clients (``selectors``), reads newline-delimited JSON requests,
checks and prepares each (heli_hil.operate.requests: a design, a set-point's limits) and offers the
change to the loop in its slot (heli_hil.handover).  It then waits, polling, for the loop to say at
which tick it applied it, and answers one line.  Requests are served one at a time, the clients in
turn (one request of each a round), at most MAX_REQUESTS_PER_S over all; a client whose socket cannot
take its answer (it does not read them) is dropped, never waited for.

The loop never waits for the channel.  While the channel handles a request it holds the
interpreter's lock for at most ``PREPARE_SWITCH_S`` at a time (``sys.setswitchinterval``), so a
design in Python delays a tick by a fraction of a period, not CPython's 5 ms default.  Idle, the
thread sleeps in ``select``.

Every request and its outcome goes to ``events.csv`` (``t, tick, request, outcome, detail``), written
by this thread, never by the loop.
"""
from __future__ import annotations

import csv
import json
import os
import selectors
import socket
import stat
import sys
import threading
import time
from pathlib import Path

from ..handover import AXES, ChangeSlot
from ..schema import ConfigError
from .config import SOCKET_NAME
from .requests import MAX_LINE, Preparer, Refused, describe, parse
from .unix_socket import short_unix_path

#: s: how long ``finish`` waits for the channel's thread to end
JOIN_TIMEOUT_S = 3.0
#: s: the interpreter's switch interval while a change is prepared (the loop's tick waits at most this
#: long for the lock a design in the channel's thread holds)
PREPARE_SWITCH_S = 1e-4
#: s: how often the channel looks whether the loop has taken a change
POLL_S = 2e-4
EVENT_FIELDS = ("t", "tick", "request", "outcome", "detail")
#: requests a second the channel answers at most, over all its clients (PACE_BURST of them at once): each
#: holds the interpreter's lock for tens of us, and a client sending faster (a script in a tight loop, or
#: one that never reads) waits in the kernel's buffers rather than taking the loop's periods (seen before:
#: 100 of 500 periods lost to one client's stream of status requests in a real-time flight)
MAX_REQUESTS_PER_S = 500.0
PACE_BURST = 20
#: s: the channel's pause after an accept that failed (out of descriptors: the socket stays readable)
ACCEPT_BACKOFF_S = 0.05
#: what _take_line gives for a line longer than MAX_LINE (answered with one refusal)
_TOO_LONG = object()


class _Pace:
    """At most ``rate`` a second on average, ``burst`` of them back to back: ``wait`` sleeps (the
    interpreter's lock free) until the next may go."""

    def __init__(self, rate: float, burst: int) -> None:
        self.period = 1.0 / rate
        self.burst = burst
        self.next = 0.0

    def wait(self) -> None:
        now = time.monotonic()
        if self.next > now:
            time.sleep(self.next - now)
            now = self.next
        self.next = max(self.next, now - (self.burst - 1) * self.period) + self.period


def _take_line(conn, buf: bytearray, skipping: set):
    """The next request in a client's buffer: its line (bytes, without the newline), _TOO_LONG (a line
    past MAX_LINE, whose rest up to its newline is then dropped as it comes), or None (no whole line)."""
    while True:
        nl = buf.find(b"\n")
        if conn in skipping:   # the rest of a line already refused: dropped, never read as a request
            if nl < 0:
                buf.clear()
                return None
            del buf[:nl + 1]
            skipping.discard(conn)
            continue
        if nl < 0 and len(buf) <= MAX_LINE:
            return None
        if nl < 0 or nl > MAX_LINE:
            if nl < 0:
                buf.clear()
                skipping.add(conn)
            else:
                del buf[:nl + 1]
            return _TOO_LONG
        line = bytes(buf[:nl])
        del buf[:nl + 1]
        if line.strip():
            return line


def _claim(path: Path) -> None:
    """Make room for our socket: nothing there, or a socket of ours nobody listens on (a flight of ours
    that ended without removing it).  Anything else is refused: another flight flying here, or a file
    that is not ours, is never unlinked."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    if not stat.S_ISSOCK(st.st_mode) or st.st_uid != os.geteuid():
        raise ConfigError(f"{path}: exists and is not a control socket of this user's: not removed (move it, "
                          f"or fly with another --log-dir)")
    name, fd = short_unix_path(path)
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        probe.connect(name)
    except (ConnectionRefusedError, FileNotFoundError):
        os.unlink(path)   # ours, and dead
        return
    finally:
        probe.close()
        if fd is not None:
            os.close(fd)
    raise ConfigError(f"{path}: another flight is listening on it (one flight a log directory)")


class ControlChannel:
    """The channel of one flight.  ``start`` binds the socket (before the flight: exit 2 if it cannot);
    ``attach`` gives it the loop; ``finish`` stops it and says what it did (summary.json ``operate``)."""

    def __init__(self, cfg, stop) -> None:
        self.cfg = cfg
        self.stop = stop
        self.path = Path(cfg.log_dir) / SOCKET_NAME
        self.slot = ChangeSlot()
        self.prep = Preparer(cfg)
        self.prep.warm()
        self.loop = None
        self.follows = {ax: "scenario" for ax in AXES}   # what each axis follows, as last applied
        self.counts = {"requests": 0, "applied": 0, "refused": 0, "answered": 0, "clients_dropped": 0}
        self.applied: list[dict] = []
        self._sock: socket.socket | None = None
        self._sel = selectors.DefaultSelector()
        self._wake_r, self._wake_w = socket.socketpair()
        self._thread: threading.Thread | None = None
        self._events = None
        self._events_path: Path | None = None
        self._events_csv = None
        self._closing = False
        self._ours: tuple[int, int] | None = None   # (device, inode) of the socket we bound: the one we remove

    # -- life ------------------------------------------------------------------------------
    def start(self) -> "ControlChannel":
        _claim(self.path)
        # Bound and listening under a name of its own first, then linked into place: the socket's name
        # appears only once it listens (a client that sees the file never finds it refusing: seen, a
        # connect between bind and listen on a loaded machine), and the link never replaces a file
        # another flight put there since _claim.
        staging = self.path.with_name(f".{self.path.name}.{os.getpid()}")
        name, fd = short_unix_path(staging)
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        old = os.umask(0o177)   # born 0600: no instant at which another user could connect
        try:
            sock.bind(name)
            os.chmod(staging, 0o600)
            sock.listen(8)
            st = os.lstat(staging)
            self._ours = (st.st_dev, st.st_ino)
            os.link(staging, self.path)
        except OSError as exc:
            sock.close()
            raise ConfigError(f"{self.path}: cannot listen: {exc.strerror or exc}") from None
        finally:
            os.umask(old)
            if fd is not None:
                os.close(fd)
            try:
                os.unlink(staging)
            except OSError:
                pass
        sock.setblocking(False)
        self._sock = sock
        # Under a name of its own until the flight is built (attach): the log directory's earlier run is
        # cleared only once the bus is open (heli_hil.run_files), and a bus that cannot be opened leaves
        # that run as it was, its events.csv too.
        self._events_path = self.path.parent / f".events.csv.{os.getpid()}"
        self._events = open(self._events_path, "w", newline="", encoding="utf-8")
        self._events_csv = csv.writer(self._events)
        self._events_csv.writerow(EVENT_FIELDS)
        self._events.flush()
        self._sel.register(sock, selectors.EVENT_READ, None)
        self._sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._thread = threading.Thread(target=self._serve, name="heli-hil control channel", daemon=True)
        self._thread.start()
        return self

    def attach(self, loop) -> None:
        """The flight this channel operates, built: its requests' log becomes the run's events.csv."""
        final = self.path.parent / "events.csv"
        os.replace(self._events_path, final)
        self._events_path = final
        self.loop = loop

    def finish(self) -> dict:
        self._closing = True
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass
        if self._thread is not None:
            self._thread.join(timeout=JOIN_TIMEOUT_S)
        for s in list(self._sel.get_map().values()):
            try:
                s.fileobj.close()
            except OSError:
                pass
        self._sel.close()
        self._wake_w.close()
        try:
            st = os.lstat(self.path)
            if self._ours == (st.st_dev, st.st_ino):   # ours, not one put there since
                os.unlink(self.path)
        except OSError:
            pass
        if self._events is not None:
            self._events.close()
            if self.loop is None:   # no flight was built: what was asked before is not a run's log
                try:
                    os.unlink(self._events_path)
                except OSError:
                    pass
        return {"enabled": True, "socket": str(self.path), **self.counts,
                "controller": self.prep.label, "follows": dict(self.follows), "changes": self.applied}

    # -- the thread ------------------------------------------------------------------------
    def _serve(self) -> None:
        """Clients served in turn, one request of each a round, paced to MAX_REQUESTS_PER_S over all: a
        client's lines wait in its buffer (and it is not read again) until they are answered, so a flood
        neither grows memory nor starves the others, a ``stop`` among them included."""
        bufs: dict[socket.socket, bytearray] = {}
        skipping: set[socket.socket] = set()   # clients whose too-long line is dropped up to its newline
        queued: list[socket.socket] = []      # clients with lines read and not yet answered, not read meanwhile
        pace = _Pace(MAX_REQUESTS_PER_S, PACE_BURST)
        while not self._closing:
            for key, _ in self._sel.select(timeout=0.0 if queued else 0.5):
                if key.data == "wake":
                    return
                if key.fileobj is self._sock:
                    try:
                        conn, _ = self._sock.accept()
                    except OSError:   # (EMFILE: the socket stays readable; no spinning on it meanwhile)
                        time.sleep(ACCEPT_BACKOFF_S)
                        continue
                    conn.setblocking(False)
                    bufs[conn] = bytearray()
                    self._sel.register(conn, selectors.EVENT_READ, "client")
                    continue
                conn = key.fileobj
                try:
                    data = conn.recv(65536)
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError:
                    data = b""
                if not data:   # gone (mid-line or not): what it had not finished is dropped
                    self._drop(conn, bufs, skipping, queued)
                    continue
                bufs[conn] += data
                self._sel.unregister(conn)
                queued.append(conn)
            for conn in list(queued):   # one request of each, in turn
                if self._closing:   # (finish() is waiting to close what this thread uses)
                    return
                item = _take_line(conn, bufs[conn], skipping)
                if item is None:        # all answered: read it again
                    queued.remove(conn)
                    self._sel.register(conn, selectors.EVENT_READ, "client")
                    continue
                pace.wait()
                answer = (self._refuse("(too long)", f"a request line is at most {MAX_LINE} bytes")
                          if item is _TOO_LONG else self._answer(item))
                sent = self._reply(conn, answer)
                if sent is not True:
                    self._drop(conn, bufs, skipping, queued, full=sent == "full")

    def _drop(self, conn, bufs: dict, skipping: set, queued: list, full: bool = False) -> None:
        """A client closed, gone, or (``full``) not reading its answers: forgotten, with what it had not had
        answered; of a client dropped for not reading, that is one row in events.csv, and a ``stop`` among
        its unread requests is still taken (a safe stop asked for is never lost)."""
        if full:
            self.counts["clients_dropped"] += 1
            left = 0
            stop = False
            while (item := _take_line(conn, bufs.get(conn, bytearray()), skipping)) is not None:
                left += 1
                if item is not _TOO_LONG and not stop:
                    try:
                        stop = parse(item)[0] == "stop"
                    except Refused:
                        pass
            t, tick = self._now()
            self._event(t, tick, "(client dropped)", "refused", f"its socket took no more answers: {left} "
                                                                f"request(s) after it not handled"
                                                                + ("; a stop among them taken" if stop else ""))
            if stop:
                self._answer(b'{"op": "stop"}')
        if conn in queued:
            queued.remove(conn)
        else:
            try:
                self._sel.unregister(conn)
            except (KeyError, ValueError):
                pass
        conn.close()
        bufs.pop(conn, None)
        skipping.discard(conn)

    def _reply(self, conn: socket.socket, answer: dict) -> bool | str:
        """The answer, without waiting: True sent, "full" when the client cannot take it whole now (its
        socket's buffer full of answers it has not read), "gone" when it has gone; either way it is then
        dropped, its answers in events.csv.  (Waiting for a client that does not read held every other client, a ``stop`` too.)"""
        data = (json.dumps(answer, separators=(",", ":")) + "\n").encode()
        try:
            return True if conn.send(data) == len(data) else "full"
        except BlockingIOError:
            return "full"
        except OSError:   # BrokenPipeError, ConnectionResetError: it has gone
            return "gone"

    # -- one request -----------------------------------------------------------------------
    def _now(self) -> tuple[float, int]:
        loop = self.loop
        if loop is None:
            return 0.0, 0
        return loop.fault_time(), loop.ticks

    def _event(self, t: float, tick: int, request: str, outcome: str, detail: str) -> None:
        self._events_csv.writerow((f"{t:.6f}", tick, request, outcome, detail))
        self._events.flush()

    def _refuse(self, request: str, why: str) -> dict:
        t, tick = self._now()
        self.counts["requests"] += 1
        self.counts["refused"] += 1
        self._event(t, tick, request, "refused", why)
        return {"ok": False, "outcome": "refused", "t": t, "tick": tick, "detail": why}

    def _answer(self, line: bytes) -> dict:
        """One answer whatever the line: a request that trips over something no check foresaw is refused
        with what it was, and the channel serves on (it must never fall silent while the flight flies).
        Every request is handled at the PREPARE_SWITCH_S switch interval: the loop waits at most that
        for the interpreter's lock, whatever the request."""
        old = sys.getswitchinterval()
        sys.setswitchinterval(PREPARE_SWITCH_S)
        try:
            return self._handle(line)
        except Exception as exc:   # noqa: BLE001 - the channel's boundary
            return self._refuse("(request)", f"not handled: {type(exc).__name__}: {exc}"[:300])
        finally:
            sys.setswitchinterval(old)

    def _handle(self, line: bytes) -> dict:
        try:
            op, args = parse(line)
        except Refused as exc:
            return self._refuse("(malformed)", str(exc))
        text = describe(op, args)
        loop = self.loop
        if op == "status":
            self.counts["requests"] += 1
            self.counts["answered"] += 1
            t, tick = self._now()
            self._event(t, tick, text, "answered", "")
            return self._status()
        if op == "stop":   # in any phase, as SIGINT: while arming too
            self.stop.signame = "heli-hil ctl stop"
            t, tick = self._now()
            self.counts["requests"] += 1
            self.counts["applied"] += 1
            self._event(t, tick, text, "applied", "safe stop requested")
            self.applied.append({"t": t, "tick": tick, "request": text})
            return {"ok": True, "outcome": "applied", "t": t, "tick": tick, "detail": "safe stop requested"}
        if loop is None or loop.phase != "flight":
            phase = "arming" if loop is None else loop.phase
            return self._refuse(text, f"the flight is {phase}: changes are taken while it flies")
        try:
            after = None
            if op == "set_reference":
                change = self.prep.reference(args)
                detail = ", ".join(f"{ax} held at {v:.6g} rad" for ax, v in change.values.items())
            elif op == "resume":
                change = self.prep.resume(args)
                detail = ", ".join(f"{ax} follows the scenario" for ax in change.values)
            elif op == "set_gain":
                change, table = self.prep.gains(args)
                after = ("gains", table)
                detail = f"{self.prep.label}: " + ", ".join(f"{k}={v}" for k, v in args.items())
            else:
                change, table, est, label = self.prep.switch(args)
                after = ("switch", table, est, label)
                detail = f"{label} ({table['name']}) designed for {self.cfg.rig.params.name} at {self.cfg.rate_hz:g} Hz"
        except Refused as exc:
            return self._refuse(text, str(exc))
        asked = loop.ticks
        if not self.slot.offer(change):   # cannot happen: one request at a time, each waits for its take
            return self._refuse(text, "the loop has not taken the last change yet")
        # Until the loop has taken it, or can no longer: it flies (phase "flight") only inside fly(), so a
        # change still in the slot once the phase has moved on was never taken and never will be.  No
        # time limit: a change withdrawn while the loop might still be taking it could land unannounced.
        while not change.done:
            if loop.phase != "flight":
                if change.done:
                    break
                self.slot.pending = None
                return self._refuse(text, "the flight ended before the loop took the change")
            time.sleep(POLL_S)
        if change.refused is not None:
            self.counts["requests"] += 1
            self.counts["refused"] += 1
            self._event(change.t, change.tick, text, "refused", change.refused)
            return {"ok": False, "outcome": "refused", "t": change.t, "tick": change.tick, "detail": change.refused}
        if after is not None and after[0] == "gains":
            self.prep.controller = after[1]
        elif after is not None:
            self.prep.controller, self.prep.estimator, self.prep.label = after[1], after[2], after[3]
        for ax in change.values:
            self.follows[ax] = "scenario" if change.kind == "resume" else f"{change.values[ax]:.6g} rad"
        detail += f"; asked at tick {asked}"
        self.counts["requests"] += 1
        self.counts["applied"] += 1
        self._event(change.t, change.tick, text, "applied", detail)
        self.applied.append({"t": change.t, "tick": change.tick, "request": text})
        return {"ok": True, "outcome": "applied", "t": change.t, "tick": change.tick, "detail": detail}

    def _status(self) -> dict:
        loop = self.loop
        t, tick = self._now()
        out = {"ok": True, "outcome": "status", "t": t, "tick": tick,
               "phase": "arming" if loop is None else loop.phase,
               "controller": self.prep.label, "law": self.prep.controller["name"],
               "follows": dict(self.follows), "params": self.prep.status_params(),
               "configs": self.prep.shipped_configs()}
        if loop is not None:
            est = loop.est
            out.update(missed=loop.missed, angles_rad={"elevation": est.eps, "pitch": est.rho, "travel": est.lam},
                       travel_tracked=loop.ref.track_travel)
        return out


def start_operate(cfg, stop) -> ControlChannel:
    """The flight's control channel, listening (a ConfigError, exit 2, when it cannot)."""
    return ControlChannel(cfg, stop).start()
