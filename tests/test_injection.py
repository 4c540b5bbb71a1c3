"""Disturbance and fault injection: values at the right times, faults changing the plant, clear errors."""
from __future__ import annotations

import math

import pytest

from firmware_sim.injection import Injection, InjectionError
from heli_plant.models import make_plant
from heli_plant.params import RigParams, linear_coefficients

P0 = RigParams()
V_OP = linear_coefficients(P0).v_op


def inj(dist=(), faults=()):
    return Injection.from_tables(list(dist), list(faults), "test.toml")


def test_none_injects_nothing():
    i = Injection.none()
    assert not i
    assert i.disturbance(3.0) == (0.0, 0.0)
    assert i.measure(3.0, 0.1, 0.2, 0.3) == (0.1, 0.2, 0.3)
    pl = make_plant(P0)
    i.apply_plant_faults(pl, 3.0)
    assert (pl.thrust_front, pl.thrust_back) == (1.0, 1.0)
    assert pl.extra_viscous == (0.0, 0.0, 0.0) and pl.extra_coulomb == (0.0, 0.0, 0.0)
    assert i.to_dict() == {"disturbances": [], "faults": [], "quiet_from_s": 0.0}


def test_step_starts_at_start_and_stops_at_end():
    i = inj([{"axis": "elevation", "kind": "step", "start": 5.0, "amplitude": 0.3, "end": 8.0}])
    assert i.disturbance(4.999) == (0.0, 0.0)
    assert i.disturbance(5.0) == (0.3, 0.0)
    assert i.disturbance(7.999) == (0.3, 0.0)
    assert i.disturbance(8.0) == (0.0, 0.0)


def test_pulse_lasts_its_duration_on_pitch():
    i = inj([{"axis": "pitch", "kind": "pulse", "start": 2.0, "amplitude": -1.5, "duration": 0.5}])
    assert i.disturbance(1.99) == (0.0, 0.0)
    assert i.disturbance(2.25) == (0.0, -1.5)
    assert i.disturbance(2.5) == (0.0, 0.0)


def test_sine_has_its_frequency_and_phase_from_start():
    i = inj([{"axis": "elevation", "kind": "sine", "start": 1.0, "amplitude": 0.2,
              "frequency_hz": 0.5, "phase_deg": 90.0}])
    assert i.disturbance(0.9) == (0.0, 0.0)
    assert i.disturbance(1.0)[0] == pytest.approx(0.2)            # phase 90 deg at start: peak
    assert i.disturbance(2.0)[0] == pytest.approx(-0.2)           # half a period (1 s) later: trough
    assert i.disturbance(1.5)[0] == pytest.approx(0.0, abs=1e-12)  # a quarter period: zero crossing


def test_disturbances_on_one_axis_add():
    i = inj([{"axis": "elevation", "kind": "step", "amplitude": 0.1},
             {"axis": "elevation", "kind": "step", "amplitude": 0.2, "start": 1.0},
             {"axis": "pitch", "kind": "step", "amplitude": 0.5}])
    assert i.disturbance(0.5) == pytest.approx((0.1, 0.5))
    assert i.disturbance(1.5) == pytest.approx((0.3, 0.5))


def test_thrust_loss_reduces_elevation_acceleration_by_factor():
    for model in ("paper-linear", "quanser-nonlinear", "full", "brentari"):
        pl = make_plant(P0.with_(model=model, rotor_tau=0.0))
        pl.reset(elevation=0.0)
        i = inj(faults=[{"kind": "thrust_loss", "rotor": "front", "factor": 0.7, "start": 1.0},
                        {"kind": "thrust_loss", "rotor": "back", "factor": 0.7, "start": 1.0}])
        i.apply_plant_faults(pl, 0.5)
        assert (pl.thrust_front, pl.thrust_back) == (1.0, 1.0)
        # at eps = 0 the gravity/restoring term is known; subtract it to isolate the thrust part
        grav = pl.derivatives(pl.state, 0.0, 0.0, 0.0, 0.0)[3]
        healthy = pl.derivatives(pl.state, 6.0, 6.0, 0.0, 0.0)[3] - grav
        i.apply_plant_faults(pl, 1.5)
        assert (pl.thrust_front, pl.thrust_back) == (0.7, 0.7)
        faulty = pl.derivatives(pl.state, 6.0, 6.0, 0.0, 0.0)[3] - grav
        assert faulty == pytest.approx(0.7 * healthy, rel=1e-6), model


