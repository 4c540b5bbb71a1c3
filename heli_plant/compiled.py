"""The plant models compiled (heli_plant/csrc/heli_plant.c) behind ``models.Plant``'s interface.

``make_plant`` gives one of these wherever the C library can be built: the virtual rig, the rig
process, the embedded ``sim`` bus, ``heli-rig plant`` and replay all step the compiled dynamics;
``PlantBatch`` steps many plants a call, ``Trials`` replays segments of a record under many
parameter sets a call (identification), both with the full model in vector lanes (``hp_lanes.c``:
the same equations, libmvec's sin, cos and tanh where the build has them, so equal to rounding, not to
the bit).  The
Python classes of ``models`` are the reference the tests hold it to, step for step (the C keeps their
arithmetic operation for operation, built without contraction into fused multiply-adds, so both give
the same doubles), and what runs where no C compiler or cffi is: ``make_plant`` then says so once on
stderr, and ``plant.core`` (in rig_summary.json, ``plant``) names the one that ran.

The build is ``cbuild.load_library`` (the firmware core's host build uses it too: the system C compiler, the strict
flags, cached by a hash of the sources, a cffi extension module where this Python can build one).
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from .cbuild import BuildError, compiler, load_library, unavailable
from .models import MODEL_CLASSES, PlantCommon, PlantError
from .params import RigParams, linear_coefficients, validate

CSRC = Path(__file__).resolve().parent / "csrc"
#: the single path (the embedded rig builds these too); the lanes of the batch paths
SOURCES = (CSRC / "heli_plant.c",)
LANE_SOURCES = (CSRC / "hp_lanes.c",)
HEADERS = (CSRC / "heli_plant.h", CSRC / "hp_shared.h")
BUILD = Path(__file__).resolve().parent / "build"
#: -ffp-contract=off: no a*b+c fused into one rounding (the reference rounds twice);
#: -fno-builtin-pow: pow(v, 2.0) is libm's, as Python's v ** 2 is, not folded into v * v
CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "-ffp-contract=off", "-fno-builtin-pow")


#: the cffi extension module's flags for the single path's source (the embedded rig's module uses these)
API_CFLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fno-builtin-pow")

#: what the compiler must say for the lanes to use libmvec: hp_lanes.c's own test, asked of the compiler
_VECTOR_PROBE = """#include <math.h>
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__GLIBC_PREREQ)
#if __GLIBC_PREREQ(2, 35)
hp_libmvec_yes
#endif
#endif
"""


def vector_math() -> tuple[tuple[str, ...], tuple[str, ...]]:
    """``(flags, libs)`` for the batch's lanes: glibc's libmvec (its vector sin, cos and tanh) where the C
    compiler is GCC targeting x86-64 with glibc 2.35 or later (asked of the compiler itself, which is
    what builds: not of this Python, whose platform may be another), where the lanes' loop becomes
    vector instructions; elsewhere none (the lanes then call libm one lane at a time: the single path's
    results, at its speed)."""
    try:
        cc = compiler()
        r = subprocess.run([cc, "-E", "-P", "-x", "c", "-"], input=_VECTOR_PROBE, capture_output=True, text=True)
    except (BuildError, OSError):
        return (), ()
    if r.returncode == 0 and "hp_libmvec_yes" in r.stdout:
        return ("-DHP_LIBMVEC",), ("-lmvec",)
    return (), ()


def library_flags(vector: bool = True) -> tuple[tuple[str, ...], tuple, tuple[str, ...]]:
    """``(flags, api, libs)`` of the library: the single path's flags, OpenMP's simd pragma (only) for the
    lanes' loop and, with ``vector`` where ``vector_math`` has them, libmvec's."""
    vflags, libs = vector_math() if vector else ((), ())
    api = ("_heli_plant_cffi", '#include "heli_plant.h"\n', SOURCES + LANE_SOURCES, (CSRC,),
           API_CFLAGS + ("-fopenmp-simd",) + vflags, libs)
    return CFLAGS + ("-fopenmp-simd",) + vflags, api, libs


MODEL_IDS = {"paper-linear": 0, "quanser-nonlinear": 1, "full": 2, "brentari": 3}
assert set(MODEL_IDS) == set(MODEL_CLASSES)

_LOADED = None
LOAD_MODE = None
#: why the lanes call libm instead of libmvec, where the vector build failed (None: it did not)
VECTOR_NOTE = None
_WARNED = False


def build(build_dir: Path = BUILD, vector: bool = True) -> tuple:
    """``(ffi, lib, mode)``: the library built under ``build_dir`` (or found there), loaded; without
    ``vector``, its lanes on libm (what a machine without libmvec builds)."""
    flags, api, libs = library_flags(vector)
    return load_library("heli_plant/csrc (the compiled plant)", Path(build_dir), "libheli_plant.so",
                        SOURCES + LANE_SOURCES, HEADERS[:1], HEADERS, (CSRC,), flags, api, libs)


def load():
    """``(ffi, lib)`` of the compiled plant, built if needed (once per process); BuildError says why not.
    Where the build with libmvec fails (its library missing, say), the library without it serves, and
    VECTOR_NOTE says why."""
    global _LOADED, LOAD_MODE, VECTOR_NOTE
    if _LOADED is None:
        try:
            ffi, lib, mode = build()
        except BuildError as exc:
            if not vector_math()[1]:
                raise
            ffi, lib, mode = build(vector=False)
            VECTOR_NOTE = str(exc)
        _LOADED, LOAD_MODE = (ffi, lib), mode
    return _LOADED


_PARAM_FIELDS = ("kf", "m_f", "m_b", "m_w", "l_h", "l_a", "l_w", "g", "j_e", "j_p", "j_t", "mu_e", "mu_p", "mu_t",
                 "coulomb_e", "coulomb_p", "coulomb_t", "friction_smoothing", "rotor_tau", "v_max",
                 "elevation_min", "elevation_max", "pitch_limit")
_BRENTARI_FIELDS = ("c_lambda", "b_lambda", "a_eps1", "a_eps2", "c_eps", "b_eps", "a_theta", "c_theta", "b_theta")


def _fill(ffi, p: RigParams):
    hp = ffi.new("hp_params *")
    hp.model = MODEL_IDS[p.model]
    hp.substeps = p.substeps
    for name in _PARAM_FIELDS:
        setattr(hp, name, float(getattr(p, name)))
    lin = linear_coefficients(p)
    hp.b1, hp.b2, hp.b3, hp.v_op = lin.b1, lin.b2, lin.b3, lin.v_op
    for name in _BRENTARI_FIELDS:
        setattr(hp, name, float(getattr(p.brentari, name)))
    return hp


class _StateList(list):
    """A copy of the plant's state whose item assignments also go to the C state they came from."""

    __slots__ = ("_x",)

    def __init__(self, x, values) -> None:
        super().__init__(values)
        self._x = x

    def __setitem__(self, i, v) -> None:
        super().__setitem__(i, v)
        n = len(self)
        for k in range(n)[i] if isinstance(i, slice) else (i % n,):
            self._x[k] = list.__getitem__(self, k)


