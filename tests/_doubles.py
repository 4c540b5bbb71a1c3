"""Test doubles around the real controllers: the runner builds the configured controller and the test
wraps it, so the loop flies the real law with one behaviour changed or watched."""
from __future__ import annotations

from heli_hil import runner


class ControllerWrapper:
    """Delegates everything to the real controller ``inner``; subclasses change or record one thing."""

    def __init__(self, inner) -> None:
        self.inner, self.lin, self.name = inner, inner.lin, inner.name

    @property
    def pitch_ref(self):
        return self.inner.pitch_ref

    def reset(self):
        self.inner.reset()

    def design(self):
        return self.inner.design()

    def applied(self, vf, vb):
        self.inner.applied(vf, vb)

    def update(self, *a):
        return self.inner.update(*a)


def fly_with_double(monkeypatch, make) -> list:
    """Make the runner wrap the configured (real) controller in ``make(controller)``; the doubles
    made are appended to the returned list as runs build them."""
    made: list = []
    real_build = runner.build_controller

    def build(cfg):
        ctrl, diffs = real_build(cfg)
        made.append(make(ctrl))
        return made[-1], diffs
    monkeypatch.setattr(runner, "build_controller", build)
    return made
