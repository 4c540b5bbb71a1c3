"""Config errors name the key; the registry knows the contract's names; update() never raises for finite inputs."""
import math
import random
import tomllib

import pytest

from heli_plant.params import RigParams
from heli_hil.controllers import CONTROLLERS, ControllerConfigError, make_controller
from heli_hil.controllers.base import Reference
from tests._procs import REPO

RIG = RigParams(model="paper-linear")
#: every controller with its defaults, and every shipped config's [controller] table (the variants)
TABLES = {name: {"name": name} for name in CONTROLLERS}
TABLES.update({p.stem: tomllib.loads(p.read_text())["controller"]
               for p in sorted((REPO / "configs").glob("*.toml"))})


def test_registry_has_the_contract_names():
    assert set(CONTROLLERS) == {"adrc", "fuzzy", "backstepping", "lqr", "pid"}


@pytest.mark.parametrize("table, key, what", [
    ({"name": "adrc", "omega_c_elevation": -1.0}, "omega_c_elevation", "must be >"),
    ({"name": "adrc", "omega_o_pitch": "fast"}, "omega_o_pitch", "expected a number"),
    ({"name": "adrc", "bandwidth": 3.0}, "bandwidth", "unknown parameter"),
    ({"name": "fuzzy", "case": "medium"}, "case", "expected one of"),
    ({"name": "fuzzy", "output_scale_pitch": True}, "output_scale_pitch", "expected a number"),
    ({"name": "backstepping", "c1": 0.0}, "c1", "must be >"),
    ({"name": "backstepping", "alpha2": float("nan")}, "alpha2", "not finite"),
    ({"name": "lqr", "q": [1.0, 2.0]}, "q", "list of 8"),
    ({"name": "lqr", "r": [0.05, -1.0]}, "r[1]", "must be >"),
    ({"name": "lqr", "q": [0.0] * 8}, "q", "stabilising"),
    ({"name": "lqr", "pitch_integral_q": -1.0}, "pitch_integral_q", "must be >="),
    ({"name": "pid", "v_limit": 0.0}, "v_limit", "must be >"),
    ({"name": "pid", "pitch_ref_limit_deg": 45.0}, "pitch_ref_limit_deg", "must be <="),
    ({"name": "pid", "travel_kp": -1.0}, "travel_kp", "must be >="),
    ({"name": "quantum"}, "name", "not one of"),
    ({"omega_c_elevation": 1.0}, "name", "missing"),
])
def test_bad_parameter_is_named_in_a_one_line_message(table, key, what):
    with pytest.raises(ControllerConfigError) as info:
        make_controller(table, RIG, 0.002)
    msg = str(info.value)
    assert f"controller.{key}" in msg and what in msg and "\n" not in msg, msg


def test_bad_time_step_is_rejected():
    with pytest.raises(ControllerConfigError, match="time step"):
        make_controller({"name": "pid"}, RIG, 0.0)


@pytest.mark.parametrize("name", TABLES)
def test_update_never_raises_and_stays_within_limits_for_any_finite_input(name):
    ctl = make_controller(TABLES[name], RIG, 0.002)
    rnd = random.Random(4)
    ref = Reference()
    big = (1e-3, 1.0, 1e3, 1e9)
    for i in range(3000):
        s = big[i % 4]
        vals = [rnd.uniform(-s, s) for _ in range(6)]
        ref.elevation, ref.pitch, ref.travel = (rnd.uniform(-s, s) for _ in range(3))
        ref.elevation_d, ref.pitch_d, ref.travel_d = (rnd.uniform(-s, s) for _ in range(3))
        ref.track_travel = bool(i % 2)
        vf, vb = ctl.update(*vals, ref)
        assert math.isfinite(vf) and math.isfinite(vb)
        assert abs(vf) <= ctl.v_limit and abs(vb) <= ctl.v_limit
    ctl.reset()


@pytest.mark.parametrize("name", TABLES)
def test_design_is_reported_and_reset_restores_the_first_output(name):
    ctl = make_controller(TABLES[name], RIG, 0.002)
    assert ctl.design()
    ref = Reference(elevation=0.1, pitch=0.05)
    first = ctl.update(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, ref)
    for _ in range(200):
        ctl.update(0.05, 0.01, 0.02, 0.1, 0.0, 0.0, ref)
    ctl.reset()
    assert ctl.update(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, ref) == pytest.approx(first)
