"""The scope server: its own process at normal priority, started by ``heli-hil run --scope``.

``python -m heli_hil.scope.server --shm NAME --fd FD --parent PID ...`` (never by hand: the flying
process binds the listening socket, so that a port in use is its one-line error, creates the
ring and passes both).  It reads the ring about 60 times a second, keeps the last minute of
records for the page (at most DISPLAY_HZ a second: every n-th record as it is, lateness the
largest of the n), and serves, with the standard library only:

    GET  /              the page (from the package's static/ files)
    GET  /static/...    its script, styles and the vendored uPlot
    GET  /stream        Server-Sent Events: ``hello`` (fields, rate, window), ``rows``, ``status``
    GET  /api/state     the latest status as JSON
    POST /api/stop      the safe stop: SIGINT to the flying process, exactly as Ctrl-C; nothing else
    GET  /api/operate   the control channel's ``status`` (with ``--operate``; else ``outcome: off``)
    POST /api/operate   with ``--operate``: one request (the channel's JSON) passed to the flight's
                        control channel (heli_hil.operate), its answer passed back

Nothing here can arm the rig.  It sends the flying process SIGINT (the stop, only while that process
is its parent and the flight has not ended) and, when the flight was started with ``--operate``, the
requests of the page's operate panel to the flight's control socket, where the channel checks them
as it checks ``heli-hil ctl``'s: the page can do nothing the command line cannot.

Every request carries the token when the server has one (bound anywhere but 127.0.0.1, or a
token configured): ``?token=``, ``Authorization: Bearer`` or ``X-Scope-Token``; otherwise it is
refused (403).  Without a token, requests must name this server in their Host header (127.0.0.1
or localhost and its port): a page elsewhere cannot reach it through DNS rebinding.  The stop
also needs an ``X-Heli-Scope: stop`` header and, when the browser sends an Origin, this origin:
another site's page cannot stop a flight either; a request to the control channel likewise needs
``X-Heli-Scope: operate``.

A slow or stopped reader costs the flying process nothing: the ring overwrites, and the records
this process found overwritten are counted in the ring's header.
"""
from __future__ import annotations

import argparse
import collections
import ctypes
import hmac
import json
import math
import os
import signal
import socket
import socketserver
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from drivers import protocol as P
from drivers.numbers import whole_number

from .ring import (ENDED, FIELDS, PHASES, W_FINAL_ACK, W_FINAL_SEQ, W_HEARTBEAT, W_STOPS, Ring,
                   RingReader)

STATIC = Path(__file__).resolve().parent / "static"
#: the files the page may load, and their types; nothing else under static/ is served
STATIC_FILES = {
    "scope.js": "text/javascript; charset=utf-8",
    "operate.js": "text/javascript; charset=utf-8",
    "scope.css": "text/css; charset=utf-8",
    "vendor/uPlot.iife.min.js": "text/javascript; charset=utf-8",
    "vendor/uPlot.min.css": "text/css; charset=utf-8",
    "vendor/LICENSE.uPlot": "text/plain; charset=utf-8",
}
#: at most this many records a second go to the page (a minute of them is 15000 points a trace)
DISPLAY_HZ = 250
HISTORY_S = 62.0
POLL_S = 1.0 / 60
#: what the page gets of each record, in this order
DISPLAY_FIELDS = ("seq", "t", "ref_elevation", "elevation", "ref_pitch", "pitch", "ref_travel", "travel",
                  "v_front", "v_back", "lateness_us", "rig_flags", "missed_total")
_IDX = tuple(FIELDS.index("lateness_s" if f == "lateness_us" else f) for f in DISPLAY_FIELDS)
_LATE = FIELDS.index("lateness_s")
_T = FIELDS.index("t")
FLAG_NAMES = ((P.FLAG_ARMED, "armed"), (P.FLAG_WATCHDOG, "watchdog"), (P.FLAG_ESTOP, "estop"),
              (P.FLAG_ELEVATION_LIMIT, "elevation_limit"), (P.FLAG_PITCH_LIMIT, "pitch_limit"),
              (P.FLAG_CLAMPED, "clamped"), (getattr(P, "FLAG_SECOND_SENDER", 0), "second_sender"))


