"""Plant models (the Python reference): equilibria, stops, input maps, small-signal agreement, energy, RK4 order,
validation."""
from __future__ import annotations

import math

import pytest

from heli_plant.models import Brentari, Full, PlantError, brentari_force, make_plant
from heli_plant.params import RigConfigError, RigParams, linear_coefficients, validate

P0 = RigParams()
LIN = linear_coefficients(P0)
V_OP = LIN.v_op
DT = 0.001


def plant(model: str, **kw):
    """The reference (Python) model: the physics these tests check; tests/test_compiled_plant.py holds
    the compiled one that the rig steps to it."""
    return make_plant(P0.with_(model=model, **kw), core="python")


def spin_up(pl, vf: float, vb: float) -> None:
    """Put a lagged rotor straight at these voltages (as if it had been running)."""
    pl.set_rotor_voltages(vf, vb)
    if isinstance(pl, Full):
        assert pl.rotor_voltages == (vf, vb)


@pytest.mark.parametrize("model", ["paper-linear", "quanser-nonlinear", "full"])
def test_hover_equilibrium_at_operating_voltage(model):
    pl = plant(model)
    pl.reset(elevation=0.0)
    spin_up(pl, V_OP, V_OP)
    d = pl.derivatives(pl.state, V_OP, V_OP, 0.0, 0.0)
    # thrust balances gravity exactly at v_op: only rounding remains (accelerations ~1 rad/s^2 cancel)
    assert abs(d[3]) < 1e-12 and abs(d[4]) < 1e-12 and abs(d[5]) < 1e-12
    for _ in range(1000):
        pl.step(V_OP, V_OP, DT)
    # one second at hover: the beam must not drift (a 1 % thrust error would move it ~5e-3 rad)
    assert all(abs(v) < 1e-9 for v in pl.state[:6])


def test_brentari_rests_at_its_pendulum_equilibrium():
    pl = plant("brentari")
    assert isinstance(pl, Brentari)
    v = 5.0
    eq = pl.equilibrium_elevation(v)
    assert 0.05 < eq < 0.5  # 5 V lifts the pendulum noticeably but far from the horizontal
    pl.reset(elevation=eq)
    d = pl.derivatives(pl.state, v, v, 0.0, 0.0)
    assert abs(d[3]) < 1e-12 and abs(d[4]) < 1e-12 and abs(d[5]) < 1e-12
    for _ in range(2000):
        pl.step(v, v, DT)
    assert abs(pl.state[0] - eq) < 1e-9 and abs(pl.state[3]) < 1e-9  # an equilibrium stays put


def test_brentari_force_map_is_continuous_and_asymmetric():
    assert brentari_force(0.0) == 0.0
    assert abs(brentari_force(2.0 - 1e-9) - brentari_force(2.0 + 1e-9)) < 1e-3  # 0.1112 vs 0.111: pieces meet
    assert brentari_force(1.0) == pytest.approx(0.0278)
    assert brentari_force(-1.0) == pytest.approx(-0.0121)
    assert abs(brentari_force(-1.0)) < brentari_force(1.0)  # weaker in reverse
    assert brentari_force(-3.0) < brentari_force(-1.0)       # continues monotonically below -1 V


@pytest.mark.parametrize("model", ["quanser-nonlinear", "full"])
def test_zero_input_falls_to_table_and_rests(model):
    pl = plant(model)
    pl.reset(elevation=0.0)
    for _ in range(5000):
        pl.step(0.0, 0.0, DT)
    assert pl.state[0] == pytest.approx(math.radians(-27.5), abs=1e-12)
    assert pl.state[3] == 0.0  # inelastic stop: no bounce, velocity zeroed into the stop
    assert pl.rest_elevation() == pytest.approx(math.radians(-27.5))


def test_full_starts_resting_and_lifts_off_the_table():
    pl = plant("full")
    assert pl.angles[0] == pytest.approx(math.radians(-27.5))
    for _ in range(200):
        pl.step(0.0, 0.0, DT)
    assert pl.angles[0] == pytest.approx(math.radians(-27.5))
    for _ in range(2000):
        pl.step(V_OP + 2.0, V_OP + 2.0, DT)
    # 4 V above hover for 2 s (through a 0.1 s rotor lag) lifts the beam well off the stop
    assert pl.angles[0] > math.radians(-20.0) and pl.rates[0] > 0.0


def test_full_upper_and_pitch_stops_clamp():
    pl = plant("full")
    pl.reset(elevation=0.0)
    for _ in range(4000):
        pl.step(20.0, 20.0, DT)
    assert pl.angles[0] == pytest.approx(math.radians(36.0)) and pl.rates[0] == 0.0
    pl.reset(elevation=0.0)
    for _ in range(2000):
        pl.step(V_OP + 3.0, V_OP - 3.0, DT)
    assert pl.angles[1] == pytest.approx(math.radians(32.0)) and pl.rates[1] == 0.0


