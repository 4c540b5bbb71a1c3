"""Rig parameters: the physical constants of one helicopter, loaded from a TOML rig config.

The default set is the rig maker's (Quanser setup file, ``rig-facts.md``).  The
same numbers serve the plant models here and the host's controller design
(``linear_coefficients``), so there is exactly one place where b1, b2, b3 and
the hover voltage are computed from physics.
"""
from __future__ import annotations

import math
import stat
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Mapping

MODELS = ("paper-linear", "quanser-nonlinear", "full", "brentari")
#: ``[rig] plant``: which implementation steps the model (heli_plant.models.make_plant)
PLANT_CORES = ("auto", "c", "python")


class RigConfigError(ValueError):
    """A rig configuration value that is missing, mistyped or out of range (message names file and key)."""


@dataclass(frozen=True)
class BrentariParams:
    """Identified benchmark of Brentari et al. 2018 (theta = pitch)."""
    c_lambda: float = 0.2737
    b_lambda: float = 0.2575
    a_eps1: float = 2.3556
    a_eps2: float = 0.7990
    c_eps: float = 0.0537
    b_eps: float = 0.5650
    a_theta: float = 0.8587
    c_theta: float = 0.0482
    b_theta: float = 7.340


@dataclass(frozen=True)
class RigParams:
    """One rig.  SI units; angles in radians unless the name says deg."""
    name: str = "quanser"
    model: str = "full"
    # Physics (Quanser setup file).
    kf: float = 0.1188          # N/V thrust per volt
    m_f: float = 0.575          # kg front propeller assembly
    m_b: float = 0.575          # kg back propeller assembly
    m_w: float = 1.87           # kg counterweight
    l_h: float = 0.1778         # m pitch axis to each motor
    l_a: float = 0.6604         # m elevation axis to body
    l_w: float = 0.4699         # m elevation axis to counterweight
    g: float = 9.81
    j_e: float = 0.91           # kg m^2 (used by the simple nonlinear model)
    j_p: float = 0.0364
    j_t: float = 0.91
    # Effects of the full model.
    mu_e: float = 0.053         # N m s viscous damping, elevation
    mu_p: float = 0.048         # pitch
    mu_t: float = 0.274         # travel
    coulomb_e: float = 0.0      # N m Coulomb friction
    coulomb_p: float = 0.0
    coulomb_t: float = 0.0
    friction_smoothing: float = 0.01   # rad/s: Coulomb term is c*tanh(v/this), smooth for RK4
    rotor_tau: float = 0.1      # s first-order rotor lag; 0 = none
    # How one rig differs from its nominal twin (robustness sweeps draw these; the host's design reads none).
    kf_front_scale: float = 1.0  # front rotor's thrust constant is kf times this (a rotor weaker than its twin)
    kf_back_scale: float = 1.0   # back rotor's
    elevation_offset_deg: float = 0.0  # encoder offsets: the rig's encoders report the true angle plus this
    pitch_offset_deg: float = 0.0      # (a beam zeroed off where the host's calibration assumes it)
    v_max: float = 24.0         # V amplifier saturation
    elevation_min_deg: float = -27.5   # resting on the table
    elevation_max_deg: float = 36.0
    pitch_limit_deg: float = 32.0
    # Simulation.
    substeps: int = 1           # RK4 sub-steps per control period
    #: which implementation steps the model: "auto" (the compiled one, heli_plant/compiled.py,
    #: wherever it builds, else the Python reference, said on stderr), "c" (the compiled one or an
    #: error), "python" (the reference models: slower, the same numbers)
    plant: str = "auto"
    brentari: BrentariParams = field(default_factory=BrentariParams)

    @property
    def elevation_min(self) -> float:
        return math.radians(self.elevation_min_deg)

    @property
    def elevation_max(self) -> float:
        return math.radians(self.elevation_max_deg)

    @property
    def pitch_limit(self) -> float:
        return math.radians(self.pitch_limit_deg)

    def with_(self, **changes: Any) -> "RigParams":
        return replace(self, **changes)


@dataclass(frozen=True)
class LinearCoefficients:
    """The seed paper's linear model eps'' = b1 Vs, rho'' = b2 Vd, lambda'' = b3 rho (deviations from hover)."""
    b1: float
    b2: float
    b3: float
    v_op: float   # hover voltage per motor


def linear_coefficients(p: RigParams) -> LinearCoefficients:
    """b1..b3 and the hover voltage from physics (paper eqs. 1-4; b3's sign as rig-facts.md)."""
    b1 = p.l_a * p.kf / (p.m_w * p.l_w ** 2 + 2 * p.m_f * p.l_a ** 2)
    b2 = p.kf / (2 * p.m_f * p.l_h)
    b3 = -(p.l_w * p.m_w - 2 * p.l_a * p.m_f) * p.g / (
        p.m_w * p.l_w ** 2 + 2 * p.m_f * p.l_h ** 2 + 2 * p.m_f * p.l_a ** 2)
    v_op = (p.l_w * p.m_w - p.l_a * p.m_f - p.l_a * p.m_b) * p.g / (2 * p.kf * p.l_a)
    return LinearCoefficients(b1, b2, b3, v_op)


