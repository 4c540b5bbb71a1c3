"""The least-squares fit: the problem in normalised parameters, its residuals and forward-difference
Jacobians, the segments' initial states (variable projection), and ``least_squares`` on them."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from heli_plant.params import RigParams

from .batch import Batch
from .specs import ModelSpec

BIG = 10.0   # rad: what a non-finite prediction (a diverging trial) counts as


@dataclass
class Problem:
    spec: ModelSpec
    start: RigParams
    start_values: dict[str, float]
    free: list[str]
    scale: np.ndarray           # per free parameter
    lower: np.ndarray           # in normalised units
    upper: np.ndarray
    held: dict[str, float]      # every non-free parameter's value

    def theta(self, z: np.ndarray) -> np.ndarray:
        return np.asarray(z) * self.scale

    def columns(self, Z: np.ndarray) -> dict[str, np.ndarray]:
        """Parameter arrays for K normalised points (P, K)."""
        K = Z.shape[1]
        th = {k: np.full(K, v) for k, v in self.held.items()}
        for j, name in enumerate(self.free):
            th[name] = Z[j] * self.scale[j]
        if "kf" in th and "kf" in self.free:
            r = th["kf"] / self.start_values["kf"]
            th["kf_front"] = self.start_values["kf_front"] * r
            th["kf_back"] = self.start_values["kf_back"] * r
        return th

    def values(self, z: np.ndarray) -> dict[str, float]:
        v = dict(self.held)
        for j, name in enumerate(self.free):
            v[name] = float(z[j] * self.scale[j])
        return v


def make_problem(spec: ModelSpec, start: RigParams, free: list[str], current: dict[str, float]) -> Problem:
    spec.prepare(start)
    sv = spec.values(start)
    scale = np.array([max(abs(sv[n]), spec.param(n).floor) for n in free])
    lo, hi = [], []
    for j, n in enumerate(free):
        a, b = spec.bounds(n, current, free)
        lo.append(a / scale[j])
        hi.append(b / scale[j])
    held = {k: v for k, v in current.items() if k not in free}
    return Problem(spec, start, sv, list(free), scale, np.array(lo), np.array(hi), held)


def residuals(prob: Problem, batch: Batch, Z: np.ndarray, DX: np.ndarray | None = None) -> np.ndarray:
    """(m, K) predicted minus measured angles at every residual row of every segment, for K points.

    Rows are ordered (axis, residual row, segment): row ``i`` belongs to segment ``i % nseg``."""
    pred = prob.spec.simulate(batch, prob.columns(Z), DX)
    r = pred - batch.meas[..., None]
    r = r.reshape(-1, Z.shape[1])
    bad = ~np.isfinite(r)
    if bad.any():
        r[bad] = BIG
    np.clip(r, -BIG, BIG, out=r)
    return r


REL_STEP = 1e-6      # forward-difference step, normalised parameter units
STATE_STEP = 1e-3    # and in STATE_SCALE units (1 urad, 10 urad/s)


def jacobians(prob: Problem, batch: Batch, z: np.ndarray, dx: np.ndarray | None = None,
              states: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Forward differences, every column integrated at once.

    Returns the residuals at ``z`` (m,), their (m, P) Jacobian in normalised parameter units and,
    with ``states``, the (m, 6) derivatives of every row with respect to its own segment's six
    initial states (the segments are independent, so one perturbation of a state in every segment
    at once gives them all)."""
    P = len(z)
    nc = 1 + P + (6 if states else 0)
    Z = np.repeat(z[:, None], nc, axis=1)
    for j in range(P):
        Z[j, 1 + j] += REL_STEP
    DX = None
    if states or dx is not None:
        DX = np.zeros((6, batch.nseg, nc)) if dx is None else np.repeat(dx[:, :, None], nc, axis=2)
    if states:
        for i in range(6):
            DX[i, :, 1 + P + i] += STATE_STEP
    R = residuals(prob, batch, Z, DX)
    r = R[:, 0]
    Jp = (R[:, 1:1 + P] - r[:, None]) / REL_STEP
    D = (R[:, 1 + P:] - r[:, None]) / STATE_STEP if states else None
    return r, Jp, D


