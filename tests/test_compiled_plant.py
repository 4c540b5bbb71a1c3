"""The compiled plant (heli_plant/csrc/heli_plant.c) against the reference models (heli_plant/models.py).

The C keeps the reference's arithmetic operation for operation, so the two agree to the last bit; the
tests ask what the issue asks (1e-12 relative a step; a whole flight's telemetry), and the flights ask
for byte-identical files, which the shared arithmetic makes exact.
"""
from __future__ import annotations

import filecmp
import json
import math
import os
import random
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from heli_plant.cbuild import BuildError, compile_once, compiler
from heli_plant.compiled import CFLAGS, CSRC, SOURCES, CompiledPlant, PlantBatch, Trials, compiled_available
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


def _batch_rigs(rnd: random.Random, model: str, n: int) -> list[RigParams]:
    """``n`` rigs of one model and state size, each its own: thrust, viscous and Coulomb friction (one in
    four without any friction at all, where the lanes step a friction of zero; one in three without
    Coulomb friction), a few with three RK4 sub-steps."""
    rigs = []
    for _ in range(n):
        coulomb = rnd.choice((0.0, rnd.uniform(0.0, 0.03), rnd.uniform(0.0, 0.3)))
        mu = [rnd.choice((0.0, rnd.uniform(0.03, 0.08))), rnd.uniform(0.02, 0.06), rnd.uniform(0.1, 0.3)]
        if rnd.random() < 0.25:
            mu, coulomb = [0.0, 0.0, 0.0], 0.0
        rigs.append(P0.with_(model=model, kf_front_scale=rnd.uniform(0.9, 1.1), kf_back_scale=rnd.uniform(0.9, 1.1),
                             mu_e=mu[0], mu_p=mu[1], mu_t=mu[2], coulomb_e=coulomb, coulomb_p=coulomb / 3,
                             coulomb_t=coulomb, substeps=rnd.choice((1, 1, 1, 3))))
    return rigs


def _step_apart_and_together(batch, singles, rnd, steps, dt_choices):
    """``steps`` steps of the batch and of each plant alone from the same states (the batch's own before
    each step; every other step fresh random states across the envelope, past the stops and the
    saturation), with random voltages and disturbances; the worst relative difference and how many
    values differed at all."""
    worst, differ = 0.0, 0
    for step in range(steps):
        x = batch.states
        if step % 2:
            x = np.array([_random_state(rnd, batch.n_states, P0) for _ in singles])
            batch.states = x
        for pl, xi in zip(singles, x):
            pl.state = list(xi)
        vf = np.array([rnd.choice((rnd.uniform(-30.0, 30.0), rnd.uniform(5.0, 10.0))) for _ in singles])
        vb = np.array([rnd.choice((rnd.uniform(-30.0, 30.0), rnd.uniform(5.0, 10.0))) for _ in singles])
        de = np.array([rnd.uniform(-2.0, 2.0) for _ in singles])
        dr = np.array([rnd.uniform(-2.0, 2.0) for _ in singles])
        dt = rnd.choice(dt_choices)
        batch.step(vf, vb, dt, de, dr)
        for pl, a, b, e, r in zip(singles, vf, vb, de, dr):
            pl.step(float(a), float(b), dt, float(e), float(r))
        got, want = batch.states, np.array([pl.state for pl in singles])
        for u, v in zip(got.ravel(), want.ravel()):
            assert _close(u, v), (step, u, v)
        # relative to the value, or to 1 below it (as _close: a rate of 1e-8 may differ by 1e-18)
        worst = max(worst, float(np.max(np.abs(got - want) / np.maximum(np.abs(want), 1.0))))
        differ += int(np.sum(got != want))
    return worst, differ


def _widths() -> list[int]:
    """The lanes' vector widths this CPU runs (hp_lanes_width and every narrower one; 128 alone where
    the build has no vector math)."""
    from heli_plant.compiled import load
    have = load()[1].hp_lanes_width()
    return [w for w in (128, 256, 512) if w <= max(have, 128)]


