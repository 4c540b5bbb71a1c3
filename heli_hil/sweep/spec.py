"""The sweep file, read strictly: what to fly, around which rig, with which spreads and points.

::

    [sweep]
    name = "robustness"                 # default: the file's stem
    controllers = ["adrc", "pid"]       # config names (configs/) or files; --controller overrides
    experiment = "paper-attitude"       # scenario name or file; --experiment overrides
    rig = "quanser"                     # the nominal rig every controller designs from
                                        # (default: the controllers' own [rig] config; they must agree)
    duration_s = 25.0                   # default: the experiment's; --duration overrides
    seed = 1                            # --seed overrides
    index = "ise"                       # what "worst" and "best" mean: ise | iae | itae | rmse, summed
                                        # over the experiment's judged axes, or "<axis>.<index>",
                                        # "shaped.<index>", "<axis>.shaped.<index>"

    [draws]                             # robustness: rigs drawn around the nominal one
    n = 50                              # --draws overrides; 0 flies the nominal rig only
    spread = 0.05                       # relative spread of each parameter without its own;
                                        # --spread replaces every relative spread
    distribution = "normal"             # normal | uniform | lognormal (each parameter's default)
    [draws.parameters]                  # rig-file keys (heli_plant.params.RigParams); default:
    kf_front_scale = {}                 # the issue's set, less what the nominal model does not read
    m_w = { spread = 0.02, distribution = "uniform" }
    pitch_offset_deg = { spread_abs = 0.5 }       # absolute, in the parameter's own unit

    [tuning]                            # a tuning sweep of the one controller named
    mode = "grid"                       # grid | random
    points = 20                         # random: how many points
    by = "worst"                        # a point's score over its runs: worst | p95 | median | mean
    on_draws = false                    # also fly every point on the [draws] rigs (--draws N > 0 turns it on)
    [tuning.parameters]                 # [controller] keys of the controller's config
    omega_c_elevation = [1.5, 2.0, 3.0]                     # a list (grid: each; random: one of them)
    omega_o_elevation = { min = 8.0, max = 20.0, steps = 3 }  # grid: steps values; random: uniform
    b0_scale = { min = 0.8, max = 1.6, steps = 3, scale = "log" }

Normal: sigma = spread x |nominal| (or spread_abs); uniform: nominal +- spread x |nominal| (or
+- spread_abs); lognormal: nominal x exp(spread x N(0, 1)), relative only.  Every mistake is a
``ConfigError`` of one line naming the file, the table and the key.
"""
from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from heli_plant.params import RigParams, read_toml

from ..config import CONFIG_DIR, RIG_DIR, SCENARIO_DIR, resolve_named_file
from ..schema import ConfigError, Table

SWEEP_DIR = CONFIG_DIR / "sweeps"
DISTRIBUTIONS = ("normal", "uniform", "lognormal")
BY = ("worst", "p95", "median", "mean")
INDICES = ("ise", "iae", "itae", "rmse")
AXES = ("elevation", "pitch", "travel")
DEFAULT_CONTROLLERS = ("adrc", "fuzzy", "fuzzy-narrow", "backstepping", "lqr", "pid")
DEFAULT_EXPERIMENT = "paper-attitude"
DEFAULT_DRAWS = 20
DEFAULT_SPREAD = 0.05

#: the rig-file parameters a sweep may draw (geometry, g, stops, saturation and the solver are the rig's
#: own and stay nominal)
DRAWABLE = ("kf", "kf_front_scale", "kf_back_scale", "m_f", "m_b", "m_w", "l_h", "l_a", "l_w",
            "j_e", "j_p", "j_t", "mu_e", "mu_p", "mu_t", "coulomb_e", "coulomb_p", "coulomb_t", "rotor_tau",
            "elevation_offset_deg", "pitch_offset_deg")
