"""Transports over real buses: python-can virtual, a pty between processes, pyserial loop://,
a python-can-remote hub between processes, slcan over a pty."""
from __future__ import annotations

import os
import time
import uuid

import can
import pytest

import _procs
from drivers import (CanTransport, SerialTransport, TransportError, open_can_bus, open_pty_master,
                     open_transport, protocol as p)
from drivers.serial_framing import encode_frame

N_FRAMES = 200

#: a peer in another process: answers every MotorCommand with an Encoders frame
#: carrying its seq, stops on EStop and prints its counters.
PEER = r'''
import sys
from drivers import open_transport, protocol as p
t = open_transport(sys.argv[1])
print("ready", flush=True)
while True:
    f = t.recv(10.0)
    if f is None:
        print("peer timed out", flush=True)
        break
    fid, data, _ = f
    if fid == p.ESTOP:
        break
    if fid == p.MOTOR_COMMAND:
        vf, vb, seq, ref = p.decode_motor_command(data)
        t.send(p.ENCODERS, p.encode_encoders(seq, -seq, round(vf * 1000), ref))
print(f"stats rx={t.stats.rx} tx={t.stats.tx} rejected={t.stats.rejected}", flush=True)
t.close()
'''

#: a host in another process: N ping-pongs with the peer, then EStop; prints what it saw.
HOST = r'''
import sys
from drivers import open_transport, protocol as p
t = open_transport(sys.argv[1])
n = int(sys.argv[2])
ok = 0
for i in range(n):
    t.send(p.MOTOR_COMMAND, p.encode_motor_command(i / 1000, 0.0, i, i))
    f = t.recv(10.0)
    if f is None or f[0] != p.ENCODERS or p.decode_encoders(f[1]) != (i, -i, i, i):
        break
    ok += 1
t.send(p.ESTOP, p.encode_estop())
print(f"done ok={ok} rx={t.stats.rx} tx={t.stats.tx} rejected={t.stats.rejected}", flush=True)
t.close()
'''


def _stats(line: str) -> dict:
    return {k: int(v) for k, v in (w.split("=") for w in line.split() if "=" in w)}


def _ping_pong(host, n: int = N_FRAMES) -> int:
    """The parent as host against PEER: returns how many replies matched."""
    ok = 0
    for i in range(n):
        host.send(p.MOTOR_COMMAND, p.encode_motor_command(i / 1000, 0.0, i, i))
        f = host.recv(10.0)
        if f is None or f[0] != p.ENCODERS or p.decode_encoders(f[1]) != (i, -i, i, i):
            break  # the peer is gone or wrong: stop here, the caller's assertion shows its output
        ok += 1
    host.send(p.ESTOP, p.encode_estop())
    return ok


