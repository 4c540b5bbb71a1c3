"""What the fit can say: the parameters' uncertainty, which of them these runs cannot pin down and
what they trade off against, and how correlated the residuals are."""
from __future__ import annotations

import math

import numpy as np

from .batch import Batch
from .fit import Problem
from .runs import QUANT_RMS

REL_LIMIT = 0.2                # a parameter less certain than this (relative 1 sigma) is not identifiable


def pinv_diag(J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """diag((J^T J)^-1) and the (pseudo-)inverse itself, robust to exact singularity."""
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    tiny = s < max(s.max(), 1e-300) * 1e-13
    inv = np.where(tiny, np.inf, 1.0 / np.maximum(s, 1e-300) ** 2)
    with np.errstate(invalid="ignore"):
        G = (Vt.T * np.where(tiny, 0.0, inv)) @ Vt
        d = (Vt.T ** 2) @ inv
    return d, G


def identifiability(prob: Problem, J: np.ndarray, current: dict[str, float], noise: float = 0.0,
                    tau: float = 1.0) -> np.ndarray:
    """Per free parameter: its 1-sigma uncertainty relative to its value (or its floor, if larger) were the
    replay's error the larger of ``noise`` and the encoders' quantisation (``QUANT_RMS``, white), with the
    other free parameters and the segments' initial states estimated too (``J``: states eliminated)."""
    d, _ = pinv_diag(J)
    noise_eff, tau_eff = (noise, tau) if noise > QUANT_RMS else (QUANT_RMS, 1.0)
    ref = np.array([max(abs(current[n]), prob.spec.param(n).floor) for n in prob.free])
    with np.errstate(invalid="ignore"):
        sig = np.sqrt(np.where(np.isfinite(d), d, np.inf)) * prob.scale * noise_eff * math.sqrt(tau_eff)
    return sig / ref


def trade_offs(prob: Problem, J: np.ndarray, j: int) -> list[str]:
    """The free parameters whose changes best mimic parameter ``j``'s effect on the replay (a least-squares
    fit of its Jacobian column by the others'), largest share first; empty if they explain little of it
    (then it simply barely moves the replay)."""
    others = [k for k in range(J.shape[1]) if k != j]
    col = J[:, j]
    nj = float(np.linalg.norm(col))
    if not others or nj == 0.0:
        return []
    A = J[:, others]
    x, *_ = np.linalg.lstsq(A, col, rcond=None)
    explained = 1.0 - float(np.linalg.norm(col - A @ x)) ** 2 / nj ** 2
    if explained < 0.5:
        return []
    share = np.abs(x) * np.linalg.norm(A, axis=0)
    order = np.argsort(-share)
    return [prob.free[others[k]] for k in order if share[k] >= 0.25 * share[order[0]]]


def unidentifiable(prob: Problem, J: np.ndarray, current: dict[str, float], noise: float = 0.0,
                   tau: float = 1.0) -> dict[str, dict]:
    """The free parameters this Jacobian cannot pin down, by name, in the order they were found.

    The least certain parameter (``identifiability``) beyond ``REL_LIMIT`` is taken out, and the
    rest judged again without it: a trade-off between several (a near-singular direction shared
    by a group) takes out only as many as it must.  A model's anchor (``j_p`` of ``full``: the
    scale every thrust, gravity, inertia and friction term shares) goes first when it is among
    them, so a freed scale is held where the rig's weighed masses put it, not on whichever member
    of the group happens to be the least certain.  Each comes with what it trades off against."""
    free = list(prob.free)
    keep = list(range(len(free)))
    found: dict[str, dict] = {}
    while keep:
        sub = Problem(prob.spec, prob.start, prob.start_values, [free[k] for k in keep], prob.scale[keep],
                      prob.lower[keep], prob.upper[keep], prob.held)
        Js = J[:, keep]
        rel = identifiability(sub, Js, current, noise, tau)
        rel = np.where(np.isfinite(rel), rel, np.inf)
        j = int(np.argmax(rel))
        if rel[j] <= REL_LIMIT:
            break
        anchors = [k for k, n in enumerate(sub.free) if n in prob.spec.anchors and rel[k] > REL_LIMIT]
        if anchors:
            j = anchors[0]
        found[sub.free[j]] = {"relative_sigma": float(rel[j]) if np.isfinite(rel[j]) else None,
                              "trades_off_with": trade_offs(sub, Js, j)}
        del keep[j]
    return found


def integrated_autocorrelation(r: np.ndarray, batch: Batch) -> float:
    """Integrated autocorrelation time (in residual rows) of the residuals within segments, pooled."""
    R = r.reshape(3, len(batch.rec), batch.nseg)
    R = R - R.mean(axis=1, keepdims=True)
    var = float((R * R).mean())
    if not var > 0:
        return 1.0
    n = R.shape[1]
    tau = 1.0
    for lag in range(1, n - 1):
        rho = float((R[:, lag:] * R[:, :-lag]).mean()) / var
        if rho < 0.05:
            break
        tau += 2.0 * rho
    return tau



def unidentifiable_text(name: str, u: dict) -> str:
    if u["trades_off_with"]:
        return f"{name} (trades off with {', '.join(u['trades_off_with'])})"
    return f"{name} (barely moves the replay)"