def _log(msg: str) -> None:
    sys.stderr.write(f"{time.strftime('%H:%M:%S')} scope: {msg}\n")
    sys.stderr.flush()


def _finite(v: float):
    return v if math.isfinite(v) else None


class Hub:
    """The ring read into a minute of display rows and a status, shared by every stream."""

    def __init__(self, ring: Ring, parent: int, window_s: float, clock: str, control: str | None = None) -> None:
        self.control = Path(control) if control else None   # the flight's control socket (--operate)
        self.ring = ring
        self.parent = parent
        self.window_s = window_s
        self.clock = clock
        self.reader = RingReader(ring)
        self.stride = max(1, math.ceil(ring.rate_hz / DISPLAY_HZ))
        self.display_hz = ring.rate_hz / self.stride
        self.rows: collections.deque = collections.deque(maxlen=int(HISTORY_S * self.display_hz) + 16)
        self.ids: collections.deque = collections.deque(maxlen=self.rows.maxlen)
        self.next_id = 0
        self._count = 0
        self._late_max = -math.inf
        self._pending = None          # the newest record not yet shown (shown at the end of the flight)
        self.recent_late: collections.deque = collections.deque(maxlen=max(10, int(ring.rate_hz)))
        self.cond = threading.Condition()
        self.version = 0
        self.status: dict = {}
        self.stopping = False
        self.stop_requests = 0
        self.started = time.monotonic()
        self._acked = 0
        self._ack_at = None
        self.running = True

    # -- the reader thread ------------------------------------------------------------------
    def poll(self) -> None:
        ring = self.ring
        phase = ring.phase            # before taking: "ended" then means every record has been taken
        recs = self.reader.take()
        new = []
        stride = self.stride
        for r in recs:
            late = r[_LATE]
            self.recent_late.append(late)
            if late > self._late_max:
                self._late_max = late
            if self._count % stride == 0:          # the first of each block of ``stride``, as it is
                new.append(self._display(r))
                self._late_max = -math.inf
                self._pending = None
            else:
                self._pending = r
            self._count += 1
        ended = phase == ENDED
        if ended and self._pending is not None:     # the flight's last tick is always drawn
            new.append(self._display(self._pending))
            self._pending = None
        status = self._status(phase)
        with self.cond:
            for row in new:
                self.rows.append(row)
                self.ids.append(self.next_id)
                self.next_id += 1
            self.status = status
            self.version += 1
            self.cond.notify_all()
        self.reader.heartbeat()
        fseq = int(ring.q[W_FINAL_SEQ])
        if ended and fseq and self._acked != fseq:
            if self._ack_at is None:
                self._ack_at = time.monotonic() + 0.15   # the streams send the final status first
            elif time.monotonic() >= self._ack_at:
                ring.q[W_FINAL_ACK] = fseq
                self._acked = fseq

    def _display(self, r: tuple) -> list:
        """A record for the page; its lateness is the largest since the last one drawn."""
        row = [_finite(r[i]) for i in _IDX]
        row[DISPLAY_FIELDS.index("lateness_us")] = _finite(max(self._late_max, r[_LATE]) * 1e6)
        row[0] = int(r[0])
        return row

    def _status(self, phase: int) -> dict:
        ring = self.ring
        written = self.reader.read
        name = PHASES[phase] if phase < len(PHASES) else "unknown"
        if phase != ENDED and written > 0:
            name = "flight"
        st = ring.status()
        late = sorted(self.recent_late)
        p99 = late[min(len(late) - 1, int(0.99 * len(late)))] * 1e6 if late else None
        flags = int(st.get("rig_flags", 0))
        return {"phase": name, "stopping": self.stopping and phase != ENDED, "written": written,
                "taken": self.reader.taken, "lost": self.reader.lost, "loop": st,
                "rig_flags": [n for bit, n in FLAG_NAMES if bit and flags & bit],
                "lateness_p99_us_last_s": p99, "final": ring.final() if phase == ENDED else None,
                "stop_requests": self.stop_requests, "clock": self.clock, "rate_hz": ring.rate_hz,
                "server_uptime_s": time.monotonic() - self.started}

    def rows_after(self, last_id: int) -> tuple[list, int, int]:
        """(rows with an id above ``last_id``, the newest id, how many this stream missed)."""
        with self.cond:
            if not self.ids or self.ids[-1] <= last_id:
                return [], last_id, 0
            first = self.ids[0]                  # ids are consecutive: index = id - first
            skipped = max(0, first - last_id - 1) if last_id >= 0 else 0
            start = max(0, last_id + 1 - first)
            rows = self.rows
            out = [rows[i] for i in range(start, len(rows))]
            return out, self.ids[-1], skipped

    # -- the one thing that acts on the flight ------------------------------------------------
    def request_stop(self) -> tuple[int, dict]:
        if self.ring.phase == ENDED:
            return 409, {"ok": False, "why": "the flight has ended"}
        if os.getppid() != self.parent:
            return 409, {"ok": False, "why": "the flying process is gone"}
        try:
            os.kill(self.parent, signal.SIGINT)   # the loop's own signal path: the safe stop, nothing else
        except ProcessLookupError:
            return 409, {"ok": False, "why": "the flying process is gone"}
        self.stopping = True
        self.stop_requests += 1
        self.ring.q[W_STOPS] = self.stop_requests
        return 202, {"ok": True, "signal": "SIGINT", "pid": self.parent}


