"""Operating a running flight (heli_hil.operate): the control channel, ``heli-hil ctl``, switches and
set-points taken at tick boundaries, bumplessly, every request answered and logged.

The flights here are real ``heli-hil run --operate`` processes; the requests go through the real Unix
socket.  Lockstep flights (the embedded rig in simulated time) make the checks exact: a change applied
at tick N leaves every telemetry row before N as a flight without it.
"""
from __future__ import annotations

import csv
import json
import math
import os
import random
import socket
import stat
import sys
import threading
import time
from pathlib import Path

import pytest

from heli_hil.controllers import make_controller
from heli_hil.config import load_config
from heli_hil.controllers.base import Reference
from heli_hil.handover import HANDOVER_TAU_S
from heli_hil.operate import ctl
from tests._procs import REPO, Child
from tests._runs import summary, telemetry

CONFIGS = sorted(p.stem for p in (REPO / "configs").glob("*.toml"))
SLEW_STEP_V = 2000.0 / 500.0      # the shipped configs' [safety] slew_v_per_s at 500 Hz
SCENARIO = """
[scenario]
name = "operate-hold"
duration_s = 1000.0
travel_from_s = 1e9
[[scenario.elevation]]
kind = "step"
value = 0.15
[[scenario.pitch]]
kind = "step"
value = 0.0
"""
# (the pitch level: the travel is not flown here, and a pitched beam turns it ever faster, so the state a
# switch starts from would depend on when this machine let the request come)


def _events(log_dir: Path) -> list[dict]:
    with open(log_dir / "events.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def _fly(tmp_path: Path, config: str, *, clock: str = "lockstep", duration: float = 1000.0, bus=None,
         log_dir=None, extra=(), scenario: str = SCENARIO) -> tuple[Child, Path, Path]:
    """``heli-hil run CONFIG --operate`` on ``scenario`` (a TOML text), once its control socket is there."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    sc = tmp_path / "operate-scenario.toml"
    sc.write_text(scenario)
    log = log_dir or tmp_path / "l"
    cfg = config if config.endswith(".toml") else str(REPO / "configs" / f"{config}.toml")
    argv = [sys.executable, "-m", "heli_hil", "run", cfg, "--operate", "--clock", clock,
            "--duration", str(duration), "--scenario", str(sc), "--log-dir", str(log), *extra]
    if bus:
        argv += ["--bus", bus]
    host = Child(argv)
    sock = log / "control.sock"
    end = time.monotonic() + 30.0
    while not sock.exists():
        assert host.proc.poll() is None, host.stderr_text()[-3000:]
        assert time.monotonic() < end, "no control socket within 30 s"
        time.sleep(0.01)
    return host, sock, log


def _ask(sock: Path, op: str, **args) -> dict:
    return ctl.send(sock, {"op": op, "args": args})


def _until(sock: Path, t: float, host: Child, timeout: float = 120.0) -> dict:
    """Poll status until the flight's time has reached ``t``."""
    end = time.monotonic() + timeout
    while True:
        try:
            st = _ask(sock, "status")
        except OSError as exc:
            host.proc.wait(timeout=30)
            raise AssertionError(f"no flight answering ({exc}): {host.stderr_text()[-3000:]}") from None
        if st["phase"] == "flight" and st["t"] >= t:
            return st
        assert host.proc.poll() is None, host.stderr_text()[-3000:]
        assert time.monotonic() < end, st
        time.sleep(0.005)


def _switch_along(sock: Path, host: Child, targets, t: float, hold: float, switches: list) -> float:
    """Switch to each config of ``targets`` in turn, the first at flight time ``t``, each flying ``hold`` s;
    each switch's (tick, target) appended to ``switches`` as it is applied (a flight cut short keeps what
    it flew).  Returns once the last has flown its ``hold``: that flight time."""
    for target in targets:
        _until(sock, t, host)
        a = _ask(sock, "switch", config=target)
        assert a["ok"] and a["outcome"] == "applied", a
        switches.append((a["tick"], target))
        t = a["t"] + hold
    _until(sock, t, host)
    return t


def _stop(sock: Path, host: Child) -> dict:
    a = _ask(sock, "stop")
    assert a["ok"], a
    assert host.wait(timeout=60) == 0, host.stderr_text()[-3000:]
    return a


