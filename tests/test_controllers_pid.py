"""The one PID: derivative on measurement, back-calculation anti-windup, bumpless transfer; the travel loop."""
import math

import pytest

from heli_plant.params import RigParams, linear_coefficients
from heli_hil.controllers.base import Reference
from heli_hil.controllers.pid import PID, TRAVEL_PARAMS, TravelLoop


def test_reference_step_gives_no_derivative_kick():
    pid = PID(2.0, 0.0, 5.0, 0.002, -100.0, 100.0)
    u0 = pid.update(0.0, 0.0, 0.0)
    u1 = pid.update(1.0, 0.0, 0.0)      # the reference jumps, the measurement does not
    assert u1 - u0 == pytest.approx(2.0)   # kp * step only: D acts on the measured rate


def test_back_calculation_keeps_the_integrator_bounded_in_saturation():
    pid = PID(1.0, 10.0, 0.0, 0.002, -1.0, 1.0)
    for _ in range(20000):               # 40 s pinned against the limit by a 5-unit error
        u = pid.update(5.0, 0.0, 0.0)
    assert u == 1.0
    # Steady state of I' = ki e + kb (u_sat - u): I = u_sat - kp e + ki e / kb, far from ki e t = 2000.
    assert abs(pid.integral - (1.0 - 5.0 + 10.0 * 5.0 / pid.kb)) < 1e-6
    # And it leaves saturation within 0.5 s when the error reverses (no wound-up integral).
    for k in range(250):
        u = pid.update(-1.0, 0.0, 0.0)
        if u < 1.0:
            break
    assert u < 1.0


def test_track_gives_bumpless_transfer():
    pid = PID(3.0, 1.0, 0.5, 0.002, -10.0, 10.0)
    pid.track(2.5, 0.3, 0.1, 0.2)
    assert pid.update(0.3, 0.1, 0.2) == pytest.approx(2.5, abs=1e-3)


def test_travel_loop_sign_and_limit():
    b3 = linear_coefficients(RigParams()).b3
    p = {k: v.default for k, v in TRAVEL_PARAMS.items()}
    loop = TravelLoop(p, b3, 0.002)
    ref = Reference(travel=0.1, track_travel=True)
    r = loop.update(ref, 0.0, 0.0, 0.0)
    # b3 < 0: to move travel positive the helicopter must pitch negative.
    assert r < 0.0
    ref.travel = 100.0
    assert loop.update(ref, 0.0, 0.0, 0.0) == pytest.approx(-math.radians(p["pitch_ref_limit_deg"]))
    assert loop.r_d == 0.0     # limited: the reference is not moving


def test_a_nan_measurement_comes_out_as_nan_and_leaves_the_integrator_alone():
    """The runtime's supervisor stops on a non-finite command; a PID must not hide a NaN behind a limit."""
    import math

    from heli_hil.controllers.pid import PID
    pid = PID(2.0, 1.0, 0.5, 0.002, -5.0, 5.0)
    for _ in range(10):
        pid.update(1.0, 0.0, 0.0)
    integral = pid.integral
    assert math.isnan(pid.update(1.0, float("nan"), 0.0))
    assert pid.integral == integral
    assert math.isfinite(pid.update(1.0, 0.5, 0.0))     # and it flies on when the measurement is back


def test_the_pitch_integral_learns_while_pitch_is_tracked_and_holds_under_the_travel_loop():
    """pid-pi's rule: the pitch error is integrated while pitch is tracked directly; while the travel
    loop makes the pitch reference the integral holds the trim it learned (docs/controllers.md)."""
    from heli_hil.controllers.pid import PidController
    ctrl = PidController({"name": "pid", "pitch_ki": 30.0}, RigParams(), 0.002)
    ctrl.reset()
    ref = Reference(elevation=0.0, pitch=0.1)
    for _ in range(500):                          # 1 s of a 0.1 rad pitch error, pitch tracked directly
        ctrl.update(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, ref)
    learned = ctrl.pitch.integral
    assert learned > 0.0
    ref.track_travel, ref.travel = True, 0.5      # the travel loop takes over, far from its reference
    for _ in range(500):
        ctrl.update(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, ref)
        assert ctrl.pitch.integral == learned
    ref.track_travel = False
    ctrl.update(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, ref)
    assert ctrl.pitch.integral != learned         # and learns again once pitch is tracked directly