class CompiledPlant(PlantCommon):
    """One rig's plant in C memory, with ``models.Plant``'s interface: ``step``, ``reset``, ``state``,
    ``angles``, ``rates``, the fault hooks (``thrust_front``/``thrust_back``, ``extra_viscous``/
    ``extra_coulomb``), ``set_rotor_voltages``; ``derivatives`` for the tests."""

    core = "c"

    def __init__(self, params: RigParams) -> None:
        self.params = p = validate(params)
        if p.model not in MODEL_IDS:
            raise PlantError(f"rig model {p.model!r} is not one of {', '.join(sorted(MODEL_IDS))}")
        self._ffi, self._lib = ffi, lib = load()
        self._pl = pl = ffi.new("hp_plant *")
        if lib.hp_init(pl, _fill(ffi, p)) != 0:   # pragma: no cover - validate() refused these already
            raise PlantError(f"{p.model}: the compiled plant refused the rig's parameters")
        self.name = p.model
        self.n_states = pl.n_states
        self.has_stops = bool(pl.has_stops)
        self.saturates = bool(pl.saturates)
        self._x = pl.x
        self._hp_step = lib.hp_step
        self._emin, self._emax, self._plim = p.elevation_min, p.elevation_max, p.pitch_limit
        self.thrust_front = p.kf_front_scale
        self.thrust_back = p.kf_back_scale
        self.reset()

    # -- the fault hooks, in the C struct ------------------------------------------------------
    @property
    def thrust_front(self) -> float:
        return self._pl.thrust_front

    @thrust_front.setter
    def thrust_front(self, v: float) -> None:
        self._pl.thrust_front = v

    @property
    def thrust_back(self) -> float:
        return self._pl.thrust_back

    @thrust_back.setter
    def thrust_back(self, v: float) -> None:
        self._pl.thrust_back = v

    @property
    def extra_viscous(self) -> tuple[float, float, float]:
        return tuple(self._pl.extra_viscous)

    @extra_viscous.setter
    def extra_viscous(self, v) -> None:
        self._pl.extra_viscous = [float(a) for a in v]

    @property
    def extra_coulomb(self) -> tuple[float, float, float]:
        return tuple(self._pl.extra_coulomb)

    @extra_coulomb.setter
    def extra_coulomb(self, v) -> None:
        self._pl.extra_coulomb = [float(a) for a in v]

    # -- state --------------------------------------------------------------------------------
    @property
    def state(self) -> list[float]:
        """The state vector ``x = [eps, rho, lam, deps, drho, dlam, ...]``, as a list that writes an
        item set on it through to the plant (as the reference's own list is its state)."""
        return _StateList(self._x, self._ffi.unpack(self._x, self.n_states))

    @state.setter
    def state(self, x) -> None:
        if len(x) != self.n_states:
            raise PlantError(f"{self.name}: a state of {len(x)} values, the model has {self.n_states}")
        for i, v in enumerate(x):
            self._x[i] = v

    @property
    def t(self) -> float:
        return self._pl.t

    @t.setter
    def t(self, v: float) -> None:
        self._pl.t = v

    @property
    def rotor_voltages(self) -> tuple[float, float]:
        """Effective (lagged) motor voltages; without lag, 0, 0 (the inputs act at once)."""
        return (self._x[6], self._x[7]) if self.n_states >= 8 else (0.0, 0.0)

    def reset(self, elevation: float | None = None, pitch: float = 0.0, travel: float = 0.0) -> None:
        """Put the beam at rest at the given angles (rad); extra states (rotor lag) at zero."""
        eps, rho, lam = self._reset_angles(elevation, pitch, travel)
        self.state = [eps, rho, lam] + [0.0] * (self.n_states - 3)
        self._pl.t = 0.0

    # -- dynamics ---------------------------------------------------------------------------------
    def step(self, v_front: float, v_back: float, dt: float, d_eps: float = 0.0, d_rho: float = 0.0) -> None:
        """Advance by ``dt`` seconds holding the voltages (zero-order hold)."""
        r = self._hp_step(self._pl, v_front, v_back, dt, d_eps, d_rho)
        if r:
            raise PlantError(self._why(r, v_front, v_back, dt, d_eps, d_rho))

    def run(self, v_front, v_back, dt):
        """Step after step from the state as it is, voltage ``v_front[i]``/``v_back[i]`` held for
        ``dt[i]``: the angles before the first and after each step, an (n + 1, 3) array (replay's path:
        one call, no Python between the steps)."""
        ffi = self._ffi
        vf = np.ascontiguousarray(v_front, dtype=np.float64)
        vb = np.ascontiguousarray(v_back, dtype=np.float64)
        h = np.ascontiguousarray(dt, dtype=np.float64)
        n = len(h)
        if not len(vf) == len(vb) == n:
            raise PlantError(f"{self.name}: run: {len(vf)} front and {len(vb)} back voltages for {n} steps")
        out = np.empty((n + 1, 3))
        out[0] = self.angles
        code = ffi.new("int *")
        if n:
            done = self._lib.hp_run(self._pl, n, ffi.from_buffer("double[]", vf), ffi.from_buffer("double[]", vb),
                                    ffi.from_buffer("double[]", h), ffi.from_buffer("double[]", out[1:]), code)
            if done < n:
                raise PlantError(self._why(code[0], float(vf[done]), float(vb[done]), float(h[done]), 0.0, 0.0))
        return out

    def derivatives(self, x, v_front: float, v_back: float, d_eps: float, d_rho: float) -> list[float]:
        """The model's derivatives at state ``x`` (the friction of the last step's sub-step length)."""
        ffi = self._ffi
        dx = ffi.new("double[]", self.n_states)
        self._lib.hp_derivatives(self._pl, ffi.new("double[]", [float(v) for v in x]), v_front, v_back,
                                 d_eps, d_rho, dx)
        return ffi.unpack(dx, self.n_states)

    def _why(self, r: int, v_front, v_back, dt, d_eps, d_rho) -> str:
        return _message(self.name, r, self.state, self._ffi.unpack(self._pl.x_bad, self.n_states),
                        v_front, v_back, dt, d_eps, d_rho)


