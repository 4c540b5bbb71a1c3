"""Live scopes (``heli-hil run --scope``): the ring, the server, the token, the Stop button, a real browser.

Everything runs as real processes: the flight is ``python -m heli_hil run`` (which starts the scope
server as its own child process), the ring's writer is another process, and the browser test
drives Debian's chromium with selenium and chromium-driver.  Every address is on the loopback.
"""
from __future__ import annotations

import csv
import http.client
import json
import math
import os
import re
import shutil
import signal
import socket
import sys
import time
import tracemalloc
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from heli_hil.cli import main
from heli_hil.scope.config import DEFAULT_HOST, DEFAULT_PORT, parse_scope_arg
from heli_hil.scope.ring import (ENDED, FIELDS, HEADER_BYTES, TEE_FILENAME, W_HEARTBEAT, Ring, RingReader,
                                 make_tees)
from heli_hil.schema import ConfigError
from tests._procs import Child, free_port, listening_addresses, spawn_python
from tests._runs import rig_log, summary, telemetry, write_config

START_RE = re.compile(r"scope at (http://([^/\s]+)/\S*)\s+\(pid (\d+)")


# -- helpers ------------------------------------------------------------------------------------
class Flight:
    """A real ``heli-hil run --clock realtime --scope ...`` and the scope it printed."""

    def __init__(self, tmp_path: Path, scope_arg: str, duration: float = 60.0, clock: str = "realtime",
                 extra: str = "", args=()) -> None:
        self.log_dir = tmp_path / "l"
        cfg = write_config(tmp_path, duration=duration, extra=extra)
        argv = [sys.executable, "-m", "heli_hil", "run", str(cfg), "--clock", clock,
                "--log-dir", str(self.log_dir), *args]
        if scope_arg is not None:
            argv.append(f"--scope={scope_arg}" if scope_arg else "--scope")
        self.child = Child(argv)
        line = self.child.wait_for_line("scope at", timeout=30)
        m = START_RE.search(line)
        assert m, line
        self.url, hostport, self.scope_pid = m.group(1), m.group(2), int(m.group(3))
        self.host, port = hostport.rsplit(":", 1)
        self.port = int(port)
        tok = re.search(r"[?&]token=([^&\s]+)", self.url)
        self.token = tok.group(1) if tok else None
        self.base = f"http://{self.host}:{self.port}"

    def wait_flying(self, timeout: float = 30.0) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            st = get_json(self.base + "/api/state", self.token)
            if st.get("phase") == "flight" and st.get("written", 0) > 50:
                return
            time.sleep(0.05)
        raise AssertionError(f"the flight never started: {st}")

    def wait(self, timeout: float = 30.0) -> int:
        return self.child.wait(timeout=timeout)

    def close(self) -> None:
        self.child.terminate()


def request(url: str, token: str | None = None, method: str = "GET", headers: dict | None = None,
            timeout: float = 10.0) -> tuple[int, bytes]:
    if token:
        url += ("&" if "?" in url else "?") + f"token={token}"
    req = urllib.request.Request(url, method=method, headers=headers or {},
                                 data=b"" if method == "POST" else None)
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def get_json(url: str, token: str | None = None) -> dict:
    code, body = request(url, token)
    assert code == 200, (code, body)
    return json.loads(body)


def stop(base: str, token: str | None = None, **headers) -> tuple[int, dict]:
    h = {"X-Heli-Scope": "stop"}
    h.update(headers)
    code, body = request(base + "/api/stop", token, "POST", {k.replace("_", "-"): v for k, v in h.items()})
    try:
        return code, json.loads(body)
    except ValueError:
        return code, {"text": body.decode()}


