"""Rigs drawn around the nominal one: values, the physical checks, and the rig files that fly them.

A draw is refused and drawn again (its next attempt) when the rig it makes cannot exist: a value
``heli_plant.params.validate`` refuses (a negative mass, a negative lag), a counterweight that
outweighs the beam (it would rise unpowered), or a hover that needs more than the rig's voltage
limit on a rotor.  Every refusal is counted by its reason; a draw refused ``MAX_ATTEMPTS`` times in
a row stops the sweep before anything flies (the spreads are too wide for this rig).
"""
from __future__ import annotations

import re
from collections import Counter
from dataclasses import dataclass, field

from heli_plant.params import RigConfigError, RigParams, validate

from ..schema import ConfigError
from .spec import ParamSpec

MAX_ATTEMPTS = 1000


@dataclass
class Draw:
    index: int
    name: str                     # "draw-0007"
    values: dict[str, float]      # the drawn parameters
    attempts: int = 1             # 1 + the non-physical draws refused before this one
    refused: Counter = field(default_factory=Counter)

    def to_dict(self, rig_file: str) -> dict:
        return {"draw": self.index, "name": self.name, "params": self.values, "attempts": self.attempts,
                "refused": dict(sorted(self.refused.items())), "rig_file": rig_file}


def non_physical(p: RigParams, v_limit: float) -> str | None:
    """Why no rig can be ``p`` (a short reason, the same text for the same kind of problem), or None."""
    try:
        validate(p)
    except RigConfigError as exc:
        m = re.match(r"[^:]*: (\w+):", str(exc))
        return f"{m.group(1) if m else 'a value'} out of range"
    if p.model == "brentari":
        return None
    t_g = p.g * (p.l_w * p.m_w - p.l_a * (p.m_f + p.m_b))
    if t_g <= 0:
        return "counterweight outweighs the beam (it would rise unpowered)"
    limit = min(p.v_max, v_limit)
    # hover with the pitch balanced: each rotor gives half of T_g / l_a
    hover = max(t_g / (2 * p.kf * p.l_a * s) for s in (p.kf_front_scale, p.kf_back_scale))
    if hover >= limit:
        return f"hover needs more than the {limit:g} V limit on a rotor"
    return None


def draw_rigs(nominal: RigParams, params: list[ParamSpec], n: int, seed: int, v_limit: float) -> list[Draw]:
    """Draws 0..n-1; draw i is the same whatever n is (its values depend on seed and i only)."""
    width = max(4, len(str(max(0, n - 1))))
    out = []
    for i in range(n):
        refused: Counter = Counter()
        for attempt in range(MAX_ATTEMPTS):
            values = {p.name: p.sample(seed, i, attempt) for p in params}
            why = non_physical(nominal.with_(**values), v_limit)
            if why is None:
                out.append(Draw(i, f"draw-{i:0{width}d}", values, attempt + 1, refused))
                break
            refused[why] += 1
        else:
            top = refused.most_common(1)[0][0]
            raise ConfigError(f"[draws]: draw {i} was non-physical {MAX_ATTEMPTS} times in a row (mostly: {top}): "
                              f"the spreads are too wide for this rig")
    return out


def deviations(values: dict[str, float], params: list[ParamSpec], top: int = 3) -> str:
    """The draw's largest departures from nominal, in units of each parameter's spread."""
    rows = []
    for p in params:
        v = values[p.name]
        z = (v - p.nominal) / p.width if p.width > 0 else 0.0
        text = f"{p.name} {100 * (v / p.nominal - 1):+.1f} %" if p.spread_abs is None and p.nominal \
            else f"{p.name} {v - p.nominal:+.3g}"
        rows.append((abs(z), text))
    rows.sort(key=lambda r: -r[0])
    return ", ".join(t for _, t in rows[:top])
