"""The seed paper's Table 4, and what its units could be.

The paper states neither the units of its indices nor the window or step they were taken over.
``conventions`` converts our indices (rad, integrals over the window in s) to each plausible
reading: degrees or radians, integrals or plain sums over samples at a plausible step; the
report shows how far each lands from the paper's figures.  ``consistency`` tests the table
against itself: for one error signal over one window, RMSE^2 = ISE / T (integral; with sums,
T is the sample count) and by Cauchy-Schwarz IAE <= sqrt(T ISE) = ISE / RMSE, whatever the
units; a column that breaks that cannot come from one error signal, in any convention.  Eq. 11 as
printed (int e^2 / n dt) is the other reading: ``consistency`` reports what it implies too.
"""
from __future__ import annotations

import math

INDICES = ("ise", "iae", "itae", "rmse")

#: Table 4 as printed: controller -> axis -> index
TABLE4: dict[str, dict[str, dict[str, float]]] = {
    "ADRC": {"elevation": {"ise": 2.18, "iae": 32.38, "itae": 124.59, "rmse": 0.42},
             "pitch": {"ise": 0.52, "iae": 15.46, "itae": 56.82, "rmse": 0.20}},
    "FLC": {"elevation": {"ise": 2.24, "iae": 17.13, "itae": 11.42, "rmse": 0.22},
            "pitch": {"ise": 0.73, "iae": 10.93, "itae": 8.58, "rmse": 0.14}},
    "BSC": {"elevation": {"ise": 20.83, "iae": 211.82, "itae": 2336.20, "rmse": 2.73},
            "pitch": {"ise": 25.21, "iae": 105.91, "itae": 1168.10, "rmse": 1.37}},
}

#: which of our controller configs stands for each of the paper's columns (its FLC figures and
#: text are the narrow case of Table 2, "the responses are accepted")
PAPER_COLUMNS = {"ADRC": "adrc", "FLC": "fuzzy-narrow", "BSC": "backstepping"}

_DEG = 180.0 / math.pi
#: (name, angle unit factor from rad, sample step or None for integrals)
CONVENTIONS = [("rad, integral", 1.0, None), ("deg, integral", _DEG, None)] + [
    (f"{u}, sum over samples every {h * 1e3:g} ms", f, h)
    for u, f in (("rad", 1.0), ("deg", _DEG)) for h in (0.001, 0.002, 0.01)]


def convert(ours: dict[str, float], unit: float, step: float | None, printed: bool = False) -> dict[str, float]:
    """Our indices (rad, integrals) in another convention: angles scaled, integrals read as sums;
    ``printed``: the RMSE cell read as eq. 11 prints it, int e^2 / n dt (the mean square, for sums)."""
    per = 1.0 if step is None else 1.0 / step
    rmse = ours["rmse"] * unit
    return {"ise": ours["ise"] * unit * unit * per, "iae": ours["iae"] * unit * per,
            "itae": ours["itae"] * unit * per, "rmse": rmse * rmse if printed else rmse}


def conventions(ours: dict[str, dict[str, dict[str, float]]]) -> list[dict]:
    """For each convention, the ratio paper / ours of every Table 4 cell we have a figure for.

    ``ours``: paper column -> axis -> indices (paper definition, rad, integrals).  A convention
    "reproduces" the table when every cell is within a factor of 2 of the paper's.
    """
    rows = []
    for (name, unit, step), printed in [(c, p) for p in (False, True) for c in CONVENTIONS]:
        if printed:
            name += "; RMSE as printed (mean of e^2)"
        ratios = {}
        for col, axes in TABLE4.items():
            for axis, paper in axes.items():
                mine = (ours.get(col) or {}).get(axis)
                if not mine or any(mine.get(k) in (None, 0.0) for k in INDICES):
                    continue
                conv = convert(mine, unit, step, printed)
                for k in INDICES:
                    ratios[f"{col} {axis} {k}"] = paper[k] / conv[k]
        logs = [abs(math.log10(v)) for v in ratios.values()]
        rows.append({"convention": name, "cells": len(ratios),
                     "within_2x": sum(1 for v in logs if v <= math.log10(2.0)),
                     "median_factor": 10 ** sorted(logs)[len(logs) // 2] if logs else None,
                     "worst_factor": 10 ** max(logs) if logs else None,
                     "reproduces": bool(logs) and max(logs) <= math.log10(2.0),
                     "ratios": ratios})
    return rows


def consistency() -> list[dict]:
    """Per Table 4 column, under both readings of its eq. 11.

    Read as RMSE = sqrt(ISE / T) (what its name says): T = ISE / RMSE^2 and IAE <= sqrt(T ISE) =
    ISE / RMSE, in any units, for integrals and sums alike.  Read as printed, RMSE = int e^2 / n dt =
    ISE / n: the sample count is n = ISE / RMSE, and IAE <= sqrt(T ISE) with T = n h needs a sample
    step h >= IAE^2 / (n ISE)."""
    out = []
    for col, axes in TABLE4.items():
        for axis, v in axes.items():
            implied_t = v["ise"] / v["rmse"] ** 2
            iae_max = v["ise"] / v["rmse"]
            n = v["ise"] / v["rmse"]
            out.append({"column": f"{col} {axis}", "implied_window": implied_t, "iae": v["iae"],
                        "iae_max": iae_max, "consistent": v["iae"] <= iae_max * (1 + 1e-9),
                        "printed_samples": n, "printed_min_step_s": v["iae"] ** 2 / (n * v["ise"]),
                        "itae_over_iae_s": v["itae"] / v["iae"]})
    return out
