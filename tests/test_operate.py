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
start = 1.0
value = 0.05
"""


def _events(log_dir: Path) -> list[dict]:
    with open(log_dir / "events.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def _fly(tmp_path: Path, config: str, *, clock: str = "lockstep", duration: float = 1000.0, bus=None,
         log_dir=None, extra=()) -> tuple[Child, Path, Path]:
    tmp_path.mkdir(parents=True, exist_ok=True)
    sc = tmp_path / "operate-hold.toml"
    sc.write_text(SCENARIO)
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


def _stop(sock: Path, host: Child) -> dict:
    a = _ask(sock, "stop")
    assert a["ok"], a
    assert host.wait(timeout=60) == 0, host.stderr_text()[-3000:]
    return a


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
#: the axes' band 5 s after a switch in lockstep: 0.5 deg, six encoder counts (measured over the 72
#: switches: within 0.38 deg, the paper's fuzzy law's slow elevation integral the farthest; every other
#: law within 0.06 deg).  In real time, 1 deg: the same flights, with the jitter of a real loop
BAND_RAD = math.radians(0.5)
BAND_REALTIME_RAD = math.radians(1.0)


def _check_switch(rows: list[dict], tick: int, rate: float, what: str, held: bool = True,
                  band: float = BAND_RAD) -> None:
    """At the tick a switch was applied the voltages are the last tick's (the handover: the incoming law's
    first output is what was applied), and over the next 0.2 s they move by at most a quarter of the slew
    step a tick (a law switched in cold asks for more than half of it at once: the first test above);
    5 s later (``held``) elevation and pitch within BAND_RAD of their references."""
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
    switches = []
    t = 8.0
    try:
        for other in others:
            for target in (other, first):
                _until(sock, t, host)
                a = _ask(sock, "switch", config=target)
                assert a["ok"] and a["outcome"] == "applied", a
                switches.append((a["tick"], f"{first}->{target}" if target == other else f"{other}->{first}"))
                t = a["t"] + HOLD_S
        _until(sock, t, host)
        _stop(sock, host)
    finally:
        host.terminate()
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
            t = 7.0
            for target in CHAIN:
                _until(sock, t, host)
                a = _ask(sock, "switch", config=target)
                assert a["ok"], a
                switches.append((a["tick"], target))
                t = a["t"] + 5.5
            _until(sock, t, host)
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
            _check_switch(rows, tick, 500.0, what, held=missed[end] == missed[tick], band=BAND_REALTIME_RAD)
    if sp is not None:
        assert all(r["input_elevation"] == 0.1 for r in rows[sp["tick"]:])
    with open(tmp_path / "rig" / "rig_log.csv", newline="") as fh:
        rig_rows = list(csv.DictReader(fh))
    # (while armed: the safe stop's 0 V is a step by design)
    steps = [max(abs(float(b["cmd_front"]) - float(a["cmd_front"])), abs(float(b["cmd_back"]) - float(a["cmd_back"])))
             for a, b in zip(rig_rows, rig_rows[1:]) if a["armed"] == b["armed"] == "1"]
    assert steps and max(steps) <= SLEW_STEP_V + 1e-6, max(steps)


def test_a_set_point_and_a_gain_change_show_from_the_tick_the_answer_names(tmp_path):
    """Lockstep, so a flight is the same every time: the flight with a set-point step and a gain change
    equals the flight without them row for row up to the tick each answer names, and differs from there
    (the set-point in input_elevation from that row; the gain in the voltages)."""
    plain_host, _, plain_log = _fly(tmp_path / "a", "adrc", duration=14.0)
    assert plain_host.wait(timeout=120) == 0, plain_host.stderr_text()[-2000:]
    host, sock, log = _fly(tmp_path / "b", "adrc", duration=14.0)
    try:
        _until(sock, 6.0, host)
        ref = _ask(sock, "set_reference", elevation=math.radians(5.0))
        assert ref["ok"], ref
        _until(sock, ref["t"] + 3.0, host)
        gain = _ask(sock, "set_gain", omega_c_pitch=5.0)
        assert gain["ok"], gain
        assert host.wait(timeout=120) == 0, host.stderr_text()[-2000:]
    finally:
        host.terminate()
    plain, rows = telemetry(plain_log), telemetry(log)
    n = ref["tick"]
    lines = (log / "telemetry.csv").read_text().splitlines()
    plain_lines = (plain_log / "telemetry.csv").read_text().splitlines()
    assert lines[:n + 1] == plain_lines[:n + 1] and lines[n + 1] != plain_lines[n + 1]   # (+1: the header)
    assert rows[n - 1]["input_elevation"] == pytest.approx(0.15)
    assert all(r["input_elevation"] == pytest.approx(math.radians(5.0)) for r in rows[n:])
    g = gain["tick"]
    assert g > n
    assert rows[g - 1]["v_front"] != rows[g]["v_front"] or rows[g + 1]["v_front"] != rows[g + 2]["v_front"]
    assert summary(log)["operate"]["applied"] == 2
    ev = [e for e in _events(log) if e["outcome"] == "applied"]
    assert [int(e["tick"]) for e in ev] == [n, g]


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
]


def _raw(sock: Path, payload: bytes) -> dict:
    return ctl.send_line(sock, payload)


def test_refused_requests_leave_the_flight_as_a_flight_without_them(tmp_path):
    """Every malformed or refused request gets one refused answer with its reason, and the telemetry is
    byte for byte that of the same lockstep flight with no requests."""
    plain_host, _, plain_log = _fly(tmp_path / "a", "lqr-pi", duration=10.0)
    assert plain_host.wait(timeout=120) == 0
    host, sock, log = _fly(tmp_path / "b", "lqr-pi", duration=10.0)
    answers = []
    try:
        _until(sock, 2.0, host)
        for payload in BAD_REQUESTS:
            answers.append(_raw(sock, payload))
        assert host.wait(timeout=120) == 0
    finally:
        host.terminate()
    for payload, a in zip(BAD_REQUESTS, answers):
        assert a["ok"] is False and a["outcome"] == "refused" and a["detail"], (payload, a)
        assert "\n" not in a["detail"]
    assert (log / "telemetry.csv").read_bytes() == (plain_log / "telemetry.csv").read_bytes()
    s = summary(log)
    assert s["operate"]["refused"] == len(BAD_REQUESTS) and s["operate"]["applied"] == 0


def test_a_thousand_random_requests_from_two_clients_during_a_real_time_flight(tmp_path):
    """Two clients send 500 requests each (valid, invalid, malformed, cut off mid-line) while a real-time
    flight on the embedded rig flies: every complete request answered, the flight unharmed, ticks + missed
    the flight's periods.  (The timing fault off, as in every flight of the suite's that is not about it: a
    flight this machine held off the CPU until the beam was lost is accepted only as tests._runs says.)"""
    from tests._runs import completed_or_stopped_by_the_machine, write_config
    (tmp_path / "operate-hold.toml").write_text(SCENARIO)
    cfg = write_config(tmp_path, "adrc", scenario=str(tmp_path / "operate-hold.toml"))
    host, sock, log = _fly(tmp_path, str(cfg), clock="realtime", duration=25.0)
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
                a = _raw(sock, payload)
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
        except OSError:   # no flight any more: said below
            resumed = False
        code = host.wait(timeout=90)
    finally:
        host.terminate()
    s = summary(log)
    if not completed_or_stopped_by_the_machine(code, s, 500.0, host.stderr_text()):
        return   # (the requests sent after the stop found no flight: what is owed then is the safe stop)
    assert errors == []
    assert s["exit_reason"] == "duration"
    tm = s["timing"]
    assert tm["ticks"] + tm["missed"] == tm["expected"]
    answered = sum(counts.values())
    ops = s["operate"]
    assert resumed and ops["requests"] == before + answered + 1        # + the resume
    assert len(_events(log)) == ops["requests"]


# --- the socket --------------------------------------------------------------------------------------

def test_the_socket_is_the_users_alone_and_goes_with_the_flight(tmp_path):
    host, sock, log = _fly(tmp_path, "adrc", duration=3.0)
    try:
        mode = stat.S_IMODE(os.stat(sock).st_mode)
        assert mode == 0o600, oct(mode)
        assert host.wait(timeout=60) == 0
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
