"""Controller step cost (median and p99, us), beside scikit-fuzzy and pyadrc when installed.

Run: ``OPENBLAS_NUM_THREADS=1 python -m heli_hil.bench.controllers [--quick]``.
The target is <= 5 us median a step; nothing asserts it (the machines are noisy).
"""
from __future__ import annotations

import sys

from heli_plant.params import RigParams
from heli_hil.bench.timing import print_table, time_call
from heli_hil.controllers import make_controller
from heli_hil.controllers.base import Reference
from heli_hil.differentiator import Differentiator

CASES = (("adrc", {"name": "adrc"}), ("fuzzy (wide)", {"name": "fuzzy"}),
         ("fuzzy (narrow)", {"name": "fuzzy", "case": "narrow"}), ("backstepping", {"name": "backstepping"}),
         ("lqr", {"name": "lqr"}), ("pid", {"name": "pid"}))
DT = 0.002


def _step_fn(ctl, track_travel: bool):
    ref = Reference(elevation=0.2, pitch=0.1, travel=0.5, track_travel=track_travel)
    state = [0.0]

    def step():
        # Inputs move every call so no branch is always the cheap one.
        x = state[0] = (state[0] + 0.001) % 0.3
        ctl.update(x, 0.5 * x, -x, 0.1, -0.1, 0.05, ref)
    return step


def measure(quick: bool = False) -> list[dict]:
    n = 4000 if quick else 40000
    rig = RigParams(model="full")
    rows = []
    for label, table in CASES:
        for travel in (False, True):
            ctl = make_controller(table, rig, DT)
            t = time_call(_step_fn(ctl, travel), n=n)
            rows.append({"what": f"{label} step", "travel_loop": travel, **t})
    d = Differentiator(DT)
    rows.append({"what": "differentiator update (one axis)", "travel_loop": None,
                 **time_call(lambda: d.update(0.1), n=n)})
    rows.extend(_libraries(quick))
    return rows


def _libraries(quick: bool) -> list[dict]:
    rows = []
    try:
        import numpy as np
        from skfuzzy import control as fctl
        import skfuzzy
        from heli_hil.controllers.fuzzy import CASES as FCASES, rule_consequent
        s_e, s_de, s_u = FCASES["wide"]["elevation"]
        names = ("NH", "NL", "Z", "PL", "PH")
        e = fctl.Antecedent(np.linspace(-3 * s_e, 3 * s_e, 601), "e")
        de = fctl.Antecedent(np.linspace(-3 * s_de, 3 * s_de, 601), "de")
        u = fctl.Consequent(np.linspace(-3 * s_u, 3 * s_u, 601), "u")
        for var, s in ((e, s_e), (de, s_de), (u, s_u)):
            for k, nm in enumerate(names):
                p = (k - 2) * s
                var[nm] = skfuzzy.trimf(var.universe, [p - s, p, p + s])
        sim = fctl.ControlSystemSimulation(fctl.ControlSystem(
            [fctl.Rule(e[names[i]] & de[names[j]], u[names[rule_consequent(i, j)]])
             for i in range(5) for j in range(5)]), cache=False)   # its cache would time a dict look-up
        x = [0.0]

        def evaluate():
            x[0] = (x[0] + 0.37) % 20.0
            sim.input["e"] = x[0] - 10.0
            sim.input["de"] = 5.0 - x[0]
            sim.compute()
        rows.append({"what": "scikit-fuzzy evaluation (one axis)", "travel_loop": None,
                     **time_call(evaluate, n=20 if quick else 200, batch=1, warmup=2)})
    except ImportError:
        pass
    try:
        import pyadrc
        a = pyadrc.StateSpace(order=2, delta=DT, b0=0.0858, w_cl=2.0, k_eso=6.0)
        rows.append({"what": "pyadrc StateSpace step (one axis)", "travel_loop": None,
                     **time_call(lambda: a(0.1, 0.0, 0.2), n=2000 if quick else 20000)})
    except ImportError:
        pass
    return rows


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    rows = measure(quick="--quick" in argv)
    print_table(rows, ["what", "travel_loop", "median_us", "p99_us", "calls"],
                title="Controller step cost (target <= 5 us median; one run on this machine)")


if __name__ == "__main__":
    main()