@dataclass(frozen=True)
class Authority:
    """What the rig can do to each axis about hover: the accelerations the voltage clamp leaves.

    From the linear model's coefficients (the thrust map about hover) and the supervisor's clamp
    ``v``: both motors at +v gives elevation ``b1 (2v - 2 v_op)`` upwards, both at -v
    ``b1 (2v + 2 v_op)`` downwards (braking a fall has the first, braking a rise the second);
    the motors' difference with their sum at hover gives pitch ``b2 2 (v - v_op)`` either way; a
    pitch angle ``travel_pitch`` gives travel ``|b3| travel_pitch``.  ``lag_s``: how fast the
    thrust follows a command, the rotor lag or the slew limit over the whole swing, whichever is
    slower (the jerk a reference may ask)."""
    elevation_up: float     # rad/s^2
    elevation_down: float   # rad/s^2
    pitch: float            # rad/s^2, either way
    travel: float           # rad/s^2, either way
    lag_s: float            # s


def authority(p: RigParams, v_clamp: float, slew_v_per_s: float, travel_pitch: float) -> Authority:
    """The rig's authority under the clamp ``v_clamp`` (V, each motor; the rig's own v_max if lower)
    and the slew limit (V/s); ``travel_pitch`` (rad) the pitch the travel loop may lean on.  Raises
    ValueError (naming the numbers) when the clamp leaves no thrust above hover: no reference flies."""
    c = linear_coefficients(p)
    v = min(v_clamp, p.v_max)
    if v <= c.v_op:
        raise ValueError(f"a clamp of {v:g} V leaves no thrust above the hover voltage {c.v_op:.3g} V")
    lag = max(p.rotor_tau, 2.0 * v / slew_v_per_s if slew_v_per_s > 0 else 0.0)
    return Authority(elevation_up=c.b1 * 2.0 * (v - c.v_op), elevation_down=c.b1 * 2.0 * (v + c.v_op),
                     pitch=c.b2 * 2.0 * (v - c.v_op), travel=abs(c.b3) * travel_pitch, lag_s=lag)


# --- validation ------------------------------------------------------------------

_POSITIVE = {"kf", "m_f", "m_b", "m_w", "l_h", "l_a", "l_w", "g", "j_e", "j_p", "j_t", "v_max",
             "pitch_limit_deg", "friction_smoothing", "kf_front_scale", "kf_back_scale"}
_NON_NEGATIVE = {"mu_e", "mu_p", "mu_t", "coulomb_e", "coulomb_p", "coulomb_t", "rotor_tau"}


#: no parameter of a rig a lab has comes near this in its own units (kg, m, N/V, s, deg): a value beyond it is a
#: typo or a cut exponent, and left in it overflows the design's arithmetic (an LQR on b1 = 1e300) far from
#: the key that caused it
PLAUSIBLE = 1e6


