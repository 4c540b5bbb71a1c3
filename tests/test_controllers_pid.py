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