@pytest.mark.parametrize("width", [128, 256, 512])
@pytest.mark.parametrize("model", sorted(MODEL_CLASSES))
def test_the_batch_path_equals_the_single_path_step_for_step(model, width):
    """Each plant of a batch, one step at a time from the same state, is the single path's to 1e-12
    relative, at each vector width the CPU has: the full model's lanes run the single path's arithmetic
    with libmvec's sin, cos and tanh (within 4 ulp of libm's), so they differ at most in the last bits;
    the other models take the single path, to the bit."""
    if width not in _widths():
        pytest.skip(f"this CPU's lanes are narrower than {width} bits")
    rnd = random.Random(model)
    rigs = _batch_rigs(rnd, model, 61)        # seven blocks of eight and a part block
    batch = PlantBatch(rigs, width=width)
    singles = [CompiledPlant(p) for p in rigs]
    worst, differ = _step_apart_and_together(batch, singles, rnd, 200, (0.001, 0.002, 0.0137))
    assert [pl.t for pl in singles] == batch.times.tolist()
    if model != "full":
        assert differ == 0, f"{model}: {differ} values not bit-equal on the single path"
    assert worst < 1e-12


def test_a_long_batch_run_stays_with_the_single_path():
    """20 s of 1 kHz flight of 16 full rigs, side by side and one by one: the last bits the lanes' libmvec
    calls differ by do not grow into the angles (1e-9 rad, the flights' bound)."""
    rnd = random.Random(7)
    rigs = _batch_rigs(rnd, "full", 16)
    batch = PlantBatch(rigs)
    singles = [CompiledPlant(p) for p in rigs]
    v_op = 7.5
    for k in range(20_000):
        vf = np.array([v_op + 2.0 * math.sin(0.001 * k * (1 + i % 5)) for i in range(16)])
        vb = np.array([v_op + 2.0 * math.cos(0.0013 * k * (1 + i % 3)) for i in range(16)])
        batch.step(vf, vb, 0.001)
        for pl, a, b in zip(singles, vf, vb):
            pl.step(float(a), float(b), 0.001)
    got, want = batch.states[:, :3], np.array([pl.state[:3] for pl in singles])
    assert np.abs(got - want).max() < 1e-9


def test_the_lanes_run_on_vector_math_where_the_build_has_it():
    """Where the compiler says libmvec is there (GCC, x86-64, glibc 2.35 or later: compiled.vector_math),
    the library this process loaded links it, its lanes run at a vector width and it calls libmvec's
    vector sin, cos and tanh; elsewhere the lanes say they do not (0)."""
    from heli_plant import compiled
    _ffi, lib = compiled.load()
    width = lib.hp_lanes_width()
    if not compiled.vector_math()[1]:
        assert width == 0
        return
    assert compiled.VECTOR_NOTE is None and width in (128, 256, 512)
    maps = Path("/proc/self/maps")
    nm = shutil.which("nm")
    if not maps.exists() or nm is None:
        pytest.skip("no /proc/self/maps or no nm to read the loaded library with")
    # a mapping's path (the sixth field), " (deleted)" after it where a process building the same cache
    # entry at once replaced the file (with the same build: the path now holds its twin)
    paths = (line.split(maxsplit=5)[-1].removesuffix(" (deleted)") for line in maps.read_text().splitlines()
             if len(line.split(maxsplit=5)) == 6)
    loaded = {p for p in paths
              if p.startswith(str(compiled.BUILD)) and re.search(r"(_heli_plant_cffi[^/]*|libheli_plant)\.so$", p)}
    assert loaded, "the compiled plant's library is not mapped into this process"
    for so in loaded:
        syms = subprocess.run([nm, "-D", "--undefined-only", so], capture_output=True, text=True).stdout
        for f in ("sin", "cos", "tanh"):
            assert re.search(rf"_ZGV[bcde]N\d+v_{f}\b", syms), f"no vector {f} in {so}"


def test_a_build_whose_libmvec_will_not_link_flies_the_lanes_on_libm(tmp_path):
    """A compiler that says libmvec is there but whose link of it fails (a broken install, another
    libc's sysroot): the plant still loads, its lanes on libm (width 0), and compiled.VECTOR_NOTE says
    why; a fresh process through the whole build."""
    cc = compiler()
    wrapper = tmp_path / "cc"
    wrapper.write_text(f"""#!/bin/sh
# the system compiler, except that -lmvec does not link (and another --version: its own cache key)
for a in "$@"; do
  if [ "$a" = "--version" ]; then echo "mvec-less wrapper"; exec "{cc}" --version; fi
  if [ "$a" = "-lmvec" ]; then echo "ld: cannot find -lmvec" >&2; exit 1; fi
done
exec "{cc}" "$@"
""")
    wrapper.chmod(0o755)
    code = ("from heli_plant import compiled; from heli_plant.models import make_plant; "
            "from heli_plant.params import RigParams; ffi, lib = compiled.load(); p = make_plant(RigParams()); "
            "print(p.core, lib.hp_lanes_width()); print(compiled.VECTOR_NOTE)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO,
                       env={**os.environ, "CC": str(wrapper)})
    assert r.returncode == 0, r.stderr
    first, note = r.stdout.splitlines()[:2]
    assert first == "c 0" and "cannot find -lmvec" in note, r.stdout