def _plain_flight(d: Path, config: str, t: float) -> Path:
    """The same lockstep flight with no request, stopped once it has flown ``t`` s: its log directory.
    (Flights here end by a stop, never by their duration: a request must not race the flight's end.)"""
    host, sock, log = _fly(d, config)
    try:
        _until(sock, t, host)
        _stop(sock, host)
    finally:
        host.terminate()
    return log


def _same_rows_until(log: Path, plain_log: Path, tick: int) -> list[str]:
    """telemetry.csv's lines of ``log``, asserting that its rows before ``tick`` are ``plain_log``'s."""
    lines = (log / "telemetry.csv").read_text().splitlines()
    plain_lines = (plain_log / "telemetry.csv").read_text().splitlines()
    assert lines[:tick + 1] == plain_lines[:tick + 1]   # (+1: the header)
    return lines


# --- the handover itself, on the controller objects ---------------------------------------------------

@pytest.mark.parametrize("incoming", CONFIGS)
def test_an_incoming_law_takes_over_at_the_applied_voltages_and_continues_from_them(incoming):
    """Every shipped law, taking over from voltages 3 V off its own hover output on each motor: its first
    output is those voltages exactly, and the next tick's moves from them by a fraction of the slew step
    (the integrators back-calculated, or the offset decaying over HANDOVER_TAU_S), where the law on its own
    asks for more than the slew step away: what the handover is for."""
    cfg = load_config(REPO / "configs" / f"{incoming}.toml")
    dt = 1.0 / cfg.rate_hz
    ref = Reference(elevation=0.15, pitch=0.05)
    state = (0.15, 0.05, 0.0, 0.0, 0.0, 0.0)
    cold = make_controller(cfg.controller, cfg.rig.params, dt)   # the law switched in as it is, no handover
    cold.reset()
    own = cold.update(*state, ref)
    v_op = cold.lin.v_op
    applied = (v_op + 3.0, v_op - 3.0)
    assert max(abs(own[0] - applied[0]), abs(own[1] - applied[1])) > SLEW_STEP_V / 2, own   # the test can fail
    law = make_controller(cfg.controller, cfg.rig.params, dt)
    law.reset()
    law.seed(*state, ref, *applied)
    law.update(*state, ref)
    first = law.take_over(*applied, HANDOVER_TAU_S)
    assert first == applied
    law.applied(*first)
    nxt = law.update(*state, ref)
    law.applied(*nxt)
    step = max(abs(nxt[0] - applied[0]), abs(nxt[1] - applied[1]))
    assert step <= 0.1 * SLEW_STEP_V, (incoming, nxt, applied)


# --- switches in flight ------------------------------------------------------------------------------

HOLD_S = 6.0            # s each controller flies before the next switch
#: the axes' band 5 s after a switch: 1 deg, eleven encoder counts, a beam held, not lost (a kick is what
#: the slew checks catch).  The state a lockstep switch starts from is where the machine let the request
#: come (one encoder count's rate spike, or none), so the error 5 s later varies: measured over the 72
#: switches within 0.38 deg, the paper's fuzzy laws' slow elevation integral the farthest, every other law
#: within 0.06 deg; before the fuzzy laws' handover kept a rate spike out of their integral, 0.85 deg
BAND_RAD = math.radians(1.0)
def _check_switch(rows: list[dict], tick: int, rate: float, what: str, held: bool = True,
                  band: float = BAND_RAD) -> None:
    """At the tick a switch was applied the voltages are the last tick's (the handover: the incoming law's
    first output is what was applied), and over the next 0.2 s they move by at most a quarter of the slew
    step a tick (a law switched in cold asks for more than half of it at once: the first test above);
    5 s later (``held``) elevation and pitch within ``band`` of their references."""
    for col in ("v_front", "v_back"):
        assert rows[tick][col] == rows[tick - 1][col], (what, col, rows[tick - 1][col], rows[tick][col])
    for k in range(tick + 1, tick + int(0.2 * rate)):
        for col in ("v_front", "v_back"):
            d = abs(rows[k][col] - rows[k - 1][col])
            assert d <= SLEW_STEP_V / 4, (what, k - tick, col, d)
    if held:
        later = rows[tick + int(5.0 * rate)]
        assert abs(later["elevation"] - later["ref_elevation"]) <= band, (what, later)
        assert abs(later["pitch"] - later["ref_pitch"]) <= band, (what, later)