@pytest.mark.parametrize("model", ["paper-linear", "quanser-nonlinear", "full"])
def test_pure_vd_gives_pitch_acceleration_b2_vd(model):
    vd = 1.0
    pl = plant(model, rotor_tau=0.0) if model == "full" else plant(model)
    pl.reset(elevation=0.0)
    d = pl.derivatives(pl.state, V_OP + vd / 2, V_OP - vd / 2, 0.0, 0.0)
    # linear and full use b2's own inertia 2 m_f l_h^2; the simple model's lumped J_p = 0.0364 is 0.12 % off it
    assert d[4] == pytest.approx(LIN.b2 * vd, rel=1e-12 if model != "quanser-nonlinear" else 2e-3)
    for _ in range(20):
        pl.step(V_OP + vd / 2, V_OP - vd / 2, DT)
    # from rest, 20 ms: rho = b2 Vd t^2 / 2; damping (full, 1.3/s) changes it by < 1 %
    assert pl.angles[1] == pytest.approx(0.5 * LIN.b2 * vd * 0.02 ** 2, rel=0.01)
    assert abs(pl.angles[0]) < 1e-9  # the sum stayed at hover: no elevation motion from a pure difference


def test_brentari_pure_difference_gives_b_theta_fd():
    pl = plant("brentari")
    pl.reset(elevation=0.0)
    vf, vb = 3.0, 1.0
    d = pl.derivatives(pl.state, vf, vb, 0.0, 0.0)
    assert d[4] == pytest.approx(P0.brentari.b_theta * (brentari_force(vf) - brentari_force(vb)), rel=1e-12)


@pytest.mark.parametrize("model,bound", [("quanser-nonlinear", 0.1), ("full", 0.05)])
def test_small_signal_agreement_with_paper_linear(model, bound):
    nl = plant(model, mu_e=0.0, mu_p=0.0, mu_t=0.0, rotor_tau=0.0)
    ln = plant("paper-linear")
    nl.reset(elevation=0.0)
    ln.reset(elevation=0.0)
    u = (V_OP + 0.3, V_OP + 0.1)   # dVs = 0.4 V, Vd = 0.2 V
    for _ in range(300):
        nl.step(*u, DT)
        ln.step(*u, DT)
    for i in range(3):
        a, b = nl.state[i], ln.state[i]
        assert b != 0.0
        # full: same inertias as b1..b3; the travel torque is Vs*sin(rho), and the 0.4 V above hover
        # that the linearisation drops adds 0.4/14.9 = 2.7 % to travel (eps, rho agree to < 0.5 %) -> 5 %;
        # simple: also its lumped J_e, J_t (0.91) are 0.5 % / 4 % off b1's and b3's denominators -> 10 %
        assert abs(a - b) <= bound * abs(b), (i, a, b)


def _conservative_full():
    return plant("full", mu_e=0.0, mu_p=0.0, mu_t=0.0, coulomb_e=0.0, coulomb_p=0.0, coulomb_t=0.0,
                 rotor_tau=0.0, elevation_min_deg=-170.0, elevation_max_deg=170.0, pitch_limit_deg=170.0)


def test_full_energy_not_created_without_damping():
    pl = _conservative_full()
    pl.reset(elevation=-0.3, pitch=0.2)
    pl.state[4], pl.state[5] = 0.3, 0.8       # pitch and travel spinning: all coupling terms active
    e0 = pl.energy()
    lo, hi = [0.0, 0.0], [0.0, 0.0]
    worst = 0.0
    for _ in range(20000):                    # 20 s at 1 kHz, no input
        pl.step(0.0, 0.0, DT)
        worst = max(worst, abs(pl.energy() - e0))     # neither created nor lost
        for k in range(2):
            lo[k] = min(lo[k], pl.state[k])
            hi[k] = max(hi[k], pl.state[k])
    # the stops were never touched (they would remove energy)
    assert lo[0] > math.radians(-170) and hi[0] < math.radians(170) and max(-lo[1], hi[1]) < math.radians(170)
    assert lo[0] < -0.6   # the beam really swung (gravity exchanged energy)
    # RK4 at 1 ms errs ~1e-13 J here; a wrong coupling term creates > 1e-4 J over this run
    assert worst < 1e-9   # |E - E0|: a mis-derived coupling term also shows as energy lost


def test_rk4_is_fourth_order():
    def run(h, t_end=1.0):
        pl = plant("full", elevation_min_deg=-89.0, elevation_max_deg=89.0, pitch_limit_deg=89.0)
        pl.reset(elevation=0.1, pitch=0.1)
        pl.state[5] = 0.5
        for _ in range(round(t_end / h)):
            pl.step(9.0, 6.0, h)
        return pl.state

    ref = run(0.02 / 64)
    e1 = max(abs(a - b) for a, b in zip(run(0.02), ref))
    e2 = max(abs(a - b) for a, b in zip(run(0.01), ref))
    # error ~ h^4: halving h divides it by 16; [12, 20] allows the higher-order terms at these steps
    assert 12.0 <= e1 / e2 <= 20.0, (e1, e2)


