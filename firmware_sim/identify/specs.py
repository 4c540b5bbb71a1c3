"""Each model's identifiable parameters: their units, floors and bounds, how they are read from and
written back to a rig file's RigParams, and which of them ``--free`` names."""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Sequence

import numpy as np

from heli_plant.params import MODELS, BrentariParams, RigParams

from .batch import Batch, simulate_brentari, simulate_full
from .runs import IdentifyError

SUPPORTED = ("full", "brentari")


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
        return simulate_full(batch, th, dx)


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
        return simulate_brentari(batch, th, dx)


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