def sse(host: str, port: int, path: str, until, timeout: float = 20.0) -> list[tuple[str, dict]]:
    """Read Server-Sent Events from ``path`` until ``until(events)`` is true (or the stream ends)."""
    conn = http.client.HTTPConnection(host, port, timeout=timeout)
    conn.request("GET", path)
    resp = conn.getresponse()
    assert resp.status == 200, resp.status
    assert resp.getheader("Content-Type") == "text/event-stream"
    events: list[tuple[str, dict]] = []
    name, data = None, []
    end = time.monotonic() + timeout
    try:
        while time.monotonic() < end:
            line = resp.fp.readline()
            if not line:
                break
            line = line.decode().rstrip("\n")
            if line.startswith("event: "):
                name = line[7:]
            elif line.startswith("data: "):
                data.append(line[6:])
            elif line == "" and name:
                events.append((name, json.loads("\n".join(data))))
                name, data = None, []
                if until(events):
                    break
    finally:
        conn.close()
    return events


def rows_of(events) -> list[dict]:
    fields = next(e for n, e in events if n == "hello")["fields"]
    return [dict(zip(fields, r)) for n, e in events if n == "rows" for r in e["rows"]]


def telemetry_by_t(log_dir: Path) -> dict:
    return {round(r["t"], 6): r for r in telemetry(log_dir)}


def assert_matches_telemetry(samples, log_dir: Path) -> int:
    """Every sample (a dict with t and telemetry fields) equals telemetry.csv's row at the same t."""
    rows = telemetry_by_t(log_dir)
    n = 0
    for s in samples:
        row = rows.get(round(s["t"], 6))
        assert row is not None, f"no telemetry row at t = {s['t']}"
        for k in ("elevation", "pitch", "travel", "ref_elevation", "ref_pitch", "ref_travel", "v_front", "v_back"):
            assert math.isclose(s[k], row[k], rel_tol=1e-6, abs_tol=1e-9), (k, s[k], row[k], s["t"])
        n += 1
    return n


def assert_complete_stop(log_dir: Path, how: str = "stopped by SIGINT") -> dict:
    s = summary(log_dir)
    assert s["exit_reason"] == how and s["faults"] == []
    assert 0 < s["timing"]["ticks"] < s["timing"]["expected"]
    assert len(telemetry(log_dir)) == s["timing"]["ticks"]     # every tick flown is in the telemetry
    last = rig_log(log_dir)[-1]
    assert last["v_front"] == 0.0 and last["v_back"] == 0.0 and last["armed"] == 0
    assert s["rig_confirmed_disarmed"] is True
    return s


@pytest.fixture
def flights():
    started: list[Flight] = []
    yield started
    for f in started:
        f.close()


# -- the ring -----------------------------------------------------------------------------------
WRITER = """
import json, sys, time
from heli_hil.scope.ring import Ring, make_tees, ENDED, W_HEARTBEAT, W_READ

class Sink:
    path = None
    def row(self, *v): pass
    def close(self): pass

def values(k):
    return [k + j / 32 for j in range(17)]

ring = Ring.create(1000.0, capacity=256)
tel, tim = make_tees(ring, Sink(), Sink())
print("ring", ring.name, flush=True)
while ring.d[W_HEARTBEAT] == 0.0:          # the reader is there
    time.sleep(0.001)
def write(k):
    tel.row(*values(k))
    tim.row(k, k * 1e-6, 2e-6, 3e-6, 0.0, k)
burst = int(sys.argv[1])
for k in range(burst):                       # with the reader held off: it must be overwritten
    write(k)
print("burst", ring.written, flush=True)
end = time.monotonic() + 20
while ring.q[W_READ] < ring.written and time.monotonic() < end:
    time.sleep(0.001)
print("caught up", ring.written, flush=True)
for k in range(burst, burst + 200):         # now at a pace the reader keeps up with
    write(k)
    time.sleep(0.0005)
ring.set_phase(ENDED)
while ring.q[W_READ] < ring.written and time.monotonic() < end:
    time.sleep(0.001)
print("done", ring.written, flush=True)
ring.close()
"""


