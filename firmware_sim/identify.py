"""``heli-rig identify``: grey-box identification of a rig's parameters from its recorded flights.

    heli-rig identify --input RUN.csv [--input RUN2.csv ...] [--model NAME] [--config START.toml]
                      [--free PARAM,...] [--validate HELD_OUT.csv] --out RIG.toml [--report DIR]

The method (docs/identify.md has the reasoning and the figures):

* Data.  Any CSV with the columns ``t, elevation, pitch, travel, v_front, v_back`` (a
  ``telemetry.csv`` as ``heli-hil run`` writes it: the voltages of row ``i`` act from ``t[i]`` to
  ``t[i+1]``, the rig's zero-order hold).  Rows within 2 deg of an end stop (the beam on its
  table before take-off, a pitch stop) are left out: an inelastic stop says nothing about the
  parameters.  The logged ``*_rate`` columns (causally filtered, they lag) are not used.
* Short segments (multiple shooting).  The usable rows are cut into segments of ``--segment``
  seconds (default 2 s), each replayed from its own initial state: an open-loop replay of a
  whole flight drifts off on any error (pitch and travel are double integrators), a segment
  only so far.  The rotors' lagged voltages at a segment's start follow from the voltage record
  and the rotor time constant alone; the six mechanical states (angles, rates) are estimated
  with the parameters, starting from a local cubic fit to the measured angles (+-40 ms).
* The fit, in two passes of ``scipy.optimize.least_squares`` (trust-region reflective, bounds
  from physics) on the predicted minus measured angles (rad) of every segment at up to 100 Hz,
  in normalised parameters (each divided by its start value or a floor).  Pass 1: 0.5 s
  segments from the measured states, the strong effects only (thrust, gravity, inertia, rotor
  lag): robust from a start 25 % off.  Pass 2: the full segments and every free parameter, each
  segment's initial state re-fitted for every parameter vector tried (variable projection:
  batched Gauss-Newton, six unknowns a segment) and the Jacobian the projected one.
  Jacobians are forward differences with every column simulated at once: the segments under the
  perturbed parameter sets are replayed in one call to the compiled plant the rig steps
  (``heli_plant.compiled.Trials``; tested equal to the reference ``heli_plant.models`` to rounding).
* Uncertainty.  From the Jacobian at the optimum, the segments' states eliminated (a Schur
  complement): covariance ``s^2 (J^T J)^-1``, ``s^2`` the residual variance times the residuals'
  integrated autocorrelation time (rows of one segment are not independent).
* Identifiability.  A parameter is *not identifiable from these runs* when its 1-sigma
  uncertainty would exceed ``REL_LIMIT`` (20 %) of its value (or of its floor, for one near 0)
  were the replay's error no smaller than the encoders' quantisation: the Jacobian is near
  singular in its direction.  Judged at the start of pass 2 and at its optimum.  Such
  parameters are named with what they trade off against, held at their start values (one at a
  time, the least certain first, so a trade-off within a group holds only as many as it must)
  and the rest fitted again; the rig file's comment block names them.
* Scale.  Motion fixes torques only relative to inertias: multiplying every thrust gain, the
  gravity term, every inertia and every friction coefficient of ``full`` by one factor leaves
  every trajectory unchanged.  One of them must come from outside the flight: by default the
  pitch inertia ``j_p = (m_f + m_b) l_h^2`` (rotor assemblies weighed, arm measured) is held
  at the start file's value; ``--free +j_p,-kf_front`` moves the anchor to a thrust-stand figure.

Parameters are those of the model's equations, not the rig file's raw fields: for ``full``
the two rotors' thrust gains, the lumped gravity torque ``t_g``, the inertias, friction,
rotor lag and encoder offsets; the rig file written maps them back (geometry ``l_a, l_h``
and ``g`` held) so that ``heli-hil run``, its controller designs and ``heli-rig`` read it as
it is.  ``brentari``: its nine coefficients, the back rotor's thrust relative to the front's
and the encoder offsets.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import hashlib
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from heli_plant.params import MODELS, BrentariParams, RigConfigError, RigParams, read_toml
from .rig_config import load_rig_config

REQUIRED = ("t", "elevation", "pitch", "travel", "v_front", "v_back")
AXES = ("elevation", "pitch", "travel")
SUPPORTED = ("full", "brentari")
MIN_ROWS = 50
STOP_MARGIN_DEG = 2.0          # rows this close to an end stop are left out
FIT_WINDOW_S = 0.04            # +- s of the local cubic fit that gives each segment's initial state
RESIDUAL_HZ = 100.0            # residuals at most this often (the dynamics are far slower)
FIRST_SEGMENT_S = 0.5          # the first pass's segments
COUNT_RAD = 2 * math.pi / 4096                   # rad: an elevation/pitch encoder count
QUANT_RMS = COUNT_RAD / math.sqrt(12)             # rad: its quantisation error, RMS
POOR_RMS = 5 * COUNT_RAD                          # a replay error beyond this after the fit is worth a warning
REL_LIMIT = 0.2                # a parameter less certain than this (relative 1 sigma) is not identifiable
#: units of the segments' initial-state corrections: 1 mrad on the angles, 10 mrad/s on the rates
STATE_SCALE = np.array([1e-3, 1e-3, 1e-3, 1e-2, 1e-2, 1e-2])


class IdentifyError(ValueError):
    """Bad input, a parameter that is not the model's, a model that diverges: one line, exit 2."""


# --- data ---------------------------------------------------------------------------------------

@dataclass
class Run:
    path: str
    t: np.ndarray          # (n,)
    meas: np.ndarray       # (n, 3) measured elevation, pitch, travel (rad)
    vf: np.ndarray         # (n,) commanded voltages (V), row i acting from t[i] to t[i+1]
    vb: np.ndarray
    sha256: str = ""

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])


def read_run(path: str | Path) -> Run:
    """A recorded run's columns as arrays; one-line IdentifyError naming file, column or row."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except IsADirectoryError:
        raise IdentifyError(f"{path}: is a directory, not a telemetry file") from None
    except OSError as exc:
        raise IdentifyError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        text = raw.decode()
    except UnicodeDecodeError:
        raise IdentifyError(f"{path}: not a text file") from None
    lines = text.splitlines()
    if not lines:
        raise IdentifyError(f"{path}: empty (need a header with {', '.join(REQUIRED)})")
    names = [h.strip().strip('"') for h in lines[0].split(",")]
    missing = [c for c in REQUIRED if c not in names]
    if missing:
        raise IdentifyError(f"{path}: header: column {missing[0]!r} missing (need {', '.join(REQUIRED)})")
    cols = [names.index(c) for c in REQUIRED]
    body = [ln for ln in lines[1:] if ln.strip()]
    if len(body) < MIN_ROWS:
        raise IdentifyError(f"{path}: {len(body)} data rows: too few to identify from (need at least {MIN_ROWS})")
    try:
        data = np.loadtxt(body, delimiter=",", usecols=cols, ndmin=2, dtype=float)
    except (ValueError, IndexError) as exc:
        raise IdentifyError(f"{path}: {str(exc).splitlines()[0]}") from None
    bad = ~np.isfinite(data)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise IdentifyError(f"{path}: row {row + 2}: column {REQUIRED[col]!r} is not finite")
    t = data[:, 0]
    dt = np.diff(t)
    if not (dt > 0).all():
        row = int(np.argmax(~(dt > 0))) + 3
        raise IdentifyError(f"{path}: row {row}: column 't' does not increase")
    return Run(str(path), t, data[:, 1:4].copy(), data[:, 4].copy(), data[:, 5].copy(),
               hashlib.sha256(raw).hexdigest())


# --- parameters ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class Param:
    name: str
    unit: str
    floor: float                 # scale for one whose value is 0 (and the least scale of any)
    lower: float = -math.inf
    upper: float = math.inf
    doc: str = ""
    primary: bool = False        # a strong effect, fitted already in the short first pass


class ModelSpec:
    """A model's identifiable parameters, how they are read from and written to a RigParams, and its replay."""
    name: str
    params: tuple[Param, ...]
    default_free: tuple[str, ...]
    anchors: dict[str, str] = {}      # held by default: why

    def values(self, p: RigParams) -> dict[str, float]:
        raise NotImplementedError

    def rig(self, start: RigParams, values: dict[str, float]) -> RigParams:
        raise NotImplementedError

    def simulate(self, batch: "Batch", th: dict[str, np.ndarray], dx: np.ndarray | None = None) -> np.ndarray:
        """Predicted angles (3, nrec, nseg, K) for K parameter sets (``th``: name -> (K,)), the segments
        starting from the measured state plus ``dx`` ((6, nseg) or (6, nseg, K), in STATE_SCALE units)."""
        raise NotImplementedError

    def resolve(self, values: dict[str, float], free: Sequence[str], start: dict[str, float]) -> dict[str, float]:
        return dict(values)

    def prepare(self, p: RigParams) -> None:
        """Note what ``bounds`` needs of the start rig."""

    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params)

    def param(self, name: str) -> Param:
        for p in self.params:
            if p.name == name:
                return p
        raise KeyError(name)

    def bounds(self, name: str, values: dict[str, float], free: Sequence[str]) -> tuple[float, float]:
        p = self.param(name)
        return p.lower, p.upper


