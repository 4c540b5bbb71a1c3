"""The host's end of the rig protocol, over any transport.

``poll()`` drains what has arrived (newest encoder sample wins, older ones of
the same tick are counted as superseded, gaps in the rig's sample counter as
missed, a sample at or behind the newest one already taken -- a repeat, a
stale frame -- is dropped and counted in ``stale_samples``, never taken) and
keeps the latest rig status.  ``sample_rx_time`` is the newest sample's
arrival time as the transport stamped it (``time.monotonic``: see
drivers.transport), not the time this poll took it off the queue.  The send side numbers motor
commands and says which encoder sample each was computed from.

One sender: a MotorCommand, Enable or HostHeartbeat that arrives and is not an
echo of one this link sent (CAN shows every node every frame; a host does not
receive its own unless asked to) is counted in ``foreign_frames``, for the
supervisor to stop on.  Send errors the transport counts stay in its
``stats.tx_errors``, which the supervisor watches too.
"""
from __future__ import annotations

import time

from drivers import protocol as P
from drivers.transport import Transport


#: frames taken from the transport per tick at the most (a 1 kHz rig sends ~1.1 a ms)
MAX_DRAIN = 256
#: frames this link sent that it remembers, to recognise an echo of its own (receive_own_messages)
OWN_MEMORY = 256
#: host->rig frames only one host may send: seen from anyone else, a second sender
HOST_COMMAND_IDS = frozenset((P.MOTOR_COMMAND, P.ENABLE, P.HOST_HEARTBEAT))