def test_one_rotor_thrust_loss_pitches_the_body():
    pl = make_plant(P0.with_(rotor_tau=0.0))
    pl.reset(elevation=0.0)
    i = inj(faults=[{"kind": "thrust_loss", "rotor": "front", "factor": 0.5}])
    for k in range(200):
        i.apply_plant_faults(pl, k * 0.001)
        pl.step(V_OP, V_OP, 0.001)
    assert pl.angles[1] < -0.01  # the back rotor wins: the body pitches back (negative rho)


def test_stuck_encoder_holds_the_value_at_fault_start():
    i = inj(faults=[{"kind": "encoder_stuck", "axis": "pitch", "start": 1.0, "end": 2.0}])
    assert i.measure(0.9, 0.1, 0.2, 0.3) == (0.1, 0.2, 0.3)
    assert i.measure(1.0, 0.1, 0.25, 0.3) == (0.1, 0.25, 0.3)
    assert i.measure(1.5, 0.4, 0.9, 0.6) == (0.4, 0.25, 0.6)   # only pitch holds
    assert i.measure(2.0, 0.4, 0.9, 0.6) == (0.4, 0.9, 0.6)    # released at end


def test_encoder_bias_adds():
    i = inj(faults=[{"kind": "encoder_bias", "axis": "travel", "bias_deg": 2.0, "start": 1.0}])
    assert i.measure(0.5, 0.0, 0.0, 1.0) == (0.0, 0.0, 1.0)
    assert i.measure(1.5, 0.0, 0.0, 1.0) == pytest.approx((0.0, 0.0, 1.0 + math.radians(2.0)))


def test_friction_fault_adds_friction_and_slows_travel():
    i = inj(faults=[{"kind": "friction", "axis": "travel", "viscous": 0.5, "coulomb": 0.1, "start": 0.0}])
    pl = make_plant(P0.with_(rotor_tau=0.0))
    i.apply_plant_faults(pl, 0.0)
    assert pl.extra_viscous == (0.0, 0.0, 0.5) and pl.extra_coulomb == (0.0, 0.0, 0.1)
    ref = make_plant(P0.with_(rotor_tau=0.0))
    for p in (pl, ref):
        p.reset(elevation=0.0)
        p.state[5] = 1.0
    for _ in range(1000):
        pl.step(V_OP, V_OP, 0.001)
        ref.step(V_OP, V_OP, 0.001)
    # the added 0.5 N m s alone would leave e^-0.5 of the healthy rate after 1 s; Coulomb takes more
    assert pl.rates[2] < 0.65 * ref.rates[2]


def test_to_dict_describes_what_is_configured():
    i = inj([{"axis": "pitch", "kind": "sine", "amplitude": 0.1, "frequency_hz": 2.0}],
            [{"kind": "thrust_loss", "rotor": "back", "factor": 0.5, "start": 3.0, "end": 4.0}])
    d = i.to_dict()
    assert d["disturbances"] == [{"axis": "pitch", "kind": "sine", "start": 0.0, "amplitude": 0.1,
                                  "frequency_hz": 2.0, "phase_deg": 0.0}]
    assert d["faults"] == [{"kind": "thrust_loss", "start": 3.0, "end": 4.0, "rotor": "back", "factor": 0.5}]


