"""The control channel's clients (heli_hil.operate.channel): one that floods it or never reads its answers
is paced and dropped, and the others, a ``stop`` among them, are still answered.  Real flights with
``--operate`` in another process, real Unix sockets."""
from __future__ import annotations

import socket
import threading
import time

from heli_hil.operate import ctl
from heli_hil.operate.channel import _Pace
from tests._operate import _ask, _fly, _until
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
    # it was answered only what its socket could hold, not its 50,000 requests
    assert ops["answered"] < 50_000 // 10, ops


def test_a_stop_among_a_flood_from_another_client_is_taken(tmp_path):
    """Clients are served in turn, one request of each a round: a flood does not put a ``stop`` behind it."""
    host, sock, log = _fly(tmp_path, "adrc")
    try:
        _until(sock, 1.0, host)
        flood, _ = _flooder(sock)
        a = _ask(sock, "stop")
        assert a["ok"] and a["outcome"] == "applied", a
        assert host.proc.wait(timeout=60) == 0
        flood.join(timeout=60)
    finally:
        host.terminate()
    assert summary(log)["exit_reason"] == "stopped by heli-hil ctl stop"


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