def test_ring_between_two_processes_overwrites_and_counts(tmp_path):
    burst = 100_000
    writer = spawn_python(WRITER, str(burst))
    try:
        name = writer.wait_for_line("ring", timeout=20).split()[1]
        ring = Ring.attach(name)
        reader = RingReader(ring)
        got: list[tuple] = []
        reader.heartbeat()
        # The reader takes nothing until the writer has written its whole burst: of those 100,000 records
        # a 256-record ring holds the last 256, so at least burst - 256 are overwritten before they are
        # read, however fast either process runs.  (Racing the writer instead -- it was "far faster" --
        # makes the count of lost records this machine's speed.)
        writer.wait_for_line("burst", timeout=60)
        end = time.monotonic() + 60
        while time.monotonic() < end:
            got.extend(reader.take())
            if ring.phase == ENDED and reader.read >= ring.written:
                break
            time.sleep(0.005)                  # a slow reader: 5 ms between looks at a 256-record ring
        written = ring.written
        writer.wait_for_line("done", timeout=20)
        assert written == burst + 200
        # nothing torn, nothing out of order, every record as the writer wrote it
        seqs = [int(r[0]) for r in got]
        assert seqs == sorted(set(seqs))
        for r in got:
            k = int(r[0])
            assert list(r[1:18]) == [k + j / 32 for j in range(17)]
            assert r[FIELDS.index("lateness_s")] == k * 1e-6 and r[FIELDS.index("missed_total")] == k
        # what it missed is counted, and is exactly what it did not get
        assert reader.lost >= burst - ring.capacity, (reader.lost, ring.capacity)
        assert reader.taken + reader.lost == written
        assert len(got) == reader.taken
        # the paced part after catching up came through whole
        assert seqs[-200:] == list(range(burst, burst + 200))
        del got
        ring.close()
        assert writer.wait(timeout=10) == 0
    finally:
        writer.terminate()


def test_the_tees_allocate_nothing_that_stays_and_pass_every_row_on():
    class Sink:
        path = Path("x.csv")

        def __init__(self):
            self.rows = 0
            self.closed = False

        def row(self, *v):
            self.rows += 1

        def close(self):
            self.closed = True

    ring = Ring.create(500.0)
    try:
        t_sink, g_sink = Sink(), Sink()
        tel, tim = make_tees(ring, t_sink, g_sink)
        assert tel.path == t_sink.path

        def fly(n):
            for k in range(n):
                tel.row(0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, k, 3, 0.5, 0.6, 0.7)
                tim.row(k, 1e-6, 2e-6, 3e-6, 4e-6, 0)
        fly(5000)
        # Only what the tees' own code allocated counts: the process's total also moves with whatever
        # another thread of it does meanwhile (pytest-xdist's channel to its controller: seen +32 bytes).
        tracemalloc.start(25)
        try:
            fly(1000)
            before = tracemalloc.take_snapshot()
            fly(50_000)
            after = tracemalloc.take_snapshot()
        finally:
            tracemalloc.stop()
        tees = [tracemalloc.Filter(True, TEE_FILENAME, all_frames=True)]
        grown = [d for d in after.filter_traces(tees).compare_to(before.filter_traces(tees), "lineno")
                 if d.size_diff > 0]
        assert not grown, [str(d) for d in grown[:3]]
        assert t_sink.rows == g_sink.rows == ring.written == 56_000
        tel.close()
        tim.close()
        assert t_sink.closed and g_sink.closed
        assert len(ring.buf) == HEADER_BYTES + ring.capacity * ring.record_bytes
    finally:
        ring.close()


# -- configuration and bad input ------------------------------------------------------------------
def test_scope_argument_and_defaults():
    d = parse_scope_arg("")
    assert (d.enabled, d.host, d.port, d.needs_token) == (True, DEFAULT_HOST, DEFAULT_PORT, False)
    assert (DEFAULT_HOST, DEFAULT_PORT) == ("127.0.0.1", 8765)
    assert parse_scope_arg("127.0.0.2:9000").needs_token
    assert parse_scope_arg(":9000").host == DEFAULT_HOST
    assert parse_scope_arg("localhost").host == DEFAULT_HOST
    assert parse_scope_arg("[::1]:9000").host == "::1"
    for bad in ("foo:80", "127.0.0.1:http", "127.0.0.1:70000", "::1:80", "[::1", ":²", ":٣٣٣٣"):   # (digits to
        # str.isdigit, not to a port: int() raised on the first and took the second)
        with pytest.raises(ConfigError, match="--scope"):
            parse_scope_arg(bad)


