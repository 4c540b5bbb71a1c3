"""One sender, commands that land, sends that fail, limits in time (issue 10).

The host stops (``second_sender``, exit 1, safe stop) on a MotorCommand, Enable or HostHeartbeat
it did not send, or when the rig says it saw a second sender; on ``commands_not_applied`` when
RigStatus.applied_seq does not follow what it sent; on ``tx_errors`` when the transport refuses
its sends.  The bus cases run heli-rig in another process on a python-can-remote hub with a third
node on it; the rest run in lockstep on the embedded rig, with the fault put into the transport.
Every case checks the rig's own log: the rogue's voltage never held, 0 V and disarmed at the end.

The second-process tests give the rig a 1 s watchdog and the host a 1 s stale limit (as
test_runtime_realtime does, more so) and generous rate limits: a loaded machine stalling either
process must not turn the fault under test into another one.
"""
from __future__ import annotations

import csv
import json
import math
import sys
import time

import pytest

from drivers import protocol as P
from drivers.transport import TransportStats, open_transport
from heli_hil import runner
from heli_hil.config import SafetyConfig, load_config
from heli_hil.rig_link import OWN_MEMORY, RigLink
from heli_hil.safety import APPLY_TIMEOUT_S, STATUS_TIMEOUT_S, TX_ERROR_LIMIT, Fault, Supervisor
from tests._cores import core_line
from tests._procs import Child
from tests._runs import RIGS, rig_log, summary, write_config
from tests.test_runtime_safety import _assert_rig_left_safe, _assert_safe_stop, _start_host, _wait_flying

#: 500 periods (1 s at 500 Hz; the status and applied-command limits follow it): a shared 2-core
#: machine has held a hub's frames for 200 ms.  A hub on a loaded machine delivers encoder frames in
#: bunches, and the rates estimated from a bunch spike: rate limits are not under test here either.
HOST_EXTRA = ("[safety]\nstale_ticks = 500\nelevation_rate_limit_deg_s = 1000.0\n"
              "pitch_rate_limit_deg_s = 2000.0\ntravel_rate_limit_deg_s = 2000.0\n")
ROGUE_V = (17.777, 18.333)   # no command of the host's slew ramp (steps of 2 or 4 V from 0)

#: every test here runs on both firmware cores, the Python and the C one (tests/conftest.py); heli-rig
#: processes get the core in their rig file (_rig_on)
pytestmark = pytest.mark.usefixtures("firmware_core")


def _rig_on(tmp_path, bus: str, rate_hz: float = 1000.0) -> Child:
    cfg = tmp_path / "rig.toml"
    cfg.write_text((RIGS / "quanser.toml").read_text()
                   + f"\n[firmware]\n{core_line()}watchdog_ms = 1000.0\nsample_rate_hz = {rate_hz}\n")
    rig = Child([sys.executable, "-m", "firmware_sim", "--config", str(cfg), "--bus", bus,
                 "--log-dir", str(tmp_path / "rig")])
    rig.wait_for_line("ready", timeout=20)
    return rig


