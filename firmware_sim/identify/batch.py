"""Segments of the runs laid side by side (multiple shooting), and their replay on the compiled plant,
many parameter sets and segments a call."""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from heli_plant.params import BrentariParams, RigParams

from .runs import IdentifyError, Run

STOP_MARGIN_DEG = 2.0          # rows this close to an end stop are left out
FIT_WINDOW_S = 0.04            # +- s of the local cubic fit that gives each segment's initial state
RESIDUAL_HZ = 100.0            # residuals at most this often (the dynamics are far slower)
#: units of the segments' initial-state corrections: 1 mrad on the angles, 10 mrad/s on the rates
STATE_SCALE = np.array([1e-3, 1e-3, 1e-3, 1e-2, 1e-2, 1e-2])


@dataclass
class Batch:
    """Segments of one or more runs, laid side by side for a vectorised replay."""
    seg_rows: int                 # rows per segment (L)
    vf: np.ndarray                # (nseg, L) voltages, clamped as the rig clamps them
    vb: np.ndarray
    dt: np.ndarray                # (nseg, L - 1)
    x0: np.ndarray                # (6, nseg) measured initial angles and rates (angles in the encoders' frame)
    rec: np.ndarray               # (nrec,) row indices within a segment where residuals are taken
    meas: np.ndarray              # (3, nrec, nseg)
    tmeas: np.ndarray             # (nrec, nseg) times, for plots
    seg_run: np.ndarray           # (nseg,) run index
    seg_start: np.ndarray         # (nseg,) first row in its run
    runs: list[Run]
    params: RigParams             # geometry, limits and settings that are not fitted
    v_limit: float
    _u0: dict = field(default_factory=dict)

    @property
    def nseg(self) -> int:
        return self.vf.shape[0]

    def initial(self, K: int, dx: np.ndarray | None = None) -> np.ndarray:
        """Initial angles and rates (6, nseg, K) in the encoders' frame: measured, plus ``dx`` if given."""
        x = np.repeat(self.x0[:, :, None], K, axis=2)
        if dx is not None:
            d = np.asarray(dx)
            x += (d if d.ndim == 3 else d[:, :, None]) * STATE_SCALE[:, None, None]
        return x

    def rotor_start(self, tau: float) -> tuple[np.ndarray, np.ndarray]:
        """Lagged rotor voltages at every segment's start for time constant ``tau`` (from 0 V at the log's start).

        u' = (v - u) / tau is linear and driven by the voltages alone; RK4 over a held v gives
        exactly u(t + h) = v + (u - v) R(h / tau), R(z) = 1 - z + z^2/2 - z^3/6 + z^4/24, which is
        what the plant's own RK4 does to its rotor states.
        """
        key = float(tau)
        got = self._u0.get(key)
        if got is not None:
            return got
        uf = np.zeros(self.nseg)
        ub = np.zeros(self.nseg)
        n = self.params.substeps
        vm = self.params.v_max
        for ri, run in enumerate(self.runs):
            idx = np.nonzero(self.seg_run == ri)[0]
            if idx.size == 0:
                continue
            last = int(self.seg_start[idx].max())
            vf = np.clip(np.clip(run.vf[:last], -self.v_limit, self.v_limit), -vm, vm)
            vb = np.clip(np.clip(run.vb[:last], -self.v_limit, self.v_limit), -vm, vm)
            z = np.diff(run.t[:last + 1]) / n / tau
            R = (1.0 - z + z * z / 2.0 - z ** 3 / 6.0 + z ** 4 / 24.0) ** n
            a = 0.0
            b = 0.0
            hist_f = np.empty(last + 1)
            hist_b = np.empty(last + 1)
            hist_f[0] = hist_b[0] = 0.0
            Rl, vfl, vbl = R.tolist(), vf.tolist(), vb.tolist()
            for k in range(last):
                r = Rl[k]
                a = vfl[k] + (a - vfl[k]) * r
                b = vbl[k] + (b - vbl[k]) * r
                hist_f[k + 1] = a
                hist_b[k + 1] = b
            uf[idx] = hist_f[self.seg_start[idx]]
            ub[idx] = hist_b[self.seg_start[idx]]
        self._u0[key] = (uf, ub)
        if len(self._u0) > 64:
            self._u0.pop(next(iter(self._u0)))
        return uf, ub