def test_on_libm_the_lanes_are_the_single_path_to_the_bit(tmp_path):
    """The library as a machine without libmvec builds it: the lanes then call libm's sin, cos and tanh,
    and as they do the single path's arithmetic operation for operation (one source of the equations,
    hp_shared.h), each lane's step is the single path's to the bit; with and without Coulomb friction
    (without, the lanes leave its zero terms out), lag and none, one and three sub-steps, from random
    states across the envelope."""
    from heli_plant import compiled
    ffi, lib, _mode = compiled.build(tmp_path, vector=False)
    assert lib.hp_lanes_width() == 0
    rnd = random.Random(11)
    for tau in (0.1, 0.0):
        rigs = [p.with_(rotor_tau=tau) for p in _batch_rigs(rnd, "full", 29)]
        pls, one = ffi.new("hp_plant[]", len(rigs)), ffi.new("hp_plant[]", len(rigs))
        for i, p in enumerate(rigs):
            for arr in (pls, one):
                assert lib.hp_init(arr + i, compiled._fill(ffi, p)) == 0
                arr[i].thrust_front, arr[i].thrust_back = p.kf_front_scale, p.kf_back_scale
        n = pls[0].n_states
        codes = ffi.new("int[]", len(rigs))
        for step in range(300):
            for i in range(len(rigs)):
                x = _random_state(rnd, n, P0) if step % 3 == 0 else ffi.unpack(pls[i].x, n)
                pls[i].x[0:n] = one[i].x[0:n] = x
            vf = [rnd.uniform(-30.0, 30.0) for _ in rigs]
            vb = [rnd.uniform(-30.0, 30.0) for _ in rigs]
            dt = rnd.choice((0.001, 0.002, 0.0137))
            lib.hp_step_batch(pls, len(rigs), vf, vb, dt, ffi.NULL, ffi.NULL, codes)
            for i in range(len(rigs)):
                assert lib.hp_step(one + i, vf[i], vb[i], dt, 0.0, 0.0) == codes[i]
                assert ffi.unpack(pls[i].x, n) == ffi.unpack(one[i].x, n), (tau, step, i)


def _segments(rnd, K: int, nseg: int, L: int, volts: float, rates: float):
    """Trials.replay's inputs: ``nseg`` segments of ``L`` rows about hover (voltages within +-``volts``,
    steps of 2 ms +-25 %), and each of ``K`` trials' start in each (elevation within +-0.3 rad, rates
    within +-``rates``, the rotors at hover)."""
    vf = 7.5 + rnd.uniform(-volts, volts, (nseg, L))
    vb = 7.5 + rnd.uniform(-volts, volts, (nseg, L))
    dt = rnd.uniform(0.0015, 0.0025, (nseg, L - 1))
    x0 = np.zeros((K, nseg, 8))
    x0[:, :, 0] = rnd.uniform(-0.3, 0.3, (K, nseg))
    x0[:, :, 3:6] = rnd.uniform(-rates, rates, (K, nseg, 3))
    x0[:, :, 6:8] = 7.5
    return vf, vb, dt, x0