@pytest.mark.parametrize("first", CONFIGS[:-1])
def test_every_pair_of_shipped_controllers_switched_both_ways_in_flight(tmp_path, first):
    """``first`` flies, then each config after it in the list takes over and hands back (lockstep, the
    full rig): every switch applied, no fault, no kick at the switch, both axes held 5 s after."""
    others = CONFIGS[CONFIGS.index(first) + 1:]
    host, sock, log = _fly(tmp_path, first)
    applied = []
    try:
        _switch_along(sock, host, [c for other in others for c in (other, first)], 8.0, HOLD_S, applied)
        _stop(sock, host)
    finally:
        host.terminate()
    switches = [(tick, f"{first}->{target}" if target != first else f"{others[i // 2]}->{first}")
                for i, (tick, target) in enumerate(applied)]
    s = summary(log)
    assert s["faults"] == [] and s["exit_reason"] == "stopped by heli-hil ctl stop", s["faults"]
    assert s["operate"]["applied"] == len(switches) + 1 and s["operate"]["controller"] == first
    rows = telemetry(log)
    for tick, what in switches:
        _check_switch(rows, tick, 500.0, what)
    ev = [e for e in _events(log) if e["request"].startswith("switch")]
    assert [int(e["tick"]) for e in ev] == [tick for tick, _ in switches]


CHAIN = ("lqr-pi", "fuzzy-pi", "pid-pi", "backstepping", "adrc")


def test_switches_and_a_set_point_in_a_real_time_flight_against_heli_rig_on_a_pty(tmp_path):
    """The same in real time against ``heli-rig`` on a pty: ADRC hands over along CHAIN (each law flying
    5.5 s), then a set-point step.  Every change applied, no fault, no kick at any switch in the host's
    telemetry, and the rig's own log shows no step of applied voltage above the slew step.  The axes'
    band 5 s after a switch is checked where the loop kept its periods (this machine's load is not the
    handover's: missed periods are what the timing fault is for).  The guards are widened as in the other
    real-time suites (stale 0.5 s, the rig's watchdog 1 s); a flight this machine still held off the CPU
    until the beam was lost is accepted only as tests._runs says, with what it flew checked."""
    from tests._runs import completed_or_stopped_by_the_machine, write_config
    rig_cfg = tmp_path / "rig.toml"
    rig_cfg.write_text((REPO / "configs" / "rigs" / "quanser.toml").read_text() + "\n[firmware]\nwatchdog_ms = 1000.0\n")
    rig = Child([sys.executable, "-m", "firmware_sim", "--config", str(rig_cfg), "--bus", "serial:pty",
                 "--log-dir", str(tmp_path / "rig")])
    port = rig.wait_for_line("serial port", timeout=20).split()[-1]
    rig.wait_for_line("ready", timeout=20)
    (tmp_path / "operate-hold.toml").write_text(SCENARIO)
    cfg = write_config(tmp_path, "adrc", scenario=str(tmp_path / "operate-hold.toml"),
                       extra="[safety]\nstale_ticks = 250\n")
    host, sock, log = _fly(tmp_path, str(cfg), clock="realtime", duration=60.0, bus=f"serial:{port}")
    switches = []
    sp = None
    try:
        try:
            _switch_along(sock, host, CHAIN, 7.0, 5.5, switches)
            sp = _ask(sock, "set_reference", elevation=0.1)
            assert sp["ok"], sp
            _until(sock, sp["t"] + 2.0, host)
            _stop(sock, host)
        except (AssertionError, OSError):
            code = host.proc.wait(timeout=30)
            if code == 0 or completed_or_stopped_by_the_machine(code, summary(log), 500.0, host.stderr_text()):
                raise
    finally:
        host.terminate()
        rig.terminate()
    s = summary(log)
    stopped = s["exit_reason"] == "stopped by heli-hil ctl stop"
    assert stopped or s["faults"], s["faults"]
    assert not stopped or s["faults"] == [], s["faults"]
    rows = telemetry(log)
    with open(log / "timing.csv", newline="") as fh:
        missed = [int(r["missed_total"]) for r in csv.DictReader(fh)]
    for tick, what in switches:
        end = tick + int(5.0 * 500)
        if end < len(rows):
            _check_switch(rows, tick, 500.0, what, held=missed[end] == missed[tick])
    if sp is not None:
        assert all(r["input_elevation"] == 0.1 for r in rows[sp["tick"]:])
    # the rig's own log: each command it applied within the slew step of the one it applied before (the
    # commands, not its samples: a rig sample held off the CPU takes two commands' steps at once; and
    # before the safe stop, whose 0 V is a step by design)
    with open(tmp_path / "rig" / "rig_rx.csv", newline="") as fh:
        applied = [(float(r["a"]), float(r["b"])) for r in csv.DictReader(fh)
                   if r["frame"] == "MotorCommand" and r["verdict"] == "applied"]
    flown = [v for v in applied[:-1]] if applied and applied[-1] == (0.0, 0.0) else applied
    steps = [max(abs(b[0] - a[0]), abs(b[1] - a[1])) for a, b in zip(flown, flown[1:])]
    assert steps and max(steps) <= SLEW_STEP_V + 0.002, max(steps)   # (the log's 1 mV, twice)