def reader_thread(hub: Hub, httpd) -> None:
    while hub.running:
        t0 = time.monotonic()
        try:
            hub.poll()
        except Exception as exc:   # the ring went away (the flying process ended): stop serving
            _log(f"reading the ring: {type(exc).__name__}: {exc}")
            break
        if os.getppid() != hub.parent:
            _log("the flying process is gone: exiting")
            break
        time.sleep(max(0.0, POLL_S - (time.monotonic() - t0)))
    hub.running = False
    with hub.cond:
        hub.version += 1
        hub.cond.notify_all()
    threading.Thread(target=httpd.shutdown, daemon=True).start()


class Handler(BaseHTTPRequestHandler):
    server_version = "heli-hil-scope"
    sys_version = ""
    hub: Hub
    token: str | None
    port: int
    page: bytes

    def log_message(self, fmt, *args) -> None:
        # control characters escaped, as http.server's own log_message does: a request line is the client's
        _log(f"{self.client_address[0]} {(fmt % args).translate(self._control_char_table)}")

    # -- checks on every request ------------------------------------------------------------
    def _token_ok(self, query: dict) -> bool:
        tok = self.token
        if tok is None:
            host = (self.headers.get("Host") or "").lower()
            return host in (f"127.0.0.1:{self.port}", f"localhost:{self.port}")
        given = (query.get("token") or [""])[0]
        auth = self.headers.get("Authorization") or ""
        if not given and auth.startswith("Bearer "):
            given = auth[7:].strip()
        if not given:
            given = self.headers.get("X-Scope-Token") or ""
        return hmac.compare_digest(given.encode(), tok.encode())

    def _send(self, code: int, body: bytes, ctype: str = "text/plain; charset=utf-8", extra=()) -> None:
        self.send_response(code)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Referrer-Policy", "no-referrer")
        for k, v in extra:
            self.send_header(k, v)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, code: int, obj) -> None:
        self._send(code, json.dumps(obj, allow_nan=False, default=str).encode(), "application/json")

    def _gate(self) -> tuple[str, dict] | None:
        u = urlsplit(self.path)
        query = parse_qs(u.query)
        if not self._token_ok(query):
            self._send(403, b"forbidden: this scope needs its token (printed by heli-hil run at start)\n")
            return None
        return u.path, query

    def do_HEAD(self) -> None:
        self.do_GET()

    def do_GET(self) -> None:
        g = self._gate()
        if g is None:
            return
        path, _ = g
        if path in ("/", "/index.html"):
            self._send(200, self.page, "text/html; charset=utf-8",
                       extra=(("Content-Security-Policy",
                               "default-src 'self'; img-src 'self' data:; style-src 'self'; "
                               "script-src 'self'; connect-src 'self'"),))
        elif path.startswith("/static/") and path[len("/static/"):] in STATIC_FILES:
            name = path[len("/static/"):]
            self._send(200, self.server.static[name], STATIC_FILES[name])
        elif path == "/stream":
            self._stream()
        elif path == "/api/state":
            with self.hub.cond:
                st = dict(self.hub.status)
            self._json(200, st)
        elif path == "/api/operate":
            if self.hub.control is None:   # the page asks on load: "off" is an answer, not an error
                self._json(200, {"ok": False, "outcome": "off", "detail": "this flight was started without --operate"})
            else:
                self._operate(b'{"op": "status"}\n')
        elif path == "/favicon.ico":
            self._send(204, b"")
        else:
            self._send(404, b"not found\n")

    def do_POST(self) -> None:
        g = self._gate()
        if g is None:
            return
        path, _ = g
        n = whole_number((self.headers.get("Content-Length") or "0").strip(), 2**62)
        if n is None:   # ('abc' raised out of the handler, '-1' read to EOF)
            self._send(400, b"bad request: Content-Length is not a whole number of bytes\n")
            return
        body = self.rfile.read(min(n, 65536)) if n else b""
        if path not in ("/api/stop", "/api/operate"):
            self._send(404, b"not found\n")
            return
        origin = self.headers.get("Origin")
        if path == "/api/operate":
            if self.headers.get("X-Heli-Scope") != "operate" or (
                    origin is not None and origin != f"http://{self.headers.get('Host', '')}"):
                self._send(403, b"forbidden: changes are requested by the scope's own page\n")
                return
            if n > 65536 or b"\n" in body or not body.strip():
                self._json(200, {"ok": False, "outcome": "refused",
                                 "detail": "a request is one JSON object of at most 64 KiB"})
                return
            self._operate(body + b"\n")
            _log(f"operate request by {self.client_address[0]}: {body[:200]!r}")
            return
        if self.headers.get("X-Heli-Scope") != "stop" or (
                origin is not None and origin != f"http://{self.headers.get('Host', '')}"):
            self._send(403, b"forbidden: the stop is requested by the scope's own page\n")
            return
        code, body = self.hub.request_stop()
        _log(f"stop requested by {self.client_address[0]}: {body}")
        self._json(code, body)

    def _operate(self, line: bytes) -> None:
        """One request to the flight's control channel, its answer back as it came (the channel checks)."""
        if self.hub.control is None:
            self._send(404, b"this flight was started without --operate\n")
            return
        from heli_hil.operate.ctl import send_line
        try:
            answer = send_line(self.hub.control, line, timeout=5.0)
        except (OSError, ValueError) as exc:
            self._json(503, {"ok": False, "outcome": "refused", "detail": f"no flight answering: {exc}"})
            return
        self._json(200, answer)

    # -- the stream ---------------------------------------------------------------------------
    def _event(self, name: str, obj) -> None:
        data = json.dumps(obj, allow_nan=False, separators=(",", ":"), default=str)
        self.wfile.write(f"event: {name}\ndata: {data}\n\n".encode())

    def _stream(self) -> None:
        hub = self.hub
        self.connection.settimeout(10.0)   # a browser that stops reading loses its stream, not the server
        self.send_response(200)
        self.send_header("Content-Type", "text/event-stream")
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Accel-Buffering", "no")
        self.end_headers()
        last_id = -1
        seen = -1
        sent_status = 0.0
        try:
            self._event("hello", {"fields": DISPLAY_FIELDS, "rate_hz": hub.ring.rate_hz, "stride": hub.stride,
                                  "display_hz": hub.display_hz, "window_s": hub.window_s, "clock": hub.clock,
                                  "token_required": self.token is not None,
                                  "operate": hub.control is not None})
            self.wfile.flush()
            while hub.running:
                with hub.cond:
                    if hub.version == seen:
                        hub.cond.wait(timeout=0.5)
                    seen = hub.version
                    status = hub.status
                rows, last_id, skipped = hub.rows_after(last_id)
                if rows:
                    self._event("rows", {"rows": rows, "skipped": skipped})
                now = time.monotonic()
                if now - sent_status >= 0.1 or status.get("phase") == "ended":
                    self._event("status", status)
                    sent_status = now
                self.wfile.flush()
        except (BrokenPipeError, ConnectionResetError, TimeoutError, socket.timeout, OSError):
            return