_FRICTION = {"mu_e", "mu_p", "mu_t", "coulomb_e", "coulomb_p", "coulomb_t"}
#: what each plant model never reads (heli_plant.models): a draw of one of these would change nothing
NOT_READ = {
    "full": {"j_e", "j_p", "j_t"},
    "quanser-nonlinear": _FRICTION | {"rotor_tau"},
    "paper-linear": _FRICTION | {"rotor_tau", "j_e", "j_p", "j_t"},
    "brentari": _FRICTION | {"rotor_tau", "kf", "m_f", "m_b", "m_w", "l_h", "l_a", "l_w", "j_e", "j_p", "j_t"},
}
#: without a [draws.parameters] table: the issue's set (Kf per rotor, masses, inertias, damping, rotor
#: lag, encoder offsets), each at the table's spread; offsets (nominal 0) absolute, in deg
DEFAULT_PARAMETERS: dict[str, dict] = {
    "kf_front_scale": {}, "kf_back_scale": {}, "m_f": {}, "m_b": {}, "m_w": {},
    "j_e": {}, "j_p": {}, "j_t": {}, "mu_e": {}, "mu_p": {}, "mu_t": {}, "rotor_tau": {},
    "elevation_offset_deg": {"spread_abs": 0.5}, "pitch_offset_deg": {"spread_abs": 0.5},
}


def _rng(*key: int):
    import numpy as np
    return np.random.default_rng([int(k) & 0xFFFFFFFF for k in key])


@dataclass(frozen=True)
class ParamSpec:
    """One drawn rig parameter."""
    name: str
    nominal: float
    distribution: str
    spread: float | None = None        # relative
    spread_abs: float | None = None    # in the parameter's unit

    def sample(self, seed: int, draw: int, attempt: int) -> float:
        """This parameter's value in draw ``draw`` (attempt ``attempt`` after non-physical ones).

        Each parameter has a stream of its own, keyed by (seed, draw, attempt, name): adding a
        parameter to a sweep, or reordering them, leaves the others' values as they were."""
        g = _rng(seed, draw, attempt, zlib.crc32(self.name.encode()))
        if self.distribution == "lognormal":
            return self.nominal * math.exp(self.spread * g.standard_normal())
        width = self.spread_abs if self.spread_abs is not None else self.spread * abs(self.nominal)
        z = g.standard_normal() if self.distribution == "normal" else g.uniform(-1.0, 1.0)
        return self.nominal + width * z

    @property
    def width(self) -> float:
        """One unit of spread in the parameter's unit (sigma, half-width, or log-sigma x nominal)."""
        return self.spread_abs if self.spread_abs is not None else self.spread * abs(self.nominal)

    def describe(self) -> str:
        what = {"normal": "sigma", "uniform": "+-", "lognormal": "log-sigma"}[self.distribution]
        amount = f"{self.spread_abs:g} (absolute)" if self.spread_abs is not None else f"{self.spread:.3g} (relative)"
        return f"{self.distribution}, {what} {amount}"

    def to_dict(self) -> dict:
        return {"name": self.name, "nominal": self.nominal, "distribution": self.distribution,
                "spread": self.spread, "spread_abs": self.spread_abs}


@dataclass(frozen=True)
class TuneParam:
    name: str
    values: tuple | None = None            # a list given
    lo: float | None = None                # or a range
    hi: float | None = None
    steps: int | None = None
    scale: str = "linear"

    def grid(self) -> list:
        if self.values is not None:
            return list(self.values)
        if self.steps == 1:
            return [self.lo]
        if self.scale == "log":
            a, b = math.log(self.lo), math.log(self.hi)
            return [math.exp(a + (b - a) * i / (self.steps - 1)) for i in range(self.steps)]
        return [self.lo + (self.hi - self.lo) * i / (self.steps - 1) for i in range(self.steps)]

    def sample(self, seed: int, point: int):
        g = _rng(seed, 0x7E57, point, zlib.crc32(self.name.encode()))
        if self.values is not None:
            return self.values[int(g.integers(len(self.values)))]
        if self.scale == "log":
            return math.exp(g.uniform(math.log(self.lo), math.log(self.hi)))
        return float(g.uniform(self.lo, self.hi))

    def to_dict(self) -> dict:
        if self.values is not None:
            return {"name": self.name, "values": list(self.values)}
        return {"name": self.name, "min": self.lo, "max": self.hi, "steps": self.steps, "scale": self.scale}


@dataclass(frozen=True)
class TuningSpec:
    mode: str
    points: int | None
    by: str
    on_draws: bool
    params: tuple[TuneParam, ...]

    def to_dict(self) -> dict:
        return {"mode": self.mode, "points": self.points, "by": self.by, "on_draws": self.on_draws,
                "parameters": [p.to_dict() for p in self.params]}