class FullSpec(ModelSpec):
    name = "full"
    params = (
        Param("kf_front", "N/V", 0.01, 1e-6, math.inf, "front rotor's thrust per volt (kf * kf_front_scale)",
              primary=True),
        Param("kf_back", "N/V", 0.01, 1e-6, math.inf, "back rotor's thrust per volt (kf * kf_back_scale)",
              primary=True),
        Param("kf", "N/V", 0.01, 1e-6, math.inf, "both rotors' thrust per volt, their ratio held (instead of "
              "kf_front, kf_back)", primary=True),
        Param("t_g", "N m", 0.1, 1e-6, math.inf, "lumped gravity torque at eps = 0: g (l_w m_w - l_a (m_f + m_b))",
              primary=True),
        Param("j_e", "kg m^2", 0.05, 1e-6, math.inf, "elevation inertia at rho = 0: m_w l_w^2 + (m_f + m_b) l_a^2",
              primary=True),
        Param("j_p", "kg m^2", 0.005, 1e-6, math.inf, "pitch inertia (m_f + m_b) l_h^2", primary=True),
        Param("mu_e", "N m s", 0.01, 0.0, math.inf, "viscous friction, elevation"),
        Param("mu_p", "N m s", 0.005, 0.0, math.inf, "viscous friction, pitch"),
        Param("mu_t", "N m s", 0.02, 0.0, math.inf, "viscous friction, travel"),
        Param("coulomb_e", "N m", 0.01, 0.0, math.inf, "Coulomb friction, elevation"),
        Param("coulomb_p", "N m", 0.002, 0.0, math.inf, "Coulomb friction, pitch"),
        Param("coulomb_t", "N m", 0.01, 0.0, math.inf, "Coulomb friction, travel"),
        Param("rotor_tau", "s", 0.02, 0.004, 2.0, "rotor lag time constant", primary=True),
        Param("elevation_offset_deg", "deg", 1.0, -10.0, 10.0, "elevation encoder offset (reads true + this)"),
        Param("pitch_offset_deg", "deg", 1.0, -10.0, 10.0, "pitch encoder offset (reads true + this)"),
    )
    default_free = ("kf_front", "kf_back", "t_g", "j_e", "mu_e", "mu_p", "mu_t", "coulomb_e", "coulomb_p",
                    "coulomb_t", "rotor_tau", "elevation_offset_deg", "pitch_offset_deg")
    anchors = {"j_p": "the scale anchor: motion fixes torques only relative to inertias "
                      "(weigh the rotor assemblies: j_p = (m_f + m_b) l_h^2)"}
    exclusive = (("kf", ("kf_front", "kf_back")),)

    def values(self, p: RigParams) -> dict[str, float]:
        M = p.m_f + p.m_b
        return {"kf_front": p.kf * p.kf_front_scale, "kf_back": p.kf * p.kf_back_scale,
                "kf": p.kf * 0.5 * (p.kf_front_scale + p.kf_back_scale),
                "t_g": p.g * (p.l_w * p.m_w - p.l_a * M), "j_e": p.m_w * p.l_w ** 2 + M * p.l_a ** 2,
                "j_p": M * p.l_h ** 2, "mu_e": p.mu_e, "mu_p": p.mu_p, "mu_t": p.mu_t,
                "coulomb_e": p.coulomb_e, "coulomb_p": p.coulomb_p, "coulomb_t": p.coulomb_t,
                "rotor_tau": p.rotor_tau, "elevation_offset_deg": p.elevation_offset_deg,
                "pitch_offset_deg": p.pitch_offset_deg}

    def resolve(self, values: dict[str, float], free: Sequence[str], start: dict[str, float]) -> dict[str, float]:
        """Make kf, kf_front and kf_back agree with whichever of them was fitted."""
        v = dict(values)
        if "kf" in free:
            r = v["kf"] / start["kf"]
            v["kf_front"], v["kf_back"] = start["kf_front"] * r, start["kf_back"] * r
        else:
            v["kf"] = 0.5 * (v["kf_front"] + v["kf_back"])
        return v

    def rig(self, start: RigParams, values: dict[str, float]) -> RigParams:
        p = start
        v = dict(self.values(start))
        v.update(values)
        kf = 0.5 * (v["kf_front"] + v["kf_back"])
        M0 = p.m_f + p.m_b
        M = v["j_p"] / p.l_h ** 2
        X = v["t_g"] / p.g + p.l_a * M            # m_w l_w
        Y = v["j_e"] - M * p.l_a ** 2              # m_w l_w^2
        if not (X > 0 and Y > 0):
            raise IdentifyError(f"identified t_g {v['t_g']:.6g} N m, j_e {v['j_e']:.6g} kg m^2 and j_p "
                                f"{v['j_p']:.6g} kg m^2 need a counterweight with no positive mass or arm "
                                "(j_e must exceed j_p (l_a / l_h)^2): no rig file can say that")
        s0 = self.values(start)
        return p.with_(kf=kf, kf_front_scale=v["kf_front"] / kf, kf_back_scale=v["kf_back"] / kf,
                       m_f=M * p.m_f / M0, m_b=M * p.m_b / M0, m_w=X * X / Y, l_w=Y / X,
                       j_e=p.j_e * v["j_e"] / s0["j_e"], j_p=p.j_p * v["j_p"] / s0["j_p"],
                       j_t=p.j_t * (v["j_e"] + v["j_p"]) / (s0["j_e"] + s0["j_p"]),
                       mu_e=v["mu_e"], mu_p=v["mu_p"], mu_t=v["mu_t"], coulomb_e=v["coulomb_e"],
                       coulomb_p=v["coulomb_p"], coulomb_t=v["coulomb_t"], rotor_tau=v["rotor_tau"],
                       elevation_offset_deg=v["elevation_offset_deg"], pitch_offset_deg=v["pitch_offset_deg"])

    def bounds(self, name, values, free):
        lo, hi = super().bounds(name, values, free)
        if name == "j_e" and "j_p" not in free:
            # the counterweight's own inertia must stay positive
            lo = values["j_p"] * (self._la / self._lh) ** 2 * 1.0001
        return lo, hi

    def prepare(self, p: RigParams) -> None:
        self._la, self._lh = p.l_a, p.l_h

    def simulate(self, batch, th, dx=None):
        return _simulate_full(batch, th, dx)