def _message(name: str, r: int, x, x_bad, v_front, v_back, dt, d_eps, d_rho) -> str:
    """The reference's PlantError message for hp_step's code ``r`` (``x`` the state it kept, ``x_bad``
    the state a diverged step reached)."""
    if r == 1:
        return f"{name}: motor voltage is not finite (front {v_front!r}, back {v_back!r})"
    if r == 2:
        return f"{name}: disturbance is not finite ({d_eps!r}, {d_rho!r})"
    if r == 3:
        return f"{name}: time step must be > 0, got {dt!r}"
    if r == 4:
        return f"{name}: state is not finite ({', '.join(f'{v:.6g}' for v in x)})"
    return f"{name}: state diverged ({', '.join(f'{v:.6g}' for v in x_bad)})"


class PlantBatch:
    """Many compiled plants stepped in one call (``hp_step_batch``): a batch of drawn rigs, or one rig
    from many states.  All of one state size (the same model, with or without rotor lag).  Full plants
    step in vector lanes, equal to ``CompiledPlant``'s steps to rounding (docs/plant.md); ``width``:
    the lanes at most that many bits wide (how the tests run the narrower paths a CPU also has)."""

    def __init__(self, rigs, width: int = 512) -> None:
        self.width = width
        rigs = [validate(p) for p in rigs]
        if not rigs:
            raise PlantError("a plant batch needs at least one rig")
        self._ffi, self._lib = ffi, lib = load()
        self.n = n = len(rigs)
        self._pls = pls = ffi.new("hp_plant[]", n)
        for i, p in enumerate(rigs):
            if p.model not in MODEL_IDS or lib.hp_init(pls + i, _fill(ffi, p)) != 0:
                raise PlantError(f"plant {i} of {n}: rig model {p.model!r} cannot be compiled")
            pls[i].thrust_front = p.kf_front_scale
            pls[i].thrust_back = p.kf_back_scale
        sizes = {pls[i].n_states for i in range(n)}
        if len(sizes) != 1:
            raise PlantError(f"a plant batch is of one state size; these rigs have {sorted(sizes)}")
        self.n_states = sizes.pop()
        self.rigs = rigs
        self._codes = ffi.new("int[]", n)
        self.states = np.array([CompiledPlant(p).state for p in rigs])   # each at rest, as a plant starts

    @property
    def states(self) -> np.ndarray:
        """An (n, n_states) copy of the plants' states."""
        ffi, pls, m = self._ffi, self._pls, self.n_states
        return np.array([ffi.unpack(pls[i].x, m) for i in range(self.n)])

    @states.setter
    def states(self, x) -> None:
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (self.n, self.n_states):
            raise PlantError(f"plant batch: states of shape {x.shape}, the batch is ({self.n}, {self.n_states})")
        for i in range(self.n):
            self._pls[i].x[0:self.n_states] = x[i].tolist()

    @property
    def times(self) -> np.ndarray:
        return np.array([self._pls[i].t for i in range(self.n)])

    def step(self, v_front, v_back, dt: float, d_eps=None, d_rho=None) -> None:
        """Each plant ``i`` one step of ``dt`` with ``v_front[i]``, ``v_back[i]`` (and disturbances, if
        given); a PlantError names the first plant that could not step (the others have stepped)."""
        ffi = self._ffi
        n = self.n
        arrays = [np.ascontiguousarray(a, dtype=np.float64) for a in (v_front, v_back)]
        dist = [None if a is None else np.ascontiguousarray(a, dtype=np.float64) for a in (d_eps, d_rho)]
        for a in arrays + [a for a in dist if a is not None]:
            if a.shape != (n,):
                raise PlantError(f"plant batch: an input of shape {a.shape} for {n} plants")
        bufs = [ffi.from_buffer("double[]", a) for a in arrays]
        dbufs = [ffi.NULL if a is None else ffi.from_buffer("double[]", a) for a in dist]
        if self._lib.hp_step_batch_at(self.width, self._pls, n, bufs[0], bufs[1], dt, dbufs[0], dbufs[1],
                                      self._codes):
            i = next(k for k in range(n) if self._codes[k])
            pl, m = self._pls[i], self.n_states
            de = 0.0 if dist[0] is None else float(dist[0][i])
            dr = 0.0 if dist[1] is None else float(dist[1][i])
            why = _message(self.rigs[i].model, self._codes[i], ffi.unpack(pl.x, m), ffi.unpack(pl.x_bad, m),
                           float(arrays[0][i]), float(arrays[1][i]), dt, de, dr)
            raise PlantError(f"plant {i} of {n}: {why}")