@dataclass
class SweepSpec:
    name: str
    source: str | None                     # the sweep file, or None (the built-in defaults)
    text: str                              # its text ("" without one)
    controllers: list[tuple[str, Path]]
    experiment: tuple[str, Path]
    rig: tuple[str, Path] | None           # None: the controllers' own [rig] config (resolved by plan)
    duration_s: float | None
    seed: int
    index: str
    n_draws: int
    params: list[ParamSpec] = field(default_factory=list)   # nominal values filled in by ``bind``
    raw_params: dict[str, dict] = field(default_factory=dict)   # [draws.parameters] as read
    params_defaulted: bool = False         # no [draws.parameters]: DEFAULT_PARAMETERS
    default_spread: float = DEFAULT_SPREAD
    default_distribution: str = "normal"
    spread_override: float | None = None
    tuning: TuningSpec | None = None
    duration_from: str = "the experiment's duration"   # what set duration_s, for a message about it

    @property
    def kind(self) -> str:
        return "tuning" if self.tuning is not None else "robustness"

    def to_dict(self) -> dict:
        return {"name": self.name, "kind": self.kind, "file": self.source,
                "controllers": [{"label": a, "path": str(b)} for a, b in self.controllers],
                "experiment": {"label": self.experiment[0], "path": str(self.experiment[1])},
                "rig": None if self.rig is None else {"label": self.rig[0], "path": str(self.rig[1])},
                "duration_s": self.duration_s, "seed": self.seed, "index": self.index, "draws": self.n_draws,
                "spread_override": self.spread_override,
                "parameters": [p.to_dict() for p in self.params],
                "tuning": None if self.tuning is None else self.tuning.to_dict()}


def _resolve(value: str, directory: Path, where: str, what: str, base: Path | None) -> tuple[str, Path]:
    """A name shipped in ``directory`` or a file (relative to the sweep file's directory, then to here)."""
    if base is not None and not Path(value).is_absolute() and (base / value).is_file():
        value = str(base / value)
    p = resolve_named_file(value, directory, where, what)
    return p.stem, p.resolve()


def check_index(index: str, where: str) -> str:
    parts = index.split(".")
    ok = (len(parts) == 1 and parts[0] in INDICES) or \
         (len(parts) == 2 and parts[0] in AXES + ("shaped",) and parts[1] in INDICES) or \
         (len(parts) == 3 and parts[0] in AXES and parts[1] == "shaped" and parts[2] in INDICES)
    if not ok:
        raise ConfigError(f"{where}: {index!r} is not an index (ise, iae, itae or rmse, alone or as "
                          f"<axis>.<index>, shaped.<index>, <axis>.shaped.<index>)")
    return index


