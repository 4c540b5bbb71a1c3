"""Disturbance and fault injection for the virtual rig, built from TOML-style lists of tables.

Disturbances are angular accelerations (rad/s^2) on elevation and pitch, the seed
paper's D_eps and D_rho (its Fig. 4 uses steps, pulses and sinusoids)::

    [[disturbances]]
    axis = "elevation"        # or "pitch"
    kind = "step"             # "step" | "pulse" | "sine"
    start = 5.0               # s (default 0)
    amplitude = 0.3           # rad/s^2
    duration = 1.0            # s, pulse only (required there)
    frequency_hz = 0.5        # sine only (required there)
    phase_deg = 0.0           # sine only; the phase at t = start
    end = 20.0                # optional, any kind: off from here on

Faults change the plant or what the encoders report::

    [[faults]]
    kind = "thrust_loss"   rotor = "front"|"back"  factor = 0.7   (thrust multiplier 0..1)
    kind = "encoder_stuck" axis = "elevation"|"pitch"|"travel"     (holds the value at fault start)
    kind = "encoder_bias"  axis = ...  bias_deg = 2.0              (adds)
    kind = "friction"      axis = ...  viscous = 0.05 (N m s)  coulomb = 0.02 (N m)
    kind = "rotor_stall"   rotor = "front"|"back"   (the rotor stops: no thrust, and its motor draws
                                                     the stall current the rig's firmware trips on)
    kind = "encoder_silent"                         (the encoder interface stops answering: the
                                                     firmware gets no fresh reading and latches
                                                     encoder_silent after [firmware] encoder_silent_samples)
    start = 3.0 (default 0), end = 8.0 (optional) on every fault

Every window is ``start <= t < end``.  The sizes (amplitude, frequency_hz, bias_deg, viscous,
coulomb) are held to |value| <= 1e6, the rig parameters' bound (heli_plant.params.PLAUSIBLE).  ``Injection`` precomputes everything so
that the per-sample calls (1 kHz on the rig) are a few float comparisons, and
the common no-fault case returns at once.
"""
from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

from heli_plant.params import PLAUSIBLE

AXES3 = ("elevation", "pitch", "travel")
_DIST_AXES = ("elevation", "pitch")
_DIST_KINDS = ("step", "pulse", "sine")
_FAULT_KINDS = ("thrust_loss", "encoder_stuck", "encoder_bias", "friction", "rotor_stall", "encoder_silent")
_ROTORS = ("front", "back")

_DIST_KEYS = {
    "step": {"axis", "kind", "start", "amplitude", "end"},
    "pulse": {"axis", "kind", "start", "amplitude", "duration", "end"},
    "sine": {"axis", "kind", "start", "amplitude", "frequency_hz", "phase_deg", "end"},
}
_FAULT_KEYS = {
    "thrust_loss": {"kind", "rotor", "factor", "start", "end"},
    "encoder_stuck": {"kind", "axis", "start", "end"},
    "encoder_bias": {"kind", "axis", "bias_deg", "start", "end"},
    "friction": {"kind", "axis", "viscous", "coulomb", "start", "end"},
    "rotor_stall": {"kind", "rotor", "start", "end"},
    "encoder_silent": {"kind", "start", "end"},
}

_INF = math.inf
_ZERO2 = (0.0, 0.0)
_ZERO3 = (0.0, 0.0, 0.0)


class InjectionError(ValueError):
    """A disturbance or fault table that is malformed (message names where, the index and the key)."""


# --- parsing helpers -----------------------------------------------------------------

