"""``heli-rig identify``: the virtual rig identified from its own flights, as a user would do it.

The flights are real lockstep ``heli-hil run``s (deterministic): the embedded rig flies a rig file
whose parameters are 10-25 % off the nominal ``quanser.toml`` while the controller designs from
the nominal (``[rig] config`` = nominal, ``sim_config`` = the true rig), so the logs are those of a
rig the controller does not know.  The true rig file is written here from raw fields (masses,
arms, kf), and what identify fits (thrust per rotor, the gravity torque, the inertias) is computed
from them by the formulas below, independently of ``firmware_sim.identify``.

Two views of the same flights: the rig's own ``rig_log.csv`` (the plant's true angles, and the
voltages it applied: what a perfect sensor would give) and the host's ``telemetry.csv`` as logged
(encoder counts, floor-quantised, 4096 a turn on elevation and pitch, with the true rig's encoder
offsets; rates filtered, and not used).

The pitch inertia ``j_p = (m_f + m_b) l_h^2`` is the same in both rigs: motion fixes torques only
relative to inertias (every thrust gain, gravity term, inertia and friction coefficient times one
factor gives the same flight), so one of them must come from outside the flights, and identify
holds ``j_p`` by default (weighed rotor assemblies).  Everything else differs.
"""
from __future__ import annotations

import contextlib
import io
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from _procs import REPO, clean_env
from firmware_sim import identify as I
from firmware_sim.cli import main as rig_main
from heli_plant.models import make_plant
from heli_plant.params import RigParams, linear_coefficients, load_rig_file
from firmware_sim.rig_config import load_rig_config

NOMINAL = REPO / "configs" / "rigs" / "quanser.toml"
COUNT = 2 * math.pi / 4096          # rad: one elevation/pitch encoder count

# The rig the virtual rig flies: against quanser.toml, kf +14 % with the rotors split +4/-4 % (front
# +18.6 %, back +9.4 %), counterweight lighter (-17 %) on a longer arm (+23 %) (gravity torque +17 %,
# elevation inertia +12 %), damping +25/-19/+17 %, rotor lag +20 %, some travel Coulomb friction, the
# encoders off by 1 deg (elevation) and 0.5 deg (pitch).  Rotor assemblies and arms as nominal.
TRUE_RIG = (Path(__file__).resolve().parents[1] / "configs" / "rigs" / "off-nominal.toml").read_text()

STEP_ONLY = """\
[scenario]
name = "step-only"
duration_s = 16.0
[[scenario.elevation]]
kind = "step"
start = 6.0
value_deg = 10.0
"""


def physical(p: RigParams) -> dict[str, float]:
    """What identify fits, from a rig file's raw fields (the full model's equations, models.Full)."""
    M = p.m_f + p.m_b
    j_e = p.m_w * p.l_w ** 2 + M * p.l_a ** 2
    j_p = M * p.l_h ** 2
    return {"kf_front": p.kf * p.kf_front_scale, "kf_back": p.kf * p.kf_back_scale,
            "t_g": p.g * (p.l_w * p.m_w - p.l_a * M), "j_e": j_e, "j_p": j_p, "j_t": j_e + j_p,
            "mu_e": p.mu_e, "mu_p": p.mu_p, "mu_t": p.mu_t, "rotor_tau": p.rotor_tau,
            "coulomb_t": p.coulomb_t, "elevation_offset_deg": p.elevation_offset_deg,
            "pitch_offset_deg": p.pitch_offset_deg}


def test_the_true_rig_is_10_to_25_percent_off_the_nominal():
    nom = physical(load_rig_file(NOMINAL))
    true = physical(RigParams().with_(**_raw_true()))
    for name in ("kf_front", "kf_back", "t_g", "j_e", "j_t", "mu_e", "mu_p", "mu_t", "rotor_tau"):
        off = abs(true[name] / nom[name] - 1.0)
        assert 0.09 <= off <= 0.25, (name, off)
    assert true["j_p"] == nom["j_p"]