class BrentariSpec(ModelSpec):
    name = "brentari"
    _coefficients = {          # unit, floor, lower bound, what it is
        "c_lambda": ("1/s", 0.02, 0.0, "travel damping"),
        "b_lambda": ("rad/s^2", 0.02, 1e-6, "travel input gain"),
        "a_eps1": ("rad/s^2", 0.1, -math.inf, "elevation pendulum term"),
        "a_eps2": ("rad/s^2", 0.1, -math.inf, "elevation pendulum term, its cos theta part"),
        "c_eps": ("1/s", 0.01, 0.0, "elevation damping"),
        "b_eps": ("rad/s^2", 0.05, 1e-6, "elevation input gain"),
        "a_theta": ("rad/s^2", 0.1, -math.inf, "pitch pendulum term"),
        "c_theta": ("1/s", 0.01, 0.0, "pitch damping"),
        "b_theta": ("rad/s^2", 0.5, 1e-6, "pitch input gain"),
    }
    params = tuple(Param(n, u, fl, lo, math.inf, d, primary=not n.startswith("c_"))
                   for n, (u, fl, lo, d) in _coefficients.items()) + (
        Param("kf_back_scale", "", 0.1, 0.2, 5.0, "back rotor's thrust relative to the front's (the common "
              "thrust scale is in b_eps, b_lambda, b_theta)"),
        Param("elevation_offset_deg", "deg", 1.0, -10.0, 10.0, "elevation encoder offset (reads true + this)"),
        Param("pitch_offset_deg", "deg", 1.0, -10.0, 10.0, "pitch encoder offset (reads true + this)"),
    )
    default_free = tuple(f.name for f in fields(BrentariParams)) + (
        "kf_back_scale", "elevation_offset_deg", "pitch_offset_deg")
    anchors = {}
    exclusive = ()

    def values(self, p):
        v = {f.name: float(getattr(p.brentari, f.name)) for f in fields(BrentariParams)}
        v.update(kf_back_scale=p.kf_back_scale / p.kf_front_scale, elevation_offset_deg=p.elevation_offset_deg,
                 pitch_offset_deg=p.pitch_offset_deg)
        return v

    def rig(self, start, values):
        v = dict(self.values(start))
        v.update(values)
        b = BrentariParams(**{f.name: v[f.name] for f in fields(BrentariParams)})
        return start.with_(brentari=b, kf_back_scale=start.kf_front_scale * v["kf_back_scale"],
                           elevation_offset_deg=v["elevation_offset_deg"], pitch_offset_deg=v["pitch_offset_deg"])

    def simulate(self, batch, th, dx=None):
        return _simulate_brentari(batch, th, dx)


SPECS: dict[str, ModelSpec] = {"full": FullSpec(), "brentari": BrentariSpec()}


def spec_for(model: str) -> ModelSpec:
    if model not in MODELS:
        raise IdentifyError(f"--model: {model!r} is not a model (models: {', '.join(MODELS)})")
    if model not in SPECS:
        raise IdentifyError(f"--model: identify fits {' or '.join(SUPPORTED)}, not {model!r} (fit full and "
                            "derive the linear model's b1..b3 from it)")
    return SPECS[model]


def parse_free(spec: ModelSpec, text: str | None) -> list[str]:
    """``--free``: a list replacing the defaults, or ``+name`` / ``-name`` items changing them."""
    free = list(spec.default_free)
    if text is None:
        return free
    items = [s.strip() for s in text.split(",") if s.strip()]
    if not items:
        raise IdentifyError("--free: empty list (name the parameters to fit)")
    known = spec.names()
    relative = all(s[0] in "+-" for s in items)
    if not relative and any(s[0] in "+-" for s in items):
        raise IdentifyError("--free: give a list of names, or +name/-name changes to the defaults, not both")
    out = list(free) if relative else []
    for s in items:
        name = s[1:] if relative else s
        if name not in known:
            raise IdentifyError(f"--free: {name!r} is not a parameter of the {spec.name} model "
                                f"(its parameters: {', '.join(known)})")
        if relative and s[0] == "-":
            if name in out:
                out.remove(name)
        elif name not in out:
            out.append(name)
    for one, group in getattr(spec, "exclusive", ()):
        if one in out and any(g in out for g in group):
            if relative and one not in free:
                out = [n for n in out if n not in group]     # +kf replaces the per-rotor gains
            else:
                raise IdentifyError(f"--free: {one} and {'/'.join(group)} overlap (fit one common gain or "
                                    "one per rotor)")
    if not out:
        raise IdentifyError("--free: nothing left to fit")
    return out


# --- segments side by side ----------------------------------------------------------------------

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


def _simulate_full(b: Batch, th: dict[str, np.ndarray], dx: np.ndarray | None = None) -> np.ndarray:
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


def _simulate_brentari(b: Batch, th: dict[str, np.ndarray], dx: np.ndarray | None = None) -> np.ndarray:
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


# --- the fit --------------------------------------------------------------------------------------

BIG = 10.0   # rad: what a non-finite prediction (a diverging trial) counts as


@dataclass
class Problem:
    spec: ModelSpec
    start: RigParams
    start_values: dict[str, float]
    free: list[str]
    scale: np.ndarray           # per free parameter
    lower: np.ndarray           # in normalised units
    upper: np.ndarray
    held: dict[str, float]      # every non-free parameter's value

    def theta(self, z: np.ndarray) -> np.ndarray:
        return np.asarray(z) * self.scale

    def columns(self, Z: np.ndarray) -> dict[str, np.ndarray]:
        """Parameter arrays for K normalised points (P, K)."""
        K = Z.shape[1]
        th = {k: np.full(K, v) for k, v in self.held.items()}
        for j, name in enumerate(self.free):
            th[name] = Z[j] * self.scale[j]
        if "kf" in th and "kf" in self.free:
            r = th["kf"] / self.start_values["kf"]
            th["kf_front"] = self.start_values["kf_front"] * r
            th["kf_back"] = self.start_values["kf_back"] * r
        return th

    def values(self, z: np.ndarray) -> dict[str, float]:
        v = dict(self.held)
        for j, name in enumerate(self.free):
            v[name] = float(z[j] * self.scale[j])
        return v


def make_problem(spec: ModelSpec, start: RigParams, free: list[str], current: dict[str, float]) -> Problem:
    spec.prepare(start)
    sv = spec.values(start)
    scale = np.array([max(abs(sv[n]), spec.param(n).floor) for n in free])
    lo, hi = [], []
    for j, n in enumerate(free):
        a, b = spec.bounds(n, current, free)
        lo.append(a / scale[j])
        hi.append(b / scale[j])
    held = {k: v for k, v in current.items() if k not in free}
    return Problem(spec, start, sv, list(free), scale, np.array(lo), np.array(hi), held)


def residuals(prob: Problem, batch: Batch, Z: np.ndarray, DX: np.ndarray | None = None) -> np.ndarray:
    """(m, K) predicted minus measured angles at every residual row of every segment, for K points.

    Rows are ordered (axis, residual row, segment): row ``i`` belongs to segment ``i % nseg``."""
    pred = prob.spec.simulate(batch, prob.columns(Z), DX)
    r = pred - batch.meas[..., None]
    r = r.reshape(-1, Z.shape[1])
    bad = ~np.isfinite(r)
    if bad.any():
        r[bad] = BIG
    np.clip(r, -BIG, BIG, out=r)
    return r


REL_STEP = 1e-6      # forward-difference step, normalised parameter units
STATE_STEP = 1e-3    # and in STATE_SCALE units (1 urad, 10 urad/s)