def test_a_set_point_shows_from_the_tick_the_answer_names(tmp_path):
    """Lockstep, so a flight is the same every time: the flight with a set-point step equals the flight
    without it row for row up to the tick the answer names, and from that row on the set-point is the
    reference input."""
    host, sock, log = _fly(tmp_path / "b", "adrc")
    try:
        _until(sock, 6.0, host)
        ref = _ask(sock, "set_reference", elevation=math.radians(5.0))
        assert ref["ok"], ref
        _until(sock, ref["t"] + 2.0, host)
        end = _stop(sock, host)
    finally:
        host.terminate()
    n = ref["tick"]
    lines = _same_rows_until(log, _plain_flight(tmp_path / "a", "adrc", end["t"]), n)
    plain_lines = (tmp_path / "a" / "l" / "telemetry.csv").read_text().splitlines()
    assert lines[n + 1] != plain_lines[n + 1]
    rows = telemetry(log)
    assert rows[n - 1]["input_elevation"] == pytest.approx(0.15)
    assert all(r["input_elevation"] == pytest.approx(math.radians(5.0)) for r in rows[n:end["tick"]])
    ev = [e for e in _events(log) if e["outcome"] == "applied" and e["request"].startswith("set")]
    assert [int(e["tick"]) for e in ev] == [n] and summary(log)["operate"]["applied"] == 2   # (and the stop)


def _pitch_iae(rows: list[dict], tick: int, seconds: float = 3.0) -> float:
    """rad s: the pitch's absolute error against the shaped reference it follows, over ``seconds`` from ``tick``."""
    return sum(abs(r["pitch"] - r["ref_pitch"]) for r in rows[tick:tick + int(seconds * 500)]) / 500.0


def test_a_gain_change_flies_the_law_with_the_new_gain(tmp_path):
    """ADRC's pitch bandwidth from 3.5 to 1.0 rad/s in flight, then a pitch step of 0.1 rad: the pitch
    follows its shaped reference with more than twice the error (IAE over 3 s) of the same step in a
    flight without the change (measured: 2.6 times; lockstep, so the same every run): the law with the
    new gain flies, and the channel's status says so."""
    def flight(d: Path, gain: bool) -> float:
        host, sock, log = _fly(d, "adrc")
        try:
            t = 6.0
            if gain:
                _until(sock, t, host)
                a = _ask(sock, "set_gain", omega_c_pitch=1.0)
                assert a["ok"], a
                st = _ask(sock, "status")
                assert st["params"]["omega_c_pitch"]["value"] == 1.0, st["params"]["omega_c_pitch"]
                t = a["t"] + 2.0
            _until(sock, t, host)
            step = _ask(sock, "set_reference", pitch=0.1)
            assert step["ok"], step
            _until(sock, step["t"] + 3.5, host)
            _stop(sock, host)
        finally:
            host.terminate()
        return _pitch_iae(telemetry(log), step["tick"])

    slow, fast = flight(tmp_path / "gain", True), flight(tmp_path / "plain", False)
    print(f"pitch IAE over 3 s after a 0.1 rad step: {slow:.5f} rad s with omega_c_pitch 1.0, {fast:.5f} with 3.5")
    assert slow > 2.0 * fast, (slow, fast)


