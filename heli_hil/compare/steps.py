"""Step-response figures from a logged run: overshoot and 2 % settling time of every reference step.

A step is a change of the scenario's *reference input* (telemetry ``input_<axis>``); the
response to it is judged until the next change or the next break (a disturbance starting,
the end of the run).  An input that appears (NaN before: the travel loop taking over) is a
step from where the output was then.  Overshoot is the largest excursion past the new value,
in % of the step; settling is the time from the step to the last moment the output was
outside +-2 % of the step around the new value (None when it never settled before the
response window closed).  These are the rig maker's figures (its LQR: 18.5 % and 7.8 s on a
7.5 deg elevation step), so they are taken on the input, not on the shaped reference.
"""
from __future__ import annotations

import math

import numpy as np

BAND = 0.02          # the 2 % settling band, as a fraction of the step
MIN_STEP = 1e-6      # rad: smaller input changes are not steps


def step_responses(t, r, y, breaks=()) -> list[dict]:
    """Every step of input ``r`` (arrays over time ``t``) and the response of output ``y`` to it."""
    t = np.asarray(t, float)
    r = np.asarray(r, float)
    y = np.asarray(y, float)
    known = np.isfinite(r)
    starts = []
    for i in range(len(r)):
        if not known[i]:
            continue
        if i == 0 or not known[i - 1]:
            if i > 0:                             # an input appearing: a step from where the output is
                starts.append((i, float(y[i])))
            continue
        if abs(r[i] - r[i - 1]) > MIN_STEP:
            starts.append((i, float(r[i - 1])))
    out = []
    ends = [i for i, _ in starts[1:]] + [len(t)]
    for (i0, r0), i_next in zip(starts, ends):
        t0 = t[i0]
        cut = [b for b in breaks if b > t0 + 1e-9]
        t_end = min([t[i_next - 1] + 1e-12] + cut)
        seg = slice(i0, int(np.searchsorted(t, t_end, side="right")))
        r1 = float(r[i0])
        size = r1 - r0
        if abs(size) <= MIN_STEP:
            continue
        ys, ts = y[seg], t[seg]
        past = (ys - r1) * math.copysign(1.0, size)
        overshoot = max(0.0, float(np.max(past))) / abs(size) * 100.0 if len(ys) else None
        outside = np.nonzero(np.abs(ys - r1) > BAND * abs(size))[0]
        if len(outside) == 0:
            settling = 0.0
        elif outside[-1] == len(ys) - 1:
            settling = None                       # still outside the band when the window closed
        else:
            settling = float(ts[outside[-1] + 1] - t0)
        out.append({"t": float(t0), "from": r0, "to": r1, "size": size,
                    "direction": "up" if size > 0 else "down",
                    "overshoot_pct": overshoot, "settling_s": settling,
                    "window_s": float(ts[-1] - t0) if len(ts) else 0.0,
                    # the run ended before the next change: an unsettled last step may only be cut short
                    "cut_by_end": i_next == len(t) and not cut})
    return out


def summarise(steps: list[dict]) -> dict:
    """Worst overshoot and settling over the steps, per direction and overall.

    Settling is None when a step never settled within its window; a last step the end of the run
    cut short before it settled is left out of the settling figure (counted in ``cut_short``)."""
    def worst(items, key):
        if key == "settling_s":
            items = [s for s in items if not (s["settling_s"] is None and s.get("cut_by_end"))]
        vals = [s[key] for s in items]
        if not vals:
            return None
        if key == "settling_s" and any(v is None for v in vals):
            return None
        return max(vals)
    res = {"steps": len(steps), "overshoot_pct": worst(steps, "overshoot_pct"),
           "settling_s": worst(steps, "settling_s"),
           "unsettled": sum(1 for s in steps if s["settling_s"] is None and not s.get("cut_by_end")),
           "cut_short": sum(1 for s in steps if s["settling_s"] is None and s.get("cut_by_end"))}
    for d in ("up", "down"):
        sel = [s for s in steps if s["direction"] == d]
        res[f"overshoot_{d}_pct"] = worst(sel, "overshoot_pct")
        res[f"settling_{d}_s"] = worst(sel, "settling_s")
    return res
