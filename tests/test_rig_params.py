"""Rig parameter sets: every configs/rigs/*.toml loads and flies; parameter errors are one clear line."""
from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import pytest

from firmware_sim.injection import Injection
from heli_plant.models import make_plant
from heli_plant.params import (RigConfigError, RigParams, linear_coefficients, load_rig_file,
                                 params_from_table)

RIGS = sorted((Path(__file__).resolve().parent.parent / "configs" / "rigs").glob("*.toml"))


def test_the_rig_sets_the_task_names_exist():
    names = {p.name for p in RIGS}
    assert {"quanser.toml", "quanser-linear.toml", "quanser-simple.toml", "brentari.toml",
            "kf-0.22.toml", "identified-inertias.toml"} <= names


@pytest.mark.parametrize("path", RIGS, ids=[p.stem for p in RIGS])
def test_every_rig_file_loads_and_flies_a_step(path):
    params = load_rig_file(path)
    with path.open("rb") as fh:
        doc = tomllib.load(fh)
    inj = Injection.from_document(doc, str(path))
    pl = make_plant(params)
    lin = linear_coefficients(params)
    e0 = pl.angles[0]
    dt = 0.002
    for k in range(1500):            # 3 s at 500 Hz: 1 V above hover on both motors, a little Vd
        t = k * dt
        inj.apply_plant_faults(pl, t)
        d_eps, d_rho = inj.disturbance(t)
        pl.step(lin.v_op + 1.0, lin.v_op + 0.9, dt, d_eps, d_rho)
        assert all(math.isfinite(v) for v in pl.state), (k, pl.state)
    m = inj.measure(pl.t, *pl.angles)
    assert all(math.isfinite(v) for v in m)
    # 2 V of extra sum thrust lifts every model's beam from where it started
    assert pl.angles[0] > e0 + 0.01, (pl.angles, e0)


def test_default_params_are_the_quanser_file():
    p = load_rig_file(next(r for r in RIGS if r.name == "quanser.toml"))
    assert p == RigParams()
    assert p.model == "full"


def test_linear_coefficients_match_rig_facts():
    c = linear_coefficients(RigParams())
    # rig-facts.md quotes these to 3-4 figures
    assert c.b1 == pytest.approx(0.0858, abs=5e-4)
    assert c.b2 == pytest.approx(0.581, abs=5e-4)
    assert c.b3 == pytest.approx(-1.230, abs=5e-3)
    assert c.v_op == pytest.approx(7.46, abs=0.01)


def test_robustness_sets_change_what_they_say():
    by = {r.name: load_rig_file(r) for r in RIGS}
    kf = by["kf-0.22.toml"]
    assert kf.kf == 0.22
    # hover voltage is T_g / (2 Kf l_a): scales as 1/Kf
    assert linear_coefficients(kf).v_op == pytest.approx(linear_coefficients(RigParams()).v_op * 0.1188 / 0.22)
    ii = by["identified-inertias.toml"]
    assert (ii.j_e, ii.j_p, ii.j_t) == (1.1555, 0.0398, 1.1785)
    assert by["brentari.toml"].model == "brentari"
    assert by["quanser-linear.toml"].model == "paper-linear"
    assert by["quanser-simple.toml"].model == "quanser-nonlinear"


@pytest.mark.parametrize("table,message", [
    ({"kff": 0.2}, "rig.toml: [rig]: kff: unknown key"),
    ({"kf": "lots"}, "rig.toml: [rig]: kf: expected a number, got 'lots'"),
    ({"m_w": -1.0}, "rig.toml: [rig]: m_w: must be > 0"),
    ({"mu_p": -0.1}, "rig.toml: [rig]: mu_p: must be >= 0"),
    ({"model": "toy"}, "rig.toml: [rig]: model: 'toy' is not one of"),
    ({"model": 3}, "rig.toml: [rig]: model: expected a string"),
    ({"substeps": 0}, "rig.toml: [rig]: substeps: must be a whole number from 1 to 100"),
    ({"elevation_min_deg": 5.0}, "rig.toml: [rig]: elevation_min_deg/elevation_max_deg: need min < 0 < max"),
    ({"brentari": {"b_theta": "x"}}, "rig.toml: [rig]: brentari.b_theta: expected a finite number"),
    ({"brentari": {"zeta": 1.0}}, "rig.toml: [rig]: brentari.zeta: unknown key"),
    ({"friction_smoothing": 0.0}, "rig.toml: [rig]: friction_smoothing: must be > 0"),
])
def test_bad_rig_table_is_one_clear_line(table, message):
    with pytest.raises(RigConfigError) as exc:
        params_from_table(table, "rig.toml: [rig]")
    assert str(exc.value).startswith(message)
    assert "\n" not in str(exc.value)


def test_bad_rig_files(tmp_path):
    with pytest.raises(RigConfigError, match="no such file"):
        load_rig_file(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[rig\n")
    with pytest.raises(RigConfigError, match="bad.toml: not valid TOML"):
        load_rig_file(bad)
    bom = tmp_path / "bom.toml"          # saved by a Windows editor: read as the TOML it is
    bom.write_bytes(b"\xef\xbb\xbf[rig]\nkf = 0.12\n")
    assert load_rig_file(bom).kf == 0.12
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"[rig]\nname = \"\xff\"\n")
    with pytest.raises(RigConfigError, match="binary.toml: not a text file"):
        load_rig_file(binary)
    odd = tmp_path / "odd.toml"
    odd.write_text("[rigg]\nkf = 1.0\n")
    with pytest.raises(RigConfigError, match="odd.toml: rigg: unknown table"):
        load_rig_file(odd)


def test_every_float_field_is_validated():
    # each float field of RigParams rejects NaN with a message naming it (new fields included)
    for f in dataclasses.fields(RigParams):
        if f.type in ("float", float):
            with pytest.raises(RigConfigError, match=f"{f.name}: nan is not finite"):
                params_from_table({f.name: float("nan")}, "rig")
