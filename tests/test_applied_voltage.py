"""Every controller is told the voltage that was actually applied, not the one it asked for.

The supervisor clamps to its own ``v_max`` (here 12 V, far inside the controllers' 24 V clip) and
slew-limits; an observer or anti-windup told what the law asked for would estimate a disturbance
that is not there (ADRC's ESO was told up to 8 V more than was applied).  The controller's own
record of the applied voltages (``u_sum_applied``, ``u_diff_applied``) is held against what the
loop sent (telemetry.csv) and against what the virtual rig applied (its own rig_log.csv).
"""
from __future__ import annotations

import pytest

from heli_hil.cli import main
from tests._doubles import ControllerWrapper, fly_with_double
from tests._runs import rig_log, summary, telemetry, write_config

CONTROLLERS = ("adrc", "fuzzy", "backstepping", "lqr", "pid")
V_MAX = 12.0


class Recorder(ControllerWrapper):
    """Records, each tick, what the real controller believes was applied (the loop tells it through
    ``applied`` after the supervisor)."""

    def __init__(self, inner) -> None:
        super().__init__(inner)
        self.beliefs: list[tuple[float, float, bool]] = []

    def applied(self, vf, vb):
        self.inner.applied(vf, vb)
        c = self.inner
        v_op = c.lin.v_op
        self.beliefs.append((v_op + 0.5 * (c.u_sum_applied + c.u_diff_applied),
                             v_op + 0.5 * (c.u_sum_applied - c.u_diff_applied), c.saturated))


@pytest.mark.parametrize("name", CONTROLLERS)
def test_the_controller_knows_the_voltage_the_rig_applied(tmp_path, monkeypatch, name):
    made = fly_with_double(monkeypatch, Recorder)
    # the linear reference model's take-off asks for more than the clamp (the authority shaper would not)
    cfg = write_config(tmp_path, name, duration=4.0, extra=f"[safety]\nv_max = {V_MAX}\n", shaper="model")
    assert main(["run", str(cfg), "--log-dir", str(tmp_path / "l")]) == 0
    s = summary(tmp_path / "l")
    assert s["timing"]["supervisor"]["clamped_ticks"] > 0     # the take-off asks for more than 12 V
    rows = telemetry(tmp_path / "l")
    beliefs = made[0].beliefs
    assert len(beliefs) == len(rows) == s["timing"]["ticks"]
    for row, (bf, bb, _) in zip(rows, beliefs):
        # telemetry prints 7 significant digits
        assert bf == pytest.approx(row["v_front"], abs=1e-5) and bb == pytest.approx(row["v_back"], abs=1e-5)
        assert abs(bf) <= V_MAX and abs(bb) <= V_MAX
    # clamped ticks are seen as saturated by the law (its anti-windup acts on them)
    assert any(sat for bf, bb, sat in beliefs if max(abs(bf), abs(bb)) >= V_MAX - 1e-9)
    # the rig applied nothing the controller did not know of: every armed sample's voltage is one it
    # believed applied (the frame carries millivolts)
    believed = {round(v * 1000) for bf, bb, _ in beliefs for v in (bf, bb)}
    believed.add(0)   # armed before the first flight command and after the safe stop's 0 V
    armed = [r for r in rig_log(tmp_path / "l") if r["armed"]]
    assert armed
    for r in armed:
        for v in (r["v_front"], r["v_back"]):
            mv = round(v * 1000)
            assert {mv - 1, mv, mv + 1} & believed, (r["t"], v)


class EsoWatch(ControllerWrapper):
    """Records each tick the measured elevation the ADRC got and its observer's state after the update."""

    def __init__(self, inner) -> None:
        super().__init__(inner)
        self.ticks: list[tuple[float, float, float, float]] = []

    def update(self, *a):
        out = self.inner.update(*a)
        e = self.inner.eso_e
        self.ticks.append((a[0], e.x1, e.x2, e.x3))
        return out


def test_the_adrc_observer_is_fed_what_the_rig_was_sent(tmp_path, monkeypatch):
    """An observer rebuilt from telemetry alone (the measured elevation, and the voltages the loop sent on
    the tick before) must follow the flying observer: fed anything else (the law's own request, or the
    request plus an offset) the disturbance estimate x3 parts from it at once."""
    from heli_hil.controllers.adrc import ESO

    made = fly_with_double(monkeypatch, EsoWatch)
    cfg = write_config(tmp_path, "adrc", duration=3.0, extra=f"[safety]\nv_max = {V_MAX}\n", shaper="model")
    assert main(["run", str(cfg), "--log-dir", str(tmp_path / "l")]) == 0
    rows = telemetry(tmp_path / "l")
    w = made[0]
    ctl = w.inner
    assert summary(tmp_path / "l")["timing"]["supervisor"]["clamped_ticks"] > 50   # the clamp did bite
    eso = ESO(ctl.b0_e, ctl.p["omega_o_elevation"], ctl.dt)
    worst = 0.0
    for k, (eps, x1, x2, x3) in enumerate(w.ticks):
        u_prev = rows[k - 1]["v_front"] + rows[k - 1]["v_back"] - 2 * ctl.lin.v_op if k else 0.0
        eso.update(eps, u_prev)
        worst = max(worst, abs(eso.x3 - x3))
    # telemetry prints voltages to 7 digits: the rebuilt x3 agrees to far better than one volt's worth
    # of disturbance (b0 * 1 V = 0.086 rad/s^2); fed 8 V too much it would be ~0.7 rad/s^2 off
    assert worst < 1e-3 * ctl.b0_e, worst
