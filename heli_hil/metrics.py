"""Performance indices and timing statistics, accumulated as the run goes.

Tracking, per axis, over the axis' window [t0, tf] (from the scenario's ``index_from_s``; for
travel, from the later of that and the moment the travel loop takes over), the seed paper's
eqs. 8-11 with its garbled RMSE read as sqrt(mean e^2): ISE = int e^2 dt, IAE = int |e| dt,
ITAE = int (t - t0)|e| dt, each by the trapezoid rule over the logged timestamps (the rectangle
rule overstates ISE by 5 % at 50 Hz), RMSE = sqrt(mean e_k^2).  Two errors are integrated:

* the paper's, ``e = R - y`` with R the scenario's *reference input* (the raw step or square
  wave, before any shaping): ``ise``, ``iae``, ``itae``, ``rmse``;
* against the *shaped* reference the controller was actually asked to follow (how well the
  trajectory is followed, without the shaper's own lag): the same under ``shaped``.

While the travel loop flies, the pitch reference is that loop's own output (there is no pitch
reference input), so both pitch errors are taken against it.  Plus control effort int u^2 dt and
total variation sum |u_k - u_{k-1}| of the axis' own input (elevation: Vs - 2 V_op; pitch: Vd;
travel: the pitch reference the travel loop makes).  Constant memory: the sums are plain floats
updated once per tick, so a day-long run costs what a ten-second one does.
``tracking_indices`` computes the same from arrays.
"""
from __future__ import annotations

import math
from array import array

import numpy as np


INDEX_KEYS = ("ise", "iae", "itae", "rmse")


def percentiles_us(samples_s, qs=(50, 99, 99.9)) -> dict[str, float]:
    """Percentiles of durations given in seconds, as microseconds keyed p50, p99, p999 (and max)."""
    a = np.asarray(samples_s, dtype=float) * 1e6
    if a.size == 0:
        return {"p50": float("nan"), "p99": float("nan"), "p999": float("nan"), "max": float("nan")}
    out = {}
    for q in qs:
        key = "p" + (str(q).replace(".", "") if q != int(q) else str(int(q)))
        out[key] = float(np.percentile(a, q))
    out["max"] = float(a.max())
    return out


class _Integrals:
    """ISE, IAE, ITAE and the sum of e^2 of one error signal, by the trapezoid rule (plain floats)."""

    __slots__ = ("ise", "iae", "itae", "sum_e2", "_e", "_ae")

    def __init__(self) -> None:
        self.ise = self.iae = self.itae = self.sum_e2 = 0.0
        self._e = self._ae = 0.0

    def add(self, h: float, t_prev: float, t: float, e: float, started: bool) -> None:
        ae = abs(e)
        if started:
            e0 = self._e
            self.ise += 0.5 * h * (e0 * e0 + e * e)
            self.iae += 0.5 * h * (self._ae + ae)
            self.itae += 0.5 * h * (t_prev * self._ae + t * ae)
        self._e, self._ae = e, ae
        self.sum_e2 += e * e

    def result(self, n: int) -> dict[str, float]:
        return {"ise": self.ise, "iae": self.iae, "itae": self.itae, "rmse": math.sqrt(self.sum_e2 / n)}


class AxisAccumulator:
    """One axis' indices: the paper's error (reference input - output) and the shaped-reference error."""

    __slots__ = ("paper", "shaped", "n", "effort_u2", "total_variation",
                 "_t", "_u", "_started", "_recent", "_window", "_t0", "_t_abs")

    def __init__(self, window: int = 500) -> None:
        # |e| of the last ``window`` ticks (one second at the loop rate): "settled at the end" in the summary
        self._window = max(1, int(window))
        self._recent = [0.0] * self._window
        self.paper = _Integrals()
        self.shaped = _Integrals()
        self.effort_u2 = self.total_variation = 0.0
        self.n = 0
        self._t = self._u = 0.0
        self._t0 = 0.0            # the window's start: ITAE weighs |e| by the time since it
        self._t_abs = 0.0         # the last sample's time, as given
        self._started = False

    def add(self, t: float, e: float, u: float, e_shaped: float | None = None) -> None:
        """One sample at time ``t``: the paper's error ``e``, the axis' input ``u`` and the error
        against the shaped reference (``e`` itself when not given)."""
        if e_shaped is None:
            e_shaped = e
        if not self._started:
            self._t0 = t
        self._t_abs = t
        t -= self._t0
        t_prev = self._t
        h = t - t_prev
        ae = abs(e)
        a_s = abs(e_shaped)
        pa, sh = self.paper, self.shaped
        # _Integrals.add for both errors, written out (every tick, every axis): the same operations
        if self._started:
            e0 = pa._e
            pa.ise += 0.5 * h * (e0 * e0 + e * e)
            pa.iae += 0.5 * h * (pa._ae + ae)
            pa.itae += 0.5 * h * (t_prev * pa._ae + t * ae)
            e0 = sh._e
            sh.ise += 0.5 * h * (e0 * e0 + e_shaped * e_shaped)
            sh.iae += 0.5 * h * (sh._ae + a_s)
            sh.itae += 0.5 * h * (t_prev * sh._ae + t * a_s)
            u0 = self._u
            self.effort_u2 += 0.5 * h * (u0 * u0 + u * u)
            self.total_variation += abs(u - u0)
        else:
            self._started = True
        pa._e, pa._ae = e, ae
        pa.sum_e2 += e * e
        sh._e, sh._ae = e_shaped, a_s
        sh.sum_e2 += e_shaped * e_shaped
        self._t, self._u = t, u
        n = self.n
        self._recent[n % self._window] = ae
        self.n = n + 1

    def result(self) -> dict:
        if self.n < 2:   # no window to integrate over: no figure, not a perfect 0
            return ({k: None for k in INDEX_KEYS + ("effort_u2", "total_variation", "max_abs_error_last_s")}
                    | {"shaped": {k: None for k in INDEX_KEYS}, "window_s": None, "samples": self.n})
        m = min(self.n, self._window)
        final = max(self._recent[:m])
        return (self.paper.result(self.n)
                | {"window_s": [self._t0, self._t_abs], "shaped": self.shaped.result(self.n),
                   "effort_u2": self.effort_u2, "total_variation": self.total_variation,
                   "max_abs_error_last_s": final, "samples": self.n})