def _wait_buffered(fd: int, n: int, timeout: float = 10.0) -> None:
    """Until ``fd`` (a tty) has at least ``n`` bytes waiting to be read (FIONREAD: nothing is read)."""
    import fcntl
    import struct
    import termios
    end = time.monotonic() + timeout
    while (have := struct.unpack("i", fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0"))[0]) < n:
        assert time.monotonic() < end, f"{have} of {n} bytes readable after {timeout} s"
        time.sleep(0.001)


def _returns_none_after_about(t, timeout: float) -> None:
    t0 = time.monotonic()
    assert t.recv(timeout) is None
    elapsed = time.monotonic() - t0
    assert elapsed >= 0.9 * timeout  # it waited (clock granularity aside) rather than returning at once
    assert elapsed < 5 * timeout + 0.5  # generous: it returned, it did not hang


# --- python-can virtual, two buses in one process --------------------------------

@pytest.fixture
def virtual_pair():
    ch = f"v-{uuid.uuid4().hex[:8]}"
    a, b = open_transport(f"can:virtual:{ch}"), open_transport(f"can:virtual:{ch}")
    yield a, b, ch
    a.close()
    b.close()


def test_virtual_frames_both_ways_with_equal_counts(virtual_pair):
    a, b, _ = virtual_pair
    for i in range(N_FRAMES):
        a.send(p.MOTOR_COMMAND, p.encode_motor_command(1.0, -1.0, i, i))
        b.send(p.ENCODERS, p.encode_encoders(i, i, i, i))
    got_b = [b.recv(1.0) for _ in range(N_FRAMES)]
    got_a = [a.recv(1.0) for _ in range(N_FRAMES)]
    assert [p.decode_motor_command(f[1])[2] for f in got_b] == list(range(N_FRAMES))
    assert [p.decode_encoders(f[1])[3] for f in got_a] == list(range(N_FRAMES))
    assert a.stats.tx == b.stats.rx == N_FRAMES and b.stats.tx == a.stats.rx == N_FRAMES
    assert a.recv(0) is None and b.recv(0) is None  # no echo of own frames


def test_virtual_unknown_ids_and_wrong_lengths_are_rejected_never_returned(virtual_pair):
    t, _, ch = virtual_pair
    raw = open_can_bus("virtual", ch)
    try:
        for msg in (can.Message(arbitration_id=0x555, data=bytes(8), is_extended_id=False),
                    can.Message(arbitration_id=p.MOTOR_COMMAND, data=bytes(7), is_extended_id=False),
                    can.Message(arbitration_id=p.MOTOR_COMMAND, data=bytes(8), is_extended_id=True),
                    can.Message(arbitration_id=p.ENCODERS, dlc=8, is_remote_frame=True, is_extended_id=False),
                    can.Message(arbitration_id=p.ENCODERS, data=p.encode_encoders(1, 2, 3, 4),
                                is_extended_id=False)):
            raw.send(msg)
        f = t.recv(1.0)
        assert f is not None and f[0] == p.ENCODERS and p.decode_encoders(f[1]) == (1, 2, 3, 4)
        assert t.stats.rejected == 4 and t.stats.rx == 1
        raw.send(can.Message(arbitration_id=0x7FF, data=b"\x01", is_extended_id=False))
        assert t.recv(0.2) is None  # only a foreign frame: nothing returned
        assert t.stats.rejected == 5
    finally:
        raw.shutdown()


def test_virtual_recv_timeout_returns_none(virtual_pair):
    _returns_none_after_about(virtual_pair[0], 0.2)
    assert virtual_pair[0].recv(0) is None


def test_virtual_recv_deadline_holds_while_foreign_frames_arrive(virtual_pair):
    t, _, ch = virtual_pair
    raw = open_can_bus("virtual", ch)
    try:
        for _ in range(20):
            raw.send(can.Message(arbitration_id=0x555, data=bytes(8), is_extended_id=False))
        _returns_none_after_about(t, 0.2)
        assert t.stats.rejected == 20
    finally:
        raw.shutdown()


def test_open_can_bus_ignores_can_environment(monkeypatch):
    # python-can's can.Bus would merge these into the bus arguments; open_can_bus must not
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    monkeypatch.setenv("CAN_CHANNEL", "vcan9")
    monkeypatch.setenv("CAN_CONFIG", '{"receive_own_messages": true}')
    bus = open_can_bus("virtual", "env-check")
    try:
        from can.interfaces.virtual import VirtualBus

        assert isinstance(bus, VirtualBus) and bus.channel_id == "env-check"
        assert bus.receive_own_messages is False
    finally:
        bus.shutdown()


def test_can_transport_listeners_see_both_directions(virtual_pair):
    _, b, ch = virtual_pair
    seen = can.BufferedReader()
    t = CanTransport(open_can_bus("virtual", ch), f"can:virtual:{ch}", listeners=(seen,))
    try:
        t.send(p.HOST_HEARTBEAT, p.encode_host_heartbeat(1, p.HOST_FLYING))
        b.send(p.RIG_HEARTBEAT, p.encode_rig_heartbeat(5, 6, 7))
        assert t.recv(1.0)[0] == p.RIG_HEARTBEAT
        ids = [seen.get_message(0).arbitration_id for _ in range(2)]
        assert ids == [p.HOST_HEARTBEAT, p.RIG_HEARTBEAT]
    finally:
        t.close()


# --- a real pty between two processes --------------------------------------------

def test_pty_frames_both_ways_between_processes():
    host, slave = open_pty_master()
    try:
        with _procs.spawn_python(PEER, f"serial:{slave}") as peer:
            peer.wait_for_line("ready", timeout=20)
            host.port.write(b"\x13\x37garbage\x00")  # one bad chunk for the peer to count
            assert _ping_pong(host) == N_FRAMES, (peer.lines, peer.stderr_text()[-2000:])
            st = _stats(peer.wait_for_line("stats", timeout=20))
            assert peer.wait() == 0
        assert st == {"rx": N_FRAMES + 1, "tx": N_FRAMES, "rejected": 1}  # commands + EStop; the garbage
        assert host.stats.rx == N_FRAMES and host.stats.tx == N_FRAMES + 1 and host.stats.rejected == 0
    finally:
        host.close()


def test_pty_master_survives_the_other_side_closing_and_reopening():
    host, slave = open_pty_master()
    try:
        for _ in range(2):  # a second process opens the same slave after the first has gone
            with _procs.spawn_python(PEER, f"serial:{slave}") as peer:
                peer.wait_for_line("ready", timeout=20)
                assert _ping_pong(host, 20) == 20, (peer.lines, peer.stderr_text()[-2000:])
                peer.wait_for_line("stats", timeout=20)
                assert peer.wait() == 0
            assert host.recv(0.1) is None  # no EIO from the master: the slave is still held open
    finally:
        host.close()


def test_pty_recv_timeout_returns_none():
    host, slave = open_pty_master()
    try:
        _returns_none_after_about(host, 0.2)
        with open_transport(f"serial:{slave}") as other:
            _returns_none_after_about(other, 0.2)
            assert other.recv(0) is None
    finally:
        host.close()


def test_pty_hang_up_raises_transport_error_not_a_raw_exception():
    host, slave = open_pty_master()
    other = open_transport(f"serial:{slave}")
    try:
        host.close()  # the rig's end goes away
        with pytest.raises(TransportError, match=f"serial:{slave}") as info:
            other.recv(0.2)
        assert "\n" not in str(info.value)
    finally:
        other.close()


def test_pty_hang_up_seen_by_a_write_is_named_a_hang_up_as_a_read_names_it():
    """The other end closed, and the next thing this side does is write (a host sending its command
    before it reads): the kernel answers EIO, and the fault says the line hung up, as a read's does."""
    host, slave = open_pty_master()
    other = open_transport(f"serial:{slave}")
    try:
        host.close()
        with pytest.raises(TransportError, match="line hung up") as info:
            for _ in range(100):   # (the first write after the close may still be taken: a tty's buffer)
                other.send(p.HOST_HEARTBEAT, p.encode_host_heartbeat(0, 0))
        assert str(info.value).startswith(f"serial:{slave}: ") and "\n" not in str(info.value)
    finally:
        other.close()


def test_pty_full_line_counts_tx_errors_instead_of_blocking():
    host, slave = open_pty_master(write_timeout=0.001)
    other = open_transport(f"serial:{slave}")  # opened, but never read
    try:
        frame = p.encode_motor_command(1.0, 1.0, 0, 0)
        for _ in range(200_000):
            host.send(p.MOTOR_COMMAND, frame)
            if host.stats.tx_errors:
                break
        assert host.stats.tx_errors >= 1 and host.stats.tx > 0
    finally:
        other.close()
        host.close()


def test_pty_send_frames_is_one_write_and_recv_some_one_read(monkeypatch):
    """The frames of a tick go out in one os.write and arrive as the frames they were; recv_some reads
    the line once and returns what is there, in order, up to its bound."""
    host, slave = open_pty_master()
    other = open_transport(f"serial:{slave}")
    try:
        writes, reads = [], []
        real_write, real_read = os.write, os.read
        monkeypatch.setattr(os, "write", lambda fd, b: writes.append(len(b)) or real_write(fd, b))
        cmd = p.encode_motor_command(1.0, 2.0, 7, 3)
        hb = p.encode_host_heartbeat(1, p.HOST_FLYING)
        host.send_frames(((p.MOTOR_COMMAND, cmd), (p.HOST_HEARTBEAT, hb)))
        assert len(writes) == 1 and host.stats.tx == 2
        monkeypatch.setattr(os, "read", lambda fd, n: reads.append(n) or real_read(fd, n))
        deadline = time.monotonic() + 2.0
        got = []
        while len(got) < 2 and time.monotonic() < deadline:
            got += other.recv_some(256)
        assert [(f[0], f[1]) for f in got] == [(p.MOTOR_COMMAND, cmd), (p.HOST_HEARTBEAT, hb)]
        assert other.stats.rx == 2
        reads.clear()
        for i in range(5):
            host.send(p.HOST_HEARTBEAT, p.encode_host_heartbeat(i, p.HOST_IDLE))
        # a pty hands written bytes to its reader through the kernel's flip buffer, on a worker thread:
        # wait until all five frames are readable (FIONREAD, no read) rather than sleep and hope
        _wait_buffered(other.port.fileno(), sum(len(encode_frame(p.HOST_HEARTBEAT, p.encode_host_heartbeat(
            i, p.HOST_IDLE))) for i in range(5)))
        first = other.recv_some(3)
        assert len(first) == 3 and len(reads) == 1       # one read brought all five in
        assert len(other.recv_some(3)) == 2 and len(reads) == 1   # the rest without reading again
        assert other.recv_some(3) == [] and len(reads) == 2       # then one read finds the line empty
    finally:
        other.close()
        host.close()


# --- pyserial loop:// ------------------------------------------------------------

def test_loop_url_round_trip_rejects_and_timeout():
    with open_transport("serial:loop://") as t:
        assert isinstance(t, SerialTransport)
        t.send(p.ENABLE, p.encode_enable(p.CMD_ARM, 1))
        t.port.write(encode_frame(0x555, bytes(8)) + encode_frame(p.ENCODERS, bytes(7)))
        t.send(p.ESTOP, p.encode_estop(3))
        got = [t.recv(1.0), t.recv(1.0)]
        assert [(f[0], f[1]) for f in got] == [(p.ENABLE, p.encode_enable(p.CMD_ARM, 1)),
                                              (p.ESTOP, p.encode_estop(3))]
        assert t.stats.rejected == 2 and t.stats.rx == 2 and t.stats.tx == 2
        _returns_none_after_about(t, 0.2)
        assert t.recv(0) is None


# --- a python-can-remote hub between two processes --------------------------------

def test_remote_hub_frames_between_two_client_processes(can_hub):
    assert _procs.listening_addresses(can_hub.port) == ["127.0.0.1"]  # never 0.0.0.0
    with _procs.spawn_python(PEER, can_hub.spec) as peer:
        peer.wait_for_line("ready", timeout=20)
        with _procs.spawn_python(HOST, can_hub.spec, str(N_FRAMES)) as host:
            done = _stats(host.wait_for_line("done", timeout=60))
            assert host.wait() == 0
        st = _stats(peer.wait_for_line("stats", timeout=20))
        assert peer.wait() == 0
    assert done == {"ok": N_FRAMES, "rx": N_FRAMES, "tx": N_FRAMES + 1, "rejected": 0}
    assert st == {"rx": N_FRAMES + 1, "tx": N_FRAMES, "rejected": 0}


def test_remote_recv_timeout_and_dead_hub_raises_transport_error(tmp_path):
    from conftest import start_can_hub

    hub = start_can_hub(tmp_path)
    t = open_transport(hub.spec)
    try:
        _returns_none_after_about(t, 0.2)
        hub.child.terminate()
        with pytest.raises(TransportError, match="receive failed"):
            for _ in range(50):  # the hub's death shows on the socket within a few reads
                t.recv(0.1)
    finally:
        t.close()
        hub.child.terminate()


def test_remote_open_with_no_hub_is_a_transport_error():
    port = _procs.free_port()
    with pytest.raises(TransportError, match=f"can:remote:ws://127.0.0.1:{port}/: cannot open"):
        open_transport(f"can:remote:ws://127.0.0.1:{port}/")


# --- slcan over a pty: python-can's adapter driver against our rig end -----------

def test_slcan_over_a_pty_through_open_can_bus():
    adapter, slave = open_pty_master()  # the adapter's side: LAWICEL ASCII, read raw
    t = open_transport(f"can:slcan:{slave}@115200")
    try:
        t.send(p.MOTOR_COMMAND, p.encode_motor_command(1.0, -1.0, 2, 3))
        deadline, text = time.monotonic() + 5, b""
        while not (b"t1008" in text and b"\r" in text.split(b"t1008", 1)[1]) and time.monotonic() < deadline:
            time.sleep(0.01)
            text += adapter.port.read(4096)
        assert b"t1008" + p.encode_motor_command(1.0, -1.0, 2, 3).hex().upper().encode() + b"\r" in text
        adapter.port.write(b"t2008" + p.encode_encoders(5, 6, 7, 8).hex().upper().encode() + b"\r")
        f = t.recv(2.0)
        assert f is not None and f[0] == p.ENCODERS and p.decode_encoders(f[1]) == (5, 6, 7, 8)
    finally:
        t.close()
        adapter.close()


# --- opening errors ---------------------------------------------------------------

def test_open_missing_serial_port_is_one_line_transport_error(tmp_path):
    missing = tmp_path / "ttyNOPE"
    with pytest.raises(TransportError, match=f"serial:{missing}: cannot open") as info:
        open_transport(f"serial:{missing}")
    assert "\n" not in str(info.value)


def test_pty_slave_is_raw():
    import termios

    host, slave = open_pty_master()
    try:
        fd = os.open(slave, os.O_RDWR | os.O_NOCTTY)
        try:
            lflag = termios.tcgetattr(fd)[3]
            assert not lflag & (termios.ECHO | termios.ICANON)  # no echo, no line editing
            os.write(fd, encode_frame(p.ENCODERS, b"\r\n\x03\x1a\x7f\x11\x13\x00"))  # control bytes pass
        finally:
            os.close(fd)
        f = host.recv(1.0)
        assert f is not None and f[1] == b"\r\n\x03\x1a\x7f\x11\x13\x00"
    finally:
        host.close()


# --- arrival times (issue 10): the frame's own, not the moment it was taken off a queue ---------------

def test_can_frames_carry_their_arrival_time_not_the_dequeue_time(virtual_pair):
    """python-can stamps a frame when it is received (here: on time.time's clock, as most interfaces);
    the transport moves that stamp onto time.monotonic.  A frame left waiting 80 ms is 80 ms old when
    it is taken."""
    a, b, _ = virtual_pair
    t_send = time.monotonic()
    a.send(p.ENCODERS, p.encode_encoders(1, 2, 3, 4))   # the virtual bus stamps the frame in here
    t_sent = time.monotonic()
    time.sleep(0.08)
    t_recv = time.monotonic()
    fid, _, t_arrival = b.recv(1.0)
    now = time.monotonic()
    assert fid == p.ENCODERS
    # The stamp (time.time) is moved onto time.monotonic with the offset of two clock reads inside recv
    # (monotonic first): a gap between them can only put the frame earlier, and by no more than recv took.
    assert t_send - (now - t_recv) <= t_arrival <= t_sent, (t_arrival - t_send, now - t_recv)
    assert now - t_arrival >= 0.08                      # the wait in the queue is in it (sleep: >= 0.08 s)
    assert b.stats.stamp_fallbacks == 0


@pytest.mark.parametrize("stamp", [0.0, 1e3, time.time() + 3600.0], ids=["none", "device-clock", "future"])
def test_a_can_stamp_on_another_clock_falls_back_to_the_receive_time_and_is_counted(stamp):
    class _Bus:
        def __init__(self):
            self.msgs = [can.Message(arbitration_id=p.ENCODERS, data=p.encode_encoders(0, 0, 0, 1),
                                     is_extended_id=False, timestamp=stamp)]

        def recv(self, timeout=None):
            return self.msgs.pop(0) if self.msgs else None

    tr = CanTransport(_Bus(), "test")
    before = time.monotonic()
    _, _, t = tr.recv(0.0)
    assert before <= t <= time.monotonic() and tr.stats.stamp_fallbacks == 1


def test_serial_frames_carry_the_time_of_the_read_that_brought_them():
    """Two frames read in one go and taken 80 ms apart carry the same time: the read's."""
    host, slave = open_pty_master()
    try:
        with open_transport(f"serial:{slave}") as other:
            both = (encode_frame(p.ENCODERS, p.encode_encoders(0, 0, 0, 1))
                    + encode_frame(p.ENCODERS, p.encode_encoders(0, 0, 0, 2)))
            other.port.write(both)
            _wait_buffered(host.port.fileno(), len(both))   # both in the kernel's buffer: one read takes them
            first = host.recv(1.0)
            t_read = time.monotonic()
            time.sleep(0.08)
            second = host.recv(0.0)
            assert p.decode_encoders(first[1])[3] == 1 and p.decode_encoders(second[1])[3] == 2
            assert second[2] == first[2] <= t_read
    finally:
        host.close()
