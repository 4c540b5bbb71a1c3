"""The ``sim`` bus: the virtual rig's firmware embedded in the host's process.

It is a ``drivers.Transport`` like any other, so the loop cannot tell it from
a CAN or serial rig; the clock steps it (``advance``) to the host's time
before every read, in lockstep or in real time.
"""
from __future__ import annotations

import time
from collections import deque

from drivers.transport import Transport, TransportStats
from heli_plant.models import PlantError

from .safety import Fault


def _plant_fault(exc: PlantError) -> Fault:
    # the embedded rig's model failed (a state no longer finite): it has stopped its motors and disarmed,
    # as a heli-rig process exits on one; the host stops on it by name, not as an internal error
    return Fault("rig_plant", f"the embedded rig's plant model failed: {exc}")


class SimTransport(Transport):
    echoes_own_frames = False   # the rig's frames only: what the host sends goes to the firmware, never back

    def __init__(self, firmware) -> None:
        self.firmware = firmware
        self.spec = "sim"
        self.stats = TransportStats()
        self._rx: deque = deque(maxlen=4096)  # a host that stops reading cannot grow memory
        self._now = 0.0
        self.rig_summary_path = None

    def advance(self, now: float) -> None:
        """Run the rig up to ``now``; what it publishes becomes readable."""
        self._now = now
        stamp = time.monotonic()
        try:
            out = self.firmware.advance(now)
        except PlantError as exc:
            raise _plant_fault(exc) from None
        for frame_id, payload in out:
            self._rx.append((frame_id, payload, stamp))

    def send(self, frame_id: int, payload: bytes) -> None:
        try:
            self.firmware.receive(frame_id, payload, self._now)
        except PlantError as exc:
            raise _plant_fault(exc) from None
        self.stats.tx += 1

    def recv(self, timeout: float = 0.0):
        if self._rx:
            self.stats.rx += 1
            return self._rx.popleft()
        return None

    def recv_some(self, max_frames: int) -> list:
        """What the rig has published, up to ``max_frames``, in one take (the loop's read, every tick)."""
        rx = self._rx
        n = len(rx)
        if not n:
            return []
        if n <= max_frames:
            out = list(rx)
            rx.clear()
        else:
            out = [rx.popleft() for _ in range(max_frames)]
        self.stats.rx += len(out)
        return out

    def close(self) -> None:
        """The embedded rig stopped and its logs closed; ``rig_summary_path`` is where its
        rig_summary.json went (its log directory, or the temp directory when that refused it; None:
        nowhere)."""
        self.rig_summary_path = self.firmware.close()