def validate(p: RigParams, where: str = "rig") -> RigParams:
    """Raise RigConfigError for any value no rig can have; return ``p``."""
    for f in fields(p):
        v = getattr(p, f.name)
        if f.type in ("float", float):
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise RigConfigError(f"{where}: {f.name}: expected a number, got {v!r}")
            if not math.isfinite(v):
                raise RigConfigError(f"{where}: {f.name}: {v!r} is not finite")
            if f.name in _POSITIVE and v <= 0:
                raise RigConfigError(f"{where}: {f.name}: must be > 0, got {v!r}")
            if f.name in _NON_NEGATIVE and v < 0:
                raise RigConfigError(f"{where}: {f.name}: must be >= 0, got {v!r}")
            if abs(v) > PLAUSIBLE:
                raise RigConfigError(f"{where}: {f.name}: {v!r} is beyond any rig (|value| <= {PLAUSIBLE:g} in "
                                     "the units it is given in)")
    if p.model not in MODELS:
        raise RigConfigError(f"{where}: model: {p.model!r} is not one of {', '.join(MODELS)}")
    if p.plant not in PLANT_CORES:
        raise RigConfigError(f"{where}: plant: {p.plant!r} is not one of {', '.join(PLANT_CORES)}")
    if isinstance(p.substeps, bool) or not isinstance(p.substeps, int) or not 1 <= p.substeps <= 100:
        raise RigConfigError(f"{where}: substeps: must be a whole number from 1 to 100, got {p.substeps!r}")
    if not p.elevation_min_deg < 0 < p.elevation_max_deg:
        raise RigConfigError(f"{where}: elevation_min_deg/elevation_max_deg: need min < 0 < max, "
                             f"got {p.elevation_min_deg!r}, {p.elevation_max_deg!r}")
    for f in fields(p.brentari):
        v = getattr(p.brentari, f.name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise RigConfigError(f"{where}: brentari.{f.name}: expected a finite number, got {v!r}")
    return p


def params_from_table(table: Mapping[str, Any], where: str = "rig") -> RigParams:
    """RigParams from a TOML table (``[rig]`` keys plus an optional ``[rig.brentari]``); unknown keys are errors."""
    known = {f.name for f in fields(RigParams)}
    kw: dict[str, Any] = {}
    for key, value in table.items():
        if key not in known:
            raise RigConfigError(f"{where}: {key}: unknown key (known: {', '.join(sorted(known))})")
        if key == "brentari":
            if not isinstance(value, Mapping):
                raise RigConfigError(f"{where}: brentari: expected a table")
            bknown = {f.name for f in fields(BrentariParams)}
            for bk in value:
                if bk not in bknown:
                    raise RigConfigError(f"{where}: brentari.{bk}: unknown key")
            kw[key] = BrentariParams(**{k: (float(v) if isinstance(v, int) and not isinstance(v, bool) else v)
                                         for k, v in value.items()})
        elif key in ("name", "model", "plant"):
            if not isinstance(value, str):
                raise RigConfigError(f"{where}: {key}: expected a string, got {value!r}")
            kw[key] = value
        elif key == "substeps":
            kw[key] = value
        else:
            kw[key] = float(value) if isinstance(value, int) and not isinstance(value, bool) else value
    return validate(RigParams(**kw), where)


def read_toml(path: str | Path, error: type[ValueError] = RigConfigError, what: str = "file") -> dict:
    """A TOML file as a dict, or ``error`` with one line naming the file and what is wrong with it.

    The one reader of configuration files for the rig and the host alike (they pass their own error class).
    """
    path = Path(path)
    try:
        with path.open("rb") as fh:
            data = fh.read()
        # a byte-order mark, as some Windows editors save UTF-8, is not TOML's but no error of the user's
        return tomllib.loads(data.removeprefix(b"\xef\xbb\xbf").decode("utf-8"))
    except FileNotFoundError:
        raise error(f"{path}: no such file ({what})") from None
    except IsADirectoryError:
        raise error(f"{path}: is a directory, not a {what}") from None
    except PermissionError:
        raise error(f"{path}: cannot be read (permission denied)") from None
    except UnicodeDecodeError:
        raise error(f"{path}: not a text file") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None


#: the shipped configuration tree (controller configs, rig files, scenarios), beside the packages
CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"


def resolve_named_file(value: str, directory: Path, where: str, what: str,
                       error: type[ValueError] = RigConfigError) -> Path:
    """A path to a TOML file, or the bare name of one shipped in ``directory`` (``paper-travel``);
    else ``error`` naming ``where`` and the names there are.  One resolver for the rig and the host."""
    shown = repr(value) if len(value) <= 200 else f"{value[:200]!r}... ({len(value)} characters)"

    def kind(q: Path) -> str | None:
        try:
            mode = q.stat().st_mode
        except (FileNotFoundError, NotADirectoryError):
            return None
        except OSError as exc:   # a name too long, a loop of links, no permission to look
            raise error(f"{where}: {shown}: {exc.strerror or exc}") from None
        return "file" if stat.S_ISREG(mode) else "directory" if stat.S_ISDIR(mode) else "other"
    p = Path(value)
    here = kind(p)
    if here == "file":
        return p
    named = Path(directory) / f"{value}.toml"
    if "/" not in value and kind(named) == "file":
        return named
    if here == "directory":
        raise error(f"{where}: {shown} is a directory, not a {what} file")
    if here == "other":   # (/dev/null, a FIFO: reading one would hang or read nothing)
        raise error(f"{where}: {shown} is not a regular file, not a {what} file")
    known = ", ".join(sorted(q.stem for q in Path(directory).glob("*.toml")))
    raise error(f"{where}: no such {what} {shown} (a file, or one of: {known})")


def load_rig_file(path: str | Path) -> RigParams:
    """Load a rig TOML file whose parameters are in a ``[rig]`` table."""
    path = Path(path)
    doc = read_toml(path, RigConfigError, "rig file")
    if not doc:    # a file cut to nothing would fly the default rig unasked; no --rig flies that
        raise RigConfigError(f"{path}: empty rig file (no [rig], [firmware], [[disturbances]] or [[faults]])")
    unknown = set(doc) - {"rig", "firmware", "disturbances", "faults"}
    if unknown:
        raise RigConfigError(f"{path}: {sorted(unknown)[0]}: unknown table")
    return params_from_table(doc.get("rig", {}), where=f"{path}: [rig]")