def _raw_true() -> dict:
    import tomllib
    return tomllib.loads(TRUE_RIG)["rig"]


# --- flights -------------------------------------------------------------------------------------

def _rig_log_as_run(log_dir: Path, out: Path) -> Path:
    """The rig's own log as identify reads it: true angles, and the voltages applied from each row on.

    rig_log.csv row k holds the voltage applied during the period that *ended* at sample k (the
    firmware logs after stepping the plant); a run's row i holds the one applied from t[i].  The rig
    samples at 1 kHz and the host commands at 500 Hz, so every other row is kept, on the parity at
    which the commands change."""
    a = np.genfromtxt(log_dir / "rig_log.csv", delimiter=",", names=True)
    vf = np.append(a["v_front"][1:], a["v_front"][-1])
    vb = np.append(a["v_back"][1:], a["v_back"][-1])
    changes = np.nonzero((np.diff(vf) != 0) | (np.diff(vb) != 0))[0] + 1
    parity = changes % 2
    assert (parity == parity[0]).all()
    keep = np.arange(len(vf)) % 2 == parity[0]
    data = np.column_stack((a["t"], a["elevation"], a["pitch"], a["travel"], vf, vb))[keep]
    np.savetxt(out, data, delimiter=",", header="t,elevation,pitch,travel,v_front,v_back", comments="",
               fmt="%.9g")
    return out


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    """Three lockstep flights of the true rig with the nominal design, flown side by side:
    the shipped identification scenario (40 s), a held-out flight of another kind (the rig maker's
    travel square wave, 20 s) and a step-only flight (16 s)."""
    d = tmp_path_factory.mktemp("identify")
    true_rig = d / "true.toml"
    true_rig.write_text(TRUE_RIG)
    cfg = d / "run.toml"
    cfg.write_text(f'[controller]\nname = "adrc"\n\n[rig]\nconfig = "{NOMINAL}"\nsim_config = "{true_rig}"\n\n'
                   f'[scenario]\nfile = "{REPO}/configs/scenarios/identification.toml"\n\n'
                   '[loop]\nstatus_line = "off"\n')
    step = d / "step-only.toml"
    step.write_text(STEP_ONLY)
    plan = {"id": ["--scenario", "identification"],
            "held_out": ["--scenario", "quanser-travel-square", "--duration", "20"],
            "step": ["--scenario", str(step)]}
    procs = {k: subprocess.Popen([sys.executable, "-m", "heli_hil", "run", str(cfg), *args,
                                  "--log-dir", str(d / k)], cwd=REPO, env=clean_env(),
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for k, args in plan.items()}
    for k, p in procs.items():
        out, err = p.communicate(timeout=120)
        assert p.returncode == 0, (k, err)
    runs = {"dir": d, "true_rig": true_rig}
    for k in plan:
        runs[k] = d / k / "telemetry.csv"
        runs[k + "_truth"] = _rig_log_as_run(d / k, d / k / "truth.csv")
    return runs


def identify_cli(*args: str) -> tuple[int, str, str]:
    """``heli-rig identify ARGS`` in this process: exit code, stdout, stderr."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = rig_main(["identify", *args])
        except SystemExit as exc:      # argparse's usage errors
            rc = exc.code
    return rc, out.getvalue(), err.getvalue()


def _identify(flights, name: str, inputs: str, validate: str, *extra: str) -> dict:
    d = flights["dir"]
    out = d / f"{name}.toml"
    report = d / f"{name}-report"
    rc, so, se = identify_cli("--input", str(flights[inputs]), "--validate", str(flights[validate]),
                              "--config", str(NOMINAL), "--out", str(out), "--report", str(report), *extra)
    assert rc == 0, se
    return {"rig": out, "report": json.loads((report / "report.json").read_text()), "dir": report,
            "stdout": so, "stderr": se}


@pytest.fixture(scope="module")
def from_truth(flights):
    return _identify(flights, "from-truth", "id_truth", "held_out_truth")


@pytest.fixture(scope="module")
def from_telemetry(flights):
    return _identify(flights, "from-telemetry", "id", "held_out")


# --- the replay identify integrates is the plant model's -------------------------------------------

def _synthetic_run(p: RigParams, seconds: float = 4.0, rate: float = 500.0) -> I.Run:
    """A plant driven open-loop about hover (no controller, no logs): its true angles and voltages."""
    plant = make_plant(p)
    lin = linear_coefficients(p)
    plant.reset(elevation=0.05, pitch=0.02)
    if p.model == "full":
        plant.set_rotor_voltages(lin.v_op, lin.v_op)
    n = int(seconds * rate) + 1
    t = np.arange(n) / rate
    # a difference that integrates twice to a bounded pitch (cosine), a slow sum, a fast tone for the lag
    vd = np.cos(2 * np.pi * 0.7 * t) + 0.3 * np.sin(2 * np.pi * 3.1 * t)
    vs = 0.5 * np.sin(2 * np.pi * 0.3 * t)
    vf = np.round(lin.v_op + vs + vd, 3)
    vb = np.round(lin.v_op + vs - vd, 3)
    meas = np.empty((n, 3))
    for i in range(n):
        meas[i] = plant.angles
        plant.step(float(vf[i]), float(vb[i]), 1.0 / rate)
    return I.Run("synthetic", t, meas, vf, vb)


@pytest.mark.parametrize("model, tau", [("full", 0.1), ("full", 0.0), ("brentari", 0.1)])
def test_the_batched_replay_is_the_reference_models_own(model, tau):
    """Identify replays all segments under all parameter sets in one call to the compiled plant, the full
    model's set from its lumped parameters; it must be the model and integrator of the reference,
    ``heli_plant.models`` (RK4 at the log's step, saturation, rotor lag, smoothed Coulomb friction,
    thrust factors, stops), not an approximation of it: equal to 1e-9 rad from the same initial state
    (the rest is floating-point rounding)."""
    p = RigParams(model=model, coulomb_e=0.02, coulomb_p=0.003, coulomb_t=0.03, kf_back_scale=0.93,
                  elevation_offset_deg=0.7, pitch_offset_deg=-0.4, substeps=2, rotor_tau=tau)
    spec = I.spec_for(model)
    spec.prepare(p)
    v = spec.values(p)
    run = _synthetic_run(p.with_(elevation_offset_deg=0.0, pitch_offset_deg=0.0))
    run.meas[:, 0] += math.radians(p.elevation_offset_deg)    # as the encoders would read it
    run.meas[:, 1] += math.radians(p.pitch_offset_deg)
    b = I.make_batch([run], p, 24.0, 1.0, (p.elevation_offset_deg, p.pitch_offset_deg))
    dx = np.random.default_rng(1).normal(size=(6, b.nseg))
    # two parameter sets side by side, the second another rig (the back rotor's thrust, friction, offsets):
    # each trial's column of the batch must be its own rig's replay
    p2 = p.with_(kf_back_scale=0.97, mu_e=0.07, coulomb_p=0.006, elevation_offset_deg=0.2, pitch_offset_deg=0.3)
    rigs = (p, p2)
    v2 = spec.values(p2)
    pred = spec.simulate(b, {k: np.array([x, v2[k]]) for k, x in v.items()}, dx)
    assert pred.shape == (3, len(b.rec), b.nseg, 2)
    x0 = b.initial(1, dx)[:, :, 0]
    worst = 0.0
    for j, pj in enumerate(rigs):
        off = np.radians([pj.elevation_offset_deg, pj.pitch_offset_deg, 0.0])
        for k in range(b.nseg):
            plant = make_plant(pj, core="python")
            state = list(plant.state)
            state[:3] = x0[:3, k] - off
            state[3:6] = x0[3:6, k]
            if len(state) == 8:
                state[6:8] = [u[k] for u in b.rotor_start(pj.rotor_tau)]
            plant.state = state
            got = []
            for i in range(b.seg_rows - 1):
                plant.step(b.vf[k, i], b.vb[k, i], b.dt[k, i])
                got.append(plant.angles)
            got = np.array(got)[b.rec - 1] + off
            worst = max(worst, float(np.abs(got.T - pred[:, :, k, j]).max()))
    assert worst < 1e-9


def test_rotor_states_at_a_segment_start_are_the_plants():
    """The lagged rotor voltages a segment starts with come from the voltage record alone; they must
    be what the plant's own RK4 made of the same record."""
    p = RigParams(rotor_tau=0.13)
    run = _synthetic_run(p)
    b = I.make_batch([run], p, 24.0, 0.5, (0.0, 0.0))
    plant = make_plant(p)
    us = [(0.0, 0.0)]
    for i in range(len(run.t) - 1):
        plant.step(float(run.vf[i]), float(run.vb[i]), float(run.t[i + 1] - run.t[i]))
        plant.state[:6] = [0.0] * 6   # the mechanics do not matter here; keep them off the stops
        us.append((plant.state[6], plant.state[7]))
    us = np.array(us)[b.seg_start]
    uf, ub = b.rotor_start(p.rotor_tau)
    assert np.abs(us[:, 0] - uf).max() < 1e-12 and np.abs(us[:, 1] - ub).max() < 1e-12


def test_a_rig_file_written_from_its_own_parameters_is_itself(tmp_path):
    """The mapping from what identify fits back to a rig file's fields (geometry and g held) is exact,
    and the file written is one the rig's loader reads back to the same rig."""
    for path in (NOMINAL, REPO / "configs" / "rigs" / "brentari.toml"):
        p = load_rig_file(path)
        spec = I.spec_for(p.model)
        spec.prepare(p)
        back = spec.rig(p, spec.values(p))
        for f in ("kf", "m_f", "m_b", "m_w", "l_w", "mu_e", "rotor_tau", "kf_front_scale", "brentari"):
            a, b = getattr(p, f), getattr(back, f)
            assert a == pytest.approx(b, rel=1e-12) if isinstance(a, float) else a == b, f
        out = tmp_path / "back.toml"
        out.write_text(I.rig_toml(back, ["a comment"]))
        again = load_rig_config(out).params
        assert spec.values(again) == pytest.approx(spec.values(p), rel=1e-6)


def test_free_lists_replace_or_change_the_defaults():
    spec = I.spec_for("full")
    assert I.parse_free(spec, None) == list(spec.default_free)
    assert I.parse_free(spec, "kf_front,t_g") == ["kf_front", "t_g"]
    plus = I.parse_free(spec, "+j_p,-coulomb_p")
    assert "j_p" in plus and "coulomb_p" not in plus and "kf_front" in plus
    common = I.parse_free(spec, "+kf")          # one common gain replaces the per-rotor ones
    assert "kf" in common and "kf_front" not in common and "kf_back" not in common
    for bad, why in (("kf,kf_front", "overlap"), ("+j_p,t_g", "not both"), (",", "empty"),
                     ("-" + ",-".join(spec.default_free), "nothing left")):
        with pytest.raises(I.IdentifyError, match=why):
            I.parse_free(spec, bad)


def test_segments_come_from_every_run_and_keep_off_the_stops():
    p = RigParams()
    a, b = _synthetic_run(p, seconds=3.0), _synthetic_run(p, seconds=2.2)
    b.meas[500:, 0] = p.elevation_min          # the second run lands on its table at 1 s
    batch = I.make_batch([a, b], p, 24.0, 0.5, (0.0, 0.0))
    assert set(batch.seg_run.tolist()) == {0, 1}
    ends = batch.seg_start + batch.seg_rows
    assert (ends[batch.seg_run == 1] <= 500).all()
    with pytest.raises(I.IdentifyError, match="one rate"):
        fast = I.Run("fast", a.t / 2, a.meas, a.vf, a.vb)
        I.make_batch([a, fast], p, 24.0, 0.5, (0.0, 0.0))


# --- identification from the flights ---------------------------------------------------------------

def _check_recovered(result, truth: dict, rel_tol: dict) -> dict:
    ident = physical(load_rig_file(result["rig"]))
    errors = {k: ident[k] / truth[k] - 1.0 for k in rel_tol}
    bad = {k: e for k, e in errors.items() if abs(e) > rel_tol[k]}
    assert not bad, (bad, result["stdout"])
    return errors


TOLERANCES = {"kf_front": 0.03, "kf_back": 0.03, "t_g": 0.03, "j_e": 0.10, "j_t": 0.10}


def _held_out_ratio(result) -> dict:
    v = result["report"]["rmse_rad"]["validate"][0]
    return {ax: v["after"][ax] / v["before"][ax] for ax in I.AXES}


def test_identifies_the_virtual_rig_from_its_own_flights(flights, from_truth):
    """From the plant's true angles (the rig's own log), starting from the nominal file.

    Tolerances (the issue's): thrust gain per rotor and the gravity torque within 3 %, the inertias
    (j_e; j_t = j_e + j_p, the full model's travel inertia level) within 10 %; the thrust and gravity
    terms set the hover and every acceleration, the inertias only how fast it comes.  What is seen
    here is far inside: the replay is the plant's own model and integrator, so with no sensor in the
    way the fit lands on the true values to ~1e-6.  Damping and rotor lag within 2 %.  The held-out
    flight (another kind: travel steps) replays with less than a third of the nominal file's RMSE on
    every axis (2 s segments re-initialised from the measured state, the figure identify reports)."""
    truth = physical(load_rig_file(flights["true_rig"]))
    _check_recovered(from_truth, truth, {**TOLERANCES, "mu_e": 0.02, "mu_p": 0.02, "mu_t": 0.02, "rotor_tau": 0.02})
    assert from_truth["report"]["unidentifiable"] == {}
    assert all(r < 1 / 3 for r in _held_out_ratio(from_truth).values()), _held_out_ratio(from_truth)
    # the rig's own log has no encoders: no offsets seen, none identified
    got = physical(load_rig_file(from_truth["rig"]))
    assert abs(got["elevation_offset_deg"]) < 0.01 and abs(got["pitch_offset_deg"]) < 0.01


def test_identifies_the_rig_from_what_the_host_logged(flights, from_telemetry):
    """From telemetry.csv as the host logged it: floor-quantised encoder angles (1.5 mrad a count)
    with the encoders' offsets; the logged rates (causally filtered) are not used, every segment's
    initial state is estimated with the parameters.

    Same tolerances as from the true angles (3 % on thrust and gravity, 10 % on the inertias) and the
    same held-out criterion (a third of the nominal's RMSE).  Seen: well under 1 %, the replay RMSE
    after the fit at the encoders' resolution.  The encoder offsets come out as the host sees them: a
    floor-quantising encoder reads half a count (0.044 deg) low on average, in the direction it counts
    (the elevation encoder counts down), so each offset is within half a count plus 0.05 deg of the
    true one, half a count off it on average."""
    truth = physical(load_rig_file(flights["true_rig"]))
    _check_recovered(from_telemetry, truth, {**TOLERANCES, "mu_e": 0.10, "mu_p": 0.05, "mu_t": 0.05,
                                                    "rotor_tau": 0.02})
    rep = from_telemetry["report"]
    assert rep["unidentifiable"] == {}, rep["unidentifiable"]
    ratio = _held_out_ratio(from_telemetry)
    assert all(r < 1 / 3 for r in ratio.values()), ratio
    got = physical(load_rig_file(from_telemetry["rig"]))
    half = math.degrees(COUNT) / 2
    assert abs(got["elevation_offset_deg"] - (truth["elevation_offset_deg"] + half)) < 0.05 + half
    assert abs(got["pitch_offset_deg"] - (truth["pitch_offset_deg"] - half)) < 0.05 + half
    # the replay after the fit is at the encoders' resolution (1 count = 1.53 mrad)
    for f in rep["rmse_rad"]["fit"] + rep["rmse_rad"]["validate"]:
        assert max(f["after"].values()) < COUNT / 2, f
    # every parameter comes with its uncertainty, and the truth is within a few of them (thrust, gravity,
    # inertia: the quantisation is not white noise, so allow 5 sigma)
    for name in ("kf_front", "kf_back", "t_g", "j_e"):
        p = rep["parameters"][name]
        assert p["sigma"] > 0 and abs(p["estimate"] - truth[name]) < 5 * p["sigma"] + 1e-3 * truth[name], name


def test_the_identified_file_says_where_it_came_from_and_the_report_has_plots(flights, from_telemetry):
    text = from_telemetry["rig"].read_text()
    head = [ln for ln in text.splitlines() if ln.startswith("#")]
    assert "heli-rig identify" in head[0] and "model full" in head[0] and str(NOMINAL) in head[0]
    assert any(str(flights["id"]) in ln and "sha256" in ln for ln in head)
    assert any("kf_front" in ln and "+-" in ln for ln in head)
    assert any("validate" in ln and "->" in ln for ln in head)
    assert any("held at the start value: j_p" in ln for ln in head)
    for png in ("fit-1.png", "validate-1.png"):
        data = (from_telemetry["dir"] / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    rep = from_telemetry["report"]
    assert set(rep["parameters"]["kf_front"]) >= {"start", "estimate", "sigma", "unit"}
    assert rep["seconds"] > 0 and rep["segments"] >= 10
    # what the batch ran on, said: the lanes' width (as this machine's build has it) and no failed vector build
    from heli_plant.compiled import lanes_summary
    assert rep["batch_lanes"] == lanes_summary()


def test_the_identified_file_closes_the_loop(flights, from_telemetry, tmp_path):
    """``heli-hil compare --rig RIG.toml`` designs from the identified file and flies against it; the
    rig process and the replay take it as it is."""
    rig = from_telemetry["rig"]
    out = tmp_path / "cmp"
    p = subprocess.run([sys.executable, "-m", "heli_hil", "compare", "--experiment", "paper-attitude",
                        "--rig", str(rig), "--controller", "adrc", "--duration", "12", "--out", str(out)],
                       cwd=REPO, env=clean_env(), capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    doc = json.loads((out / "comparison.json").read_text())
    (run,) = doc["runs"]
    assert run["job"]["rig_path"] == str(rig) and run["failed"] == []
    summary = json.loads((Path(run["job"]["log_dir"]) / "summary.json").read_text())
    assert summary["design"]["v_op"] == pytest.approx(linear_coefficients(load_rig_file(rig)).v_op, rel=1e-9)
    assert summary["design"]["v_op"] != pytest.approx(linear_coefficients(load_rig_file(NOMINAL)).v_op, rel=0.01)
    rc = rig_main(["replay", "--input", str(flights["held_out"]), "--config", str(rig),
                   "--out", str(tmp_path / "pred.csv")])
    assert rc == 0


def test_a_step_only_flight_leaves_parameters_unidentifiable_and_says_which(flights):
    """An elevation step and a hover: travel hardly moves, so its viscous friction is not seen apart
    from its Coulomb friction and the pitch offset (both give travel torques of the same sign as the
    slow drift).  The tool names it (stderr, the rig file's comment, report.json), holds it at the
    start file's value instead of writing a number the data do not support, and fits the rest."""
    d = flights["dir"]
    out = d / "step.toml"
    rc, so, se = identify_cli("--input", str(flights["step"]), "--config", str(NOMINAL), "--out", str(out),
                              "--report", str(d / "step-report"))
    assert rc == 0, se
    rep = json.loads((d / "step-report" / "report.json").read_text())
    assert "mu_t" in rep["unidentifiable"], rep["unidentifiable"]
    assert "not identifiable from these runs" in se and "mu_t" in se
    assert any("NOT IDENTIFIABLE" in ln and "mu_t" in ln for ln in out.read_text().splitlines() if ln[:1] == "#")
    assert load_rig_file(out).mu_t == load_rig_file(NOMINAL).mu_t
    assert rep["parameters"]["mu_t"]["fitted"] is False


def test_the_scale_is_named_when_every_inertia_is_freed(flights):
    """Freeing j_p as well makes the Jacobian singular (thrust, gravity, inertias and friction all times
    one factor fly the same); the tool names the direction instead of returning an arbitrary scale."""
    p = load_rig_file(NOMINAL)
    spec = I.spec_for("full")
    spec.prepare(p)
    run = I.read_run(flights["step"])
    b = I.make_batch([run], p, 24.0, 2.0, (0.0, 0.0))
    free = I.parse_free(spec, "+j_p")
    values = spec.values(p)
    prob = I.make_problem(spec, p, free, values)
    z = np.array([values[n] for n in free]) / prob.scale
    _, Jp, D = I.jacobians(prob, b, z, None, states=True)
    found = I.unidentifiable(prob, I.project_states(Jp, D, b), values)
    # the anchor is held (where the rig's weighed masses put it), named with the group it trades off with
    assert list(found) == ["j_p"], found
    assert {"kf_front", "kf_back", "t_g"} <= set(found["j_p"]["trades_off_with"]), found


# --- bad input -------------------------------------------------------------------------------------

@pytest.fixture
def good_run(tmp_path):
    p = RigParams()
    run = _synthetic_run(p, seconds=3.0)
    path = tmp_path / "run.csv"
    np.savetxt(path, np.column_stack((run.t, run.meas, run.vf, run.vb)), delimiter=",",
               header="t,elevation,pitch,travel,v_front,v_back", comments="", fmt="%.9g")
    return path


def _bad_cases(tmp_path: Path, good: Path) -> dict:
    text = good.read_text().splitlines()
    missing = tmp_path / "missing.csv"
    missing.write_text("\n".join([text[0].replace(",v_back", "")] + [ln.rsplit(",", 1)[0] for ln in text[1:]]))
    few = tmp_path / "few.csv"
    few.write_text("\n".join(text[:11]))
    blowup = tmp_path / "blowup.toml"
    blowup.write_text("[rig]\nrotor_tau = 0.0002\n")     # RK4 at 2 ms on a 0.2 ms lag: it diverges
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("")
    out = str(tmp_path / "o.toml")
    return {
        "missing column": (["--input", str(missing), "--out", out], "'v_back' missing"),
        "too few rows": (["--input", str(few), "--out", out], "too few"),
        "unknown --free parameter": (["--input", str(good), "--free", "kf_front,warp_drive", "--out", out],
                                     "'warp_drive' is not a parameter of the full model"),
        "a model that diverges": (["--input", str(good), "--config", str(blowup), "--out", out], "diverges"),
        "unwritable --out (no such directory)": (["--input", str(good), "--out", str(not_a_dir / "x.toml")],
                                                 "does not exist"),
        "unwritable --out (a directory)": (["--input", str(good), "--out", str(tmp_path)], "is a directory"),
        "unsupported model": (["--input", str(good), "--model", "paper-linear", "--out", out], "paper-linear"),
        "no such input": (["--input", str(tmp_path / "nope.csv"), "--out", out], "nope.csv"),
    }


@pytest.mark.parametrize("case", ["missing column", "too few rows", "unknown --free parameter",
                                  "a model that diverges", "unwritable --out (no such directory)",
                                  "unwritable --out (a directory)", "unsupported model", "no such input"])
def test_bad_input_is_one_line_and_exit_2(tmp_path, good_run, case):
    args, expect = _bad_cases(tmp_path, good_run)[case]
    rc, out, err = identify_cli(*args)
    assert rc == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("heli-rig identify: ") and expect in lines[0], lines[0]
    assert not (tmp_path / "o.toml").exists()


def test_bad_input_from_the_command_line_has_no_traceback(tmp_path, good_run):
    """The same through the installed entry point, in its own process."""
    p = subprocess.run([sys.executable, "-m", "firmware_sim", "identify", "--input", str(good_run),
                        "--free", "j_q", "--out", str(tmp_path / "o.toml")],
                       cwd=REPO, env=clean_env(), capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and "Traceback" not in p.stderr and "'j_q'" in p.stderr