BAD_REQUESTS = [
    b"not json\n",
    b"[1, 2]\n",
    b'{"op": "fly"}\n',
    b'{"op": "status", "extra": 1}\n',
    b'{"op": "set_gain", "args": {"omega_c_pitch": -1}}\n',
    b'{"op": "set_gain", "args": {"no_such_gain": 1}}\n',
    b'{"op": "set_gain", "args": {"omega_c_pitch": "fast"}}\n',
    b'{"op": "set_reference", "args": {"elevation": 1.2}}\n',
    b'{"op": "set_reference", "args": {"pitch": -0.9}}\n',
    b'{"op": "set_reference", "args": {"travel": 1.0}}\n',   # travel is not tracked in this scenario
    b'{"op": "set_reference", "args": {"yaw": 0}}\n',
    b'{"op": "set_reference", "args": {"elevation": NaN}}\n',
    b'{"op": "switch", "args": {"config": "no-such-controller"}}\n',
    b'{"op": "switch", "args": {"config": "/etc/passwd"}}\n',
    b'{"op": "resume", "args": {"axes": ["yaw"]}}\n',
    b'{"op": "resume", "args": {"axes": 0}}\n',
    b'{"op": "set_reference", "args": {"elevation": 1' + b"0" * 400 + b'}}\n',   # no float holds it
    b"[" * 5000 + b"\n",                                                       # nested past the parser
    b" " * 200_000 + b'{"op": "stop"}\n',   # too long: refused, and its tail never read as a request
]


def _raw(sock: Path, payload: bytes, timeout: float = ctl.TIMEOUT_S) -> dict:
    return ctl.send_line(sock, payload, timeout)


def test_refused_requests_leave_the_flight_as_a_flight_without_them(tmp_path):
    """Every malformed or refused request gets one refused answer with its reason, and the telemetry is
    row for row that of the same lockstep flight with no requests, up to the stop that ends both."""
    host, sock, log = _fly(tmp_path / "b", "lqr-pi")
    try:
        _until(sock, 2.0, host)
        answers = [_raw(sock, payload) for payload in BAD_REQUESTS]
        end = _stop(sock, host)
    finally:
        host.terminate()
    for payload, a in zip(BAD_REQUESTS, answers):
        assert a["ok"] is False and a["outcome"] == "refused" and a["detail"], (payload, a)
        assert "\n" not in a["detail"]
    _same_rows_until(log, _plain_flight(tmp_path / "a", "lqr-pi", end["t"]), end["tick"])
    s = summary(log)
    assert s["operate"]["refused"] == len(BAD_REQUESTS) and s["operate"]["applied"] == 1   # (the stop)