def _rig_rx(log_dir) -> list[dict]:
    with open(log_dir / "rig_rx.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def _runs(rows, volts) -> list[int]:
    """Lengths of the runs of consecutive rig samples applying exactly ``volts``."""
    runs, n = [], 0
    for r in rows:
        if (r["v_front"], r["v_back"]) == volts:
            n += 1
        elif n:
            runs.append(n)
            n = 0
    return runs + ([n] if n else [])


def _held(rx: list[dict], volts) -> list[float]:
    """Rig time (s) each rogue voltage was applied for: from its 'applied' row in rig_rx.csv to the next
    row that changed what the motors got (another command applied, a disarm, the second-sender latch)."""
    out = []
    for i, r in enumerate(rx):
        if r["frame"] == "MotorCommand" and r["verdict"] == "applied" and (float(r["a"]), float(r["b"])) == volts:
            nxt = next((q for q in rx[i + 1:] if q["verdict"] in ("applied", "disarmed", "second_sender", "estop")),
                       None)
            out.append(math.inf if nxt is None else float(nxt["t"]) - float(r["t"]))
    return out


# --- a third node on the bus ------------------------------------------------------------------

@pytest.mark.parametrize("host_hz,rig_hz", [(500.0, 500.0), (1000.0, 500.0), (500.0, 1000.0)])
def test_a_rogue_sender_on_the_hub_stops_the_host_and_never_flies_the_rig(tmp_path, can_hub, host_hz, rig_hz):
    """The issue's attack: a third node that listens to the host's MotorCommands and answers each with
    its own (about 18 V both motors, sequence one ahead).  Its first frame may be the next expected
    one, and nothing tells it from the host's: the rig applies it.  The host's next frame (the same
    sequence with another payload: the rig latches second_sender, 0 V) or the host's safe stop ends
    it: at most that one frame is applied, and what ends it is the host's.  How long it is held is
    the host's period plus however late the host and the hub are on this machine (printed: a figure,
    not a bound), and the rig's own log shows it on no more samples than that interval can touch.
    The host stops on the first foreign frame it sees."""
    bus = can_hub.spec
    rig = _rig_on(tmp_path, bus, rig_hz)
    rogue_sent = 0
    try:
        cfg = write_config(tmp_path, duration=30.0, extra=HOST_EXTRA)
        host = Child([sys.executable, "-m", "heli_hil", "run", str(cfg), "--bus", bus, "--rate", str(host_hz),
                      "--log-dir", str(tmp_path / "l")])
        _wait_flying(tmp_path / "l")
        time.sleep(1.0)
        with open_transport(bus) as rogue:
            end = time.monotonic() + 5.0
            while host.proc.poll() is None and time.monotonic() < end:
                f = rogue.recv(0.01)
                if f is not None and f[0] == P.MOTOR_COMMAND:
                    _, _, seq, ref = P.decode_motor_command(f[1])
                    rogue.send(P.MOTOR_COMMAND, P.encode_motor_command(*ROGUE_V, (seq + 1) & 0xFFFF, ref))
                    rogue_sent += 1
        assert host.proc.wait(timeout=20) == 1, host.stderr_text()
        s = _assert_safe_stop(tmp_path / "l", "second_sender")
    finally:
        rig.terminate()
    assert rogue_sent >= 1
    assert "MotorCommand" in s["faults"][0]["detail"]
    rows = rig_log(tmp_path / "rig")
    rx = _rig_rx(tmp_path / "rig")
    held = _held(rx, ROGUE_V)
    rs = json.loads((tmp_path / "rig" / "rig_summary.json").read_text())
    # in the rig's clock: its first rogue frame, and the host's safe-stop disarm (the host saw the rogue
    # through the hub, stopped, and its disarm came back through the hub)
    t_rogue = next(float(r["t"]) for r in rx if r["frame"] == "MotorCommand" and float(r["a"]) == ROGUE_V[0])
    t_disarm = next(float(r["t"]) for r in rx if r["frame"] == "Enable" and r["a"] == str(P.CMD_DISARM))
    print(f"host {host_hz:g} Hz, rig {rig_hz:g} Hz: rogue frames sent {rogue_sent}, applied {len(held)}, "
          f"held {[round(h * 1e3, 2) for h in held]} ms, rig samples with the rogue's voltage "
          f"{_runs(rows, ROGUE_V)}, rig latched second_sender {rs['counters']['second_senders']}x, "
          f"host's disarm at the rig {(t_disarm - t_rogue) * 1e3:.1f} ms after the rogue's first frame")
    assert t_disarm > t_rogue                  # the host's safe stop came after (and because of) the rogue
    assert len(held) <= 1                      # at most its first frame, never another
    if held:
        # what ended it is the host's: its next command (the rogue's sequence with the host's payload,
        # which latches second_sender) or its safe stop's disarm, never another applied frame
        i = next(i for i, r in enumerate(rx) if r["frame"] == "MotorCommand" and r["verdict"] == "applied"
                 and (float(r["a"]), float(r["b"])) == ROGUE_V)
        end = next(q for q in rx[i + 1:] if q["verdict"] in ("applied", "disarmed", "second_sender", "estop"))
        assert end["verdict"] in ("second_sender", "disarmed"), end
        assert end["frame"] == "Enable" or (float(end["a"]), float(end["b"])) != ROGUE_V, end
        # The rogue's voltage is on exactly the rig samples run between the rig taking its frame and taking
        # what ended it (rig_rx.csv's sample: the sample each took effect before), and on no other
        k_on, k_off = int(rx[i]["sample"]), int(end["sample"])
        on = [int(r["sample"]) for r in rows if (r["v_front"], r["v_back"]) == ROGUE_V]
        assert on == list(range(k_on, k_off)), (k_on, k_off, on)
        # When the rig took both frames on time (no sample later than its arrival stamp had run yet: the
        # rig process was not catching samples up), that is the sample instants in the interval the stamps
        # span: an interval of length h holds at most floor(h * rig_hz) + 1 of them (the stamps are logged to
        # 1 us: 1e-3 of a period of slack).  A rig process held off the CPU runs its due samples at once when
        # it is back, so a frame that arrived meanwhile lands later than its stamp: then only the above holds.
        T_rig = 1.0 / rig_hz
        if all((k - 1) * T_rig <= float(r["t"]) + 1e-6 for r, k in ((rx[i], k_on), (end, k_off))):
            assert k_off - k_on <= math.floor(held[0] * rig_hz + 1e-3) + 1, (held, k_on, k_off)
    else:
        assert _runs(rows, ROGUE_V) == []
    assert rows[-1]["v_front"] == 0.0 and rows[-1]["v_back"] == 0.0 and rows[-1]["armed"] == 0
    assert rs["armed"] is False and rs["voltages"] == [0.0, 0.0]


def test_one_rogue_frame_30000_ahead_on_the_hub_is_never_applied(tmp_path, can_hub):
    bus = can_hub.spec
    rig = _rig_on(tmp_path, bus)
    try:
        cfg = write_config(tmp_path, duration=30.0, extra=HOST_EXTRA)
        host = _start_host(cfg, tmp_path / "l", bus)
        _wait_flying(tmp_path / "l")
        time.sleep(1.0)
        with open_transport(bus) as rogue:
            end = time.monotonic() + 10.0
            while (f := rogue.recv(0.1)) is None or f[0] != P.MOTOR_COMMAND:
                assert time.monotonic() < end and host.proc.poll() is None, host.stderr_text()
            seq = P.decode_motor_command(f[1])[2]
            # voltages no command of the host's takes (15.0 V, used before, its take-off passes through)
            rogue.send(P.MOTOR_COMMAND, P.encode_motor_command(*ROGUE_V, (seq + 30000) & 0xFFFF, 0))
        assert host.proc.wait(timeout=20) == 1, host.stderr_text()
        _assert_safe_stop(tmp_path / "l", "second_sender")   # the host saw it on the bus
    finally:
        rig.terminate()
    rs = json.loads((tmp_path / "rig" / "rig_summary.json").read_text())
    assert rs["counters"]["out_of_window"] == 1 and rs["counters"]["second_senders"] == 0
    rows = rig_log(tmp_path / "rig")
    assert _runs(rows, ROGUE_V) == []                    # not for one sample
    assert rows[-1]["v_front"] == 0.0 and rows[-1]["armed"] == 0


# --- in lockstep, the fault put into the embedded rig's transport ----------------------------------

def _patch_sim(monkeypatch, wrap) -> None:
    """Make the runner hand ``wrap(sim, clock)`` the embedded rig's transport and the loop's clock
    before the flight."""
    real = runner._open_sim

    def open_sim(cfg, clock, log_dir):
        sim = real(cfg, clock, log_dir)
        wrap(sim, clock)
        return sim
    monkeypatch.setattr(runner, "_open_sim", open_sim)


class _FlightClock:
    """The rig time of the host's first MotorCommand: the flight's t = 0 in the embedded rig's clock."""

    def __init__(self, sim) -> None:
        self.t0 = None
        self.sim = sim

    def seen(self, frame_id) -> float | None:
        if frame_id == P.MOTOR_COMMAND and self.t0 is None:
            self.t0 = self.sim._now
        return None if self.t0 is None else self.sim._now - self.t0


def test_the_rig_reporting_a_second_sender_stops_the_host(tmp_path, monkeypatch):
    """A second sender only the rig sees (a serial line, a frame the host missed): at t = 2 s a frame
    with the host's next sequence and another payload reaches the rig; it latches second_sender and
    the host stops on its status."""
    def wrap(sim, _clock):
        fw, clock, real_send = sim.firmware, _FlightClock(sim), sim.send
        state = {"done": False}

        def send(fid, payload):
            t = clock.seen(fid)
            if fid == P.MOTOR_COMMAND and not state["done"] and t is not None and t >= 2.0:
                state["done"] = True
                seq = P.decode_motor_command(payload)[2]
                fw.receive(P.MOTOR_COMMAND, P.encode_motor_command(*ROGUE_V, seq, 0), sim._now)
            real_send(fid, payload)
        sim.send = send
    _patch_sim(monkeypatch, wrap)
    cfg = load_config(write_config(tmp_path), log_dir=str(tmp_path / "l"))
    assert runner.run(cfg) == 1
    s = _assert_safe_stop(tmp_path / "l", "second_sender")
    assert "the rig reports" in s["faults"][0]["detail"] and 2.0 <= s["faults"][0]["t"] <= 2.0 + 0.006
    rows = rig_log(tmp_path / "l")
    assert sum(1 for r in rows if (r["v_front"], r["v_back"]) == ROGUE_V) <= 1
    _assert_rig_left_safe(tmp_path / "l")


def test_commands_that_do_not_land_stop_the_host_in_100_ms(tmp_path, monkeypatch):
    """From t = 2 s the link loses every MotorCommand (and says nothing); heartbeats still arrive and
    keep the rig's watchdog fed.  RigStatus.applied_seq stops following: commands_not_applied."""
    def wrap(sim, _clock):
        clock, real_send = _FlightClock(sim), sim.send

        def send(fid, payload):
            t = clock.seen(fid)
            if fid == P.MOTOR_COMMAND and t is not None and t >= 2.0:
                return                               # lost on the way
            real_send(fid, payload)
        sim.send = send
    _patch_sim(monkeypatch, wrap)
    cfg = load_config(write_config(tmp_path), log_dir=str(tmp_path / "l"))
    assert runner.run(cfg) == 1
    s = _assert_safe_stop(tmp_path / "l", "commands_not_applied")
    t = s["faults"][0]["t"]
    # the first status 100 ms after the first lost command (statuses every 20 ms)
    assert 2.0 + APPLY_TIMEOUT_S <= t <= 2.0 + APPLY_TIMEOUT_S + 0.025, t
    rs = json.loads((tmp_path / "l" / "rig_summary.json").read_text())
    assert rs["counters"]["watchdog_trips"] == 0 and rs["counters"]["heartbeat_feeds"] > 0
    _assert_rig_left_safe(tmp_path / "l")


def test_send_errors_are_counted_in_the_summary_and_a_fault_past_the_limit(tmp_path, monkeypatch):
    """From t = 2 s the transport refuses every send (a full queue, bus off): counted, not swallowed,
    and more than TX_ERROR_LIMIT of them within a second stops the flight (tx_errors)."""
    def wrap(sim, _clock):
        clock, real_send = _FlightClock(sim), sim.send
        state = {"on": True}

        def send(fid, payload):
            t = clock.seen(fid)
            if state["on"] and t is not None and t >= 2.0:
                if fid == P.ENABLE:                  # the safe stop's disarm gets through again
                    state["on"] = False
                else:
                    sim.stats.tx_errors += 1
                    return
            real_send(fid, payload)
        sim.send = send
    _patch_sim(monkeypatch, wrap)
    cfg = load_config(write_config(tmp_path), log_dir=str(tmp_path / "l"))
    assert runner.run(cfg) == 1
    s = _assert_safe_stop(tmp_path / "l", "tx_errors")
    assert s["frames"]["tx_errors"] > TX_ERROR_LIMIT
    assert s["faults"][0]["t"] < 2.0 + (TX_ERROR_LIMIT + 3) / s["rate_hz"]   # one command a tick refused
    _assert_rig_left_safe(tmp_path / "l")


def test_a_clean_flight_reports_zero_tx_errors_and_no_foreign_frames(tmp_path):
    cfg = load_config(write_config(tmp_path, duration=2.0), log_dir=str(tmp_path / "l"))
    assert runner.run(cfg) == 0
    fr = summary(tmp_path / "l")["frames"]
    assert fr["tx_errors"] == 0 and fr["foreign_host_frames"] == 0
    assert fr["rig_applied_seq_last"] == fr["commands_sent"] % 65536


# --- the link on its own ---------------------------------------------------------------------------

class _Echo:
    """A transport that returns what is put in its inbox; ``echo`` puts every sent frame there too."""

    spec = "test"

    def __init__(self, echo: bool) -> None:
        self.echo, self.inbox, self.stats = echo, [], TransportStats()

    def send(self, fid, payload):
        if self.echo:
            self.inbox.append((fid, payload, 0.0))

    def recv(self, timeout=0.0):
        return self.inbox.pop(0) if self.inbox else None


def test_an_echo_of_the_hosts_own_frames_is_not_a_second_sender():
    tr = _Echo(echo=True)           # receive_own_messages, a hub that echoes: still one sender
    link = RigLink(tr)
    for _ in range(300):
        link.send_motor(5.0, 5.0)
        link.send_heartbeat(P.HOST_FLYING)
        link.send_enable(P.CMD_ARM)
        link.poll()
    assert link.foreign_frames == 0
    Supervisor(SafetyConfig(), 0.002).check_senders(link)
    tr.inbox.append((P.MOTOR_COMMAND, P.encode_motor_command(6.0, 5.0, link.seq, 0), 0.0))  # not ours
    tr.inbox.append((P.ESTOP, P.encode_estop(1), 0.0))                                   # an e-stop node: fine
    link.poll()
    assert link.foreign_frames == 1
    with pytest.raises(Fault) as exc:
        Supervisor(SafetyConfig(), 0.002).check_senders(link)
    assert exc.value.kind == "second_sender" and "MotorCommand" in exc.value.detail


def test_a_transport_that_never_echoes_leaves_the_link_no_memory_and_any_host_frame_is_foreign():
    """The embedded rig's bus hands back nothing the host sends (drivers.transport.echoes_own_frames): the link
    remembers none of its frames (nothing to tell an echo by), so a host command that does come is another
    node's, even one equal to the host's own; on a transport that may echo, the memory stays bounded."""
    from heli_hil.simbus import SimTransport
    assert SimTransport.echoes_own_frames is False

    class _NoEcho(_Echo):
        echoes_own_frames = False
    tr = _NoEcho(echo=False)
    link = RigLink(tr)
    for _ in range(300):
        link.send_motor(5.0, 5.0, P.HOST_FLYING)
        link.send_heartbeat(P.HOST_FLYING)
        link.send_enable(P.CMD_ARM)
    assert link._own == {}
    tr.inbox.append((P.MOTOR_COMMAND, P.encode_motor_command(5.0, 5.0, link.seq, 0), 0.0))   # the host's own bytes
    link.poll()
    assert link.foreign_frames == 1
    echo = RigLink(_Echo(echo=True))
    for _ in range(300):
        echo.send_motor(5.0, 5.0, P.HOST_FLYING)
        echo.send_enable(P.CMD_ARM)
    assert 0 < len(echo._own) <= OWN_MEMORY


# --- every time limit is a time ------------------------------------------------------------------

class _FakeLink:
    """What Supervisor.check_link reads of a RigLink."""

    def __init__(self) -> None:
        self.foreign_frames, self.foreign_last = 0, None
        self.status_flags, self.status_fault = P.FLAG_ARMED, P.FAULT_NONE
        self.new_sample, self.status_age = True, 0
        self.seq = self.applied_seq = self.commands_sent = 0
        self.transport = _Echo(False)


@pytest.mark.parametrize("skip", [0, 1, 4])
def test_stale_and_status_limits_hold_in_time_when_periods_are_skipped(skip):
    """The loop runs one tick in every ``skip + 1`` periods (the others lost and skipped): the 50 ms
    stale limit still trips 50 ms after the last sample, the 250 ms status limit 250 ms after the last
    status; counted in ticks they became 50 ms x (skip + 1)."""
    dt = 0.002
    sup = Supervisor(SafetyConfig(), dt)          # stale_ticks 25 at 500 Hz: 50 ms
    link = _FakeLink()
    step = dt * (skip + 1)
    t = 0.0
    for _ in range(10):
        sup.check_link(link, t)
        t += step
    t_last = t - step
    link.new_sample = False
    link.status_age = 1
    with pytest.raises(Fault) as exc:
        while t < 10.0:
            sup.check_link(link, t)
            t += step
    assert exc.value.kind == "stale_encoder"
    assert 0.050 - 1e-9 <= t - t_last < 0.050 + step + 1e-9, (skip, t - t_last)
    # the status: samples keep coming, RigStatus does not
    sup = Supervisor(SafetyConfig(), dt)
    link = _FakeLink()
    t = 0.0
    sup.check_link(link, t)
    link.status_age = 1
    with pytest.raises(Fault) as exc:
        while t < 10.0:
            t += step
            sup.check_link(link, t)
    assert exc.value.kind == "rig_status_lost"
    assert STATUS_TIMEOUT_S < t <= STATUS_TIMEOUT_S + step + 1e-9, (skip, t)


def _healthy_flight(sup, link, dt: float, ticks: int) -> float:
    """``ticks`` checks of a flight whose every status reports the command sent the tick before; the
    time of the last check."""
    t = 0.0
    for k in range(1, ticks + 1):
        link.seq = link.commands_sent = k
        link.applied_seq = k - 1
        sup.check_link(link, t)
        t += dt
    return t - dt


def test_a_status_read_after_the_hosts_own_stall_does_not_count_the_stall_against_the_rig():
    """The host is held off the CPU for 1 s: its first check after reads a status the rig sent during the
    stall, before the rig had the host's last command.  That is no evidence that commands are not landing
    (the rig's later statuses say what happened: here its watchdog tripped), and the supervisor must not
    call it that (seen: a stalled host stopped on commands_not_applied, not rig_watchdog).  A rig that
    does stop applying is still caught once the host has run one apply limit since the command."""
    dt = 0.002
    sup = Supervisor(SafetyConfig(), dt)
    link = _FakeLink()
    t = _healthy_flight(sup, link, dt, 200)
    t += 1.0                                      # the stall; then the status sent during it, reporting 199
    sup.check_link(link, t)
    link.status_flags = P.FLAG_WATCHDOG           # the next statuses: the rig's watchdog tripped
    with pytest.raises(Fault) as exc:
        sup.check_link(link, t + dt)
    assert exc.value.kind == "rig_watchdog"
    # the same stall, and then statuses that stay at 199 while the host sends 201, 202, ...: not landing.
    # 200 went out just after the last check before the stall, and the host has run an apply limit since
    # that check once its own checks have covered apply_s beyond the stall (less the periods of the two
    # checks about it)
    sup = Supervisor(SafetyConfig(), dt)
    link = _FakeLink()
    t = _healthy_flight(sup, link, dt, 200) + 1.0
    t_resumed = t
    with pytest.raises(Fault) as exc:
        while t < t_resumed + 1.0:
            sup.check_link(link, t)
            link.seq = link.commands_sent = link.seq + 1
            t += dt
    assert exc.value.kind == "commands_not_applied" and "200 went out" in exc.value.detail, exc.value.detail
    assert sup.apply_s - 2 * dt - 1e-9 <= t - t_resumed <= sup.apply_s + 1e-9, t - t_resumed


def test_stalls_that_recur_cannot_hide_commands_that_do_not_land():
    """A host stalled 150 ms (longer than the 100 ms apply limit) after every 40 ms of flight, against a rig
    that stopped applying: the stalls do not count, the flight between them does, so the fault comes
    once the host has run the apply limit since the first command the rig did not apply."""
    dt = 0.002
    sup = Supervisor(SafetyConfig(), dt)
    link = _FakeLink()
    t = _healthy_flight(sup, link, dt, 100)
    link.applied_seq = link.seq                   # from here the rig applies nothing more
    ran = 0.0
    with pytest.raises(Fault) as exc:
        for _ in range(100):
            for _ in range(20):                   # 40 ms of flight
                t += dt
                ran += dt
                link.seq = link.commands_sent = link.seq + 1
                sup.check_link(link, t)
            t += 0.150                            # and a stall
    assert exc.value.kind == "commands_not_applied"
    assert sup.apply_s <= ran <= sup.apply_s + 2 * 0.040 + 1e-9, ran


@pytest.mark.parametrize("drop,kind,limit", [(P.ENCODERS, "stale_encoder", 0.050),
                                              (P.RIG_STATUS, "rig_status_lost", STATUS_TIMEOUT_S)])
def test_time_limits_hold_in_a_flight_that_skips_periods(tmp_path, monkeypatch, drop, kind, limit):
    """Lockstep on the embedded rig with a stalling clock (as test_runtime_units): from t = 1 s every
    deadline is woken 1.5 periods late, so every other period is lost and skipped; from t = 1.5 s the
    rig's Encoders (or RigStatus) frames stop.  The 50 ms stale limit (stale_ticks 25 at 500 Hz) and
    the 250 ms status limit trip after 50 and 250 ms, not after 25 or 125 executed ticks (100, 500 ms)."""
    period = 0.002

    def wrap(sim, clock):
        fw, fc, real_send, real_advance, real_wait = sim.firmware, _FlightClock(sim), sim.send, None, clock.wait_until
        real_advance = fw.advance

        def send(fid, payload):
            fc.seen(fid)
            real_send(fid, payload)

        def advance(now):
            out = real_advance(now)
            if fc.t0 is not None and now - fc.t0 >= 1.5:
                return [f for f in out if f[0] != drop]
            return out

        def wait_until(t):
            if fc.t0 is not None and t - fc.t0 >= 1.0:
                t += 1.5 * period
            return real_wait(t)
        sim.send, fw.advance, clock.wait_until = send, advance, wait_until
    _patch_sim(monkeypatch, wrap)
    cfg = load_config(write_config(tmp_path), log_dir=str(tmp_path / "l"))
    assert runner.run(cfg) == 1
    s = _assert_safe_stop(tmp_path / "l", kind)
    assert s["timing"]["missed"] > 100                      # periods were skipped: one in two from 1 s on
    after = s["faults"][0]["t"] - 1.5
    slack = 2 * period + (0.020 if drop == P.RIG_STATUS else 0.0)   # one executed tick; a status every 20 ms
    assert limit - slack <= after <= limit + 2 * period, after


def test_a_second_sender_latched_on_the_rig_stops_the_host_while_arming(tmp_path, monkeypatch):
    """A rig that latched second_sender in an earlier flight refuses to arm; the host says why (not an
    arming timeout) and never flies."""
    def wrap(sim, _clock):
        sim.firmware.second_sender = True
    _patch_sim(monkeypatch, wrap)
    cfg = load_config(write_config(tmp_path), log_dir=str(tmp_path / "l"))
    assert runner.run(cfg) == 1
    s = _assert_safe_stop(tmp_path / "l", "second_sender")
    assert s["faults"][0]["phase"] == "arming" and "latched" in s["faults"][0]["detail"]
    assert s["timing"]["ticks"] == 0
    _assert_rig_left_safe(tmp_path / "l")