@pytest.mark.parametrize("dist,faults,message", [
    ([{"axis": "elevation", "kind": "ramp", "amplitude": 1}], [],
     "test.toml: disturbances[0]: kind: 'ramp' is not one of step, pulse, sine"),
    ([{"axis": "elevation", "kind": "step", "amplitude": 1}, {"axis": "yaw", "kind": "step", "amplitude": 1}], [],
     "test.toml: disturbances[1]: axis: 'yaw' is not one of elevation, pitch"),
    ([{"axis": "pitch", "kind": "step", "amplitude": "big"}], [],
     "test.toml: disturbances[0]: amplitude: expected a number, got 'big'"),
    ([{"axis": "pitch", "kind": "pulse", "amplitude": 1.0}], [],
     "test.toml: disturbances[0]: duration: missing"),
    ([{"axis": "pitch", "kind": "step", "amplitude": 1.0, "duration": 2.0}], [],
     "test.toml: disturbances[0]: duration: unknown key for kind 'step'"),
    ([{"axis": "pitch", "kind": "sine", "amplitude": 1.0, "frequency_hz": -1}], [],
     "test.toml: disturbances[0]: frequency_hz: must be > 0"),
    ([{"axis": "pitch", "kind": "step", "amplitude": 1.0, "start": 3.0, "end": 2.0}], [],
     "test.toml: disturbances[0]: end: must be after start"),
    ([], [{"kind": "thrust_loss", "rotor": "front", "factor": 1.5}],
     "test.toml: faults[0]: factor: must be from 0 to 1"),
    ([], [{"kind": "thrust_loss", "rotor": "left", "factor": 0.5}],
     "test.toml: faults[0]: rotor: 'left' is not one of front, back"),
    ([], [{"kind": "melt"}], "test.toml: faults[0]: kind: 'melt' is not one of"),
    ([], [{"kind": "friction", "axis": "pitch", "viscous": -1.0}], "test.toml: faults[0]: viscous: must be >= 0"),
    ([], [{"kind": "friction", "axis": "pitch"}], "test.toml: faults[0]: viscous/coulomb: give at least one"),
    ([], [{"kind": "encoder_bias", "axis": "pitch", "bias_deg": float("nan")}],
     "test.toml: faults[0]: bias_deg: nan is not finite"),
    ([], ["not a table"], "test.toml: faults[0]: expected a table, got str"),
    # a size the plant multiplies in, beyond any rig: refused here, not an overflow mid-flight
    ([{"axis": "pitch", "kind": "step", "amplitude": -1e308}], [],
     "test.toml: disturbances[0]: amplitude: -1e+308 is beyond any rig (|value| <= 1e+06)"),
    ([{"axis": "pitch", "kind": "sine", "amplitude": 1.0, "frequency_hz": 1e300}], [],
     "test.toml: disturbances[0]: frequency_hz: 1e+300 is beyond any rig"),
    ([], [{"kind": "friction", "axis": "travel", "coulomb": 1e7}], "test.toml: faults[0]: coulomb: 10000000.0 is beyond"),
    ([], [{"kind": "friction", "axis": "travel", "viscous": 2e6}], "test.toml: faults[0]: viscous: 2000000.0 is beyond"),
    ([], [{"kind": "encoder_bias", "axis": "pitch", "bias_deg": 1e308}], "test.toml: faults[0]: bias_deg: 1e+308 is"),
])
def test_bad_tables_name_where_index_and_key(dist, faults, message):
    with pytest.raises(InjectionError) as exc:
        Injection.from_tables(dist, faults, "test.toml")
    assert str(exc.value).startswith(message)
    assert "\n" not in str(exc.value)


def test_tables_must_be_lists():
    with pytest.raises(InjectionError, match=r"test.toml: disturbances: expected a list of tables"):
        Injection.from_tables({"axis": "pitch"}, [], "test.toml")
    assert isinstance(InjectionError("x"), ValueError)


def test_from_document_reads_both_lists():
    doc = {"rig": {}, "disturbances": [{"axis": "pitch", "kind": "step", "amplitude": 0.5}],
           "faults": [{"kind": "encoder_bias", "axis": "elevation", "bias_deg": 1.0}]}
    i = Injection.from_document(doc, "rig.toml")
    assert i.disturbance(0.0) == (0.0, 0.5)
    assert i.measure(0.0, 0.0, 0.0, 0.0)[0] == pytest.approx(math.radians(1.0))


@pytest.mark.parametrize("tables, quiet", [
    ([], 0.0),
    ([{"axis": "pitch", "kind": "pulse", "start": 20.0, "duration": 3.0, "amplitude": 0.6}], 23.0),
    ([{"axis": "elevation", "kind": "step", "start": 5.0, "amplitude": 0.1}], 5.0),   # a constant from 5 s
    ([{"axis": "elevation", "kind": "step", "start": 5.0, "end": 9.0, "amplitude": 0.1}], 9.0),
    ([{"axis": "pitch", "kind": "sine", "start": 1.0, "end": 12.0, "frequency_hz": 1.0, "amplitude": 0.1},
      {"axis": "elevation", "kind": "pulse", "start": 2.0, "duration": 1.0, "amplitude": 0.1}], 12.0),
    ([{"axis": "pitch", "kind": "sine", "start": 1.0, "frequency_hz": 1.0, "amplitude": 0.1}], math.inf),
])
def test_quiet_from_is_when_the_last_disturbance_stops_changing(tables, quiet):
    inj = Injection.from_tables(tables, [], "t")
    assert inj.quiet_from() == quiet and inj.to_dict()["quiet_from_s"] == (None if quiet == math.inf else quiet)


@pytest.mark.parametrize("faults, quiet", [
    ([{"kind": "thrust_loss", "rotor": "front", "factor": 0.5, "start": 30.0}], 30.0),   # a constant from 30 s
    ([{"kind": "encoder_bias", "axis": "pitch", "bias_deg": 1.0, "start": 3.0, "end": 33.0}], 33.0),
])
def test_a_fault_counts_as_a_change_at_its_start_and_its_end(faults, quiet):
    pulse = [{"axis": "pitch", "kind": "pulse", "start": 20.0, "duration": 3.0, "amplitude": 0.6}]
    assert Injection.from_tables(pulse, faults, "t").quiet_from() == quiet
