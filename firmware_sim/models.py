"""Plant models of the 3-DOF helicopter, selectable by name (``RigParams.model``).

Every model takes absolute motor voltages (V) and integrates with a fixed-step
RK4 (``params.substeps`` sub-steps per call of ``step``).  State vector
``x = [eps, rho, lam, deps, drho, dlam, ...]`` (extra states, such as rotor lag,
follow); ``angles`` and ``rates`` are the first six.  Disturbances enter as
angular accelerations (rad/s^2) on elevation and pitch, the seed paper's D_eps
and D_rho.
"""
from __future__ import annotations

import math

from .params import RigParams, linear_coefficients, validate


class PlantError(ValueError):
    """An input or state no physical rig can have (NaN voltage, infinite state)."""


class Plant:
    """Base class: fixed-step RK4 on ``derivatives``; subclasses give the physics."""

    name = "base"
    n_states = 6

    def __init__(self, params: RigParams) -> None:
        self.params = validate(params)
        self.state = [0.0] * self.n_states
        self.t = 0.0
        self.reset()

    # -- what a subclass provides ------------------------------------------------
    def derivatives(self, x: list[float], v_front: float, v_back: float,
                    d_eps: float, d_rho: float) -> list[float]:
        raise NotImplementedError

    def rest_elevation(self) -> float:
        """Where the beam is when nothing drives it (0 for the linear model)."""
        return 0.0

    # -- the common part ---------------------------------------------------------------
    def reset(self, elevation: float | None = None, pitch: float = 0.0, travel: float = 0.0) -> None:
        self.state = [0.0] * self.n_states
        self.state[0] = self.rest_elevation() if elevation is None else float(elevation)
        self.state[1] = float(pitch)
        self.state[2] = float(travel)
        self.t = 0.0

    @property
    def angles(self) -> tuple[float, float, float]:
        x = self.state
        return x[0], x[1], x[2]

    @property
    def rates(self) -> tuple[float, float, float]:
        x = self.state
        return x[3], x[4], x[5]

    def step(self, v_front: float, v_back: float, dt: float,
             d_eps: float = 0.0, d_rho: float = 0.0) -> None:
        """Advance by ``dt`` seconds holding the voltages (zero-order hold)."""
        if not (math.isfinite(v_front) and math.isfinite(v_back)):
            raise PlantError(f"{self.name}: motor voltage is not finite (front {v_front!r}, back {v_back!r})")
        if not (math.isfinite(d_eps) and math.isfinite(d_rho)):
            raise PlantError(f"{self.name}: disturbance is not finite ({d_eps!r}, {d_rho!r})")
        if not dt > 0:
            raise PlantError(f"{self.name}: time step must be > 0, got {dt!r}")
        n = self.params.substeps
        h = dt / n
        x = self.state
        f = self.derivatives
        for _ in range(n):
            k1 = f(x, v_front, v_back, d_eps, d_rho)
            k2 = f([a + 0.5 * h * b for a, b in zip(x, k1)], v_front, v_back, d_eps, d_rho)
            k3 = f([a + 0.5 * h * b for a, b in zip(x, k2)], v_front, v_back, d_eps, d_rho)
            k4 = f([a + h * b for a, b in zip(x, k3)], v_front, v_back, d_eps, d_rho)
            x = [a + (h / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                 for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]
            x = self.constrain(x)
        for v in x:
            if not math.isfinite(v):
                raise PlantError(f"{self.name}: state diverged to {v!r}")
        self.state = x
        self.t += dt

    def constrain(self, x: list[float]) -> list[float]:
        """End stops and other hard limits after each sub-step; none by default."""
        return x


class PaperLinear(Plant):
    """The seed paper's eqs. 5-7 about hover: eps'' = b1 (Vs - 2 V_op), rho'' = b2 Vd, lam'' = b3 rho."""

    name = "paper-linear"

    def __init__(self, params: RigParams) -> None:
        self.lin = linear_coefficients(params)
        super().__init__(params)

    def derivatives(self, x, v_front, v_back, d_eps, d_rho):
        c = self.lin
        return [x[3], x[4], x[5],
                c.b1 * (v_front + v_back - 2.0 * c.v_op) + d_eps,
                c.b2 * (v_front - v_back) + d_rho,
                c.b3 * x[1]]


MODEL_CLASSES: dict[str, type[Plant]] = {
    PaperLinear.name: PaperLinear,
}


def make_plant(params: RigParams) -> Plant:
    """The plant model ``params.model`` names."""
    try:
        cls = MODEL_CLASSES[params.model]
    except KeyError:
        raise PlantError(f"rig model {params.model!r} is not one of {', '.join(sorted(MODEL_CLASSES))}") from None
    return cls(params)