def test_substeps_refine_the_same_trajectory():
    a = plant("full", substeps=1)
    b = plant("full", substeps=4)
    c = plant("full", substeps=1)
    for pl in (a, b, c):
        pl.reset(elevation=0.0)
    for _ in range(100):
        a.step(9.0, 6.0, 0.004)
        b.step(9.0, 6.0, 0.004)
    for _ in range(400):
        c.step(9.0, 6.0, 0.001)
    # 4 sub-steps of 1 ms are the same arithmetic as 4 steps of 1 ms, up to rounding
    assert max(abs(x - y) for x, y in zip(b.state, c.state)) < 1e-12
    assert a.state != b.state


def test_rotor_lag_is_first_order():
    pl = plant("full", rotor_tau=0.1)
    pl.reset(elevation=0.0)
    for _ in range(100):
        pl.step(10.0, 5.0, DT)
    uf, ub = pl.rotor_voltages
    # after one time constant a first-order lag is at 1 - 1/e of the step (RK4 error ~1e-12)
    assert uf == pytest.approx(10.0 * (1 - math.exp(-1)), rel=1e-6)
    assert ub == pytest.approx(5.0 * (1 - math.exp(-1)), rel=1e-6)


def test_large_friction_fault_stays_stable():
    pl = plant("full")
    pl.reset(elevation=0.0)
    pl.set_rotor_voltages(V_OP, V_OP)
    pl.extra_coulomb = (5.0, 5.0, 5.0)   # absurdly sticky joints: the widened tanh keeps RK4 stable
    pl.state[4] = 0.5
    for _ in range(2000):
        pl.step(V_OP + 0.5, V_OP - 0.5, DT)
    assert all(math.isfinite(v) for v in pl.state)
    # 5 N m of Coulomb friction beats 0.1 N m of pitch torque: the smoothed law creeps slowly the torque's
    # way (~6e-4 rad/s); RK4 on an un-widened tanh(v/0.01) settles at a spurious -0.02 rad/s instead
    assert 0.0 < pl.rates[1] < 0.005


def test_voltage_saturates_at_v_max():
    a, b = plant("full"), plant("full")
    for pl in (a, b):
        pl.reset(elevation=0.0)
    for _ in range(300):
        a.step(100.0, -100.0, DT)
        b.step(24.0, -24.0, DT)
    assert a.state == b.state  # beyond the amplifier limit the motor sees v_max


def test_coulomb_friction_stops_travel():
    def travel_rate(coulomb):
        pl = plant("full", rotor_tau=0.0, coulomb_t=coulomb)
        pl.reset(elevation=0.0)
        pl.state[5] = 1.0
        for _ in range(3000):
            pl.step(V_OP, V_OP, DT)
        return pl.state[5]
    # viscous only (0.274/0.95 per s): e^-0.87 of 1 rad/s is left after 3 s
    assert travel_rate(0.0) > 0.3
    # 0.5 N m Coulomb decelerates ~0.5 rad/s^2 on top: stopped before 3 s (smoothed: residual << 0.01)
    assert abs(travel_rate(0.5)) < 0.01


def test_nan_voltage_is_an_error():
    pl = plant("full")
    with pytest.raises(PlantError, match="full: motor voltage is not finite"):
        pl.step(float("nan"), 1.0, DT)


def test_nan_state_and_bad_reset_are_errors():
    pl = plant("quanser-nonlinear")
    with pytest.raises(PlantError, match="reset elevation is not finite"):
        pl.reset(elevation=float("nan"))
    with pytest.raises(PlantError, match="outside the stops"):
        pl.reset(elevation=math.radians(50))
    pl.reset(elevation=0.0)
    pl.state[3] = float("inf")
    with pytest.raises(PlantError, match="state is not finite"):
        pl.step(1.0, 1.0, DT)
    with pytest.raises(PlantError, match="time step must be > 0"):
        pl.step(1.0, 1.0, 0.0)


def test_negative_mass_is_an_error():
    with pytest.raises(RigConfigError, match="m_f: must be > 0"):
        make_plant(P0.with_(m_f=-0.5))
    with pytest.raises(RigConfigError, match="friction_smoothing: must be > 0"):
        validate(P0.with_(friction_smoothing=0.0))
    with pytest.raises(RigConfigError, match="rotor_tau: must be >= 0"):
        validate(P0.with_(rotor_tau=-0.1))


def test_unknown_model_is_an_error():
    with pytest.raises(PlantError, match="rig model 'wobbly' is not one of brentari, full"):
        make_plant(P0.with_(model="wobbly"))
    with pytest.raises(RigConfigError, match="model: 'wobbly' is not one of"):
        validate(P0.with_(model="wobbly"))


@pytest.mark.parametrize("model", ["paper-linear", "quanser-nonlinear", "full", "brentari"])
def test_angles_and_rates_are_the_first_six_states(model):
    pl = plant(model)
    pl.reset(elevation=0.1, pitch=0.05, travel=0.3)
    pl.step(V_OP + 0.5, V_OP, 0.01)
    assert pl.angles == tuple(pl.state[:3]) and pl.rates == tuple(pl.state[3:6])
    assert pl.t == pytest.approx(0.01)
