"""A request of the control channel: parsed, checked and prepared into a change, outside the loop.

One request is one line of JSON, an object ``{"op": OP, "args": {...}}``:

* ``status``: the flight as it is (phase, time, tick, the flying controller, its parameters with
  their ranges, what each axis follows);
* ``set_reference`` ``{"elevation": RAD, "pitch": RAD, "travel": RAD}`` (any of them): set-points
  held through the flight's shapers until ``resume``;
* ``resume`` ``{"axes": [AXIS, ...]}`` (none: all): the scenario's references back;
* ``set_gain`` ``{NAME: VALUE, ...}``: parameters of the flying controller, the design recomputed;
* ``switch`` ``{"config": NAME_OR_PATH}``: another controller config's ``[controller]`` and
  ``[estimator]``, designed for the flight's rig and rate;
* ``stop``: the flight's safe stop, as SIGINT's.

Everything that can be refused is refused here (``Refused``, one line), before anything reaches the
loop: a change is made whole or not at all.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from ..handover import AXES, Change

OPS = ("status", "set_reference", "resume", "set_gain", "switch", "stop")
#: bytes: a longer line is refused (and the rest of it up to its newline dropped)
MAX_LINE = 65536


class Refused(Exception):
    """A request that is not applied; ``str()`` is the one-line reason."""


class _Duplicate(Exception):
    pass


def _no_duplicates(pairs: list) -> dict:
    seen: dict = {}
    for k, v in pairs:
        if k in seen:
            raise _Duplicate(repr(k)[:80])
        seen[k] = v
    return seen


def parse(line: bytes) -> tuple[str, dict]:
    """(op, args) of one request line."""
    try:
        req = json.loads(line, object_pairs_hook=_no_duplicates)
    except _Duplicate as exc:
        raise Refused(f"{exc} given twice (one would silently win)") from None
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:   # (RecursionError: nesting too deep)
        raise Refused(f"not JSON: {type(exc).__name__}: {str(exc)[:200]}") from None
    if not isinstance(req, dict):
        raise Refused("a request is a JSON object {\"op\": ..., \"args\": {...}}")
    op = req.get("op")
    if op not in OPS:
        raise Refused(f"op {op!r}: not one of {', '.join(OPS)}")
    unknown = sorted(set(req) - {"op", "args"})
    if unknown:
        raise Refused(f"unknown key {unknown[0]!r} (a request has op and args)")
    args = req.get("args", {})
    if not isinstance(args, dict):
        raise Refused(f"args: expected an object, got {type(args).__name__}")
    return op, args


def describe(op: str, args: dict) -> str:
    """The request in one short line for events.csv: ``set_gain omega_c_pitch=4``."""
    parts = [op] + [f"{k}={json.dumps(v, separators=(',', ':'))}" for k, v in args.items()]
    text = " ".join(parts)
    return text if len(text) <= 200 else text[:197] + "..."


def _finite(name: str, v) -> float:
    try:
        x = float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan
    except OverflowError:   # an integer too large for a float
        x = math.nan
    if not math.isfinite(x):
        raise Refused(f"{name}: expected a finite number (rad), got {str(v)[:40]!r}")
    return x + 0.0   # (-0.0 is 0: "held at -0 rad" said nothing the user meant)


class Preparer:
    """Turns checked requests into changes for one flight (the flight's rig, rate, limits, scenario)."""

    def __init__(self, cfg) -> None:
        self.cfg = cfg
        self.dt = 1.0 / cfg.rate_hz
        #: what flies (or will, once the loop has taken the change in flight): the [controller] table,
        #: the [estimator] table and the config it came from
        self.controller = dict(cfg.controller)
        self.estimator = dict(cfg.estimator)
        self.label = Path(cfg.path).stem

    def warm(self) -> None:
        """Design every shipped config once for this flight, before it flies (and throw the designs away):
        what a design computes once per process is then done (the fuzzy laws' map, about a second of
        numpy that holds the interpreter's lock for tens of milliseconds at a time: in the channel's
        thread during a flight, a first switch to a fuzzy law stalled the loop past the rig's watchdog).
        A config that does not design for this flight is said so only when it is asked for."""
        for name in self.shipped_configs():
            try:
                self.switch({"config": name})
            except Refused:
                pass

    # -- set-points ------------------------------------------------------------------------
    def reference(self, args: dict) -> Change:
        if not args:
            raise Refused(f"set_reference: name at least one axis ({', '.join(AXES)})")
        s = self.cfg.safety
        deg = math.degrees
        values = {}
        for axis, v in args.items():
            if axis not in AXES:
                raise Refused(f"set_reference {axis}: not an axis ({', '.join(AXES)})")
            x = _finite(f"set_reference {axis}", v)
            if axis == "elevation" and not s.elevation_min <= x <= s.elevation_max:
                raise Refused(f"set_reference elevation {deg(x):.2f} deg: beyond the soft limits "
                              f"[{deg(s.elevation_min):g}, {deg(s.elevation_max):g}] deg")
            if axis == "pitch" and abs(x) > s.pitch_limit:
                raise Refused(f"set_reference pitch {deg(x):.2f} deg: beyond the soft limits "
                              f"+-{deg(s.pitch_limit):g} deg")
            values[axis] = x
        return Change("reference", values=values)

    def resume(self, args: dict) -> Change:
        unknown = sorted(set(args) - {"axes"})
        if unknown:
            raise Refused(f"resume: unknown key {unknown[0]!r} (resume takes axes)")
        axes = args.get("axes", list(AXES))   # no key: every axis; anything else must name them
        if not isinstance(axes, list) or not axes or not all(isinstance(a, str) and a in AXES for a in axes):
            raise Refused(f"resume axes: expected a list of {', '.join(AXES)}, got {axes!r}")
        return Change("resume", values={a: None for a in axes})

    # -- controllers -----------------------------------------------------------------------
    def _design(self, controller: dict, estimator: dict | None, where: str) -> Change:
        from ..controllers import make_controller
        from ..controllers.base import ControllerConfigError
        from ..differentiator import DifferentiatorConfigError, differentiator_from_table
        try:
            ctrl = make_controller(controller, self.cfg.rig.params, self.dt)
        except ControllerConfigError as exc:
            raise Refused(f"{where}: {exc}") from None
        except Exception as exc:   # a design that fails in a way its checks did not foresee: refused, not flown
            raise Refused(f"{where}: the design failed: {type(exc).__name__}: {exc}") from None
        diffs = None
        if estimator is not None and estimator != self.estimator:
            try:
                diffs = tuple(differentiator_from_table(estimator, self.dt) for _ in range(3))
            except DifferentiatorConfigError as exc:
                raise Refused(f"{where} [estimator] {exc}") from None
        return Change("controller", controller=ctrl, differentiators=diffs)

    def gains(self, args: dict) -> tuple[Change, dict]:
        from ..controllers import controller_class
        if not args:
            raise Refused("set_gain: name at least one parameter NAME=VALUE")
        params = controller_class(self.controller["name"]).PARAMS
        for key in args:
            if key not in params:
                raise Refused(f"set_gain {key}: not a parameter of {self.controller['name']} "
                              f"(known: {', '.join(sorted(params))})")
        table = dict(self.controller) | args
        return self._design(table, None, "set_gain"), table

    def switch(self, args: dict) -> tuple[Change, dict, dict, str]:
        from ..config import CONFIG_DIR, resolve_named_file
        from ..schema import ConfigError
        from heli_plant.params import read_toml
        unknown = sorted(set(args) - {"config"})
        if unknown:
            raise Refused(f"switch: unknown key {unknown[0]!r} (switch takes config)")
        name = args.get("config")
        if not isinstance(name, str) or not name:
            raise Refused("switch config: expected a controller config's name or path")
        try:
            path = resolve_named_file(name, CONFIG_DIR, "switch", "controller config")
            doc = read_toml(path, ConfigError, "controller config")
        except ConfigError as exc:
            raise Refused(str(exc)) from None
        ctrl, est = doc.get("controller"), doc.get("estimator", {})
        if not isinstance(ctrl, dict) or not isinstance(ctrl.get("name"), str):
            raise Refused(f"{path}: [controller] with a name is missing")
        if not isinstance(est, dict):
            raise Refused(f"{path}: [estimator]: expected a table")
        change = self._design(dict(ctrl), dict(est), f"switch {path}")
        return change, dict(ctrl), dict(est), path.stem

    @staticmethod
    def shipped_configs() -> list[str]:
        """The controller configs ``switch`` takes by name (configs/*.toml)."""
        from ..config import CONFIG_DIR
        return sorted(p.stem for p in CONFIG_DIR.glob("*.toml"))

    def status_params(self) -> dict:
        """The flying controller's parameters: value, kind and range each (what set_gain takes)."""
        from ..controllers import controller_class
        spec = controller_class(self.controller["name"]).PARAMS
        out = {}
        for key, p in spec.items():
            value = self.controller.get(key, p.default)
            kind = "choice" if isinstance(p.kind, tuple) else p.kind.__name__
            out[key] = {"value": value, "kind": kind, "min": p.lo, "max": p.hi,
                        **({"choices": list(p.kind)} if isinstance(p.kind, tuple) else {})}
        return out