def _by_segment(M: np.ndarray, batch: Batch) -> np.ndarray:
    """(m, c) rows ordered (axis, row, segment) -> (nseg, 3 * nrec, c)."""
    c = M.shape[1]
    return M.reshape(3, len(batch.rec), batch.nseg, c).transpose(2, 0, 1, 3).reshape(batch.nseg, -1, c)


def _state_steps(D: np.ndarray, r: np.ndarray, batch: Batch) -> np.ndarray:
    """Gauss-Newton steps (6, nseg) of every segment's initial state: minimise |r + D step| per segment."""
    A = _by_segment(D, batch)
    g = _by_segment(r[:, None], batch)[..., 0]
    AtA = np.einsum("kri,krj->kij", A, A)
    AtA += np.eye(6)[None] * (1e-10 * np.trace(AtA, axis1=1, axis2=2)[:, None, None] + 1e-300)
    return -np.linalg.solve(AtA, np.einsum("kri,kr->ki", A, g)[..., None])[..., 0].T


def project_states(Jp: np.ndarray, D: np.ndarray, batch: Batch) -> np.ndarray:
    """The parameters' Jacobian with each segment's initial states eliminated (what the states cannot absorb).

    (J~^T J~ is the Schur complement of the states' block of the full J^T J, so its inverse is the
    parameters' block of the full inverse: the uncertainty with the states estimated too; and J~ is
    the Jacobian of the variable-projection residual, Kaufman's form.)"""
    A = _by_segment(D, batch)
    B = _by_segment(Jp, batch)
    AtA = np.einsum("kri,krj->kij", A, A)
    AtA += np.eye(6)[None] * (1e-12 * np.trace(AtA, axis1=1, axis2=2)[:, None, None] + 1e-300)
    AtB = np.einsum("kri,krp->kip", A, B)
    coef = np.linalg.solve(AtA, AtB)
    Pj = B - np.einsum("kri,kip->krp", A, coef)
    P = Jp.shape[1]
    return Pj.reshape(batch.nseg, 3, len(batch.rec), P).transpose(1, 2, 0, 3).reshape(-1, P)


def fit_states(spec: ModelSpec, batch: Batch, th: dict[str, np.ndarray], iters: int = 3) -> np.ndarray:
    """Every segment's initial-state correction (6, nseg, K) that best fits it, for each of K parameter
    sets held fixed: batched Gauss-Newton, six unknowns a segment (state estimation, not a fit)."""
    K = len(next(iter(th.values())))
    nseg = batch.nseg
    dx = np.zeros((6, nseg, K))
    big = {k: np.repeat(np.asarray(v, float), 7) for k, v in th.items()}
    for _ in range(iters):
        DX = np.repeat(dx, 7, axis=2)
        for i in range(6):
            DX[i, :, 1 + i::7] += STATE_STEP
        pred = spec.simulate(batch, big, DX)
        R = (pred - batch.meas[..., None])
        R = np.where(np.isfinite(R), R, BIG).reshape(3, len(batch.rec), nseg, K, 7)
        r = R[..., 0]
        Dm = (R[..., 1:] - r[..., None]) / STATE_STEP                 # (3, nrec, nseg, K, 6)
        A = np.einsum("arski,arskj->skij", Dm, Dm)
        A += np.eye(6) * (1e-10 * np.trace(A, axis1=2, axis2=3)[..., None, None] + 1e-300)
        g = np.einsum("arski,arsk->ski", Dm, r)
        step = np.linalg.solve(A, g[..., None])[..., 0]               # (nseg, K, 6)
        dx -= step.transpose(2, 0, 1)
    return dx


@dataclass
class FitResult:
    z: np.ndarray
    dx: np.ndarray | None
    cost: float
    nfev: int
    njev: int
    status: str
    J: np.ndarray          # parameters' Jacobian at the optimum (the states eliminated when they were free)
    r: np.ndarray


