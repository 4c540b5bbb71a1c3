"""Scenarios: reference segments per axis, their shaping, disturbances for the embedded rig, duration.

A scenario file holds one ``[scenario]`` table::

    [scenario]
    name = "paper"
    duration_s = 40.0
    travel_from_s = 20.0        # from here the travel PID makes the pitch reference
    index_from_s = 5.0          # the performance indices' window opens here (after a take-off)
    shaper = "authority"        # the rig's authority shapes the references (default); "model": a
                                # linear reference model (shaper_wn), the seed paper's experiments'
    shaper_authority = 0.5      # the share of the rig's authority a reference may use
    shaper_wn = 3.0             # rad/s of the reference model (0 = pure rate limit); "model" only
    rate_limit_deg_s = 45.0     # the rig maker's reference rate limit (both shapers)
    [[scenario.elevation]]
    kind = "step"
    value = 0.2                 # rad (or value_deg)
    [[scenario.disturbances]]   # handed to the embedded rig (firmware_sim.injection)
    axis = "elevation"
    kind = "pulse"
    ...

The indices (ISE, IAE, ITAE, RMSE) are taken from ``index_from_s`` (default 0)
to the end: a scenario that takes off from the table and hovers first keeps
the take-off out of the figures it is compared on.

Travel references count from the travel angle at the moment the travel
loop takes over (``travel_from_s``): travel is unlimited (slip ring) and
drifts while pitch is tracked directly, so "R_lambda = 0.5 rad" means half a
radian from there.  Travel indices cover only the time the travel loop flies.
Angles may be given in rad (``value``, ``amplitude``, ``offset``) or deg
(``value_deg``, ...), never both.  Elevation references are absolute (0 =
beam horizontal); the flight starts from wherever the rig is, and the
shaper takes the reference there smoothly from the measured start.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from heli_plant.params import read_toml

from .reference import SEGMENT_KINDS, RawReference, Segment
from .schema import ConfigError, Table

AXES = ("elevation", "pitch", "travel")
SHAPERS = ("authority", "model")


@dataclass(frozen=True)
class Scenario:
    name: str
    duration_s: float
    travel_from_s: float
    shaper_wn: float
    rate_limit: float                      # rad/s
    references: dict[str, RawReference]
    disturbances: list[dict] = field(default_factory=list)
    faults: list[dict] = field(default_factory=list)
    source: str = ""
    index_from_s: float = 0.0
    shaper: str = "authority"              # "authority" (reference.AuthorityShaper) or "model" (reference.Shaper)
    shaper_authority: float = 0.5          # the share of the rig's authority the references may use

    def to_dict(self) -> dict:
        return {"name": self.name, "duration_s": self.duration_s, "travel_from_s": self.travel_from_s,
                "index_from_s": self.index_from_s,
                "shaper": self.shaper, "shaper_authority": self.shaper_authority,
                "shaper_wn": self.shaper_wn, "rate_limit_deg_s": math.degrees(self.rate_limit),
                "segments": {ax: [s.__dict__ | {"end": (None if math.isinf(s.end) else s.end)}
                                  for s in r.segments] for ax, r in self.references.items()},
                "disturbances": self.disturbances, "faults": self.faults, "source": self.source}


def _angle(t: Table, key: str) -> float:
    """``key`` in rad or ``key_deg`` in degrees, 0 if neither."""
    if t.has(key) and t.has(key + "_deg"):
        raise ConfigError(f"{t.where} {key}: give {key} (rad) or {key}_deg, not both")
    if t.has(key + "_deg"):
        return math.radians(t.number(key + "_deg"))
    return t.number(key, 0.0)


def _segment(t: Table) -> Segment:
    kind = t.string("kind", choices=SEGMENT_KINDS)
    start = t.number("start", 0.0, min=0.0)
    end = t.number("end", math.inf) if t.has("end") else math.inf
    if end <= start:
        raise ConfigError(f"{t.where} end: must be after start ({start:g} s), got {end:g}")
    value = _angle(t, "value")
    amplitude = _angle(t, "amplitude")
    offset = _angle(t, "offset")
    freq = 0.0
    phase = 0.0
    if kind in ("square", "sine"):
        freq = t.number("frequency_hz", min=0.0, exclusive_min=True, max=50.0)
        phase = math.radians(t.number("phase_deg", 0.0))
    if kind == "ramp" and math.isinf(end):
        raise ConfigError(f"{t.where} end: a ramp needs an end time")
    t.done()
    return Segment(kind, start, end, value, amplitude, freq, offset, phase)


def scenario_from_table(data, where: str) -> Scenario:
    t = Table(data, f"{where} [scenario]")
    name = t.string("name", "unnamed")
    duration = t.number("duration_s", min=0.0, exclusive_min=True, max=24 * 3600.0)
    shaper = t.string("shaper", "authority", choices=SHAPERS)
    share = t.number("shaper_authority", 0.5, min=0.0, exclusive_min=True, max=1.0)
    shaper_wn = t.number("shaper_wn", 3.0, min=0.0, max=1000.0)
    rate_limit = math.radians(t.number("rate_limit_deg_s", 45.0, min=0.0, exclusive_min=True))
    refs: dict[str, RawReference] = {}
    for axis in AXES:
        segs = tuple(_segment(Table(s, f"{where} [[scenario.{axis}]] #{i + 1}"))
                     for i, s in enumerate(t.tables(axis)))
        refs[axis] = RawReference(segs)
    default_travel_from = math.inf if not refs["travel"].segments else (
        0.0 if not refs["pitch"].segments else min(s.start for s in refs["travel"].segments))
    travel_from = t.number("travel_from_s", default_travel_from if math.isfinite(default_travel_from) else 1e12,
                           min=0.0)
    index_from = t.number("index_from_s", 0.0, min=0.0)
    if index_from >= duration:
        raise ConfigError(f"{t.where} index_from_s: {index_from:g} s leaves no window before the end "
                          f"({duration:g} s)")
    disturbances = t.tables("disturbances")
    faults = t.tables("faults")
    t.done()
    return Scenario(name, duration, travel_from, shaper_wn, rate_limit, refs, disturbances, faults, where,
                    index_from, shaper, share)


def load_scenario(path: str | Path) -> Scenario:
    path = Path(path)
    doc = read_toml(path, ConfigError, "scenario file")
    extra = sorted(set(doc) - {"scenario"})
    if extra:
        raise ConfigError(f"{path}: [{extra[0]}]: unknown table (a scenario file holds [scenario])")
    if "scenario" not in doc:
        raise ConfigError(f"{path}: [scenario]: missing")
    return scenario_from_table(doc["scenario"], str(path))