def test_on_libm_the_trials_lanes_are_the_single_path_to_the_bit(tmp_path):
    """identification's batch (hp_simulate) built on libm: each trial's angles are its plant stepped row
    by row on the single path, to the bit, NaN from where it fails; across blocks of trials with large
    Coulomb friction (whose smoothing widths follow each row's step length), without any (the lanes
    leave the terms out), with and without rotor lag, a brentari trial between them (the single path)
    and trials of two sub-steps (a block of their own); a NaN row in one segment, a trial starting from
    a state that is not finite."""
    from heli_plant import compiled
    ffi, lib, _mode = compiled.build(tmp_path, vector=False)
    rnd = np.random.default_rng(9)
    rigs = ([P0.with_(coulomb_e=0.2, coulomb_p=0.3, coulomb_t=0.3, rotor_tau=(0.1, 0.0)[k % 2]) for k in range(9)]
            + [P0.with_(mu_e=rnd.uniform(0.0, 0.1)) for _ in range(9)] + [P0.with_(model="brentari")]
            + [P0.with_(substeps=2, coulomb_t=0.05) for _ in range(3)])
    K, nseg, L = len(rigs), 3, 150
    protos = ffi.new("hp_plant[]", K)
    for k, p in enumerate(rigs):
        assert lib.hp_init(protos + k, compiled._fill(ffi, p)) == 0
        protos[k].thrust_front, protos[k].thrust_back = p.kf_front_scale * rnd.uniform(0.9, 1.1), p.kf_back_scale
    vf, vb, dt, x0 = _segments(rnd, K, nseg, L, volts=3.0, rates=1.0)
    vf[1, 90] = math.nan
    x0[3, 2, 4] = math.nan
    rec = np.arange(3, L, 7).astype(np.intc)
    out = np.empty((3, rec.size, nseg, K))
    lib.hp_simulate(protos, K, nseg, L, ffi.from_buffer("double[]", vf), ffi.from_buffer("double[]", vb),
                    ffi.from_buffer("double[]", dt), ffi.from_buffer("double[]", x0), ffi.from_buffer("int[]", rec),
                    rec.size, ffi.from_buffer("double[]", out))
    one = ffi.new("hp_plant *")
    for k in range(K):
        for s in range(nseg):
            ffi.memmove(one, protos + k, ffi.sizeof("hp_plant"))
            one.x[0:8] = x0[k, s].tolist()
            want, failed = [], False
            for i in range(L - 1):
                failed = failed or lib.hp_step(one, vf[s, i], vb[s, i], dt[s, i], 0.0, 0.0) != 0
                want.append([math.nan] * 3 if failed else [one.x[0], one.x[1], one.x[2]])
            want = np.array(want)[rec - 1].T
            assert np.isnan(want).any() == (s == 1 or (k, s) == (3, 2)), (k, s)
            assert np.array_equal(out[:, :, s, k], want, equal_nan=True), (k, s)


def test_a_batch_of_mixed_sub_steps_with_bad_plants_steps_each_as_the_single_path():
    """Full plants of one and of three sub-steps interleaved (a block ends where the count changes), one
    with a voltage that is not finite, one whose state is not finite and one that diverges: each plant's
    code, state and time are the single path's; the first bad plant is named."""
    rigs = [P0.with_(substeps=1 + 2 * (i % 3 == 0)) for i in range(20)]
    batch = PlantBatch(rigs)
    singles = [CompiledPlant(p) for p in rigs]
    x = batch.states
    x[:, 0] = np.linspace(-0.3, 0.3, 20)
    x[5, 4] = math.nan
    x[9, 3], x[9, 4] = 1e308, -1e308
    batch.states = x
    for pl, xi in zip(singles, x):
        pl.state = list(xi)
    vf = np.full(20, 7.0)
    vb = np.full(20, 6.5)
    vf[2] = math.nan
    with pytest.raises(PlantError, match=r"plant 2 of 20: full: motor voltage is not finite"):
        batch.step(vf, vb, 0.001)
    got = batch.states
    codes = {}
    for i, pl in enumerate(singles):
        codes[i] = pl._hp_step(pl._pl, float(vf[i]), float(vb[i]), 0.001, 0.0, 0.0)
        assert batch._codes[i] == codes[i], i
        assert pl.t == batch.times[i]
        assert all(_close(u, v) or (math.isnan(u) and math.isnan(v)) for u, v in zip(got[i], pl.state)), i
        if codes[i] == 5:   # HP_DIVERGED: the state it reached, kept for the message
            bad = batch._ffi.unpack(batch._pls[i].x_bad, batch.n_states)
            assert np.array_equal(bad, pl._ffi.unpack(pl._pl.x_bad, pl.n_states), equal_nan=True), i
    assert {i: c for i, c in codes.items() if c} == {2: 1, 5: 4, 9: 5}   # voltage, state, diverged
    assert [batch.times[i] for i in (2, 5, 9)] == [0.0, 0.0, 0.0]


