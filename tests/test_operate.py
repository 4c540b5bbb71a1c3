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
from pathlib import Path

import pytest

from heli_hil.controllers import make_controller
from heli_hil.config import load_config
from heli_hil.controllers.base import Reference
from heli_hil.handover import HANDOVER_TAU_S
from heli_hil.operate import ctl
from tests._operate import (CONFIGS, HOLD_S, SCENARIO, SLEW_STEP_V, _ask, _check_switch, _events, _fly,
                            _plain_flight, _same_rows_until, _stop, _switch_along, _until, fly_switches_on_a_pty)
from tests._procs import REPO, Child
from tests._runs import summary, telemetry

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


@pytest.mark.parametrize("incoming", ["fuzzy", "fuzzy-pi"])
def test_a_fuzzy_law_taking_over_at_a_rate_spike_keeps_it_out_of_its_integral(incoming):
    """A fuzzy law switched in while the measured elevation rate shows one encoder count's spike
    (0.08 rad/s: a count over a 500 Hz period, filtered) at the reference, then the rate at rest:
    once the spike has gone its output is back at the applied voltages (within 0.05 V after 3 s),
    where an integral that had absorbed the spike's rate term would hold the output off by it."""
    cfg = load_config(REPO / "configs" / f"{incoming}.toml")
    dt = 1.0 / cfg.rate_hz
    ref = Reference(elevation=0.15, pitch=0.0)
    law = make_controller(cfg.controller, cfg.rig.params, dt)
    law.reset()
    applied = (law.lin.v_op + 0.2, law.lin.v_op + 0.2)
    spike = (0.15, 0.0, 0.0, -0.08, 0.0, 0.0)
    law.seed(*spike, ref, *applied)
    law.update(*spike, ref)
    rate_term = law.gain_e * abs(law.map_e(0.0, 0.08 * 180.0 / math.pi) - law.map_e(0.0, 0.0))
    assert rate_term > 0.3, rate_term     # what an integral would keep: the test can fail
    out = law.take_over(*applied, HANDOVER_TAU_S)
    assert out == applied
    for _ in range(int(3.0 / dt)):
        law.applied(*out)
        out = law.update(0.15, 0.0, 0.0, 0.0, 0.0, 0.0, ref)
    assert max(abs(out[0] - applied[0]), abs(out[1] - applied[1])) <= 0.05, (out, applied)