class _Projected:
    """The residual with every segment's initial state re-estimated for the parameters asked about
    (variable projection): ``least_squares`` sees the parameters only, and a small dense problem."""

    def __init__(self, prob: Problem, batch: Batch, dx0: np.ndarray | None) -> None:
        self.prob, self.batch = prob, batch
        self.dx = np.zeros((6, batch.nseg)) if dx0 is None else np.array(dx0, float)
        self.first = True
        self.at: dict[bytes, np.ndarray] = {}   # z -> the states found for it
        self.jac_cache: dict = {}
        self.nfev = self.njev = 0

    def states_for(self, z: np.ndarray) -> np.ndarray:
        dx = self.dx
        for _ in range(2 if self.first else 1):   # warm-started: one Gauss-Newton step is enough
            r, _, D = self._state_jac(z, dx)
            dx = dx + _state_steps(D, r, self.batch)
        self.first = False
        return dx

    def _state_jac(self, z, dx):
        nc = 7
        Z = np.repeat(z[:, None], nc, axis=1)
        DX = np.repeat(dx[:, :, None], nc, axis=2)
        for i in range(6):
            DX[i, :, 1 + i] += STATE_STEP
        R = residuals(self.prob, self.batch, Z, DX)
        r = R[:, 0]
        return r, None, (R[:, 1:] - r[:, None]) / STATE_STEP

    def fun(self, z: np.ndarray) -> np.ndarray:
        self.nfev += 1
        dx = self.states_for(z)
        r = residuals(self.prob, self.batch, z[:, None], dx[:, :, None])[:, 0]
        self.at = {z.tobytes(): dx}
        self.dx = dx            # warm start for the next point asked about
        return r

    def parts(self, z: np.ndarray):
        key = z.tobytes()
        if key not in self.jac_cache:
            dx = self.at.get(key)
            if dx is None:
                dx = self.states_for(z)
            r, Jp, D = jacobians(self.prob, self.batch, z, dx, states=True)
            self.jac_cache = {key: (dx, r, Jp, D, project_states(Jp, D, self.batch))}
        return self.jac_cache[key]

    def jac(self, z: np.ndarray) -> np.ndarray:
        self.njev += 1
        return self.parts(z)[4]


def _inside(prob: Problem, z0: np.ndarray) -> np.ndarray:
    """``z0`` within the bounds, strictly (least_squares wants that)."""
    z0 = np.clip(z0, prob.lower, prob.upper)
    span = np.where(np.isfinite(prob.upper - prob.lower), prob.upper - prob.lower, 1.0)
    z0 = np.where(z0 <= prob.lower, prob.lower + 1e-9 * span, z0)
    return np.where(z0 >= prob.upper, prob.upper - 1e-9 * span, z0)


def fit(prob: Problem, batch: Batch, z0: np.ndarray, states: bool = False, dx0: np.ndarray | None = None,
        max_nfev: int = 40, tol: float = 1e-8) -> FitResult:
    """``least_squares`` on the segments' residuals.  With ``states`` every segment's initial state is
    estimated too (multiple shooting proper: the measured state is only its first guess), by variable
    projection: for every parameter vector tried, each segment's six initial states are re-fitted
    (Gauss-Newton, warm-started) and the Jacobian is the projected one."""
    from scipy.optimize import least_squares

    z0 = _inside(prob, z0)
    if states:
        pr = _Projected(prob, batch, dx0)
        res = least_squares(pr.fun, z0, jac=pr.jac, bounds=(prob.lower, prob.upper), method="trf",
                            x_scale="jac", ftol=tol, xtol=tol, gtol=tol, max_nfev=max_nfev)
        dx, r, Jp, D, J = pr.parts(res.x)
        return FitResult(res.x, dx, float(0.5 * r @ r), pr.nfev, pr.njev, str(res.message), J, r)
    cache: dict = {}

    def fun(z):
        return residuals(prob, batch, z[:, None])[:, 0]

    def jac(z):
        key = z.tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = jacobians(prob, batch, z)[1]
        return cache[key]

    res = least_squares(fun, z0, jac=jac, bounds=(prob.lower, prob.upper), method="trf", x_scale="jac",
                        ftol=tol, xtol=tol, gtol=tol, max_nfev=max_nfev)
    return FitResult(res.x, None, float(res.cost), int(res.nfev), int(res.njev or 0), str(res.message),
                     jac(res.x), res.fun)

