"""Every pair of shipped controllers switched both ways in real time against ``heli-rig`` on a pty.

The 72 ordered pairs of the nine shipped configs are one closed walk (each pair once: the complete
directed graph is Eulerian), flown in four flights of 18 switches, each law flying 5.5 s before the
next takes over; tests._operate.fly_switches_on_a_pty checks each flight (no fault, no kick at a switch in
the host's telemetry, the rig's own log within the slew step command by command, the axes within their
band 5 s after each switch where the loop kept its periods).  Five minutes of real-time flight: a stage
of ``./dev test`` of its own (HELI_HIL_LONG=1, ``-m long``), after the suite; the default suite flies the
same checks on a chain of five switches and all 56 pairs in lockstep.
"""
from __future__ import annotations

import os

import pytest

from tests._operate import CONFIGS, fly_switches_on_a_pty

pytestmark = [
    pytest.mark.long,
    pytest.mark.timeout(900),    # (a flight of 18 switches is about 110 s; cut short, up to three)
    pytest.mark.skipif(os.environ.get("HELI_HIL_LONG") != "1",
                       reason="minutes of real-time flight: a stage of ./dev test of its own (HELI_HIL_LONG=1)"),
]

FLIGHTS = 4
HOLD_S = 5.5


def every_pair_both_ways(nodes: list[str]) -> list[str]:
    """A closed walk through ``nodes`` that takes every ordered pair of two of them exactly once
    (Hierholzer's algorithm on the complete directed graph, where every node has as many ways in as out)."""
    left = {a: [b for b in nodes if b != a] for a in nodes}
    stack, walk = [nodes[0]], []
    while stack:
        v = stack[-1]
        if left[v]:
            stack.append(left[v].pop(0))
        else:
            walk.append(stack.pop())
    return walk[::-1]


WALK = every_pair_both_ways(CONFIGS)
PER_FLIGHT = (len(WALK) - 1) // FLIGHTS


def test_the_walk_takes_every_ordered_pair_once():
    pairs = list(zip(WALK, WALK[1:]))
    assert len(pairs) == len(CONFIGS) * (len(CONFIGS) - 1) == FLIGHTS * PER_FLIGHT
    assert set(pairs) == {(a, b) for a in CONFIGS for b in CONFIGS if a != b}


@pytest.mark.parametrize("flight", range(FLIGHTS))
def test_every_pair_of_shipped_controllers_switched_both_ways_against_heli_rig_on_a_pty(tmp_path, flight):
    """Flight ``flight`` of the walk: its first config takes over from the ADRC the flight starts with (the
    real-time suites' own flight config: guards widened for a loaded machine), then the next PER_FLIGHT
    take over in turn."""
    legs = WALK[flight * PER_FLIGHT:(flight + 1) * PER_FLIGHT + 1]
    todo = legs
    for attempt in range(3):
        switches = fly_switches_on_a_pty(tmp_path / f"flight-{attempt}", "adrc", todo, HOLD_S)
        assert [target for _, target in switches] == todo[:len(switches)], switches
        # a flight this machine held off the CPU until the beam was lost (accepted by the helper only as
        # tests._runs says) leaves the rest of the walk to a new flight, from the config flying then
        todo = todo[max(0, len(switches) - 1):]
        if len(todo) == 1:
            break
    assert len(todo) == 1, f"three flights cut short by this machine; not flown: {todo}"