class ScopeHTTPServer(ThreadingHTTPServer):
    daemon_threads = True

    def __init__(self, sock: socket.socket, handler) -> None:
        socketserver.BaseServer.__init__(self, sock.getsockname()[:2], handler)
        self.socket = sock
        host, port = sock.getsockname()[:2]
        self.server_name, self.server_port = host, port
        self.static = {name: (STATIC / name).read_bytes() for name in STATIC_FILES}


def _page(token: str | None) -> bytes:
    html = (STATIC / "index.html").read_text()
    tq = f"?token={token}" if token else ""
    return html.replace("__TQ__", tq).replace("__TOKEN__", token or "").encode()


def _normal_priority() -> None:
    """Whatever the flying process runs at, this one is an ordinary process."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass


def _die_with_parent() -> None:
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)   # PR_SET_PDEATHSIG
    except Exception:
        pass


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="heli-hil-scope")
    ap.add_argument("--shm", required=True)
    ap.add_argument("--fd", type=int, required=True)
    ap.add_argument("--parent", type=int, required=True)
    ap.add_argument("--window", type=float, default=30.0)
    ap.add_argument("--clock", default="")
    ap.add_argument("--control", default=None, help="the flight's control socket (heli-hil run --operate)")
    args = ap.parse_args(argv)
    token = os.environ.pop("HELI_SCOPE_TOKEN", "") or None
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # Ctrl-C on the terminal is the flight's; we end with it
    _normal_priority()
    _die_with_parent()
    if os.getppid() != args.parent:
        _log("the flying process is already gone")
        return 1
    ring = Ring.attach(args.shm)
    sock = socket.socket(fileno=args.fd)
    port = sock.getsockname()[1]
    hub = Hub(ring, args.parent, args.window, args.clock, args.control)
    handler = type("H", (Handler,), {"hub": hub, "token": token, "port": port, "page": _page(token)})
    httpd = ScopeHTTPServer(sock, handler)

    def _term(_sig, _frame):
        hub.running = False
        threading.Thread(target=httpd.shutdown, daemon=True).start()
    signal.signal(signal.SIGTERM, _term)
    th = threading.Thread(target=reader_thread, args=(hub, httpd), daemon=True, name="ring-reader")
    hub.poll()
    ring.d[W_HEARTBEAT] = time.monotonic()   # ready: the flying process waits for this
    th.start()
    _log(f"serving on {sock.getsockname()[0]}:{port} (pid {os.getpid()}, ring {args.shm}, "
         f"{'token required' if token else 'no token: 127.0.0.1 only'})")
    try:
        httpd.serve_forever(poll_interval=0.2)
    finally:
        hub.running = False
        with hub.cond:
            hub.cond.notify_all()
        httpd.server_close()
        th.join(timeout=1.0)
        _log(f"done: {hub.reader.taken} records taken, {hub.reader.lost} found overwritten")
        if not th.is_alive():
            ring.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