#: the axes a flight's tracking indices are kept for, in the order Tracking.add takes them
AXES = ("elevation", "pitch", "travel")


class Tracking:
    """The three axes' AxisAccumulators behind one call a tick: ``add(t, e0, u0, s0, e1, u1, s1, e2, u2, s2,
    with_third)`` (the third axis' sample only when ``with_third``: its loop flies), ``result()`` by axis.
    heli_hil.tracking_c.CTracking does the same in C, one call across cffi a tick; this is where no C
    compiler is (``make_tracking``), and the reference it is held to."""

    core = "python"

    def __init__(self, window: int) -> None:
        self.axes = tuple(AxisAccumulator(window) for _ in AXES)

    def add(self, t: float, e0: float, u0: float, s0: float, e1: float, u1: float, s1: float,
            e2: float, u2: float, s2: float, with_third: int) -> None:
        a, b, c = self.axes
        a.add(t, e0, u0, s0)
        b.add(t, e1, u1, s1)
        if with_third:
            c.add(t, e2, u2, s2)

    def result(self) -> dict:
        return {ax: acc.result() for ax, acc in zip(AXES, self.axes)}


def make_tracking(window: int) -> tuple["Tracking", str | None]:
    """The flight's tracker of ``window`` ticks' |e| and why it is the Python one (None: the C one)."""
    from heli_plant.cbuild import BuildError
    from .tracking_c import CTracking
    try:
        return CTracking(window), None
    except BuildError as exc:
        return Tracking(window), str(exc)


def tracking_indices(t, e, u=None) -> dict[str, float]:
    """The same indices from whole arrays (t from the window's start), for offline checks and ``compare``."""
    t = np.asarray(t, float)
    e = np.asarray(e, float)
    tt = t - t[0]
    out = {"ise": float(np.trapezoid(e * e, t)), "iae": float(np.trapezoid(np.abs(e), t)),
           "itae": float(np.trapezoid(tt * np.abs(e), t)), "rmse": float(np.sqrt(np.mean(e * e)))}
    if u is not None:
        u = np.asarray(u, float)
        out["effort_u2"] = float(np.trapezoid(u * u, t))
        out["total_variation"] = float(np.sum(np.abs(np.diff(u))))
    return out


class TimingRecorder:
    """Per-tick lateness, compute time and latency in preallocated arrays (a ring once full).

    ``latency``: host clock, from the encoder frame's arrival to the command frame sent.
    ``rig_latency``: rig clock, from the encoder sample to the command applied, as the rig
    reports it (RigStatus.latency, 50 Hz; the latest value each tick).
    """

    def __init__(self, capacity: int) -> None:
        cap = max(16, min(int(capacity), 4_000_000))
        # array.array: an item set costs half a numpy array's, four a tick; numpy reads them in place
        self.lateness = array("d", bytes(8 * cap))
        self.compute = array("d", bytes(8 * cap))
        self.latency = array("d", bytes(8 * cap))
        self.rig_latency = array("d", bytes(8 * cap))   # seconds, as the rig measured it (RigStatus.latency)
        self.cap = cap
        self.n = 0

    def add(self, lateness: float, compute: float, latency: float, rig_latency: float = 0.0) -> None:
        i = self.n % self.cap
        self.lateness[i] = lateness
        self.compute[i] = compute
        self.latency[i] = latency
        self.rig_latency[i] = rig_latency
        self.n += 1

    def summary(self) -> dict:
        m = min(self.n, self.cap)
        late = percentiles_us(self.lateness[:m])
        comp = percentiles_us(self.compute[:m])
        lat = percentiles_us(self.latency[:m])
        rig = percentiles_us(self.rig_latency[:m])
        return {"lateness_us": {k: late[k] for k in ("p50", "p99", "p999", "max")},
                "compute_us": {k: comp[k] for k in ("p50", "p99", "max")},
                "latency_us": {k: lat[k] for k in ("p50", "p99", "max")},
                "rig_latency_us": {k: rig[k] for k in ("p50", "p99", "max")}}