def test_a_thousand_random_requests_from_two_clients_during_a_real_time_flight(tmp_path):
    """Two clients send 500 requests each (valid, invalid, malformed, cut off mid-line) while a real-time
    flight on the embedded rig flies (until a stop after the last: however long this machine takes):
    every complete request answered, the flight unharmed, ticks + missed the periods it flew.  (The
    timing fault off, as in every flight of the suite's that is not about it: a flight this machine held
    off the CPU until the beam was lost is accepted only as tests._runs says.)"""
    from tests._runs import completed_or_stopped_by_the_machine, write_config
    (tmp_path / "operate-hold.toml").write_text(SCENARIO)
    cfg = write_config(tmp_path, "adrc", scenario=str(tmp_path / "operate-hold.toml"))
    host, sock, log = _fly(tmp_path, str(cfg), clock="realtime", duration=3600.0)
    counts = {0: 0, 1: 0}
    errors: list = []

    def client(i: int) -> None:
        rnd = random.Random(i)
        try:
            for n in range(500):
                kind = rnd.randrange(6)
                if kind == 0:
                    payload = bytes(rnd.randrange(1, 256) for _ in range(rnd.randrange(1, 80))).replace(b"\n", b"") + b"\n"
                elif kind == 1:
                    payload = b'{"op": "status"}\n'
                elif kind == 2:
                    payload = json.dumps({"op": "set_reference", "args": {
                        "elevation": rnd.uniform(-0.1, 0.25), "pitch": rnd.uniform(-0.1, 0.1)}}).encode() + b"\n"
                elif kind == 3:   # gains in a range the law flies, out of their range, or no such gain
                    key, lo, hi = rnd.choice([("omega_c_pitch", 3.0, 5.0), ("omega_o_pitch", 15.0, 30.0),
                                              ("omega_c_pitch", 201.0, 1e6), ("omega_o_pitch", -5.0, 0.0),
                                              ("bogus", 0.0, 1.0)])
                    payload = json.dumps({"op": "set_gain", "args": {key: rnd.uniform(lo, hi)}}).encode() + b"\n"
                elif kind == 4:
                    payload = rnd.choice(BAD_REQUESTS)
                else:   # a client that vanishes mid-line: no answer owed
                    name, fd = ctl.short_unix_path(sock)
                    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                    try:
                        s.connect(name)
                        s.sendall(b'{"op": "set_ref')
                    finally:
                        s.close()
                        if fd is not None:
                            os.close(fd)
                    continue
                a = _raw(sock, payload, timeout=60.0)
                assert a["outcome"] in ("applied", "refused", "status"), a
                counts[i] += 1
        except Exception as exc:   # noqa: BLE001 - reported by the test below
            errors.append(repr(exc))

    try:
        _until(sock, 3.0, host, timeout=60)
        before = len(_events(log))   # the polls above
        th = [threading.Thread(target=client, args=(i,)) for i in (0, 1)]
        for x in th:
            x.start()
        for x in th:
            x.join(timeout=120)
        resumed = True
        try:
            _ask(sock, "resume")
            _ask(sock, "stop")
        except OSError:   # no flight any more: said below
            resumed = False
        code = host.wait(timeout=90)
    finally:
        host.terminate()
    s = summary(log)
    if code != 0 and not completed_or_stopped_by_the_machine(code, s, 500.0, host.stderr_text()):
        return   # (the requests sent after the stop found no flight: what is owed then is the safe stop)
    assert errors == []
    assert s["exit_reason"] == "stopped by heli-hil ctl stop"
    tm = s["timing"]
    with open(log / "timing.csv", newline="") as fh:
        last_k = int(list(csv.DictReader(fh))[-1]["tick"])
    assert tm["ticks"] + tm["missed"] == last_k + 1   # every period up to the stop flown or counted lost
    answered = sum(counts.values())
    ops = s["operate"]
    assert resumed and ops["requests"] == before + answered + 2        # + the resume and the stop
    assert len(_events(log)) == ops["requests"]


# --- the socket --------------------------------------------------------------------------------------

def test_the_socket_is_the_users_alone_and_goes_with_the_flight(tmp_path):
    host, sock, log = _fly(tmp_path, "adrc")
    try:
        mode = stat.S_IMODE(os.stat(sock).st_mode)
        assert mode == 0o600, oct(mode)
        _stop(sock, host)
    finally:
        host.terminate()
    assert not sock.exists()
    assert summary(log)["operate"]["socket"] == str(sock)


def test_a_file_in_the_sockets_place_is_never_removed_and_the_flight_refused(tmp_path):
    log = tmp_path / "l"
    log.mkdir()
    theirs = log / "control.sock"
    theirs.write_text("someone else's")
    argv = [sys.executable, "-m", "heli_hil", "run", str(REPO / "configs" / "adrc.toml"), "--operate",
            "--duration", "2", "--log-dir", str(log)]
    child = Child(argv)
    assert child.wait(timeout=60) == 2
    err = child.stderr_text().strip().splitlines()
    assert len(err) == 1 and "control.sock" in err[0] and "not removed" in err[0], err
    assert theirs.read_text() == "someone else's"