def _num(tab: Mapping[str, Any], key: str, at: str, default: float | None = None,
         magnitude: bool = False) -> float:
    """``tab[key]`` as a finite float; ``magnitude``: a size the plant multiplies in (an acceleration,
    a frequency, a friction, a bias), held to the rig parameters' bound (heli_plant.params.PLAUSIBLE), so
    that a typo (1e308) is refused here rather than overflowing mid-flight."""
    if key not in tab:
        if default is None:
            raise InjectionError(f"{at}: {key}: missing (required for kind {tab.get('kind')!r})")
        return default
    v = tab[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InjectionError(f"{at}: {key}: expected a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise InjectionError(f"{at}: {key}: {v!r} is not finite")
    if magnitude and abs(v) > PLAUSIBLE:
        raise InjectionError(f"{at}: {key}: {v!r} is beyond any rig (|value| <= {PLAUSIBLE:g})")
    return v


def _choice(tab: Mapping[str, Any], key: str, at: str, allowed: Sequence[str]) -> str:
    if key not in tab:
        raise InjectionError(f"{at}: {key}: missing (one of {', '.join(allowed)})")
    v = tab[key]
    if not isinstance(v, str) or v not in allowed:
        raise InjectionError(f"{at}: {key}: {v!r} is not one of {', '.join(allowed)}")
    return v


def _window(tab: Mapping[str, Any], at: str) -> tuple[float, float]:
    start = _num(tab, "start", at, 0.0)
    if start < 0:
        raise InjectionError(f"{at}: start: must be >= 0 s, got {start!r}")
    end = _num(tab, "end", at, _INF)
    if not end > start:
        raise InjectionError(f"{at}: end: must be after start ({start!r} s), got {end!r}")
    return start, end


def _check_table(tab: Any, at: str, kinds: Sequence[str], keys: Mapping[str, set]) -> str:
    if not isinstance(tab, Mapping):
        raise InjectionError(f"{at}: expected a table, got {type(tab).__name__}")
    kind = _choice(tab, "kind", at, kinds)
    for k in tab:
        if k not in keys[kind]:
            raise InjectionError(f"{at}: {k}: unknown key for kind {kind!r} "
                                 f"(known: {', '.join(sorted(keys[kind]))})")
    return kind


def _as_list(tables: Any, where: str, name: str) -> list:
    if tables is None:
        return []
    if not isinstance(tables, (list, tuple)):
        raise InjectionError(f"{where}: {name}: expected a list of tables ([[{name}]]), "
                             f"got {type(tables).__name__}")
    return list(tables)


class Injection:
    """Precomputed disturbances and faults; query with the simulated time ``t`` (s)."""

    __slots__ = ("_dist", "_thrust", "_friction", "_stuck", "_bias", "_stall", "_plant_faults",
                 "_encoder_faults", "_silent", "_described")

    def __init__(self) -> None:
        # (axis 0|1, kind 0 step|1 pulse|2 sine, start, stop, amplitude, omega, phase)
        self._dist: tuple = ()
        self._thrust: tuple = ()      # (rotor 0|1, factor, start, end)
        self._friction: tuple = ()    # (axis 0..2, viscous, coulomb, start, end)
        self._stuck: list = []        # [axis, start, end, held value or None]
        self._bias: tuple = ()        # (axis, bias rad, start, end)
        self._stall: tuple = ()       # (rotor 0|1, start, end)
        self._silent: tuple = ()      # (start, end): the encoder interface does not answer
        self._plant_faults = False
        self._encoder_faults = False
        self._described: dict = {"disturbances": [], "faults": []}

    # -- construction ---------------------------------------------------------------
    @classmethod
    def none(cls) -> "Injection":
        """Nothing injected."""
        return cls()

    @classmethod
    def from_document(cls, doc: Mapping[str, Any], where: str) -> "Injection":
        """From a parsed TOML document's ``[[disturbances]]`` and ``[[faults]]`` (either may be absent)."""
        return cls.from_tables(doc.get("disturbances", []), doc.get("faults", []), where)

    @classmethod
    def from_tables(cls, disturbances: list[dict], faults: list[dict], where: str) -> "Injection":
        """Build from lists of tables; raise InjectionError naming ``where``, the index and the key."""
        inj = cls()
        dist, d_desc = [], []
        for i, tab in enumerate(_as_list(disturbances, where, "disturbances")):
            at = f"{where}: disturbances[{i}]"
            kind = _check_table(tab, at, _DIST_KINDS, _DIST_KEYS)
            axis = _choice(tab, "axis", at, _DIST_AXES)
            amp = _num(tab, "amplitude", at, magnitude=True)
            start, end = _window(tab, at)
            desc = {"axis": axis, "kind": kind, "start": start, "amplitude": amp}
            omega = phase = 0.0
            stop = end
            if kind == "pulse":
                dur = _num(tab, "duration", at)
                if not dur > 0:
                    raise InjectionError(f"{at}: duration: must be > 0 s, got {dur!r}")
                stop = min(end, start + dur)
                desc["duration"] = dur
            elif kind == "sine":
                f_hz = _num(tab, "frequency_hz", at, magnitude=True)
                if not f_hz > 0:
                    raise InjectionError(f"{at}: frequency_hz: must be > 0, got {f_hz!r}")
                ph = _num(tab, "phase_deg", at, 0.0)
                omega, phase = 2.0 * math.pi * f_hz, math.radians(ph)
                desc["frequency_hz"], desc["phase_deg"] = f_hz, ph
            if end != _INF:
                desc["end"] = end
            dist.append((_DIST_AXES.index(axis), _DIST_KINDS.index(kind), start, stop, amp, omega, phase))
            d_desc.append(desc)
        thrust, friction, stuck, bias, stall, silent, f_desc = [], [], [], [], [], [], []
        for i, tab in enumerate(_as_list(faults, where, "faults")):
            at = f"{where}: faults[{i}]"
            kind = _check_table(tab, at, _FAULT_KINDS, _FAULT_KEYS)
            start, end = _window(tab, at)
            desc: dict[str, Any] = {"kind": kind, "start": start}
            if kind == "thrust_loss":
                rotor = _choice(tab, "rotor", at, _ROTORS)
                factor = _num(tab, "factor", at)
                if not 0.0 <= factor <= 1.0:
                    raise InjectionError(f"{at}: factor: must be from 0 to 1 (a thrust multiplier), got {factor!r}")
                thrust.append((_ROTORS.index(rotor), factor, start, end))
                desc.update(rotor=rotor, factor=factor)
            elif kind == "rotor_stall":
                rotor = _choice(tab, "rotor", at, _ROTORS)
                stall.append((_ROTORS.index(rotor), start, end))
                desc["rotor"] = rotor
            elif kind == "encoder_silent":
                silent.append((start, end))
            else:
                axis = _choice(tab, "axis", at, AXES3)
                ax = AXES3.index(axis)
                desc["axis"] = axis
                if kind == "encoder_stuck":
                    stuck.append([ax, start, end, None])
                elif kind == "encoder_bias":
                    b = _num(tab, "bias_deg", at, magnitude=True)
                    bias.append((ax, math.radians(b), start, end))
                    desc["bias_deg"] = b
                else:
                    if "viscous" not in tab and "coulomb" not in tab:
                        raise InjectionError(f"{at}: viscous/coulomb: give at least one of them")
                    visc = _num(tab, "viscous", at, 0.0, magnitude=True)
                    coul = _num(tab, "coulomb", at, 0.0, magnitude=True)
                    for k, v in (("viscous", visc), ("coulomb", coul)):
                        if v < 0:
                            raise InjectionError(f"{at}: {k}: must be >= 0, got {v!r}")
                    friction.append((ax, visc, coul, start, end))
                    desc.update(viscous=visc, coulomb=coul)
            if end != _INF:
                desc["end"] = end
            f_desc.append(desc)
        inj._dist = tuple(dist)
        inj._thrust = tuple(thrust)
        inj._friction = tuple(friction)
        inj._stuck = stuck
        inj._bias = tuple(bias)
        inj._stall = tuple(stall)
        inj._silent = tuple(silent)
        inj._plant_faults = bool(thrust or friction or stall)
        inj._encoder_faults = bool(stuck or bias)
        inj._described = {"disturbances": d_desc, "faults": f_desc}
        return inj

    # -- per-sample queries ----------------------------------------------------------------
    def disturbance(self, t: float) -> tuple[float, float]:
        """(d_eps, d_rho) in rad/s^2 at time ``t``."""
        if not self._dist:
            return _ZERO2
        d = [0.0, 0.0]
        for axis, kind, start, stop, amp, omega, phase in self._dist:
            if start <= t < stop:
                if kind == 2:
                    d[axis] += amp * math.sin(omega * (t - start) + phase)
                else:
                    d[axis] += amp
        return d[0], d[1]

    def disturbance_table(self) -> tuple | None:
        """What ``disturbance`` sums, (axis, kind, start, stop, amplitude, omega, phase) in order, when
        nothing but disturbances is injected; None otherwise (a compiled sample path takes only these)."""
        if self._plant_faults or self._encoder_faults or self._silent:
            return None
        return self._dist

    def quiet_from(self) -> float:
        """The time from which nothing injected changes any more: 0 without anything, inf while a sine never
        ends (a step or a fault that never ends is a constant from its start)."""
        last = 0.0
        for _axis, kind, start, stop, _amp, _omega, _phase in self._dist:
            last = max(last, stop if kind == 2 or stop != _INF else start)
        for f in self._described["faults"]:
            last = max(last, f.get("end", f["start"]))
        return last

    def apply_plant_faults(self, plant: Any, t: float) -> None:
        """Set ``plant.thrust_front/thrust_back`` and ``extra_viscous/extra_coulomb`` active at ``t``.

        With no plant faults configured this leaves the plant alone (its defaults
        are no loss and no extra friction).
        """
        if not self._plant_faults:
            return
        tf, tb = plant.params.kf_front_scale, plant.params.kf_back_scale   # the rig's own, then the faults
        for rotor, factor, start, end in self._thrust:
            if start <= t < end:
                if rotor == 0:
                    tf *= factor
                else:
                    tb *= factor
        for rotor, start, end in self._stall:
            if start <= t < end:
                if rotor == 0:
                    tf = 0.0
                else:
                    tb = 0.0
        plant.thrust_front = tf
        plant.thrust_back = tb
        if self._friction:
            v0 = v1 = v2 = c0 = c1 = c2 = 0.0
            for ax, visc, coul, start, end in self._friction:
                if start <= t < end:
                    if ax == 0:
                        v0 += visc
                        c0 += coul
                    elif ax == 1:
                        v1 += visc
                        c1 += coul
                    else:
                        v2 += visc
                        c2 += coul
            xv = (v0, v1, v2)
            xc = (c0, c1, c2)
            # the plant recomputes its friction terms only when these change
            if plant.extra_viscous != xv:
                plant.extra_viscous = xv
            if plant.extra_coulomb != xc:
                plant.extra_coulomb = xc

    @property
    def has_stalls(self) -> bool:
        return bool(self._stall)

    @property
    def has_silence(self) -> bool:
        return bool(self._silent)

    def silent(self, t: float) -> bool:
        """Is the encoder interface silent (no fresh reading) at ``t``."""
        for start, end in self._silent:
            if start <= t < end:
                return True
        return False

    def stalled(self, t: float) -> tuple[bool, bool]:
        """(front, back): is each rotor stalled at ``t``."""
        f = b = False
        for rotor, start, end in self._stall:
            if start <= t < end:
                if rotor == 0:
                    f = True
                else:
                    b = True
        return f, b

    def measure(self, t: float, eps: float, rho: float, lam: float) -> tuple[float, float, float]:
        """What the encoders report at ``t`` for the true angles: stuck holds, bias adds."""
        if not self._encoder_faults:
            return eps, rho, lam
        m = [eps, rho, lam]
        for s in self._stuck:
            if s[1] <= t < s[2]:
                if s[3] is None:
                    s[3] = m[s[0]]       # the value at fault start
                m[s[0]] = s[3]
            elif s[3] is not None:
                s[3] = None              # released: a later window holds afresh
        for ax, b, start, end in self._bias:
            if start <= t < end:
                m[ax] += b
        return m[0], m[1], m[2]

    # -- description ------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """What is configured (normalised: SI units as given, defaults filled in), and ``quiet_from_s``:
        from when nothing of it changes (``quiet_from``; None when a sine never ends)."""
        quiet = self.quiet_from()
        return {"disturbances": [dict(d) for d in self._described["disturbances"]],
                "faults": [dict(f) for f in self._described["faults"]],
                "quiet_from_s": None if quiet == _INF else quiet}

    def __bool__(self) -> bool:
        return bool(self._dist or self._plant_faults or self._encoder_faults or self._silent)

    def __repr__(self) -> str:
        return f"Injection({self.to_dict()!r})"