def test_the_trials_replay_equals_each_trial_stepped_on_the_single_path():
    """identification's batch (Trials.replay, hp_simulate): eleven trials of the full model (a block of
    eight lanes and a part block), each its own rig (thrust factors, friction, with and without rotor lag),
    over segments of a varying step; one segment's voltage turns NaN midway and one trial starts from a
    state that is not finite: each trial's angles are its own plant stepped on the single path to 1e-9
    rad, NaN from where it failed."""
    rnd = np.random.default_rng(5)
    K, nseg, L = 11, 3, 400
    trials = Trials(P0.with_(coulomb_e=0.01, coulomb_t=0.02), K)
    for k in range(K):
        trials.set_full_lumped(k, 0.0375 * rnd.uniform(0.9, 1.1), 0.86 * rnd.uniform(0.9, 1.1), 0.2,
                               rnd.uniform(0.9, 1.1), rnd.uniform(0.9, 1.1), rnd.uniform(0.0, 0.3, 3),
                               rnd.choice([0.0, 0.02], 3), (0.0, 0.1)[k % 2])
    vf, vb, dt, x0 = _segments(rnd, K, nseg, L, volts=2.0, rates=0.5)
    vf[1, 250] = math.nan
    x0[4, 2, 1] = math.inf
    rec = np.arange(10, L, 10)
    got = trials.replay(vf, vb, dt, x0, rec)
    for k in range(K):
        for s in range(nseg):
            pl = CompiledPlant(P0)
            pl._lib.hp_set_full_lumped(pl._pl, *[trials._pls[k].k[i] for i in (0, 1, 2)],
                                       trials._pls[k].thrust_front, trials._pls[k].thrust_back,
                                       list(trials._pls[k].base_mu), list(trials._pls[k].base_cc),
                                       (0.0, 0.1)[k % 2])
            pl.state = list(x0[k, s, :pl.n_states])
            want, failed = [], False
            for i in range(L - 1):
                if not failed:
                    try:
                        pl.step(float(vf[s, i]), float(vb[s, i]), float(dt[s, i]))
                    except PlantError:
                        failed = True
                want.append([math.nan] * 3 if failed else pl.angles)
            want = np.array(want)[rec - 1].T
            bad = s == 1 or (k, s) == (4, 2)
            assert np.array_equal(np.isnan(got[:, :, s, k]), np.isnan(want)), (k, s)
            assert np.isnan(want).any() == bad, (k, s)
            ok = ~np.isnan(want)
            assert np.abs(got[:, :, s, k][ok] - want[ok]).max(initial=0.0) < 1e-9, (k, s)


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


@pytest.mark.parametrize("source", ["heli_plant.c", "hp_lanes.c"])
def test_the_source_compiles_clean_as_c99_pedantic_with_no_globals_and_cppcheck_clean(tmp_path, source):
    """Both sources with the library's flags and -Wpedantic: no warning, no global or static data, and
    calls out to libm (the lanes: libmvec's vector variants, and the CPU's features for choosing them)
    and nothing else."""
    from heli_plant.compiled import library_flags
    cc = compiler()
    obj = tmp_path / "plant.o"
    r = subprocess.run([cc, *library_flags()[0], "-Wpedantic", f"-I{CSRC}", "-c", str(CSRC / source), "-o", str(obj)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    nm = shutil.which("nm")
    if nm is not None:
        syms = subprocess.run([nm, str(obj)], capture_output=True, text=True, check=True).stdout.split("\n")
        data = [s for s in syms if re.search(r" [BbCDdGgSs] ", s)]
        assert data == [], f"global or static data: {data}"
        undef = {s.split()[-1] for s in syms if re.search(r"^\s+U ", s)}
        # libm's (sincos: the compiler's merge of a sin and a cos of one angle), and memcpy for a struct copy
        allowed = {"sin", "cos", "sincos", "tanh", "pow", "memcpy"}
        if source == "hp_lanes.c":
            # the single path's functions it calls, libmvec's variants, the CPU's features (libgcc)
            allowed |= {"hp_step", "hp_refresh_friction", "hp_commit", "__cpu_model", "__cpu_indicator_init",
                        "_GLOBAL_OFFSET_TABLE_"}
            undef = {u for u in undef if not re.fullmatch(r"_ZGV[bcde]N\d+v_(sin|cos|tanh)", u)}
        assert undef <= allowed, f"needs {sorted(undef - allowed)}"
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