def load_spec(sweep: str | None, *, controllers=None, draws=None, spread=None, seed=None, experiment=None,
              duration=None) -> SweepSpec:
    """The sweep file (a path, a name in configs/sweeps, or None for the defaults) with the command
    line's overrides; nothing about the rig is checked yet (``bind`` does that)."""
    from ..compare.runs import MAX_BATCH_DURATION_S
    if spread is not None and not (math.isfinite(spread) and spread >= 0):
        raise ConfigError(f"--spread: must be a fraction >= 0, got {spread!r}")
    if draws is not None and draws < 0:
        raise ConfigError(f"--draws: must be >= 0, got {draws}")
    if duration is not None and not (math.isfinite(duration) and 0 < duration <= MAX_BATCH_DURATION_S):
        raise ConfigError(f"--duration: must be > 0 s and at most {MAX_BATCH_DURATION_S:g} s, got {duration!r}")
    if seed is not None and not 0 <= seed < 2 ** 32:
        raise ConfigError(f"--seed: must be from 0 to {2 ** 32 - 1}, got {seed}")
    doc: dict[str, Any] = {}
    source, text, base = None, "", None
    if sweep is not None:
        path = resolve_named_file(sweep, SWEEP_DIR, "sweep file", "sweep file")
        doc = read_toml(path, ConfigError, "sweep file")
        source, text, base = str(path), path.read_text(), path.resolve().parent
    f = source or "defaults"
    unknown = sorted(set(doc) - {"sweep", "draws", "tuning"})
    if unknown:
        raise ConfigError(f"{f}: [{unknown[0]}]: unknown table (known: sweep, draws, tuning)")
    st = Table(doc.get("sweep", {}), f"{f}: [sweep]")
    name = st.string("name", Path(source).stem if source else "robustness")
    if not name or "/" in name:
        raise ConfigError(f"{st.where} name: {name!r} cannot name a directory")
    ctrl_names = st.raw("controllers", list(DEFAULT_CONTROLLERS))
    if not isinstance(ctrl_names, list) or not ctrl_names or not all(isinstance(c, str) for c in ctrl_names):
        raise ConfigError(f"{st.where} controllers: expected a list of config names or files")
    ctrl_where = f"{st.where} controllers"
    if controllers:
        ctrl_names, ctrl_where, cbase = list(controllers), "--controller", None
    else:
        cbase = base
    ctrls: list[tuple[str, Path]] = []
    for c in ctrl_names:
        label, p = _resolve(c, CONFIG_DIR, ctrl_where, "controller config", cbase)
        if label in (x for x, _ in ctrls):
            raise ConfigError(f"{ctrl_where}: {c!r} given twice (or two files named {label!r})")
        ctrls.append((label, p))
    exp_value = experiment if experiment is not None else st.string("experiment", DEFAULT_EXPERIMENT)
    exp = _resolve(exp_value, SCENARIO_DIR, "--experiment" if experiment is not None else f"{st.where} experiment",
                   "experiment", None if experiment is not None else base)
    rig = _resolve(st.string("rig"), RIG_DIR, f"{st.where} rig", "rig file", base) if st.has("rig") else None
    dur = st.number("duration_s", min=0.0, exclusive_min=True, max=MAX_BATCH_DURATION_S) if st.has("duration_s") else None
    if duration is not None:
        dur = float(duration)
    sd = st.integer("seed", 0, min=0, max=2 ** 32 - 1)
    if seed is not None:
        sd = seed
    index = check_index(st.string("index", "ise"), f"{st.where} index")
    st.done()

    dt = Table(doc.get("draws", {}), f"{f}: [draws]")
    n = dt.integer("n", DEFAULT_DRAWS if "tuning" not in doc else 0, min=0, max=1_000_000)
    if draws is not None:
        n = draws
    d_spread = dt.number("spread", DEFAULT_SPREAD, min=0.0)
    d_dist = dt.string("distribution", "normal", choices=DISTRIBUTIONS)
    raw_params = dt.raw("parameters")
    if raw_params is None:
        raw_params = {k: dict(v) for k, v in DEFAULT_PARAMETERS.items()}
        defaulted = True
    else:
        defaulted = False
        if not isinstance(raw_params, dict) or not raw_params:
            raise ConfigError(f"{dt.where} parameters: expected a table of rig parameters")
    dt.done()
    dur_from = ("--duration" if duration is not None else f"{source}: [sweep] duration_s" if dur is not None
                else "the experiment's duration")
    spec = SweepSpec(name=name, source=source, text=text, controllers=ctrls, experiment=exp, rig=rig,
                     duration_s=dur, duration_from=dur_from, seed=sd, index=index, n_draws=n,
                     default_spread=d_spread, default_distribution=d_dist, spread_override=spread)
    spec.raw_params, spec.params_defaulted = raw_params, defaulted   # checked against the nominal rig by bind

    if "tuning" in doc:
        tt = Table(doc["tuning"], f"{f}: [tuning]")
        if len(ctrls) != 1:
            raise ConfigError(f"{tt.where}: tunes one controller; {len(ctrls)} are named "
                              f"({', '.join(c for c, _ in ctrls)})")
        mode = tt.string("mode", "grid", choices=("grid", "random"))
        points = tt.integer("points", 20, min=1, max=1_000_000) if mode == "random" else None
        if mode == "grid" and tt.has("points"):
            raise ConfigError(f"{tt.where} points: only for mode = \"random\" (a grid has the points its "
                              f"parameters make)")
        by = tt.string("by", "worst", choices=BY)
        on_draws = tt.boolean("on_draws", False)
        if draws is not None:
            on_draws = draws > 0
        raw = tt.raw("parameters")
        tt.done()
        if not isinstance(raw, dict) or not raw:
            raise ConfigError(f"{tt.where} parameters: missing (a table of controller parameters to tune)")
        tps = []
        for pname, v in raw.items():
            w = f"{f}: [tuning.parameters] {pname}"
            if pname == "name":
                raise ConfigError(f"{w}: the controller's name is not a parameter")
            if isinstance(v, list):
                if not v or not all(isinstance(x, (int, float, str, bool)) for x in v):
                    raise ConfigError(f"{w}: expected a non-empty list of values")
                tps.append(TuneParam(pname, values=tuple(v)))
                continue
            pt = Table(v, w)
            lo, hi = pt.number("min"), pt.number("max")
            if not hi > lo:
                raise ConfigError(f"{w} max: must be above min ({lo:g}), got {hi:g}")
            steps = pt.integer("steps", min=1, max=10_000) if mode == "grid" else None
            if mode == "random" and pt.has("steps"):
                raise ConfigError(f"{w} steps: only for a grid (mode = \"random\" draws from min..max)")
            scale = pt.string("scale", "linear", choices=("linear", "log"))
            if scale == "log" and lo <= 0:
                raise ConfigError(f"{w} min: a log scale needs min > 0, got {lo:g}")
            pt.done()
            tps.append(TuneParam(pname, lo=lo, hi=hi, steps=steps, scale=scale))
        if mode == "grid":
            total = math.prod(len(p.grid()) for p in tps)
            if total > 1_000_000:
                raise ConfigError(f"{tt.where} parameters: a grid of {total} points (at most 1000000)")
        spec.tuning = TuningSpec(mode, points, by, on_draws, tuple(sorted(tps, key=lambda p: p.name)))
    return spec