@pytest.mark.parametrize("how", ["port_in_use", "bad_hostport", "bad_table"])
def test_bad_scope_input_is_one_line_exit_2_and_no_flight(tmp_path, capsys, how):
    extra, args = "", []
    held = None
    if how == "port_in_use":
        held = socket.socket()
        held.bind(("127.0.0.1", 0))
        held.listen(1)
        args = ["--scope", f"127.0.0.1:{held.getsockname()[1]}"]
    elif how == "bad_hostport":
        args = ["--scope", "127.0.0.1:port"]
    else:
        extra = "[scope]\nenabled = true\nwindow_s = 5\n"
    try:
        cfg = write_config(tmp_path, extra=extra)
        code = main(["run", str(cfg), "--log-dir", str(tmp_path / "l"), *args])
    finally:
        if held is not None:
            held.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and "scope" in err[0], err
    assert {"port_in_use": "already in use", "bad_hostport": "not a number",
            "bad_table": "window_s"}[how] in err[0]
    assert not (tmp_path / "l" / "summary.json").exists()
    assert not (tmp_path / "l" / "telemetry.csv").exists()


# -- the server ---------------------------------------------------------------------------------
def test_page_and_stream_are_served_on_127_0_0_1_only_by_default(tmp_path, flights):
    port = free_port()
    # the [scope] table, no host given: the default address
    f = Flight(tmp_path, None, duration=30.0, extra=f"[scope]\nenabled = true\nport = {port}\n")
    flights.append(f)
    assert f.host == "127.0.0.1" and f.port == port and f.token is None
    assert listening_addresses(port) == ["127.0.0.1"]
    f.wait_flying()
    code, page = request(f.base + "/")
    assert code == 200 and b"heli-hil scope" in page
    assert b"http://" not in page and b"https://" not in page and b'"//' not in page   # no other server named
    for asset in ("static/vendor/uPlot.iife.min.js", "static/vendor/uPlot.min.css", "static/scope.js",
                  "static/scope.css", "static/vendor/LICENSE.uPlot"):
        assert request(f"{f.base}/{asset}")[0] == 200, asset
    assert request(f.base + "/static/../server.py")[0] == 404
    # a page of another site reaching us by DNS rebinding names another Host: refused
    assert request(f.base + "/", headers={"Host": f"evil.example:{port}"})[0] == 403
    events = sse(f.host, port, "/stream", lambda ev: len(rows_of(ev)) >= 100 and any(
        n == "status" and e["loop"]["frames_rx"] > 0 for n, e in ev))
    hello = events[0][1]
    assert events[0][0] == "hello" and hello["rate_hz"] == 500.0 and hello["clock"] == "realtime"
    rows = rows_of(events)
    ts = [r["t"] for r in rows]
    assert ts == sorted(ts) and ts[-1] > ts[0]
    status = [e for n, e in events if n == "status"][-1]      # the loop's and the link's counters
    assert status["phase"] == "flight" and status["loop"]["frames_rx"] > 0 and status["loop"]["ticks"] > 0
    assert "armed" in status["rig_flags"]
    os.kill(f.child.pid, signal.SIGINT)
    assert f.wait() == 0
    s = assert_complete_stop(f.log_dir)
    assert assert_matches_telemetry(rows, f.log_dir) == len(rows)
    assert s["scope"]["server"] == "ran to the end" and s["scope"]["missed"] == 0


def test_bound_elsewhere_every_request_needs_the_token(tmp_path, flights):
    port = free_port()
    f = Flight(tmp_path, f"127.0.0.2:{port}")      # still the loopback, but not 127.0.0.1
    flights.append(f)
    assert f.host == "127.0.0.2" and f.token and len(f.token) >= 16
    assert listening_addresses(port) == ["127.0.0.2"]
    base = f.base
    f.wait_flying()
    for path in ("/", "/static/scope.js", "/static/vendor/uPlot.iife.min.js", "/stream", "/api/state"):
        code, body = request(base + path)
        assert code == 403 and b"token" in body, path
        assert request(base + path, token="x" * 24)[0] == 403, path
    assert request(base + "/", token=f.token)[0] == 200
    assert request(base + "/api/state", headers={"Authorization": f"Bearer {f.token}"})[0] == 200
    code, page = request(base + "/", token=f.token)
    assert f"static/scope.js?token={f.token}".encode() in page     # the page passes it on
    # the stop without the token is refused, and the flight goes on
    assert stop(base)[0] == 403
    time.sleep(0.5)
    assert f.child.proc.poll() is None
    events = sse(f.host, port, f"/stream?token={f.token}", lambda ev: len(rows_of(ev)) >= 10)
    assert events[0][1]["token_required"] is True
    code, body = stop(base, f.token)
    assert code == 202 and body == {"ok": True, "signal": "SIGINT", "pid": f.child.pid}
    assert f.wait() == 0
    assert assert_complete_stop(f.log_dir)["scope"]["token_required"] is True