def usable_rows(run: Run, p: RigParams, offsets_deg: tuple[float, float]) -> np.ndarray:
    """Rows away from the end stops (in the model's frame: measured minus the encoder offsets)."""
    m = math.radians(STOP_MARGIN_DEG)
    e = run.meas[:, 0] - math.radians(offsets_deg[0])
    r = run.meas[:, 1] - math.radians(offsets_deg[1])
    ok = np.abs(r) < p.pitch_limit - m          # (brentari has no stops, but the rig it models has)
    ok &= (e > p.elevation_min + m) & (e < p.elevation_max - m)
    return ok


def _local_fit(t: np.ndarray, y: np.ndarray, i: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Value and slope at row ``i`` of a cubic fitted to rows i-w..i+w of each column of ``y``."""
    tt = t[i - w:i + w + 1] - t[i]
    A = np.vander(tt, 4, increasing=True)
    coef, *_ = np.linalg.lstsq(A, y[i - w:i + w + 1], rcond=None)
    return coef[0], coef[1]


def make_batch(runs: list[Run], p: RigParams, v_limit: float, segment_s: float,
               offsets_deg: tuple[float, float]) -> Batch:
    """Cut every run's usable rows into segments of ``segment_s`` and lay them side by side."""
    rates = [1.0 / float(np.median(np.diff(r.t))) for r in runs]
    if max(rates) > 1.01 * min(rates):
        raise IdentifyError(f"{runs[int(np.argmax(rates))].path}: logged at {max(rates):.0f} Hz, "
                            f"{runs[int(np.argmin(rates))].path} at {min(rates):.0f} Hz: give runs of one rate")
    dt = float(np.median(np.concatenate([np.diff(r.t) for r in runs])))
    L = max(3, int(round(segment_s / dt)) + 1)
    w = max(3, int(round(FIT_WINDOW_S / dt)))
    step = max(1, int(round(1.0 / RESIDUAL_HZ / dt)))
    rec = np.arange(step, L, step)
    segs: list[tuple[int, int]] = []
    for ri, run in enumerate(runs):
        ok = usable_rows(run, p, offsets_deg)
        n = len(run.t)
        i = w
        while i + L <= n - w:
            j = i + L
            bad = np.nonzero(~ok[i:j])[0]
            if bad.size:
                i += int(bad[-1]) + 1
                continue
            segs.append((ri, i))
            i = j - 1
    if not segs:
        total = sum(r.duration for r in runs)
        raise IdentifyError(f"{', '.join(r.path for r in runs)}: no {segment_s:g} s stretch of flight away from the "
                            f"end stops in {total:.2f} s of data: too few rows to identify from")
    nseg = len(segs)
    vf = np.empty((nseg, L))
    vb = np.empty((nseg, L))
    dtm = np.empty((nseg, L - 1))
    x0 = np.empty((6, nseg))
    meas = np.empty((3, len(rec), nseg))
    tmeas = np.empty((len(rec), nseg))
    for k, (ri, i) in enumerate(segs):
        run = runs[ri]
        vf[k] = run.vf[i:i + L]
        vb[k] = run.vb[i:i + L]
        dtm[k] = np.diff(run.t[i:i + L])
        val, slope = _local_fit(run.t, run.meas, i, w)
        x0[:3, k] = val
        x0[3:, k] = slope
        meas[:, :, k] = run.meas[i + rec].T
        tmeas[:, k] = run.t[i + rec]
    lim = v_limit
    return Batch(L, np.clip(vf, -lim, lim), np.clip(vb, -lim, lim), dtm, x0, rec, meas, tmeas,
                 np.array([s[0] for s in segs]), np.array([s[1] for s in segs]), runs, p, v_limit)


# --- the replays: the compiled plant, many trials and segments a call ---------------------------

def _trials(p: RigParams, K: int):
    """K copies of the compiled plant of ``p`` (heli_plant.compiled.Trials); IdentifyError, one line,
    where it cannot be built (identification replays the plant the rig steps, and nothing else)."""
    from heli_plant.cbuild import BuildError
    from heli_plant.compiled import Trials
    try:
        return Trials(p, K)
    except BuildError as exc:
        raise IdentifyError(f"identification replays the compiled plant, which cannot be built here: {exc}") from None


def _states(b: Batch, K: int, dx, off_e: np.ndarray, off_r: np.ndarray) -> np.ndarray:
    """Initial states (K, nseg, 8) in the model's frame: the measured angles less the encoder offsets,
    the local fits' rates (plus ``dx``), rotors at 0 (set by the caller where they lag)."""
    X = np.zeros((K, b.nseg, 8))
    X[:, :, :6] = b.initial(K, dx).transpose(2, 1, 0)
    X[:, :, 0] -= off_e[:, None]
    X[:, :, 1] -= off_r[:, None]
    return X


def simulate_full(b: Batch, th: dict[str, np.ndarray], dx: np.ndarray | None = None) -> np.ndarray:
    """Predicted angles (3, nrec, nseg, K) of the full model for K parameter sets at once: the compiled
    plant with identification's lumped parameters (hp_set_full_lumped)."""
    tau = np.asarray(th["rotor_tau"], dtype=float)
    lag = bool(np.all(tau > 0.0))      # rotor_tau = 0: no lag, the voltages act at once
    if not lag and np.any(tau > 0.0):
        raise IdentifyError("rotor_tau: some parameter sets have rotor lag and some none")
    K = tau.size
    col = {k: np.broadcast_to(np.asarray(v, dtype=float), (K,)) for k, v in th.items()}
    off_e, off_r = np.radians(col["elevation_offset_deg"]), np.radians(col["pitch_offset_deg"])
    trials = _trials(b.params, K)
    X = _states(b, K, dx, off_e, off_r)
    for k in range(K):
        trials.set_full_lumped(k, col["j_p"][k], col["j_e"][k], col["t_g"][k], col["kf_front"][k], col["kf_back"][k],
                               [col["mu_e"][k], col["mu_p"][k], col["mu_t"][k]],
                               [col["coulomb_e"][k], col["coulomb_p"][k], col["coulomb_t"][k]], tau[k])
        if lag:
            X[k, :, 6], X[k, :, 7] = b.rotor_start(float(tau[k]))
    out = trials.replay(b.vf, b.vb, b.dt, X, b.rec)
    out[0] += off_e
    out[1] += off_r
    return out


def simulate_brentari(b: Batch, th: dict[str, np.ndarray], dx: np.ndarray | None = None) -> np.ndarray:
    """Predicted angles (3, nrec, nseg, K) of the brentari model for K parameter sets at once (the
    compiled plant, each trial's coefficients and back rotor's thrust set in it)."""
    p = b.params
    K = np.asarray(th["elevation_offset_deg"], dtype=float).size
    col = {k: np.broadcast_to(np.asarray(v, dtype=float), (K,)) for k, v in th.items()}
    off_e, off_r = np.radians(col["elevation_offset_deg"]), np.radians(col["pitch_offset_deg"])
    trials = _trials(p, K)
    sf = p.kf_front_scale
    for k in range(K):
        trials.set_brentari(k, {f.name: col[f.name][k] for f in fields(BrentariParams)}, sf,
                            sf * col["kf_back_scale"][k])
    out = trials.replay(b.vf, b.vb, b.dt, _states(b, K, dx, off_e, off_r), b.rec)
    out[0] += off_e
    out[1] += off_r
    return out

