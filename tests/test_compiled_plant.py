"""The compiled plant (heli_plant/csrc/heli_plant.c) against the reference models (heli_plant/models.py).

The C keeps the reference's arithmetic operation for operation, so the two agree to the last bit; the
tests ask what the issue asks (1e-12 relative a step; a whole flight's telemetry), and the flights ask
for byte-identical files, which the shared arithmetic makes exact.
"""
from __future__ import annotations

import filecmp
import json
import math
import random
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from heli_plant.cbuild import BuildError, compile_once, compiler
from heli_plant.compiled import CFLAGS, CSRC, SOURCES, CompiledPlant, PlantBatch, compiled_available
from heli_plant.models import MODEL_CLASSES, PlantError, make_plant
from heli_plant.params import RigConfigError, RigParams, load_rig_file
from heli_hil.cli import main
from tests._cores import assert_cppcheck_clean, in_ci
from tests._procs import REPO
from tests._runs import RIGS, summary

# (in CI, where ./dev test has a C compiler, a plant that cannot be built fails the tests instead)
pytestmark = pytest.mark.skipif(compiled_available() is not None and not in_ci(),
                                reason=f"the compiled plant cannot be built here: {compiled_available()}")

P0 = RigParams()
#: the variants of each model the envelope covers: rotor lag on and off, sub-steps, Coulomb friction
#: (its tanh through the sign changes), a rig with unequal rotors
VARIANTS = {
    "lag": {},
    "no-lag": {"rotor_tau": 0.0},
    "substeps-3": {"substeps": 3},
    "coulomb": {"coulomb_e": 0.02, "coulomb_p": 0.01, "coulomb_t": 0.05},
    "unequal-rotors": {"kf_front_scale": 0.92, "kf_back_scale": 1.04},
}
CASES = [(m, v) for m in sorted(MODEL_CLASSES) for v in VARIANTS]


def _pair(model: str, variant: str):
    p = P0.with_(model=model, **VARIANTS[variant])
    return make_plant(p, core="c"), make_plant(p, core="python")


def _random_state(rnd: random.Random, n: int, p: RigParams) -> list[float]:
    """A state anywhere in the envelope and a little past it: beyond the stops, rates through zero
    (where Coulomb friction changes sign), rotor voltages past the saturation."""
    span = 1.3
    x = [rnd.uniform(span * p.elevation_min, span * p.elevation_max), rnd.uniform(-span, span) * p.pitch_limit,
         rnd.uniform(-7.0, 7.0)]
    x += [rnd.choice((rnd.uniform(-3.0, 3.0), rnd.uniform(-0.05, 0.05), 0.0)) for _ in range(3)]
    x += [rnd.uniform(-30.0, 30.0) for _ in range(n - 6)]
    return x


def _close(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-12)