def test_stop_endpoint_ends_a_realtime_flight_with_exit_0(tmp_path, flights):
    f = Flight(tmp_path, f"127.0.0.1:{free_port()}")
    flights.append(f)
    f.wait_flying()
    # only the scope's own page may ask: without its header, or from another origin, refused
    assert stop(f.base, X_Heli_Scope="arm")[0] == 403
    assert stop(f.base, Origin="http://evil.example")[0] == 403
    assert request(f.base + "/api/stop")[0] == 404           # a GET is no stop either
    time.sleep(0.3)
    assert f.child.proc.poll() is None
    code, body = stop(f.base, Origin=f"http://127.0.0.1:{f.port}")
    assert code == 202 and body["signal"] == "SIGINT"
    t0 = time.monotonic()
    assert f.wait(timeout=20) == 0
    assert time.monotonic() - t0 < 5
    s = assert_complete_stop(f.log_dir)
    assert s["scope"]["stop_requests"] == 1
    assert s["scope"]["server"] == "ran to the end"
    assert "scope at" in f.child.lines[0]


@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGSTOP], ids=["killed", "stopped"])
def test_a_dead_or_stuck_scope_server_neither_stops_nor_slows_the_flight(tmp_path, flights, how):
    duration = 6.0
    f = Flight(tmp_path, f"127.0.0.1:{free_port()}", duration=duration)
    flights.append(f)
    f.wait_flying()
    os.kill(f.scope_pid, how)
    try:
        assert f.wait(timeout=duration + 30) == 0
    finally:
        if how == signal.SIGSTOP:
            try:
                os.kill(f.scope_pid, signal.SIGCONT)
            except ProcessLookupError:
                pass
    s = summary(f.log_dir)
    tm = s["timing"]
    assert s["exit_reason"] == "duration" and s["faults"] == []
    assert tm["ticks"] + tm["missed"] == tm["expected"]
    # Not slowed: the loop writes its records into shared memory and never waits for the reader.  Shown
    # by what the code guarantees, not by a count of periods this machine happened to keep (that figure,
    # scope on and off, is heli_hil.bench.scope's): every tick flown is a record written although nobody
    # took them after the kill or stop (the flight went on ~6 s past it), and what the server missed is
    # counted, exactly what it did not take.  A loop that waited on the server would not have ended on
    # its duration, nor written a record the server never took.
    sc = s["scope"]
    assert sc["records"] == tm["ticks"] == len(telemetry(f.log_dir))
    assert sc["missed"] > 0, sc                                  # written, never taken: the writer did not wait
    assert sc["missed"] == sc["records"] - sc["taken"]
    if how == signal.SIGKILL:
        assert sc["server"] == "ended early (killed by SIGKILL)"
    else:
        assert sc["overwritten_before_read"] + sc["unread_at_end"] == sc["missed"]