class RigLink:
    __slots__ = ("transport", "have_sample", "counts", "sample", "sample_rx_time", "new_sample",
                 "status_flags", "status_fault", "status_seen", "status_age", "rig_latency_us", "rig_rejected",
                 "rig_replayed", "rig_time_us", "missed", "superseded", "encoder_frames", "encoder_span",
                 "encoder_first", "stale_samples", "fresh",
                 "applied_seq", "commands_sent", "foreign_frames", "foreign_last", "_own",
                 "_seq", "_enable_seq", "_hb_counter", "_last_sample", "_remember")

    def __init__(self, transport: Transport) -> None:
        self.transport = transport
        self.have_sample = False
        self.counts = (0, 0, 0)
        self.sample = 0
        self.sample_rx_time = 0.0
        self.new_sample = False
        self.status_flags = 0
        self.status_fault = 0
        self.status_seen = False
        self.status_age = 0      # polls since the last RigStatus (0: one arrived in this poll)
        self.rig_latency_us = 0
        self.rig_rejected = 0
        self.rig_replayed = 0
        self.rig_time_us = 0
        self.missed = 0          # encoder samples the rig sent that never arrived (counter gaps)
        self.superseded = 0      # encoder samples that arrived but a newer one in the same tick won
        self.encoder_frames = 0
        self.encoder_span = 0    # samples the rig numbered from the first one received to the last
        self.encoder_first = None  # the rig's sample counter of the first Encoders frame taken
        self.fresh = 0           # encoder samples taken in this tick so far
        self.stale_samples = 0   # Encoders frames dropped: at or behind the newest sample already taken
        self.applied_seq = 0     # RigStatus.applied_seq: the last MotorCommand the rig applied
        self.commands_sent = 0   # MotorCommands sent
        self.foreign_frames = 0  # host->rig command frames received that this link did not send
        self.foreign_last = None # (frame id, payload) of the last of them
        self._own: dict = {}     # (frame id, payload) of the last OWN_MEMORY frames sent, oldest first
        # a transport that never hands this host's own frames back to it (drivers.transport) needs no memory
        # of them: any host command it delivers is another node's
        self._remember = getattr(transport, "echoes_own_frames", True)
        self._seq = 0
        self._enable_seq = 0
        self._hb_counter = 0
        self._last_sample = None

    # -- receive -------------------------------------------------------------------
    def poll(self) -> None:
        """A tick's read: what has arrived since the last one (``begin`` then ``drain``)."""
        self.new_sample = False
        self.status_age += 1
        self.fresh = 0
        self.drain()

    def begin(self) -> None:
        """Start a tick's read without reading: ``drain`` (or ``wait_sample``) takes the frames."""
        self.new_sample = False
        self.status_age += 1
        self.fresh = 0

    def wait_sample(self, until: float, want: int) -> int:
        """Take frames as they arrive until the encoder sample numbered ``want`` (or a later one) is
        in, or until ``time.monotonic()`` reaches ``until``: the sample-triggered tick's wait.

        Returns 1 when it was there at the first read, 2 when it arrived during the wait, 0 when
        the time ran out (what did arrive was taken: a late sample of an earlier tick is held, it
        does not start this one).  Needs a transport with ``wait`` (drivers.transport); one
        without it is only drained.
        """
        self.drain()
        if self.have_sample and (self.sample - want) & 0xFFFF < 0x8000:   # want or later (serial arithmetic)
            return 1
        wait = getattr(self.transport, "wait", None)
        mono = time.monotonic
        while True:
            left = until - mono()
            if left <= 0.0 or wait is None or not wait(left):
                return 0
            self.drain()
            if self.have_sample and (self.sample - want) & 0xFFFF < 0x8000:
                return 2

    def drain(self) -> None:
        """Take what has arrived (newest encoder sample wins), bounded by MAX_DRAIN frames."""
        fresh = self.fresh
        recv_some = getattr(self.transport, "recv_some", None)
        if recv_some is not None:   # one non-blocking read on serial (drivers.transport.Transport.recv_some)
            frames = recv_some(MAX_DRAIN)   # bounded: a flooded bus must not hold the tick forever
        else:                       # a bare transport (a test's double): recv(0) until empty
            frames = []
            recv = self.transport.recv
            for _ in range(MAX_DRAIN):
                fr = recv(0.0)
                if fr is None:
                    break
                frames.append(fr)
        for fid, data, t in frames:
            if fid == P.ENCODERS:
                e, p, tr, sample = P.decode_encoders(data)
                last = self._last_sample
                if last is not None:
                    if not P.seq_ahead(sample, last):
                        self.stale_samples += 1
                        continue  # a stale or repeated sample: never let it win
                    gap = (sample - last) & 0xFFFF
                    self.missed += gap - 1
                    self.encoder_span += gap
                else:
                    self.encoder_span = 1
                    self.encoder_first = sample
                self._last_sample = sample
                self.encoder_frames += 1
                fresh += 1
                self.counts = (e, p, tr)
                self.sample = sample
                self.sample_rx_time = t
                self.new_sample = True
                self.have_sample = True
            elif fid == P.RIG_STATUS:
                (self.status_flags, self.status_fault, self.applied_seq, self.rig_latency_us,
                 self.rig_rejected, self.rig_replayed) = P.decode_rig_status(data)
                self.status_seen = True
                self.status_age = 0
            elif fid == P.RIG_HEARTBEAT:
                self.rig_time_us = P.decode_rig_heartbeat(data)[0]
            elif fid in HOST_COMMAND_IDS and (fid, bytes(data)) not in self._own:
                self.foreign_frames += 1            # another node sending what only this host may
                self.foreign_last = (fid, bytes(data))
            # an EStop from another node (a lab's e-stop button) is the rig's business: it latches
        if fresh > 1:
            self.superseded += fresh - (self.fresh if self.fresh > 1 else 1)   # all but one this tick
        self.fresh = fresh

    @property
    def armed(self) -> bool:
        return bool(self.status_flags & P.FLAG_ARMED)

    @property
    def seq(self) -> int:
        """The sequence counter of the last MotorCommand sent."""
        return self._seq

    # -- send ------------------------------------------------------------------------
    def _send(self, frame_id: int, payload: bytes) -> None:
        if self._remember:
            own = self._own
            own[(frame_id, payload)] = None
            if len(own) > OWN_MEMORY:
                del own[next(iter(own))]
        self.transport.send(frame_id, payload)

    def send_motor(self, v_front: float, v_back: float, heartbeat: int | None = None) -> None:
        """The MotorCommand; with ``heartbeat`` (a HOST_* state) the HostHeartbeat after it, both in one
        transport write (one ``os.write`` on serial: ``Transport.send_frames``)."""
        self._seq = (self._seq + 1) & 0xFFFF
        self.commands_sent += 1
        cmd = P.encode_motor_command(v_front, v_back, self._seq, self.sample)
        if heartbeat is None:
            self._send(P.MOTOR_COMMAND, cmd)
            return
        self._hb_counter = (self._hb_counter + 1) & 0xFFFF
        hb = P.encode_host_heartbeat(self._hb_counter, heartbeat)
        if self._remember:
            own = self._own
            own[(P.MOTOR_COMMAND, cmd)] = None
            own[(P.HOST_HEARTBEAT, hb)] = None
            while len(own) > OWN_MEMORY:
                del own[next(iter(own))]
        frames = ((P.MOTOR_COMMAND, cmd), (P.HOST_HEARTBEAT, hb))
        send_frames = getattr(self.transport, "send_frames", None)
        if send_frames is not None:
            send_frames(frames)
        else:
            for fid, payload in frames:
                self.transport.send(fid, payload)

    def send_enable(self, command: int) -> None:
        self._enable_seq = (self._enable_seq + 1) & 0xFFFF
        self._send(P.ENABLE, P.encode_enable(command, self._enable_seq))

    def send_heartbeat(self, state: int) -> None:
        self._hb_counter = (self._hb_counter + 1) & 0xFFFF
        self._send(P.HOST_HEARTBEAT, P.encode_host_heartbeat(self._hb_counter, state))

    def send_estop(self, reason: int = 0) -> None:
        self.transport.send(P.ESTOP, P.encode_estop(reason))