def test_travel_feedforward_follows_a_moving_reference_without_the_derivatives_lag():
    """travel_feedforward (the -pi variants): on the shaped reference, moving and accelerating, with the
    beam on it, the pitch reference is the reference's acceleration through the linear model, r''/b3;
    without it the derivative on the measured rate asks travel_kd r' / b3 against the motion."""
    b3 = linear_coefficients(RigParams()).b3
    p = {k: v.default for k, v in TRAVEL_PARAMS.items()}
    ref = Reference(travel=0.4, track_travel=True)
    ref.travel_d, ref.travel_dd = 0.1, 0.1
    plain = TravelLoop(p, b3, 0.002)
    ff = TravelLoop(dict(p, travel_feedforward=True), b3, 0.002)
    plain.pid.d_state = ref.travel_d     # each rate filter settled: on the measured rate, on the rate error
    ff.pid.d_state = 0.0
    for loop in (plain, ff):
        loop.update(ref, ref.travel, ref.travel_d, 0.0)
    assert ff.r == pytest.approx(ref.travel_dd / b3)
    assert plain.r == pytest.approx(-p["travel_kd"] / b3 * ref.travel_d)
    # and its rate: the beam pitched as asked, the pitch reference holds still (r''' = 0)
    ff.update(ref, ref.travel, ref.travel_d, ref.travel_dd / b3)
    assert ff.r_d == pytest.approx(0.0, abs=1e-12)


def test_pid_feedforward_puts_the_references_acceleration_on_the_motors_and_only_corrects_errors():
    """feedforward (pid-pi): a beam on its shaped elevation and pitch references gets exactly the
    references' accelerations through the linear model (r''/b1 on V_s, r''/b2 on V_d) from the PID;
    the published PID's derivative on the measured rates brakes the motion instead."""
    from heli_hil.controllers.pid import PidController
    rig = RigParams()
    c = linear_coefficients(rig)
    ref = Reference(elevation=0.1, pitch=0.05)
    ref.elevation_d, ref.elevation_dd, ref.pitch_d, ref.pitch_dd = 0.2, 0.5, -0.1, 2.0
    out = {}
    for ff in (False, True):
        ctrl = PidController({"name": "pid", "feedforward": ff}, rig, 0.002)
        ctrl.reset()
        ctrl.seed(ref.elevation, ref.pitch, 0.0, ref.elevation_d, ref.pitch_d, 0.0, ref, c.v_op, c.v_op)
        vf, vb = ctrl.update(ref.elevation, ref.pitch, 0.0, ref.elevation_d, ref.pitch_d, 0.0, ref)
        out[ff] = (vf + vb - 2.0 * c.v_op, vf - vb)
    assert out[True][0] == pytest.approx(ref.elevation_dd / c.b1, rel=1e-6)
    assert out[True][1] == pytest.approx(ref.pitch_dd / c.b2, rel=1e-6)
    assert out[False][0] == pytest.approx(-45.0 * ref.elevation_d, rel=1e-6)
    assert out[False][1] == pytest.approx(-8.0 * ref.pitch_d, rel=1e-6)


@pytest.mark.parametrize("feedforward", [False, True])
def test_a_travel_loop_seeded_on_a_turning_beam_continues_the_flying_pitch_reference(feedforward):
    """A switch in under the travel loop (Controller.seed): the first pitch reference is the flying law's,
    with travel_feedforward too (seeded on the measured rate, the feedforward law jumped by
    travel_kd r' / b3 at the switch: 28 deg on a beam turning at 0.3 rad/s)."""
    b3 = linear_coefficients(RigParams()).b3
    p = dict({k: v.default for k, v in TRAVEL_PARAMS.items()}, travel_feedforward=feedforward)
    loop = TravelLoop(p, b3, 0.002)
    ref = Reference(travel=1.0, track_travel=True)
    ref.travel_d = 0.3
    flying = math.radians(2.0)
    loop.seed(ref, 0.98, 0.3, flying)
    assert loop.update(ref, 0.98, 0.3, flying) == pytest.approx(flying, abs=math.radians(0.05))
