"""The control channel's clients (heli_hil.operate.channel): one that floods it or never reads its answers
is paced and dropped, and the others, a ``stop`` among them, are still answered.  Real flights with
``--operate`` in another process, real Unix sockets."""
from __future__ import annotations

import os
import socket
import threading
import time

from heli_hil.operate import ctl
from heli_hil.operate.channel import _Pace
from tests._operate import _ask, _events, _fly, _until
from tests._runs import summary

FLOOD = b'{"op": "status"}\n' * 50_000    # 850 kB of requests: past what the kernel buffers on either side


def _flooder(sock) -> tuple[threading.Thread, dict]:
    """A client that sends FLOOD and never reads: its thread ends when the channel drops it."""
    name, fd = ctl.short_unix_path(sock)
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.connect(name)
    out: dict = {}

    def run() -> None:
        try:
            s.sendall(FLOOD)
            out["ended"] = "sent everything"
        except OSError as exc:   # BrokenPipeError / ConnectionResetError: dropped
            out["ended"] = type(exc).__name__
        finally:
            s.close()
    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th, out


def test_a_client_that_never_reads_its_answers_is_dropped_and_the_others_are_answered(tmp_path):
    """Its answers fill its socket; the channel, which never waits for a client, drops it rather than
    holding every other client behind it (a reply used to wait 1 s for each; a ``ctl`` behind it gave
    up after 10 s).  A status and a stop from another client are answered meanwhile."""
    host, sock, log = _fly(tmp_path, "adrc")
    try:
        _until(sock, 1.0, host)
        flood, out = _flooder(sock)
        st = _ask(sock, "status")                 # (ctl's own 10 s timeout: a client held behind it fails)
        assert st["outcome"] == "status" and st["phase"] == "flight"
        flood.join(timeout=120)
        assert not flood.is_alive() and out["ended"] in ("BrokenPipeError", "ConnectionResetError"), out
        assert _ask(sock, "stop")["ok"]
        assert host.proc.wait(timeout=60) == 0
    finally:
        host.terminate()
    ops = summary(log)["operate"]
    assert ops["clients_dropped"] == 1
    # it was answered only what its socket could hold, not its 50,000 requests; what was not is one row
    assert ops["answered"] < 50_000 // 10, ops
    dropped = [r for r in _events(log) if r["request"] == "(client dropped)"]
    assert len(dropped) == 1 and "request(s) after it not handled" in dropped[0]["detail"], dropped


def test_a_stop_from_another_client_is_answered_in_the_next_round_not_behind_a_queue(tmp_path, monkeypatch):
    """Clients are served in turn, one request of each a round: 1,000 requests already read from one client
    do not put another's ``stop`` behind them (first come, first served, it waited behind all 1,000).  The
    channel's own thread and sockets, its first answer held (its pace) until both clients have sent, so that
    what it has read when it serves is fixed, not this machine's timing; counted in events.csv's rows."""
    import csv
    from heli_hil.config import load_config
    from heli_hil.operate import channel as ch
    from heli_hil.runner import StopFlag
    from tests._procs import REPO
    gate, serving = threading.Event(), threading.Event()
    monkeypatch.setattr(ch._Pace, "wait", lambda self: (serving.set(), gate.wait(30)))
    cfg = load_config(REPO / "configs" / "adrc.toml", log_dir=str(tmp_path))
    stop = StopFlag()
    chan = ch.ControlChannel(cfg, stop).start()
    try:
        name, _ = ctl.short_unix_path(chan.path)
        a = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        a.connect(name)
        a.sendall(b'{"op": "status"}\n' * 1000)     # 17 kB: read whole at once
        assert serving.wait(30)                          # a's first request is being served (held)
        b = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        b.connect(name)
        b.sendall(b'{"op": "stop"}\n')                 # in the kernel's buffers: accepted, then read, at
        gate.set()                                       # the channel's next two selects
        b.settimeout(30)
        assert b'"applied"' in b.recv(65536)
        # (each row flushed as it is written; no flight attached, the log is still under its own name)
        with open(tmp_path / f".events.csv.{os.getpid()}", newline="") as fh:
            rows = list(csv.DictReader(fh))
    finally:
        chan.finish()
    assert stop.signame == "heli-hil ctl stop"
    at = next(i for i, r in enumerate(rows) if r["request"] == "stop")
    assert at <= 3, at    # a's first (held), then one a round until b is read: not its 1,000


def test_the_pace_lets_a_burst_through_and_then_no_more_than_its_rate(monkeypatch):
    """The first ``burst`` waits sleep not at all; the k-th after them returns at least k periods after
    the first began (a lower bound the sleeps guarantee; how much later a loaded machine makes it is not
    bounded here)."""
    slept: list[float] = []
    real_sleep = time.sleep
    monkeypatch.setattr(time, "sleep", lambda s: (slept.append(s), real_sleep(s)))
    pace = _Pace(1000.0, 5)
    t0 = time.monotonic()
    for _ in range(5):
        pace.wait()
    assert slept == []
    for _ in range(100):
        pace.wait()
    assert time.monotonic() - t0 >= 100 * pace.period - 1e-9
    assert len(slept) >= 1


def test_a_request_during_the_safe_stop_is_stamped_with_flight_time():
    """After a flight has flown, its stop's requests (and faults) are at flight time, not back at the time
    arming took (events.csv's rows jumped back to it); before the first tick, at the arming time."""
    from types import SimpleNamespace
    from heli_hil.loop import HilLoop
    for phase, ticks, want in (("stopping", 1999, 4.0), ("flight", 3, 4.0), ("arming", 0, 0.04),
                               ("stopping", 0, 0.04)):
        loop = SimpleNamespace(phase=phase, ticks=ticks, flight_time=4.0, arming_time=0.04)
        assert HilLoop.fault_time(loop) == want, (phase, ticks)