class Trials:
    """``K`` copies of one rig's plant, each set to one trial's parameters, replayed over segments of a
    record in one call (``hp_simulate``): identification's batch, on the rig's equations (full plants in
    vector lanes, equal to the single path to rounding; ``width`` as PlantBatch's)."""

    def __init__(self, rig: RigParams, K: int, width: int = 512) -> None:
        self.width = width
        self.rig = p = validate(rig)
        self._ffi, self._lib = ffi, lib = load()
        self.K = K
        self._pls = pls = ffi.new("hp_plant[]", K)
        hp = _fill(ffi, p)
        for k in range(K):
            lib.hp_init(pls + k, hp)
            pls[k].thrust_front = p.kf_front_scale
            pls[k].thrust_back = p.kf_back_scale

    def set_full_lumped(self, k: int, j_p: float, j_e: float, t_g: float, kf_front: float, kf_back: float,
                        mu, coulomb, rotor_tau: float) -> None:
        """Trial ``k`` of the full model from identification's lumped parameters (hp_set_full_lumped)."""
        if self._lib.hp_set_full_lumped(self._pls + k, j_p, j_e, t_g, kf_front, kf_back, [float(v) for v in mu],
                                        [float(v) for v in coulomb], rotor_tau) != 0:
            raise PlantError(f"{self.rig.model}: lumped parameters are the full model's")

    def set_brentari(self, k: int, coefficients: dict, thrust_front: float, thrust_back: float) -> None:
        """Trial ``k`` of the brentari model: its coefficients (BrentariParams' names) and thrust factors."""
        pl = self._pls[k]
        for name in _BRENTARI_FIELDS:
            setattr(pl.p, name, float(coefficients[name]))
        pl.thrust_front, pl.thrust_back = thrust_front, thrust_back

    def n_states(self, k: int) -> int:
        return self._pls[k].n_states

    def replay(self, v_front, v_back, dt, x0, rec) -> np.ndarray:
        """Angles (3, nrec, nseg, K): segment ``s`` under trial ``k`` from state ``x0[k, s]`` (K, nseg, 8),
        voltages ``v_front[s, i]``, ``v_back[s, i]`` held for ``dt[s, i]``, taken after the rows ``rec``
        (1..L-1, increasing); NaN from where a trial's segment diverged."""
        ffi = self._ffi
        vf = np.ascontiguousarray(v_front, dtype=np.float64)
        vb = np.ascontiguousarray(v_back, dtype=np.float64)
        h = np.ascontiguousarray(dt, dtype=np.float64)
        x = np.ascontiguousarray(x0, dtype=np.float64)
        r = np.ascontiguousarray(rec, dtype=np.intc)
        nseg, L = vf.shape
        if vb.shape != (nseg, L) or h.shape != (nseg, L - 1) or x.shape != (self.K, nseg, 8):
            raise PlantError(f"trials: voltages {vf.shape} {vb.shape}, steps {h.shape} and states {x.shape} "
                             f"do not fit {self.K} trials of {nseg} segments of {L} rows")
        if r.size and not (r[0] >= 1 and r[-1] <= L - 1 and np.all(np.diff(r) > 0)):
            raise PlantError(f"trials: the recorded rows must increase within 1..{L - 1}")
        out = np.empty((3, r.size, nseg, self.K))
        if out.size:
            self._lib.hp_simulate_at(self.width, self._pls, self.K, nseg, L, ffi.from_buffer("double[]", vf),
                                  ffi.from_buffer("double[]", vb), ffi.from_buffer("double[]", h),
                                  ffi.from_buffer("double[]", x), ffi.from_buffer("int[]", r), r.size,
                                  ffi.from_buffer("double[]", out))
        return out


def lanes_summary() -> dict:
    """What the batch paths ran on, for a report: the lanes' vector width in bits (0: libm, one lane at a
    time), and why, where the vector build was wanted and failed."""
    return {"width_bits": load()[1].hp_lanes_width(), "vector_math_note": VECTOR_NOTE}


def compiled_available() -> str | None:
    """None when the compiled plant loads here, else the one line that says why not."""
    return unavailable(load)


def make_compiled_or_reference(params: RigParams):
    """The compiled plant; where it cannot be built, the Python reference, said once on stderr."""
    global _WARNED
    why = compiled_available()
    if why is None:
        return CompiledPlant(params)
    if not _WARNED:
        _WARNED = True
        print(f"rig plant: the compiled plant is unavailable ({why}); stepping the Python reference models "
              "(slower, the same numbers; rig_summary.json plant says which ran)", file=sys.stderr)
    return MODEL_CLASSES[params.model](params)