# --- switches in flight ------------------------------------------------------------------------------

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
    5.5 s), then a set-point step (what tests._operate.fly_switches_on_a_pty checks)."""
    fly_switches_on_a_pty(tmp_path, "adrc", CHAIN, 5.5, set_point=0.1)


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
    b'{"op": "switch", "args": {"config": "/dev/null"}}\n',                    # not a regular file
    b'{"op": "switch", "args": {"config": "' + b"x" * 5000 + b'"}}\n',           # a name too long
    b'{"op": "set_reference", "args": {"elevation": 0.1, "elevation": 0.2}}\n',   # one would silently win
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
        assert "\n" not in a["detail"] and "not handled" not in a["detail"], (payload[:100], a)   # each foreseen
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

WARM_CHECK = """
import sys
from heli_hil.config import load_config
from heli_hil.controllers import fuzzy
from heli_hil.operate.channel import ControlChannel
cfg = load_config(sys.argv[1])
assert fuzzy._unit_table.cache_info().currsize == 0, "the map is built already: the test cannot fail"
channel = ControlChannel(cfg, None)
built = fuzzy._unit_table.cache_info()
assert built.currsize == 1, built
channel.prep.switch({"config": "fuzzy-narrow"})
assert fuzzy._unit_table.cache_info().misses == built.misses, fuzzy._unit_table.cache_info()
"""


def test_what_a_design_computes_once_is_done_before_the_flight_not_in_a_switch():
    """The channel designs every shipped config when it is made (before the flight): the fuzzy laws' map
    (about a second of numpy holding the interpreter's lock for tens of milliseconds at a time) is built
    then, in a process flying ADRC, and a switch to a fuzzy law during the flight builds nothing (a first
    switch to one stalled a real-time loop past the rig's watchdog)."""
    p = Child([sys.executable, "-c", WARM_CHECK, str(REPO / "configs" / "adrc.toml")])
    assert p.wait(timeout=120) == 0, p.stderr_text()[-2000:]


def test_the_sockets_name_appears_only_once_it_listens(tmp_path, monkeypatch):
    """The channel binds and listens under a name of its own and only then links the socket into place:
    at the moment ``control.sock`` appears, a client connects (a test that waited for the file and then
    connected was refused under load, the flight between bind and listen)."""
    from heli_hil.operate import channel as ch
    cfg = load_config(REPO / "configs" / "adrc.toml", log_dir=str(tmp_path))
    seen = []
    real_link = os.link

    def link(src, dst):
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            probe.connect(str(src))
            seen.append(("connected", Path(dst).name))
        finally:
            probe.close()
        return real_link(src, dst)

    monkeypatch.setattr(ch.os, "link", link)
    channel = ch.ControlChannel(cfg, None).start()
    try:
        assert seen == [("connected", "control.sock")], seen
        assert stat.S_ISSOCK(os.lstat(tmp_path / "control.sock").st_mode)
        assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".control.sock")] == []
    finally:
        channel.finish()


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
        twice = run("set", "reference", "elevation=5deg", "elevation=10deg")   # (the last silently won)
        assert twice.wait(timeout=30) == 2 and "elevation given twice" in twice.stderr_text()
        digits = run("set", "reference", "elevation=1_0deg")                  # (float() read it as 10)
        assert digits.wait(timeout=30) == 2 and "not an angle" in digits.stderr_text()
        st = run("status")
        assert st.wait(timeout=30) == 0 and st.lines[0].startswith("flight: ") and "(0.0698132 rad)" in st.lines[0], \
            st.lines
        for argv in (("--json", str(log), "status"), (str(log), "status", "--json")):   # wherever it stands
            js = Child([sys.executable, "-m", "heli_hil", "ctl", *argv])
            assert js.wait(timeout=30) == 0 and json.loads(js.lines[0])["outcome"] == "status", js.stderr_text()
        js = run("set", "reference", "elevation=4deg", "--json")
        assert js.wait(timeout=30) == 0 and json.loads(js.lines[0])["outcome"] == "applied", js.stderr_text()
        _stop(sock, host)
    finally:
        host.terminate()
    gone = Child([sys.executable, "-m", "heli_hil", "ctl", str(log), "status"])
    assert gone.wait(timeout=30) == 2 and "no such control socket" in gone.stderr_text()
    (log / "summary.txt").write_text("not a socket")
    plain = Child([sys.executable, "-m", "heli_hil", "ctl", str(log / "summary.txt"), "status"])
    assert plain.wait(timeout=30) == 2 and f"{log / 'summary.txt'}: not a socket" in plain.stderr_text()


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
#: the flying laws move it by at most 0.03 deg a tick (0.06 the variants' feedforward travel loops); an
#: incoming law whose travel-rate filter started at rest (or at another filter's lag) ramps it by 0.3 deg
#: a tick (measured: 9 deg in the first 0.1 s).  Between a feedforward travel loop (the -pi variants,
#: ~0 pitch on a steady ramp) and a published one (its derivative on the measured rate: kd v / |b3|,
#: pinned at its 20 deg limit) the laws differ by up to that limit, which the handover hands over
#: decaying over HANDOVER_TAU_S: 20 deg x 2 ms / 0.5 s = 0.08 deg a tick at first, on top of the law's
#: own 0.03-0.06 (measured: 0.11 deg, pid-pi -> adrc)
REF_PITCH_STEP_RAD = math.radians(0.15)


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
