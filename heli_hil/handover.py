"""Changes to a running flight: prepared outside the loop, taken by it at a tick boundary.

Whoever prepares a change (the control channel, ``heli_hil.operate``) never touches the loop's
objects: it builds the change whole (a new controller designed, a set-point checked) and offers it
in a ``ChangeSlot``.  The slot is one reference, single producer and single consumer: the producer
writes it only when it is empty, the loop clears it only after it has applied (or refused) the
change and said so on it, so neither side ever waits on a lock (an attribute store is atomic in
CPython).  The loop looks at the slot once a tick: one attribute read when idle.

The loop applies a change between the estimate and the reference of a tick, so that the tick it
names is the first whose reference, control and telemetry row show it.
"""
from __future__ import annotations

from .controllers.base import HANDOVER_TAU_S  # noqa: F401 (the loop's, from the laws that define it)

AXES = ("elevation", "pitch", "travel")


class Held:
    """A set-point standing in for a scenario's reference on one axis (``at(t)`` as the scenario's)."""

    __slots__ = ("value", "base")

    def __init__(self, value: float) -> None:
        self.value = float(value)
        self.base = 0.0   # the travel reference's origin: a set-point is absolute

    def at(self, _t: float) -> float:
        return self.value


class Change:
    """One prepared change.  ``kind``:

    * ``controller``: fly ``controller`` (designed for this rig and rate, never flown) from this tick,
      with ``differentiators`` (the incoming config's rate filters) or the flight's own (None);
    * ``reference``: ``values`` {axis: rad} held as the axes' set-points (through the flight's shapers);
    * ``resume``: the axes in ``values`` back to the scenario's references.

    The loop fills ``tick`` (the row of telemetry.csv that first shows it), ``t`` (flight time) and
    ``refused`` (a reason, or None), then sets ``done`` last.
    """

    __slots__ = ("kind", "controller", "differentiators", "values", "tick", "t", "refused", "done")

    def __init__(self, kind: str, *, controller=None, differentiators=None, values=None) -> None:
        if kind not in ("controller", "reference", "resume"):
            raise ValueError(f"change kind {kind!r}")
        self.kind = kind
        self.controller = controller
        self.differentiators = differentiators
        self.values = values or {}
        self.tick: int | None = None
        self.t: float | None = None
        self.refused: str | None = None
        self.done = False


class ChangeSlot:
    """The single-producer single-consumer slot between the control channel and the loop."""

    __slots__ = ("pending",)

    def __init__(self) -> None:
        self.pending: Change | None = None

    def offer(self, change: Change) -> bool:
        """Producer: place ``change`` if the slot is empty (False: the loop has not taken the last one)."""
        if self.pending is not None:
            return False
        self.pending = change
        return True


def hand_over_differentiators(old, new, angles) -> None:
    """The incoming rate filters start at the flying ones' rates, each in its own steady state there
    (Differentiator.seed), not at rest: a switch while the beam moves must not ramp the rates up again."""
    for o, n, angle in zip(old, new, angles):
        n.seed(angle, o.rate)