@pytest.mark.parametrize("model,variant", CASES, ids=[f"{m}-{v}" for m, v in CASES])
def test_each_compiled_step_equals_the_reference_step_from_random_states(model, variant):
    c, r = _pair(model, variant)
    assert c.core == "c" and r.core == "python" and c.n_states == r.n_states
    rnd = random.Random(f"{model}-{variant}")
    faults = {"thrust": [(1.0, 1.0), (0.7, 1.0), (1.0, 0.0)],
              "friction": [((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), ((0.1, 0.0, 0.5), (0.02, 0.0, 0.1))]}
    worst = 0
    for case in range(1500):
        x = _random_state(rnd, c.n_states, c.params)
        tf, tb = rnd.choice(faults["thrust"])
        xv, xc = rnd.choice(faults["friction"])
        vf = rnd.choice((rnd.uniform(-30.0, 30.0), rnd.uniform(5.0, 10.0)))
        vb = rnd.choice((rnd.uniform(-30.0, 30.0), rnd.uniform(5.0, 10.0)))
        dt = rnd.choice((0.001, 0.002, rnd.uniform(1e-4, 0.02)))
        de, dr = rnd.choice(((0.0, 0.0), (rnd.uniform(-2, 2), rnd.uniform(-2, 2))))
        for pl in (c, r):
            pl.state = list(x)
            pl.thrust_front, pl.thrust_back = tf, tb
            pl.extra_viscous, pl.extra_coulomb = xv, xc
            pl.step(vf, vb, dt, de, dr)
        a, b = c.state, r.state
        assert all(_close(u, v) for u, v in zip(a, b)), (case, x, vf, vb, dt, a, b)
        worst = max(worst, sum(u != v for u, v in zip(a, b)))
    # and, as the C keeps the reference's arithmetic, the same doubles (docs/plant.md)
    assert worst == 0, f"{model} {variant}: up to {worst} values of a state not bit-equal"


@pytest.mark.parametrize("model", sorted(MODEL_CLASSES))
def test_a_long_run_of_steps_stays_with_the_reference(model):
    """Errors do not grow over 20,000 steps of changing voltages (what a flight does)."""
    c, r = _pair(model, "lag")
    rnd = random.Random(model)
    for pl in (c, r):
        pl.reset()
    for k in range(20_000):
        vf = vb = 8.0 + rnd.uniform(-2.0, 2.0)
        if k % 2000 >= 1000:
            vf, vb = rnd.uniform(-30.0, 30.0), rnd.uniform(-30.0, 30.0)
        c.step(vf, vb, 0.001)
        r.step(vf, vb, 0.001)
    assert all(_close(u, v) for u, v in zip(c.state, r.state)), (c.state, r.state)
    assert c.t == r.t


@pytest.mark.parametrize("model", sorted(MODEL_CLASSES))
def test_the_batch_path_equals_the_single_path_step_for_step(model):
    rnd = random.Random(model)
    rigs = [P0.with_(model=model, kf_front_scale=rnd.uniform(0.9, 1.1), mu_e=rnd.uniform(0.03, 0.08))
            for _ in range(64)]
    batch = PlantBatch(rigs)
    singles = [CompiledPlant(p) for p in rigs]
    x0 = np.array([_random_state(rnd, batch.n_states, P0) for _ in rigs])
    batch.states = x0
    for pl, x in zip(singles, x0):
        pl.state = list(x)
    for _ in range(200):
        vf = np.array([rnd.uniform(-25.0, 25.0) for _ in rigs])
        vb = np.array([rnd.uniform(-25.0, 25.0) for _ in rigs])
        batch.step(vf, vb, 0.002)
        for pl, a, b in zip(singles, vf, vb):
            pl.step(float(a), float(b), 0.002)
        assert np.array_equal(batch.states, np.array([pl.state for pl in singles]))


def test_the_batch_names_the_plant_that_failed_and_steps_the_others():
    batch = PlantBatch([P0, P0, P0])
    with pytest.raises(PlantError, match=r"plant 1 of 3: full: motor voltage is not finite"):
        batch.step(np.array([7.5, math.nan, 7.5]), np.array([7.5, 7.5, 7.5]), 0.001)
    t = batch.times
    assert t[0] == t[2] == 0.001 and t[1] == 0.0


def test_run_equals_step_by_step():
    c = make_plant(P0, core="c")
    rnd = np.random.default_rng(3)
    vf, vb = rnd.uniform(0.0, 15.0, 3000), rnd.uniform(0.0, 15.0, 3000)
    dt = rnd.uniform(0.001, 0.003, 3000)
    c.reset()
    got = c.run(vf, vb, dt)
    c.reset()
    want = [c.angles]
    for a, b, h in zip(vf, vb, dt):
        c.step(float(a), float(b), float(h))
        want.append(c.angles)
    assert np.array_equal(got, np.array(want))


@pytest.mark.parametrize("bad,match", [
    ((math.nan, 7.5, 0.001, 0.0, 0.0), r"full: motor voltage is not finite \(front nan, back 7.5\)"),
    ((7.5, 7.5, 0.001, math.inf, 0.0), r"full: disturbance is not finite \(inf, 0.0\)"),
    ((7.5, 7.5, 0.0, 0.0, 0.0), r"full: time step must be > 0, got 0.0"),
])
def test_bad_inputs_are_the_references_errors_and_change_nothing(bad, match):
    c, r = _pair("full", "lag")
    for pl in (c, r):
        before = list(pl.state)
        with pytest.raises(PlantError, match=match):
            pl.step(*bad)
        assert pl.state == before and pl.t == 0.0


def test_a_state_not_finite_before_the_step_is_the_references_error():
    c, r = _pair("full", "lag")
    msgs = []
    for pl in (c, r):
        x = pl.state
        x[4] = math.nan
        pl.state = x
        with pytest.raises(PlantError) as exc:
            pl.step(7.5, 7.5, 0.001)
        msgs.append(str(exc.value))
    assert msgs[0] == msgs[1] and "state is not finite" in msgs[0]


def test_a_diverged_state_is_said_and_not_kept():
    c, r = _pair("paper-linear", "lag")
    msgs = []
    for pl in (c, r):
        pl.state = [0.0, 0.0, 0.0, 1e308, -1e308, 0.0]   # finite, and its sum too
        before = list(pl.state)
        with pytest.raises(PlantError) as exc:
            pl.step(1e308, -1e308, 10.0)
        msgs.append(str(exc.value))
        assert pl.state == before
    assert msgs[0] == msgs[1] and "state diverged" in msgs[0]


def test_the_rig_file_chooses_the_implementation(tmp_path):
    f = tmp_path / "rig.toml"
    f.write_text((RIGS / "quanser.toml").read_text().replace("[rig]\n", '[rig]\nplant = "python"\n', 1))
    assert make_plant(load_rig_file(f)).core == "python"
    assert make_plant(load_rig_file(RIGS / "quanser.toml")).core == "c"
    f.write_text((RIGS / "quanser.toml").read_text().replace("[rig]\n", '[rig]\nplant = "fortran"\n', 1))
    with pytest.raises(RigConfigError, match=r"rig.toml: \[rig\]: plant: 'fortran' is not one of auto, c, python"):
        load_rig_file(f)


def test_without_a_compiler_the_rig_says_so_in_one_line_and_flies_the_reference(tmp_path):
    """A fresh process whose C compiler is missing: the library (cached by a hash that includes the
    compiler) cannot be built, the rig says what is missing once, and steps the reference."""
    code = ("from heli_plant.models import make_plant; from heli_plant.params import RigParams; "
            "p = make_plant(RigParams()); q = make_plant(RigParams()); print(p.core, q.core)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO,
                       env={"PATH": "/nonexistent", "CC": "no-such-cc", "PYTHONDONTWRITEBYTECODE": "1"})
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["python", "python"]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "compiled plant is unavailable" in lines[0] and "no-such-cc" in lines[0], r.stderr


def test_a_build_directory_that_cannot_be_written_is_a_build_error_in_one_line(tmp_path):
    """A checkout the process cannot write (a guest's read-only root, an install without write access)
    is what a missing compiler is: BuildError naming the directory, which the rig says in one line before
    it steps the reference; never an OSError out of the rig.  (A path under a regular file: root writes
    through permission bits.)"""
    blocker = tmp_path / "not-a-directory"
    blocker.write_text("")
    out = blocker / "key" / "libheli_plant.so"
    with pytest.raises(BuildError, match=r"^the plant: cannot write the build into .*not-a-directory/key: "):
        compile_once(compiler(), out, SOURCES, ("-fPIC", "-shared"), (CSRC,), CFLAGS, "the plant")
    assert not out.exists()


def test_the_source_compiles_clean_as_c99_pedantic_with_no_globals_and_cppcheck_clean(tmp_path):
    cc = compiler()
    obj = tmp_path / "heli_plant.o"
    r = subprocess.run([cc, *CFLAGS, "-Wpedantic", f"-I{CSRC}", "-c", str(SOURCES[0]), "-o", str(obj)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    nm = shutil.which("nm")
    if nm is not None:
        syms = subprocess.run([nm, str(obj)], capture_output=True, text=True, check=True).stdout.split("\n")
        data = [s for s in syms if re.search(r" [BbCDdGgSs] ", s)]
        assert data == [], f"global or static data: {data}"
        undef = {s.split()[-1] for s in syms if re.search(r"^\s+U ", s)}
        # libm's (sincos: the compiler's merge of a sin and a cos of one angle), and memcpy for a struct copy
        assert undef <= {"sin", "cos", "sincos", "tanh", "pow", "memcpy"}, f"needs {sorted(undef)}"
    assert_cppcheck_clean((CSRC,), (CSRC,))


CONFIGS = sorted(p for p in (REPO / "configs").glob("*.toml"))


@pytest.mark.parametrize("cfg", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_a_lockstep_flight_on_the_compiled_plant_writes_the_references_files(tmp_path, cfg):
    """Every shipped controller, 60 s of paper-attitude on the full rig: telemetry.csv and the rig's log
    byte for byte the same whichever implementation stepped the plant."""
    ref_rig = tmp_path / "python-plant.toml"
    ref_rig.write_text((RIGS / "quanser.toml").read_text().replace("[rig]\n", '[rig]\nplant = "python"\n', 1))
    runs = {}
    for name, rig in (("c", RIGS / "quanser.toml"), ("python", ref_rig)):
        d = tmp_path / name
        assert main(["run", str(cfg), "--scenario", "paper-attitude", "--duration", "60", "--sim-rig", str(rig),
                     "--log-dir", str(d)]) == 0
        runs[name] = d
    for name, d in runs.items():
        assert summary(d)["exit_reason"] == "duration" and summary(d)["rig_plant"] == name
        assert json.loads((d / "rig_summary.json").read_text())["plant"] == name
    for f in ("telemetry.csv", "rig_log.csv"):
        assert filecmp.cmp(runs["c"] / f, runs["python"] / f, shallow=False), f