def jacobians(prob: Problem, batch: Batch, z: np.ndarray, dx: np.ndarray | None = None,
              states: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Forward differences, every column integrated at once.

    Returns the residuals at ``z`` (m,), their (m, P) Jacobian in normalised parameter units and,
    with ``states``, the (m, 6) derivatives of every row with respect to its own segment's six
    initial states (the segments are independent, so one perturbation of a state in every segment
    at once gives them all)."""
    P = len(z)
    nc = 1 + P + (6 if states else 0)
    Z = np.repeat(z[:, None], nc, axis=1)
    for j in range(P):
        Z[j, 1 + j] += REL_STEP
    DX = None
    if states or dx is not None:
        DX = np.zeros((6, batch.nseg, nc)) if dx is None else np.repeat(dx[:, :, None], nc, axis=2)
    if states:
        for i in range(6):
            DX[i, :, 1 + P + i] += STATE_STEP
    R = residuals(prob, batch, Z, DX)
    r = R[:, 0]
    Jp = (R[:, 1:1 + P] - r[:, None]) / REL_STEP
    D = (R[:, 1 + P:] - r[:, None]) / STATE_STEP if states else None
    return r, Jp, D


def _by_segment(M: np.ndarray, batch: Batch) -> np.ndarray:
    """(m, c) rows ordered (axis, row, segment) -> (nseg, 3 * nrec, c)."""
    c = M.shape[1]
    return M.reshape(3, len(batch.rec), batch.nseg, c).transpose(2, 0, 1, 3).reshape(batch.nseg, -1, c)


def _state_steps(D: np.ndarray, r: np.ndarray, batch: Batch) -> np.ndarray:
    """Gauss-Newton steps (6, nseg) of every segment's initial state: minimise |r + D step| per segment."""
    A = _by_segment(D, batch)
    g = _by_segment(r[:, None], batch)[..., 0]
    AtA = np.einsum("kri,krj->kij", A, A)
    AtA += np.eye(6)[None] * (1e-10 * np.trace(AtA, axis1=1, axis2=2)[:, None, None] + 1e-300)
    return -np.linalg.solve(AtA, np.einsum("kri,kr->ki", A, g)[..., None])[..., 0].T


def project_states(Jp: np.ndarray, D: np.ndarray, batch: Batch) -> np.ndarray:
    """The parameters' Jacobian with each segment's initial states eliminated (what the states cannot absorb).

    (J~^T J~ is the Schur complement of the states' block of the full J^T J, so its inverse is the
    parameters' block of the full inverse: the uncertainty with the states estimated too; and J~ is
    the Jacobian of the variable-projection residual, Kaufman's form.)"""
    A = _by_segment(D, batch)
    B = _by_segment(Jp, batch)
    AtA = np.einsum("kri,krj->kij", A, A)
    AtA += np.eye(6)[None] * (1e-12 * np.trace(AtA, axis1=1, axis2=2)[:, None, None] + 1e-300)
    AtB = np.einsum("kri,krp->kip", A, B)
    coef = np.linalg.solve(AtA, AtB)
    Pj = B - np.einsum("kri,kip->krp", A, coef)
    P = Jp.shape[1]
    return Pj.reshape(batch.nseg, 3, len(batch.rec), P).transpose(1, 2, 0, 3).reshape(-1, P)


def fit_states(spec: ModelSpec, batch: Batch, th: dict[str, np.ndarray], iters: int = 3) -> np.ndarray:
    """Every segment's initial-state correction (6, nseg, K) that best fits it, for each of K parameter
    sets held fixed: batched Gauss-Newton, six unknowns a segment (state estimation, not a fit)."""
    K = len(next(iter(th.values())))
    nseg = batch.nseg
    dx = np.zeros((6, nseg, K))
    big = {k: np.repeat(np.asarray(v, float), 7) for k, v in th.items()}
    for _ in range(iters):
        DX = np.repeat(dx, 7, axis=2)
        for i in range(6):
            DX[i, :, 1 + i::7] += STATE_STEP
        pred = spec.simulate(batch, big, DX)
        R = (pred - batch.meas[..., None])
        R = np.where(np.isfinite(R), R, BIG).reshape(3, len(batch.rec), nseg, K, 7)
        r = R[..., 0]
        Dm = (R[..., 1:] - r[..., None]) / STATE_STEP                 # (3, nrec, nseg, K, 6)
        A = np.einsum("arski,arskj->skij", Dm, Dm)
        A += np.eye(6) * (1e-10 * np.trace(A, axis1=2, axis2=3)[..., None, None] + 1e-300)
        g = np.einsum("arski,arsk->ski", Dm, r)
        step = np.linalg.solve(A, g[..., None])[..., 0]               # (nseg, K, 6)
        dx -= step.transpose(2, 0, 1)
    return dx


@dataclass
class FitResult:
    z: np.ndarray
    dx: np.ndarray | None
    cost: float
    nfev: int
    njev: int
    status: str
    J: np.ndarray          # parameters' Jacobian at the optimum (the states eliminated when they were free)
    r: np.ndarray


class _Projected:
    """The residual with every segment's initial state re-estimated for the parameters asked about
    (variable projection): ``least_squares`` sees the parameters only, and a small dense problem."""

    def __init__(self, prob: Problem, batch: Batch, dx0: np.ndarray | None) -> None:
        self.prob, self.batch = prob, batch
        self.dx = np.zeros((6, batch.nseg)) if dx0 is None else np.array(dx0, float)
        self.first = True
        self.at: dict[bytes, np.ndarray] = {}   # z -> the states found for it
        self.jac_cache: dict = {}
        self.nfev = self.njev = 0

    def states_for(self, z: np.ndarray) -> np.ndarray:
        dx = self.dx
        for _ in range(2 if self.first else 1):   # warm-started: one Gauss-Newton step is enough
            r, _, D = self._state_jac(z, dx)
            dx = dx + _state_steps(D, r, self.batch)
        self.first = False
        return dx

    def _state_jac(self, z, dx):
        nc = 7
        Z = np.repeat(z[:, None], nc, axis=1)
        DX = np.repeat(dx[:, :, None], nc, axis=2)
        for i in range(6):
            DX[i, :, 1 + i] += STATE_STEP
        R = residuals(self.prob, self.batch, Z, DX)
        r = R[:, 0]
        return r, None, (R[:, 1:] - r[:, None]) / STATE_STEP

    def fun(self, z: np.ndarray) -> np.ndarray:
        self.nfev += 1
        dx = self.states_for(z)
        r = residuals(self.prob, self.batch, z[:, None], dx[:, :, None])[:, 0]
        self.at = {z.tobytes(): dx}
        self.dx = dx            # warm start for the next point asked about
        return r

    def parts(self, z: np.ndarray):
        key = z.tobytes()
        if key not in self.jac_cache:
            dx = self.at.get(key)
            if dx is None:
                dx = self.states_for(z)
            r, Jp, D = jacobians(self.prob, self.batch, z, dx, states=True)
            self.jac_cache = {key: (dx, r, Jp, D, project_states(Jp, D, self.batch))}
        return self.jac_cache[key]

    def jac(self, z: np.ndarray) -> np.ndarray:
        self.njev += 1
        return self.parts(z)[4]


def _inside(prob: Problem, z0: np.ndarray) -> np.ndarray:
    """``z0`` within the bounds, strictly (least_squares wants that)."""
    z0 = np.clip(z0, prob.lower, prob.upper)
    span = np.where(np.isfinite(prob.upper - prob.lower), prob.upper - prob.lower, 1.0)
    z0 = np.where(z0 <= prob.lower, prob.lower + 1e-9 * span, z0)
    return np.where(z0 >= prob.upper, prob.upper - 1e-9 * span, z0)


def fit(prob: Problem, batch: Batch, z0: np.ndarray, states: bool = False, dx0: np.ndarray | None = None,
        max_nfev: int = 40, tol: float = 1e-8) -> FitResult:
    """``least_squares`` on the segments' residuals.  With ``states`` every segment's initial state is
    estimated too (multiple shooting proper: the measured state is only its first guess), by variable
    projection: for every parameter vector tried, each segment's six initial states are re-fitted
    (Gauss-Newton, warm-started) and the Jacobian is the projected one."""
    from scipy.optimize import least_squares

    z0 = _inside(prob, z0)
    if states:
        pr = _Projected(prob, batch, dx0)
        res = least_squares(pr.fun, z0, jac=pr.jac, bounds=(prob.lower, prob.upper), method="trf",
                            x_scale="jac", ftol=tol, xtol=tol, gtol=tol, max_nfev=max_nfev)
        dx, r, Jp, D, J = pr.parts(res.x)
        return FitResult(res.x, dx, float(0.5 * r @ r), pr.nfev, pr.njev, str(res.message), J, r)
    cache: dict = {}

    def fun(z):
        return residuals(prob, batch, z[:, None])[:, 0]

    def jac(z):
        key = z.tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = jacobians(prob, batch, z)[1]
        return cache[key]

    res = least_squares(fun, z0, jac=jac, bounds=(prob.lower, prob.upper), method="trf", x_scale="jac",
                        ftol=tol, xtol=tol, gtol=tol, max_nfev=max_nfev)
    return FitResult(res.x, None, float(res.cost), int(res.nfev), int(res.njev or 0), str(res.message),
                     jac(res.x), res.fun)


def _pinv_diag(J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """diag((J^T J)^-1) and the (pseudo-)inverse itself, robust to exact singularity."""
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    tiny = s < max(s.max(), 1e-300) * 1e-13
    inv = np.where(tiny, np.inf, 1.0 / np.maximum(s, 1e-300) ** 2)
    with np.errstate(invalid="ignore"):
        G = (Vt.T * np.where(tiny, 0.0, inv)) @ Vt
        d = (Vt.T ** 2) @ inv
    return d, G


def identifiability(prob: Problem, J: np.ndarray, current: dict[str, float], noise: float = 0.0,
                    tau: float = 1.0) -> np.ndarray:
    """Per free parameter: its 1-sigma uncertainty relative to its value (or its floor, if larger) were the
    replay's error the larger of ``noise`` and the encoders' quantisation (``QUANT_RMS``, white), with the
    other free parameters and the segments' initial states estimated too (``J``: states eliminated)."""
    d, _ = _pinv_diag(J)
    noise_eff, tau_eff = (noise, tau) if noise > QUANT_RMS else (QUANT_RMS, 1.0)
    ref = np.array([max(abs(current[n]), prob.spec.param(n).floor) for n in prob.free])
    with np.errstate(invalid="ignore"):
        sig = np.sqrt(np.where(np.isfinite(d), d, np.inf)) * prob.scale * noise_eff * math.sqrt(tau_eff)
    return sig / ref


def trade_offs(prob: Problem, J: np.ndarray, j: int) -> list[str]:
    """The free parameters whose changes best mimic parameter ``j``'s effect on the replay (a least-squares
    fit of its Jacobian column by the others'), largest share first; empty if they explain little of it
    (then it simply barely moves the replay)."""
    others = [k for k in range(J.shape[1]) if k != j]
    col = J[:, j]
    nj = float(np.linalg.norm(col))
    if not others or nj == 0.0:
        return []
    A = J[:, others]
    x, *_ = np.linalg.lstsq(A, col, rcond=None)
    explained = 1.0 - float(np.linalg.norm(col - A @ x)) ** 2 / nj ** 2
    if explained < 0.5:
        return []
    share = np.abs(x) * np.linalg.norm(A, axis=0)
    order = np.argsort(-share)
    return [prob.free[others[k]] for k in order if share[k] >= 0.25 * share[order[0]]]


def unidentifiable(prob: Problem, J: np.ndarray, current: dict[str, float], noise: float = 0.0,
                   tau: float = 1.0) -> dict[str, dict]:
    """The free parameters this Jacobian cannot pin down, by name, in the order they were found.

    The least certain parameter (``identifiability``) beyond ``REL_LIMIT`` is taken out, and the
    rest judged again without it: a trade-off between several (a near-singular direction shared
    by a group) takes out only as many as it must.  A model's anchor (``j_p`` of ``full``: the
    scale every thrust, gravity, inertia and friction term shares) goes first when it is among
    them, so a freed scale is held where the rig's weighed masses put it, not on whichever member
    of the group happens to be the least certain.  Each comes with what it trades off against."""
    free = list(prob.free)
    keep = list(range(len(free)))
    found: dict[str, dict] = {}
    while keep:
        sub = Problem(prob.spec, prob.start, prob.start_values, [free[k] for k in keep], prob.scale[keep],
                      prob.lower[keep], prob.upper[keep], prob.held)
        Js = J[:, keep]
        rel = identifiability(sub, Js, current, noise, tau)
        rel = np.where(np.isfinite(rel), rel, np.inf)
        j = int(np.argmax(rel))
        if rel[j] <= REL_LIMIT:
            break
        anchors = [k for k, n in enumerate(sub.free) if n in prob.spec.anchors and rel[k] > REL_LIMIT]
        if anchors:
            j = anchors[0]
        found[sub.free[j]] = {"relative_sigma": float(rel[j]) if np.isfinite(rel[j]) else None,
                              "trades_off_with": trade_offs(sub, Js, j)}
        del keep[j]
    return found


def integrated_autocorrelation(r: np.ndarray, batch: Batch) -> float:
    """Integrated autocorrelation time (in residual rows) of the residuals within segments, pooled."""
    R = r.reshape(3, len(batch.rec), batch.nseg)
    R = R - R.mean(axis=1, keepdims=True)
    var = float((R * R).mean())
    if not var > 0:
        return 1.0
    n = R.shape[1]
    tau = 1.0
    for lag in range(1, n - 1):
        rho = float((R[:, lag:] * R[:, :-lag]).mean()) / var
        if rho < 0.05:
            break
        tau += 2.0 * rho
    return tau


# --- figures of merit ---------------------------------------------------------------------------

def segment_rmse(pred: np.ndarray, batch: Batch) -> list[dict[str, float]]:
    """Per column k of ``pred`` (3, nrec, nseg, K): RMSE per axis (rad) over every segment's rows."""
    err = pred - batch.meas[..., None]
    out = []
    for k in range(pred.shape[-1]):
        e = err[..., k]
        out.append({ax: float(np.sqrt(np.mean(np.where(np.isfinite(e[i]), e[i], BIG) ** 2)))
                    for i, ax in enumerate(AXES)})
    return out


def open_loop_rmse(run: Run, p: RigParams, v_limit: float) -> dict[str, float] | str:
    """RMSE per axis of the whole run replayed open loop from its first row (as ``heli-rig replay``)."""
    from heli_plant.models import PlantError, make_plant
    from .replay import replay_arrays

    off = np.radians([p.elevation_offset_deg, p.pitch_offset_deg, 0.0])
    true0 = run.meas[0] - off
    init = (min(max(float(true0[0]), p.elevation_min), p.elevation_max) if p.model != "brentari" else float(true0[0]),
            min(max(float(true0[1]), -p.pitch_limit), p.pitch_limit) if p.model != "brentari" else float(true0[1]),
            float(true0[2]))
    try:
        pred = replay_arrays(make_plant(p), run.t, run.vf, run.vb, init, v_limit) + off
    except PlantError as exc:
        return f"diverged: {exc}"
    err = pred - run.meas
    return {ax: float(np.sqrt(np.mean(err[:, i] ** 2))) for i, ax in enumerate(AXES)}


# --- the whole identification ---------------------------------------------------------------------

@dataclass
class Outcome:
    spec: ModelSpec
    start: RigParams
    rig: RigParams
    start_values: dict[str, float]
    values: dict[str, float]
    free: list[str]                       # fitted in the end
    unidentifiable: dict[str, dict]       # name -> {"rms_rad": .., "trades_off_with": [...]}
    held: dict[str, str]                  # name -> why
    sigma: dict[str, float]
    sensitivity: dict[str, float]
    segments: int
    segment_s: float
    fit_rmse: list[dict]                  # per input run: {"before":..., "after":...}
    validate_rmse: list[dict]
    open_loop: list[dict]
    seconds: float
    passes: list[dict]
    cost: float
    autocorr_rows: float
    inputs: list[Run]
    validate: list[Run]
    warnings: list[str]
    batches: dict = field(default_factory=dict)


def identify(inputs: list[Run], start: RigParams, v_limit: float, free: list[str] | None = None,
             validate: Sequence[Run] = (), segment_s: float = 2.0, open_loop: bool = True,
             log: Callable[[str], None] | None = None) -> Outcome:
    """Fit ``start.model``'s parameters to ``inputs``; see the module docstring."""
    t_begin = time.perf_counter()
    say = log or (lambda s: None)
    spec = spec_for(start.model)
    spec.prepare(start)
    free = list(spec.default_free if free is None else free)
    if start.model == "full" and "rotor_tau" in free and start.rotor_tau <= 0.0:
        raise IdentifyError("--free rotor_tau: the start rig has no rotor lag (rotor_tau = 0): give the start "
                            "file a rotor_tau > 0 to fit it")
    sv = spec.values(start)
    cur = dict(sv)
    offs = (sv["elevation_offset_deg"], sv["pitch_offset_deg"])
    held_why = {n: spec.anchors.get(n, "not in --free") for n in spec.names() if n not in free}
    if start.model == "full":     # kf and the per-rotor gains are one thing said two ways
        for n in (("kf_front", "kf_back") if "kf" in free else ("kf",)):
            held_why.pop(n, None)
    unident: dict[str, dict] = {}
    passes: list[dict] = []
    fitted = list(free)

    def record(seg, batch, fitted, r0, result, t0, **extra):
        passes.append({"segment_s": seg, "segments": batch.nseg, "free": list(fitted),
                       "cost_start": None if r0 is None else float(0.5 * r0 @ r0), "cost": result.cost,
                       "nfev": result.nfev, "njev": result.njev, "seconds": round(time.perf_counter() - t0, 3),
                       "message": result.status, **extra})
        say(f"pass {len(passes)}: {batch.nseg} segments of {seg:g} s, {len(fitted)} parameters"
            f"{' and the segments initial states' if extra.get('states') else ''}, {result.nfev} evaluations, "
            f"{passes[-1]['seconds']:.1f} s")

    # pass 1: short segments from the measured states bring a start 25 % off near the optimum
    # without any segment wandering off; not judged, not reported as the result
    # (the strong effects only: the measured initial states are noisy, and on quantised angles
    # they would drag the small ones, friction and offsets, into a wrong valley)
    primary = [n for n in fitted if spec.param(n).primary]
    if FIRST_SEGMENT_S < segment_s - 1e-9 and primary:
        batch = make_batch(inputs, start, v_limit, FIRST_SEGMENT_S, offs)
        prob = make_problem(spec, start, primary, cur)
        z = np.array([cur[n] for n in primary]) / prob.scale
        _check_start(prob, batch, z)
        t0 = time.perf_counter()
        r0 = residuals(prob, batch, z[:, None])[:, 0]
        result = fit(prob, batch, z, states=False, max_nfev=12, tol=1e-4)
        cur = spec.resolve({**cur, **prob.values(result.z)}, primary, sv)
        record(FIRST_SEGMENT_S, batch, primary, r0, result, t0, states=False)

    # pass 2: full segments, every segment's initial state a variable too; identifiability judged at
    # its start and at its optimum, the least identifiable parameter held at a time
    batch = make_batch(inputs, start, v_limit, segment_s, offs)
    prob = make_problem(spec, start, fitted, cur)
    z = np.array([cur[n] for n in fitted]) / prob.scale
    if not passes:
        _check_start(prob, batch, z)
    dx = fit_states(spec, batch, prob.columns(z[:, None]), iters=2)[:, :, 0]

    def hold_unidentifiable(prob, J, z, stage, noise=0.0, tau=1.0):
        nonlocal fitted, cur
        found = unidentifiable(prob, J, cur, noise, tau)
        if not found:
            return prob, z, False
        for name, info in found.items():
            unident[name] = {**info, "found_at": stage}
            cur[name] = sv[name]                      # back to the start file's value
        fitted = [n for n in prob.free if n not in found]
        if not fitted:
            raise IdentifyError("nothing is identifiable from these runs: " + "; ".join(
                _unident_text(n, u) for n, u in found.items()) + " (fly the identification scenario)")
        cur = spec.resolve(cur, fitted, sv)
        prob = make_problem(spec, start, fitted, cur)
        return prob, np.array([cur[n] for n in fitted]) / prob.scale, True

    r0, Jp, D = jacobians(prob, batch, z, dx, states=True)
    prob, z, _ = hold_unidentifiable(prob, project_states(Jp, D, batch), z, "start")
    t0 = time.perf_counter()
    result = fit(prob, batch, z, states=True, dx0=dx)
    cur = spec.resolve({**cur, **prob.values(result.z)}, fitted, sv)
    record(segment_s, batch, fitted, r0, result, t0, states=True)
    rms = float(np.sqrt(np.mean(result.r ** 2)))
    prob, z, changed = hold_unidentifiable(prob, result.J, result.z, "optimum", rms,
                                           integrated_autocorrelation(result.r, batch))
    if changed:
        t0 = time.perf_counter()
        result = fit(prob, batch, z, states=True, dx0=result.dx)
        cur = spec.resolve({**cur, **prob.values(result.z)}, fitted, sv)
        record(segment_s, batch, fitted, None, result, t0, states=True, refit_without=sorted(unident))
    for n in unident:
        held_why[n] = "not identifiable from these runs"

    # uncertainty at the optimum
    J = result.J
    r = result.r
    m, P = J.shape
    dof = max(1, m - P - 6 * batch.nseg)
    tau_int = integrated_autocorrelation(r, batch)
    s2 = float(r @ r) / dof
    d, _ = _pinv_diag(J)
    sig = np.sqrt(np.where(np.isfinite(d), d, np.inf) * s2 * tau_int) * prob.scale
    sigma = {n: float(sig[j]) for j, n in enumerate(prob.free)}
    sens = identifiability(prob, J, cur, math.sqrt(float(np.mean(r ** 2))), tau_int)
    sensitivity = {n: float(sens[j]) for j, n in enumerate(prob.free)}
    for j, n in enumerate(prob.free):     # 1e-27 N m is a Coulomb friction of 0 that least_squares kept inside
        lo = prob.lower[j] * prob.scale[j]
        if math.isfinite(lo) and abs(cur[n] - lo) < 1e-9 * prob.scale[j]:
            cur[n] = lo
    cur = spec.resolve(cur, prob.free, sv)
    rig = spec.rig(start, cur)

    # figures of merit: segment replays with the start and the identified parameters, each segment's
    # initial state estimated for each (the parameters held), on the fitted and the held-out runs
    def both(runs: Sequence[Run]) -> tuple[list[dict], list]:
        out, kept = [], []
        for run in runs:
            try:
                b = make_batch([run], start, v_limit, segment_s, offs)
            except IdentifyError as exc:
                out.append({"path": run.path, "error": str(exc)})
                kept.append(None)
                continue
            th = {k: np.array([sv[k], cur[k]]) for k in cur}
            dxx = fit_states(spec, b, th)
            pred = spec.simulate(b, th, dxx)
            before, after = segment_rmse(pred, b)
            out.append({"path": run.path, "segments": b.nseg, "before": before, "after": after})
            kept.append((b, pred))
        return out, kept

    fit_rmse, fit_pred = both(inputs)
    val_rmse, val_pred = both(validate)
    warnings = []
    for j, n in enumerate(prob.free):
        for side, bound in (("lower", prob.lower[j]), ("upper", prob.upper[j])):
            b = bound * prob.scale[j]
            if math.isfinite(b) and b != 0.0 and abs(cur[n] - b) <= 1e-6 * prob.scale[j]:
                warnings.append(f"{n} ended on its {side} bound ({b:.6g} {spec.param(n).unit}): the fit wanted "
                                "it further; the model or the free set is missing something")
    worst = max(((f["after"][ax], f["path"], ax) for f in fit_rmse if "after" in f for ax in AXES),
                default=(0.0, "", ""))
    if worst[0] > POOR_RMS:
        warnings.append(f"the identified model does not follow {worst[1]}: {worst[2]} replays to "
                        f"{math.degrees(worst[0]):.3g} deg RMS, the encoders resolve {math.degrees(COUNT_RAD):.3g} "
                        "deg (a structure the model lacks, a parameter held wrong, or a disturbance)")
    ol = []
    if open_loop:
        for run in list(inputs) + list(validate):
            ol.append({"path": run.path, "before": open_loop_rmse(run, start, v_limit),
                       "after": open_loop_rmse(run, rig, v_limit)})
    return Outcome(spec, start, rig, sv, cur, list(prob.free), unident, held_why, sigma, sensitivity,
                   batch.nseg, segment_s, fit_rmse, val_rmse, ol, time.perf_counter() - t_begin, passes,
                   result.cost, tau_int, list(inputs), list(validate), warnings,
                   {"fit": fit_pred, "validate": val_pred, "J": J, "r": r, "batch": batch, "scale": prob.scale})


def _check_start(prob: Problem, batch: Batch, z: np.ndarray) -> None:
    """A start that no segment can be replayed from is bad input, not a fit."""
    pred = prob.spec.simulate(batch, prob.columns(z[:, None]))
    bad = ~np.isfinite(pred).all(axis=(0, 1, 3))
    if bad.any():
        k = int(np.argmax(bad))
        run = batch.runs[int(batch.seg_run[k])]
        t0 = float(run.t[int(batch.seg_start[k])])
        raise IdentifyError(f"{run.path}: the {prob.spec.name} model diverges on this run with the start "
                            f"parameters ({int(bad.sum())} of {batch.nseg} segments, the first at t = {t0:.3f} s): "
                            "start from a rig file that flies")


# --- writing --------------------------------------------------------------------------------------

def _fmt(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        s = f"{v:.7g}"
        if "e" not in s and "." not in s and "inf" not in s and "nan" not in s:
            s += ".0"
        return s
    if isinstance(v, str):
        return json.dumps(v)
    raise TypeError(v)


def rig_toml(p: RigParams, header: Sequence[str] = (), firmware: dict | None = None) -> str:
    """A rig file (``[rig]``, ``[rig.brentari]`` for that model, ``[firmware]``) that ``load_rig_file`` reads back."""
    lines = [("# " + h).rstrip() for h in header]
    lines.append("[rig]")
    for f in fields(RigParams):
        if f.name == "brentari":
            continue
        lines.append(f"{f.name} = {_fmt(getattr(p, f.name))}")
    if p.model == "brentari":
        lines.append("")
        lines.append("[rig.brentari]")
        for f in fields(BrentariParams):
            lines.append(f"{f.name} = {_fmt(float(getattr(p.brentari, f.name)))}")
    if firmware:
        lines.append("")
        lines.append("[firmware]")
        for k, v in firmware.items():
            lines.append(f"{k} = {_fmt(v)}")
    return "\n".join(lines) + "\n"


def _deg(x: float) -> str:
    return f"{math.degrees(x):.4g}"


def header_lines(o: Outcome, start_path: str | None, when: str) -> list[str]:
    h = [f"Identified by `heli-rig identify` on {when}: model {o.spec.name}, started from "
         f"{start_path or 'the default rig (Quanser setup file)'}.",
         "inputs:"]
    for r in o.inputs:
        h.append(f"  {r.path} ({r.duration:.2f} s, {len(r.t)} rows, sha256 {r.sha256[:16]})")
    h.append(f"method: least squares on the replayed angles, {o.segments} segments of {o.segment_s:g} s "
             "re-initialised from the measured state")
    h.append(f"fitted: {', '.join(o.free)}")
    for n, why in o.held.items():
        if why == "not in --free" or n not in o.start_values:
            continue
        h.append(f"held at the start value: {n} = {o.values[n]:.6g} ({why})")
    if o.unidentifiable:
        h.append("NOT IDENTIFIABLE from these runs (held at the start file's values): "
                 + "; ".join(_unident_text(n, u) for n, u in o.unidentifiable.items()))
    for w in o.warnings:
        h.append(f"WARNING: {w}")
    h.append("estimate +- 1 sigma (start value):")
    for n in o.free:
        p = o.spec.param(n)
        h.append(f"  {n:<22} {o.values[n]:>12.6g} +- {o.sigma[n]:<10.3g} {p.unit:<7} ({o.start_values[n]:.6g})")
    h.append("segment replay RMSE (deg) per axis, start -> identified:")
    for f in o.fit_rmse:
        if "error" in f:
            continue
        h.append(f"  fit      {f['path']}: " + ", ".join(
            f"{ax} {_deg(f['before'][ax])} -> {_deg(f['after'][ax])}" for ax in AXES))
    for f in o.validate_rmse:
        if "error" in f:
            h.append(f"  validate {f['path']}: {f['error']}")
            continue
        h.append(f"  validate {f['path']}: " + ", ".join(
            f"{ax} {_deg(f['before'][ax])} -> {_deg(f['after'][ax])}" for ax in AXES))
    h.append("")
    return h


def _unident_text(name: str, u: dict) -> str:
    if u["trades_off_with"]:
        return f"{name} (trades off with {', '.join(u['trades_off_with'])})"
    return f"{name} (barely moves the replay)"


def report_dict(o: Outcome, start_path: str | None, out_path: str) -> dict:
    return {
        "model": o.spec.name, "start": start_path, "out": out_path,
        "inputs": [{"path": r.path, "rows": len(r.t), "duration_s": r.duration, "sha256": r.sha256}
                   for r in o.inputs],
        "validate": [{"path": r.path, "rows": len(r.t), "duration_s": r.duration, "sha256": r.sha256}
                     for r in o.validate],
        "segments": o.segments, "segment_s": o.segment_s, "seconds": round(o.seconds, 3), "passes": o.passes,
        "parameters": {n: {"start": o.start_values[n], "estimate": o.values[n], "sigma": o.sigma.get(n),
                           "unit": o.spec.param(n).unit, "fitted": n in o.free,
                           "held": o.held.get(n), "relative_sigma_at_resolution": o.sensitivity.get(n),
                           "doc": o.spec.param(n).doc}
                       for n in o.spec.names()},
        "unidentifiable": o.unidentifiable, "warnings": o.warnings,
        "identifiability": {"relative_sigma_limit": REL_LIMIT, "quantisation_rms_rad": QUANT_RMS},
        "residual_autocorrelation_rows": o.autocorr_rows,
        "rmse_rad": {"fit": o.fit_rmse, "validate": o.validate_rmse, "open_loop": o.open_loop},
    }


def plot_report(o: Outcome, out_dir: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    for kind, runs, preds in (("fit", o.inputs, o.batches["fit"]), ("validate", o.validate, o.batches["validate"])):
        for i, (run, bp) in enumerate(zip(runs, preds)):
            if bp is None:
                continue
            b, pred = bp
            fig, axs = plt.subplots(4, 1, figsize=(11, 9), sharex=True)
            for a, ax in enumerate(AXES):
                axx = axs[a]
                axx.plot(run.t, np.degrees(run.meas[:, a]), color="black", lw=0.8, label="measured")
                for k, (lab, col, ls) in enumerate((("start", "tab:orange", "--"), ("identified", "tab:blue", "-"))):
                    tt = np.vstack((b.tmeas, np.full((1, b.nseg), np.nan))).T.ravel()
                    yy = np.vstack((np.degrees(pred[a, :, :, k]), np.full((1, b.nseg), np.nan))).T.ravel()
                    axx.plot(tt, yy, color=col, ls=ls, lw=1.0, label=f"{lab} ({o.segment_s:g} s segments)")
                axx.set_ylabel(f"{ax} (deg)")
                axx.grid(alpha=0.3)
            axs[0].legend(loc="upper right", fontsize=8)
            axs[3].plot(run.t, run.vf, lw=0.6, color="tab:red", label="v_front")
            axs[3].plot(run.t, run.vb, lw=0.6, color="tab:green", label="v_back")
            axs[3].set_ylabel("voltage (V)")
            axs[3].set_xlabel("t (s)")
            axs[3].legend(loc="upper right", fontsize=8)
            axs[3].grid(alpha=0.3)
            fig.suptitle(f"{kind}: {run.path} — model {o.spec.name}, predicted vs measured", fontsize=10)
            fig.tight_layout()
            p = out_dir / f"{kind}-{i + 1}.png"
            fig.savefig(p, dpi=90)
            plt.close(fig)
            files.append(p)
    return files


def print_summary(o: Outcome, out) -> None:
    dur = sum(r.duration for r in o.inputs)
    print(f"heli-rig identify: model {o.spec.name}, {len(o.inputs)} run(s), {dur:.1f} s; {o.segments} segments "
          f"of {o.segment_s:g} s; {o.seconds:.1f} s", file=out)
    print(f"  {'parameter':<22} {'start':>11} {'identified':>11} {'+- 1 sigma':>11}  {'unit':<7} change", file=out)
    for n in o.spec.names():
        if n not in o.free and n not in o.unidentifiable:
            continue
        s, v = o.start_values[n], o.values[n]
        ch = f"{100 * (v - s) / s:+.1f} %" if s != 0 else ""
        sg = f"{o.sigma[n]:.3g}" if n in o.sigma else "held"
        print(f"  {n:<22} {s:>11.5g} {v:>11.5g} {sg:>11}  {o.spec.param(n).unit:<7} {ch}", file=out)
    for n, why in o.held.items():
        if n in o.spec.anchors and n not in o.unidentifiable:
            print(f"  held: {n} = {o.values[n]:.5g} ({why})", file=out)
    print("  segment replay RMSE (deg), start -> identified:", file=out)
    for kind, rows in (("fit", o.fit_rmse), ("validate", o.validate_rmse)):
        for f in rows:
            if "error" in f:
                print(f"    {kind:<8} {f['path']}: {f['error']}", file=out)
                continue
            print(f"    {kind:<8} {f['path']}: " + ", ".join(
                f"{ax} {_deg(f['before'][ax])} -> {_deg(f['after'][ax])}" for ax in AXES), file=out)
    for f in o.open_loop:
        parts = []
        for k in ("before", "after"):
            v = f[k]
            parts.append(v if isinstance(v, str) else "/".join(_deg(v[ax]) for ax in AXES))
        print(f"    open loop from the log's start (elevation/pitch/travel, deg; diverges on any unstable flight): "
              f"{f['path']}: {parts[0]} -> {parts[1]}", file=out)


def _check_out(path: str) -> None:
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise IdentifyError(f"--out {path}: is a directory, not a rig file")
    if not parent.is_dir():
        raise IdentifyError(f"--out {path}: directory {parent} does not exist")
    if (p.exists() and not os.access(p, os.W_OK)) or (not p.exists() and not os.access(parent, os.W_OK)):
        raise IdentifyError(f"--out {path}: cannot write there (permission denied)")


def _positive_seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (math.isfinite(v) and 0.05 <= v <= 60.0):
        raise argparse.ArgumentTypeError(f"{text!r}: must be from 0.05 to 60 s")
    return v


def add_arguments(r: argparse.ArgumentParser) -> None:
    r.add_argument("--input", action="append", required=True, metavar="RUN.csv",
                   help="a recorded run (telemetry.csv); give several to fit them together")
    r.add_argument("--model", choices=MODELS, help="model to fit (default: the start file's; full or brentari)")
    r.add_argument("--config", dest="identify_config", metavar="START.toml",
                   help="rig file to start from (default: the Quanser rig); held values come from it")
    r.add_argument("--free", metavar="PARAM,...", help="parameters to fit (default: the model's physical ones); "
                   "+name,-name change the default set")
    r.add_argument("--validate", action="append", default=[], metavar="HELD_OUT.csv",
                   help="a run the fit never sees, replayed before and after")
    r.add_argument("--out", required=True, metavar="RIG.toml", help="where to write the identified rig file")
    r.add_argument("--report", metavar="DIR", help="write report.json and predicted-vs-measured PNGs here")
    r.add_argument("--segment", type=_positive_seconds, default=2.0, metavar="S",
                   help="segment length in s (default 2)")


def run_cli(args: argparse.Namespace, prog: str = "heli-rig identify") -> int:
    """The ``identify`` subcommand: 0 written, 2 bad input (one line on stderr)."""
    try:
        return _run(args, prog)
    except IdentifyError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    except RigConfigError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2


def _run(args, prog) -> int:
    start_path = args.identify_config
    _check_out(args.out)
    try:
        setup = load_rig_config(start_path)
    except OSError as exc:
        raise IdentifyError(f"{start_path}: cannot read: {exc.strerror or exc}") from None
    start = setup.params
    if args.model:
        start = start.with_(model=args.model)
    spec = spec_for(start.model)
    free = parse_free(spec, args.free)
    if args.report:
        rp = Path(args.report)
        if rp.exists() and not rp.is_dir():
            raise IdentifyError(f"--report {args.report}: exists and is not a directory")
        try:
            rp.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise IdentifyError(f"--report {args.report}: cannot create: {exc.strerror or exc}") from None
    inputs = [read_run(p) for p in args.input]
    validate = [read_run(p) for p in args.validate]
    o = identify(inputs, start, setup.firmware.v_limit, free, validate, args.segment,
                 log=lambda s: print(f"{prog}: {s}", file=sys.stderr))
    when = _dt.datetime.now().isoformat(timespec="seconds")
    doc = read_toml(start_path, RigConfigError, "rig file") if start_path else {}
    firmware = doc.get("firmware")
    rig = o.rig.with_(name=Path(args.out).stem)
    text = rig_toml(rig, header_lines(o, start_path, when), firmware)
    try:
        Path(args.out).write_text(text)
    except OSError as exc:
        raise IdentifyError(f"--out {args.out}: cannot write: {exc.strerror or exc}") from None
    print_summary(o, sys.stdout)
    if o.unidentifiable:
        names = "; ".join(_unident_text(n, u) for n, u in o.unidentifiable.items())
        print(f"{prog}: not identifiable from these runs, held at the start file's values: {names}",
              file=sys.stderr)
    for w in o.warnings:
        print(f"{prog}: warning: {w}", file=sys.stderr)
    if args.report:
        rp = Path(args.report)
        (rp / "report.json").write_text(json.dumps(report_dict(o, start_path, args.out), indent=2) + "\n")
        plots = plot_report(o, rp)
        print(f"  report: {rp / 'report.json'}, {len(plots)} plot(s)", file=sys.stdout)
    print(f"  wrote {args.out}", file=sys.stdout)
    return 0