def test_lockstep_stream_follows_simulated_time(tmp_path, flights):
    """In lockstep the samples' own (simulated) times are what the page is given: every one of them."""
    f = Flight(tmp_path, f"127.0.0.1:{free_port()}", duration=30.0, clock="lockstep")
    flights.append(f)
    events = sse(f.host, f.port, "/stream",
                 lambda ev: ev[-1][0] == "status" and ev[-1][1]["phase"] == "ended", timeout=60)
    assert f.wait(timeout=60) == 0
    s = summary(f.log_dir)
    rows = rows_of(events)
    hello = events[0][1]
    assert hello["clock"] == "lockstep" and hello["stride"] == 2     # 500 Hz drawn at 250 a second
    ts = [r["t"] for r in rows]
    assert ts[0] == 0.0 and ts[-1] == pytest.approx(30.0 - 1 / 500)   # the flight's own times, first to last
    assert all(abs((b - a) - 2 / 500) < 1e-9 for a, b in zip(ts[:-1], ts[1:-1]))   # every other tick...
    assert ts[-1] - ts[-2] == pytest.approx(1 / 500)                              # ...and the last one
    assert assert_matches_telemetry(rows, f.log_dir) == len(rows) == 7501
    assert events[-1][1]["final"]["exit_reason"] == "duration"
    assert s["scope"]["missed"] == 0 and s["scope"]["records"] == 15000


def test_the_scope_on_a_rig_in_another_process_over_a_pty(tmp_path, flights):
    """Any bus: the tees see the loop's rows, whatever brought the samples (here heli-rig on a pty)."""
    rig = Child([sys.executable, "-m", "firmware_sim", "--bus", "serial:pty", "--log-dir", str(tmp_path / "rig")])
    try:
        pty = rig.wait_for_line("serial port", timeout=20).split()[-1]
        rig.wait_for_line("ready", timeout=20)
        f = Flight(tmp_path, f"127.0.0.1:{free_port()}", args=("--bus", f"serial:{pty}"))
        flights.append(f)
        f.wait_flying()
        events = sse(f.host, f.port, "/stream", lambda ev: len(rows_of(ev)) >= 50 and any(
            n == "status" and e["loop"]["frames_rx"] > 0 for n, e in ev))
        os.kill(f.child.pid, signal.SIGINT)
        assert f.wait() == 0
        s = summary(f.log_dir)
        assert s["bus"] == f"serial:{pty}" and s["exit_reason"] == "stopped by SIGINT"
        assert assert_matches_telemetry(rows_of(events), f.log_dir) >= 50
        assert s["scope"]["missed"] == 0 and s["scope"]["records"] == s["timing"]["ticks"]
    finally:
        rig.terminate()


# -- a real browser -------------------------------------------------------------------------------
def _browser():
    """Debian's chromium and chromium-driver under selenium, or a skip saying what is missing
    (in CI a failure: ./dev test installs them there)."""
    chromium = shutil.which("chromium")
    driver = shutil.which("chromedriver")
    try:
        import selenium  # noqa: F401
    except ImportError:
        selenium = None
    missing = [n for n, ok in (("chromium", chromium), ("chromium-driver", driver), ("selenium", selenium)) if not ok]
    if missing:
        msg = (f"browser test: {', '.join(missing)} not installed "
               f"(apt-get install chromium chromium-driver; pip install -e '.[test]')")
        if os.environ.get("CI") == "true":
            pytest.fail(msg + " - in CI ./dev test installs them")
        pytest.skip(msg)
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
              "--window-size=1280,1150", "--no-first-run", "--disable-background-networking",
              "--disable-component-update", "--disable-sync", "--disable-extensions", "--disable-default-apps",
              "--disable-domain-reliability", "--metrics-recording-only"):
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"performance": "ALL", "browser": "ALL"})
    # an explicit driver path: selenium never looks for (or downloads) a driver or a browser of its own
    return webdriver.Chrome(service=Service(executable_path=driver), options=opts)


def _js(drv, expr: str):
    return drv.execute_script(f"return {expr};")