def bind(spec: SweepSpec, nominal: RigParams, rig_where: str) -> None:
    """Check the drawn parameters against the nominal rig (fills in ``spec.params``)."""
    raw = spec.raw_params
    defaulted = spec.params_defaulted
    f = spec.source or "defaults"
    not_read = NOT_READ.get(nominal.model, set())
    params = []
    for pname, v in raw.items():
        w = f"{f}: [draws.parameters] {pname}"
        if pname not in DRAWABLE:
            known = {fl for fl in RigParams.__dataclass_fields__}
            why = "a rig parameter the sweep does not draw" if pname in known else "unknown parameter"
            raise ConfigError(f"{w}: {why} (drawable: {', '.join(DRAWABLE)})")
        if pname in not_read:
            if defaulted:
                continue
            raise ConfigError(f"{w}: the nominal rig's model {nominal.model!r} ({rig_where}) does not read it "
                              f"(a draw would change nothing)")
        pt = Table(v, w)
        dist = pt.string("distribution", spec.default_distribution, choices=DISTRIBUTIONS)
        rel = pt.number("spread", min=0.0) if pt.has("spread") else None
        ab = pt.number("spread_abs", min=0.0) if pt.has("spread_abs") else None
        pt.done()
        if rel is not None and ab is not None:
            raise ConfigError(f"{w}: give spread (relative) or spread_abs, not both")
        if ab is None:
            rel = spec.default_spread if rel is None else rel
            if spec.spread_override is not None:
                rel = spec.spread_override
        nom = float(getattr(nominal, pname))
        if dist == "lognormal" and ab is not None:
            raise ConfigError(f"{w} spread_abs: a lognormal spread is relative (spread)")
        if dist == "lognormal" and nom <= 0:
            raise ConfigError(f"{w} distribution: lognormal needs a nominal value > 0 ({rig_where} has {nom:g})")
        if ab is None and nom == 0 and rel > 0 and not defaulted:
            raise ConfigError(f"{w} spread: the nominal value is 0 ({rig_where}): a relative spread draws "
                              f"nothing (give spread_abs, in the parameter's unit)")
        params.append(ParamSpec(pname, nom, dist, rel if ab is None else None, ab))
    if spec.kind == "robustness" or (spec.tuning is not None and spec.tuning.on_draws):
        if spec.n_draws > 0 and not any(p.width > 0 for p in params):
            raise ConfigError(f"{f}: [draws]: every spread is 0: the {spec.n_draws} draws would all be the "
                              f"nominal rig")
    spec.params = sorted(params, key=lambda p: p.name)