def test_ctl_says_what_happened_in_one_line_and_its_exit_code(tmp_path):
    host, sock, log = _fly(tmp_path, "adrc")
    try:
        _until(sock, 2.0, host)
        run = lambda *w: Child([sys.executable, "-m", "heli_hil", "ctl", str(log), *w])   # noqa: E731
        ok = run("set", "reference", "elevation=4deg")
        assert ok.wait(timeout=30) == 0
        assert ok.lines[0].startswith("applied at tick ") and len(ok.lines) == 1, ok.lines
        no = run("set", "reference", "elevation=80deg")
        assert no.wait(timeout=30) == 1
        assert no.lines[0].startswith("refused") and "soft limits" in no.lines[0], no.lines
        bad = run("set", "reference", "elevation")
        assert bad.wait(timeout=30) == 2 and "NAME=VALUE" in bad.stderr_text()
        st = run("status")
        assert st.wait(timeout=30) == 0 and st.lines[0].startswith("flight: ") and "(0.0698132 rad)" in st.lines[0], \
            st.lines
        _stop(sock, host)
    finally:
        host.terminate()
    gone = Child([sys.executable, "-m", "heli_hil", "ctl", str(log), "status"])
    assert gone.wait(timeout=30) == 2 and "no such control socket" in gone.stderr_text()


TRAVEL_SCENARIO = """
[scenario]
name = "operate-travel"
duration_s = 1000.0
travel_from_s = 5.0
[[scenario.elevation]]
kind = "step"
value = 0.0
[[scenario.travel]]
kind = "ramp"                 # the beam turning at 0.3 rad/s from 5 s on (travel has no stops)
start = 5.0
end = 1000.0
value = 298.5
"""
TRAVEL_CHAIN = ("adrc", "fuzzy-pi", "backstepping", "lqr-pi", "pid", "fuzzy", "pid-pi")
#: rad a tick: the pitch reference's steps after a switch under the travel loop.  Turning at 0.3 rad/s
#: the flying laws move it by at most 0.03 deg a tick; an incoming law whose travel-rate filter started
#: at rest (or at another filter's lag) ramps it by 0.3 deg a tick (measured: 9 deg in the first 0.1 s)
REF_PITCH_STEP_RAD = math.radians(0.1)


def test_switches_while_the_travel_loop_moves_the_beam(tmp_path):
    """Under the travel loop, with the beam turning (a travel ramp of 0.3 rad/s): the
    voltages unchanged at the switch tick and at most a quarter of the slew step a tick for 0.2 s after,
    and the pitch reference the incoming travel loop makes continuing from the flying one's (its rate
    filter starts at the measured travel rate, its integrator, where it has one, at the flying pitch
    reference, what it cannot carry handed over decaying): no more than REF_PITCH_STEP_RAD a tick over the
    0.5 s after the switch (the tick itself excepted: the rig maker's LQR makes no pitch reference under
    the travel loop, and the one logged for it is 0)."""
    host, sock, log = _fly(tmp_path, "pid-pi", scenario=TRAVEL_SCENARIO)
    switches = []
    try:
        _switch_along(sock, host, TRAVEL_CHAIN, 12.0, 5.0, switches)
        _stop(sock, host)
    finally:
        host.terminate()
    s = summary(log)
    assert s["faults"] == [], s["faults"]
    rows = telemetry(log)
    for tick, what in switches:
        assert abs(rows[tick]["travel_rate"]) > 0.05, (what, rows[tick]["travel_rate"])   # it was turning
        _check_switch(rows, tick, 500.0, what, held=False)
        steps = [abs(rows[k]["ref_pitch"] - rows[k - 1]["ref_pitch"]) for k in range(tick + 1, tick + 250)]
        natural = max(abs(rows[k]["ref_pitch"] - rows[k - 1]["ref_pitch"]) for k in range(tick - 250, tick))
        assert max(steps) <= REF_PITCH_STEP_RAD, (what, math.degrees(max(steps)))
        jump = abs(rows[tick]["ref_pitch"] - rows[tick - 1]["ref_pitch"])
        print(f"{what}: travel rate {rows[tick]['travel_rate']:.3f} rad/s, ref_pitch step max after "
              f"{math.degrees(max(steps)):.3f} deg (before {math.degrees(natural):.3f}), at the switch "
              f"{math.degrees(jump):.3f} deg")