def _wait_js(drv, expr: str, timeout: float = 20.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = _js(drv, expr)
        if v:
            return v
        time.sleep(0.1)
    raise AssertionError(f"never true in the page: {expr}; heliScope = {_js(drv, 'JSON.stringify(window.heliScope)')}")


def test_the_page_in_a_real_browser(tmp_path, flights):
    drv = _browser()
    try:
        f = Flight(tmp_path, f"127.0.0.1:{free_port()}")
        flights.append(f)
        f.wait_flying()
        drv.get(f.base + "/")
        _wait_js(drv, "window.heliScope && window.heliScope.connected && window.heliScope.lastDrawn")
        # the traces advance while it flies: a later sample is drawn (how soon is the browser's and the
        # machine's: waited for, not timed)
        t1 = _js(drv, "heliScope.lastDrawn.t")
        _wait_js(drv, f"heliScope.lastDrawn.t > {t1!r} + 0.5")
        assert "flying" in drv.find_element("id", "phase").text
        # the page counts the frames it draws each second (how many a second is this machine's figure:
        # printed and kept in fps.json, not a bound): it drew in the seconds it has counted while flying
        _wait_js(drv, "heliScope.fpsHistory.length >= 3 && heliScope.fpsHistory.slice(1).some(n => n > 0)",
                 timeout=60)
        fps = _js(drv, "heliScope.fpsHistory")
        (tmp_path / "fps.json").write_text(json.dumps(fps))
        print(f"frames a second while flying: {fps}")
        assert all(isinstance(n, int) and n >= 0 for n in fps), fps
        # the window is selectable, 10..60 s
        from selenium.webdriver.support.ui import Select
        Select(drv.find_element("id", "window")).select_by_value("10")
        assert _js(drv, "heliScope.window") == 10, _js(drv, "heliScope.window")
        time.sleep(0.3)
        samples = _js(drv, "heliScope.drawnSamples")
        drv.save_screenshot(str(f.log_dir / "scope.png"))
        shutil.copy(f.log_dir / "scope.png", tmp_path / "scope.png")
        # Stop ends the flight, safely, and the page says so
        drv.find_element("id", "stop").click()
        assert f.wait(timeout=20) == 0
        assert _js(drv, "heliScope.stop.status") == 202
        final = _wait_js(drv, "heliScope.final", timeout=10)
        assert final["exit_reason"] == "stopped by SIGINT"
        assert "stopped by SIGINT" in drv.find_element("id", "phase").text
        s = assert_complete_stop(f.log_dir)
        assert s["scope"]["stop_requests"] == 1
        # what was drawn is what the loop logged at the same sample time
        assert assert_matches_telemetry(samples, f.log_dir) == len(samples) >= 5
        last = _js(drv, "heliScope.lastDrawn")
        assert assert_matches_telemetry([last], f.log_dir) == 1
        # nothing the page asked for left 127.0.0.1
        urls = []
        for entry in drv.get_log("performance"):
            msg = json.loads(entry["message"])["message"]
            if msg["method"] == "Network.requestWillBeSent":
                urls.append(msg["params"]["request"]["url"])
        assert urls and all(u.startswith(f"http://127.0.0.1:{f.port}/") or u.startswith("data:") for u in urls), urls
        assert any(u.endswith("/stream") for u in urls) and any("uPlot.iife.min.js" in u for u in urls)
        errors = [e for e in drv.get_log("browser") if e["level"] == "SEVERE" and "favicon" not in e["message"]
                  and "stream" not in e["message"]]
        assert not errors, errors
    finally:
        drv.quit()


def test_the_operate_panel_in_a_real_browser(tmp_path, flights):
    """A flight with --operate: the page's panel sets a set-point typed in it (applied at the tick its
    answer names: the reference input from that telemetry row, the beam following it 5 s later where the
    loop kept its periods), and a refused change shows its reason on the page, with nothing applied."""
    drv = _browser()
    try:
        f = Flight(tmp_path, f"127.0.0.1:{free_port()}", args=("--operate",))
        flights.append(f)
        assert f.token   # a page that can steer the flight needs its token, on 127.0.0.1 too
        drv.get(f.url)   # as soon as its address is printed: seconds before the control channel is up
        _wait_js(drv, "window.heliOperate && heliOperate.enabled", timeout=60)
        f.wait_flying()
        assert drv.find_element("id", "operate").is_displayed()
        assert _js(drv, "heliOperate.status.controller") == "run"   # the config file's name
        box = drv.find_element("id", "op-elevation")
        box.send_keys("5")
        drv.find_element("id", "op-set").click()
        applied = _wait_js(drv, "heliOperate.last")
        assert applied["ok"] and applied["outcome"] == "applied", applied
        assert drv.find_element("id", "op-outcome").text.startswith(f"applied at tick {applied['tick']}")
        box.clear()
        box.send_keys("80")
        drv.find_element("id", "op-set").click()
        refused = _wait_js(drv, "heliOperate.last && heliOperate.last.ok === false && heliOperate.last")
        text = drv.find_element("id", "op-outcome").text
        assert text.startswith("refused") and "soft limits" in text, text
        _wait_js(drv, f"heliScope.lastDrawn && heliScope.lastDrawn.t > {applied['t']!r} + 5.5", timeout=60)
        drv.find_element("id", "stop").click()
        assert f.wait(timeout=30) == 0
    finally:
        drv.quit()
    rows = telemetry(f.log_dir)
    n = applied["tick"]
    five = math.radians(5.0)
    assert rows[n - 1]["input_elevation"] == pytest.approx(0.2)
    assert all(r["input_elevation"] == pytest.approx(five) for r in rows[n:])   # the 80 deg never applied
    with open(f.log_dir / "timing.csv", newline="") as fh:
        missed = [int(r["missed_total"]) for r in csv.DictReader(fh)]
    later = n + 5 * 500
    if missed[later] == missed[n]:
        assert abs(rows[later]["elevation"] - five) <= math.radians(1.0), rows[later]
    s = summary(f.log_dir)
    assert s["operate"]["applied"] == 1 and s["operate"]["refused"] == 1, s["operate"]
    assert refused["detail"] in (f.log_dir / "events.csv").read_text()


def test_the_operate_api_is_the_pages_own_and_says_off_without_operate(tmp_path, flights):
    """With --operate the scope needs its token on 127.0.0.1 too (any local user reaches 127.0.0.1: the
    control socket is the flight's user's alone), and POST /api/operate the page's header (another site's
    page cannot steer the flight) and one request in its body; a flight without --operate answers "off"
    to the page and 404 to a change."""
    for d in ("a", "b"):
        (tmp_path / d).mkdir()
    f = Flight(tmp_path / "a", f"127.0.0.1:{free_port()}", args=("--operate",))
    flights.append(f)
    tok = f.token
    assert tok
    f.wait_flying()
    code, _ = request(f.base + "/api/operate", method="POST", headers={"X-Heli-Scope": "operate"})
    assert code == 403                                  # no token: another local user's request
    code, _ = request(f.base + "/", method="GET")
    assert code == 403                                  # nor the page that holds it
    code, _ = request(f.base + "/api/operate", tok, method="POST")
    assert code == 403
    code, body = request(f.base + "/api/operate", tok, method="POST",
                         headers={"X-Heli-Scope": "operate", "Origin": "http://evil.example"})
    assert code == 403
    code, body = request(f.base + "/api/operate", tok, method="POST", headers={"X-Heli-Scope": "operate"})
    assert code == 200 and json.loads(body)["outcome"] == "refused"
    import http.client
    import urllib.parse
    where = urllib.parse.urlsplit(f.base)
    for bad in ("abc", "-1", "9" * 5000):   # (raised out of the handler; read until the client closed; int()'s limit)
        c = http.client.HTTPConnection(where.hostname, where.port, timeout=10)
        c.putrequest("POST", f"/api/operate?token={tok}", skip_accept_encoding=True)
        c.putheader("X-Heli-Scope", "operate")
        c.putheader("Content-Length", bad)
        c.endheaders()
        assert c.getresponse().status == 400, bad
        c.close()
    code, body = request(f.base + "/api/operate", tok)
    assert code == 200 and json.loads(body)["outcome"] == "status"
    os.kill(f.child.pid, signal.SIGINT)
    assert f.wait() == 0
    g = Flight(tmp_path / "b", f"127.0.0.1:{free_port()}")
    flights.append(g)
    g.wait_flying()
    code, body = request(g.base + "/api/operate")
    assert code == 200 and json.loads(body)["outcome"] == "off"
    req = urllib.request.Request(g.base + "/api/operate", method="POST", data=b'{"op": "stop"}',
                                 headers={"X-Heli-Scope": "operate"})
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(req, timeout=10)
    assert e.value.code == 404
    assert g.child.proc.poll() is None   # and it flies on
    os.kill(g.child.pid, signal.SIGINT)
    assert g.wait() == 0
