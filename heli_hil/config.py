"""The run configuration: one TOML file naming the controller, rig, scenario, bus, rate, safety and logging.

Every table and key is checked (``schema.Table``): unknown keys, wrong types,
out-of-range values and missing files are one-line ``ConfigError``s naming
file, table, key and problem.  ``heli-hil check-config`` runs exactly this
validation, including the controller's design, without touching a bus.

Paths inside the file are relative to the file.  Tables::

    [controller]   name = "adrc" | "fuzzy" | "backstepping" | "lqr" | "pid", plus its parameters
    [estimator]    the rate differentiator (rate_filter_hz, rate_filter_zeta)
    [rig]          config = "rigs/quanser.toml"  the rig the controller designs from
                   sim_config = "..."            the embedded rig's plant, if different (robustness runs)
    [calibration]  encoder counts to radians: elevation_sign, elevation_zero_deg, pitch_sign, travel_sign
    [scenario]     file = "scenarios/paper.toml", or the scenario inline; disturbances_on = "rig" | "none"
                   (off the sim bus a scenario's disturbances need one: see DISTURBANCES_ON)
    [bus]          spec = "sim" | "can:<interface>:<channel>" | "serial:<port>[@baud]"; can_log; options
    [loop]         rate_hz, clock, duration_s, priority, spin_us, lock_memory, cpu, cpu_latency_us,
                   trigger, status_line
    [safety]       soft limits, voltage and slew limits, stale-data ticks, arming timeout
    [log]          dir, mcap (telemetry.mcap after the flight; default true), beside (a long lockstep
                   flight's logs written by a child process on another CPU; default true)
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers.busspec import BusSpecError, parse_bus_spec
from drivers.realtime import MAX_CPU_LATENCY_US, parse_cpu_latency
from heli_plant.params import CONFIG_DIR, RigConfigError, RigParams, authority, load_rig_file, read_toml, validate
from heli_plant.params import resolve_named_file as _resolve_named

from .scenario import Scenario, load_scenario, scenario_from_table
from .schema import ConfigError, Table

TABLES = ("controller", "estimator", "rig", "calibration", "scenario", "bus", "loop", "safety", "log", "scope",
          "operate")
CLOCKS = ("auto", "lockstep", "realtime")
#: when a real-time tick starts: at its deadline, or at the arrival of the encoder sample it is for (heli_hil.loop)
TRIGGERS = ("deadline", "sample")
CAN_LOG_FORMATS = ("asc", "blf", "log", "none")
#: [scenario] disturbances_on (and --disturbances-on): who injects a scenario's [[disturbances]] and
#: [[faults]].  Only the embedded rig (bus sim) injects them by itself.  Off sim the run is refused
#: unless the user says "rig" (the rig process injects them: ``heli-rig --scenario FILE``, which the
#: host cannot check) or "none" (fly the scenario without them).
DISTURBANCES_ON = ("rig", "none")


@dataclass(frozen=True)
class Calibration:
    """Raw counts to the angles the controllers use (rad, elevation 0 = beam horizontal)."""
    elevation_sign: int = -1          # the rig maker wires elevation negative going up (K_EC_E = -2pi/4096)
    elevation_zero: float = math.radians(-27.5)  # the angle at count 0: the beam resting at power-on
    pitch_sign: int = 1
    travel_sign: int = 1


#: deg the default soft limits sit inside the rig file's stops.  The rig flags a stop 0.5 deg from it
#: (``[firmware] limit_margin_deg``); 2 deg (23 encoder counts) is well clear of that and of the
#: estimate's noise, so the host names the crossing (``pitch_limit``, ``elevation_limit``) with the
#: beam still off the stop, and it leaves the beam all but 2 deg of its travel.
SOFT_LIMIT_MARGIN_DEG = 2.0


@dataclass(frozen=True)
class SafetyConfig:
    # Soft limits: crossing one is a fault.  load_config derives those [safety] does not set from the
    # rig file's stops (SOFT_LIMIT_MARGIN_DEG inside them); these are the default rig's (pitch stops
    # +-32 deg, elevation -27.5..+36 deg).  elevation_min lies below the bottom stop, because the beam
    # rests on it (the table) when a flight starts: a reading below it means a wrong calibration.
    elevation_min: float = math.radians(-29.5)
    elevation_max: float = math.radians(34.0)
    pitch_limit: float = math.radians(30.0)
    elevation_rate_limit: float = math.radians(150.0)
    pitch_rate_limit: float = math.radians(400.0)
    travel_rate_limit: float = math.radians(200.0)
    v_max: float = 20.0                          # host-side voltage limit (the rig clamps at 24 V itself)
    slew_v_per_s: float = 2000.0                 # 4 V per 2 ms tick
    stale_ticks: int = 25                        # periods' time without a new encoder sample -> safe stop
                                                 # (a time: 25 at 500 Hz is 50 ms, however many ticks ran)
    arm_timeout_s: float = 2.0                   # valid encoders and an armed rig within this, or stop
    startup_frames: int = 3                      # valid encoder frames before arming
    # The timing fault: more than this share of the loop's periods lost (skipped, never flown) over the
    # last missed_window_s is a loop that cannot keep its rate here: a safe stop before the beam goes
    # where a controller flying blind sends it.  1.0 turns it off.  (Defaults: docs/safety.md.)
    max_missed_share: float = 0.2
    missed_window_s: float = 1.0

    def to_dict(self) -> dict:
        return {"elevation_min_deg": math.degrees(self.elevation_min),
                "elevation_max_deg": math.degrees(self.elevation_max),
                "pitch_limit_deg": math.degrees(self.pitch_limit),
                "elevation_rate_limit_deg_s": math.degrees(self.elevation_rate_limit),
                "pitch_rate_limit_deg_s": math.degrees(self.pitch_rate_limit),
                "travel_rate_limit_deg_s": math.degrees(self.travel_rate_limit),
                "v_max": self.v_max, "slew_v_per_s": self.slew_v_per_s, "stale_ticks": self.stale_ticks,
                "arm_timeout_s": self.arm_timeout_s, "startup_frames": self.startup_frames,
                "max_missed_share": self.max_missed_share, "missed_window_s": self.missed_window_s}


@dataclass
class RunConfig:
    path: Path
    controller: dict[str, Any]
    estimator: dict[str, Any]
    rig_path: Path | None
    sim_rig_path: Path | None
    calibration: Calibration
    scenario: Scenario
    bus: str
    can_log: str
    bus_options: dict[str, Any]
    rate_hz: float
    clock: str
    duration_s: float | None
    priority: int | None
    spin_us: float
    lock_memory: bool
    status_line: str
    cpu: int | None
    safety: SafetyConfig
    log_dir: Path
    mcap: bool = True        # [log] mcap: telemetry.mcap written after the flight
    log_beside: bool = True  # [log] beside: a long lockstep flight's logs written beside it (log_beside)
    rig: Any = None          # the rig the controller designs from (its .params): a DesignRig, or on sim
                             # the embedded rig's setup when both are one file
    sim_rig: Any = None      # firmware_sim.rig_config.RigSetup of the embedded rig (bus sim only)
    scope: Any = None        # heli_hil.scope.ScopeConfig of [scope] (and --scope)
    operate: Any = None      # heli_hil.operate.config.OperateConfig of [operate] (and --operate)
    extra: dict = field(default_factory=dict)
    disturbances_on: str | None = None   # [scenario] disturbances_on: "rig", "none" or unset
    cpu_latency_us: int | None = 0       # [loop] cpu_latency_us: the wake-up latency bound held (None: none)
    trigger: str = "deadline"            # [loop] trigger: "deadline" or "sample" (heli_hil.loop)

    @property
    def controller_name(self) -> str:
        return self.controller["name"]

    def effective_clock(self) -> str:
        if self.clock != "auto":
            return self.clock
        return "lockstep" if self.bus == "sim" else "realtime"

    def effective_duration(self) -> float:
        return self.duration_s if self.duration_s is not None else self.scenario.duration_s


def _check_can_interface(spec: str, where: str) -> None:
    """A ``can:`` spec must name a python-can interface that can be loaded here (a typo is a usage error)."""
    bs = parse_bus_spec(spec)
    if bs.kind != "can":
        return
    import can
    from can.interface import _get_class_for_interface  # what drivers.open_can_bus uses
    try:
        _get_class_for_interface(bs.interface)
    except NotImplementedError:
        raise ConfigError(f"{where}: python-can has no interface {bs.interface!r} "
                          f"(known: {', '.join(sorted(can.VALID_INTERFACES))})") from None
    except can.CanInterfaceNotImplementedError as exc:
        raise ConfigError(f"{where}: python-can interface {bs.interface!r} cannot be loaded here: {exc}") from None


RIG_DIR = CONFIG_DIR / "rigs"
SCENARIO_DIR = CONFIG_DIR / "scenarios"


def resolve_named_file(value: str, directory: Path, where: str, what: str) -> Path:
    """A path to a TOML file, or the bare name of one shipped in ``directory``; a ConfigError otherwise."""
    return _resolve_named(value, directory, where, what, ConfigError)


@dataclass(frozen=True)
class _Stops:
    """The mechanical stops soft limits must lie within (deg), and the rig file(s) that say so."""
    elevation_min: float
    elevation_max: float
    pitch: float
    source: str


@dataclass(frozen=True)
class DesignRig:
    """The rig a controller designs from: a rig file's ``[rig]`` (the host needs no more of it)."""
    params: RigParams


def _rig_stops(rig, rig_path, sim_rig=None, sim_rig_path=None) -> _Stops:
    """The rig file's stops; on ``sim`` with another embedded rig, the tighter of the two."""
    p = rig.params
    lo, hi, pitch = p.elevation_min_deg, p.elevation_max_deg, p.pitch_limit_deg
    names = [str(rig_path) if rig_path else "the default rig"]
    if sim_rig is not None and sim_rig is not rig:
        q = sim_rig.params
        lo, hi, pitch = min(lo, q.elevation_min_deg), min(hi, q.elevation_max_deg), min(pitch, q.pitch_limit_deg)
        names.append(str(sim_rig_path))
    return _Stops(lo, hi, pitch, " and ".join(names))


def _check_soft_limits(safety: "SafetyConfig", stops: _Stops, where: str) -> None:
    """A soft limit beyond the stops could never trip; one above the bottom stop would trip at once."""
    deg = math.degrees
    eps = 1e-9
    if deg(safety.pitch_limit) > stops.pitch + eps:
        raise ConfigError(f"{where} pitch_limit_deg: {deg(safety.pitch_limit):g} deg is beyond the rig's pitch "
                          f"stops (+-{stops.pitch:g} deg, {stops.source}): it could never trip")
    if deg(safety.elevation_max) > stops.elevation_max + eps:
        raise ConfigError(f"{where} elevation_max_deg: {deg(safety.elevation_max):g} deg is beyond the rig's top "
                          f"stop ({stops.elevation_max:g} deg, {stops.source}): it could never trip")
    if deg(safety.elevation_min) > stops.elevation_min + eps:
        raise ConfigError(f"{where} elevation_min_deg: {deg(safety.elevation_min):g} deg is above the rig's bottom "
                          f"stop ({stops.elevation_min:g} deg, {stops.source}), where the beam rests when a "
                          f"flight starts: every flight would stop at once")


def _segment_bounds(sg) -> tuple[float, float, str]:
    """(lowest, highest) value one reference segment takes (rad), and the key that sets it."""
    if sg.kind in ("square", "sine"):
        a = abs(sg.amplitude)
        return sg.offset - a, sg.offset + a, "amplitude"
    if sg.kind == "ramp":
        return min(0.0, sg.value), max(0.0, sg.value), "value"
    return sg.value, sg.value, "value"


def _check_references(scenario, safety: "SafetyConfig", where_safety: str) -> None:
    """Every elevation and pitch reference the scenario asks for lies within the soft limits.

    Each segment's peak on its own, then what the segments active together add up to (at each
    segment's start, where the set of active segments changes, each at its own peak: a bound).
    The pitch reference the travel loop makes is the controller's, not the scenario's: not checked.
    """
    deg = math.degrees
    limits = {"elevation": (safety.elevation_min, safety.elevation_max,
                            f"[{deg(safety.elevation_min):g}, {deg(safety.elevation_max):g}] deg",
                            "elevation_min_deg / elevation_max_deg"),
              "pitch": (-safety.pitch_limit, safety.pitch_limit, f"+-{deg(safety.pitch_limit):g} deg",
                        "pitch_limit_deg")}
    eps = 1e-12
    for axis, (lo, hi, text, keys) in limits.items():
        segs = scenario.references[axis].segments
        bounds = [_segment_bounds(sg) for sg in segs]
        for i, (b_lo, b_hi, key) in enumerate(bounds):
            peak = b_hi if b_hi > hi + eps else (b_lo if b_lo < lo - eps else None)
            if peak is not None:
                raise ConfigError(f"{scenario.source} [[scenario.{axis}]] #{i + 1} {key}: asks for "
                                  f"{deg(peak):.1f} deg of {axis}, beyond the soft limits {text} "
                                  f"({where_safety} {keys})")
        for t in sorted({sg.start for sg in segs}):
            active = [i for i, sg in enumerate(segs)
                      if sg.start <= t and (t < sg.end or sg.kind == "ramp")]
            s_lo = sum(bounds[i][0] for i in active)
            s_hi = sum(bounds[i][1] for i in active)
            peak = s_hi if s_hi > hi + eps else (s_lo if s_lo < lo - eps else None)
            if peak is not None:
                which = ", ".join(f"#{i + 1}" for i in active)
                raise ConfigError(f"{scenario.source} [[scenario.{axis}]] {which}: together ask for up to "
                                  f"{deg(peak):.1f} deg of {axis} from t = {t:g} s, beyond the soft limits "
                                  f"{text} ({where_safety} {keys})")


def _path(t: Table, key: str, base: Path, required: bool) -> Path | None:
    if not t.has(key):
        if required:
            raise ConfigError(f"{t.where} {key}: missing")
        return None
    p = Path(t.string(key))
    p = p if p.is_absolute() else base / p
    if p.is_dir():
        raise ConfigError(f"{t.where} {key}: {str(p)!r} is a directory, not a file")
    if not p.is_file():
        raise ConfigError(f"{t.where} {key}: no such file {str(p)!r}")
    return p


def _rest_elevation_deg(setup) -> float:
    """Where the beam rests at power-on (deg): its bottom stop, or level for a model without stops
    (the seed paper's linear model starts at its linearisation point)."""
    from heli_plant.models import MODEL_CLASSES
    p = setup.params
    cls = MODEL_CLASSES.get(p.model)
    return p.elevation_min_deg if cls is None or cls.has_stops else 0.0


def _read_toml(path: Path) -> dict:
    return read_toml(path, ConfigError, "configuration file")


def load_config(path: str | Path, *, bus: str | None = None, rate_hz: float | None = None,
                duration_s: float | None = None, clock: str | None = None,
                log_dir: str | None = None, rig_override: str | None = None,
                scenario_override: str | None = None, sim_rig_override: str | None = None,
                disturbances_on: str | None = None, cpu: int | None = None,
                trigger: str | None = None, cpu_latency_us: str | None = None) -> RunConfig:
    """Read and validate a run configuration; the keyword arguments are the command line's overrides.

    ``rig_override`` (``--rig``) is a rig file that both the design and the embedded rig use;
    ``scenario_override`` (``--scenario``) a scenario file, or the name of one shipped in
    ``configs/scenarios``, flown instead of the config's; ``sim_rig_override`` (``--sim-rig``) a rig
    file the embedded rig flies instead of ``[rig] sim_config`` (the design keeps its rig);
    ``disturbances_on`` (``--disturbances-on``) overrides ``[scenario] disturbances_on``; ``cpu`` (``--cpu``)
    ``[loop] cpu``; ``trigger`` (``--trigger``) ``[loop] trigger``; ``cpu_latency_us``
    (``--cpu-latency-us``: a whole number or "off") ``[loop] cpu_latency_us``."""
    path = Path(path)
    doc = _read_toml(path)
    base = path.parent
    f = str(path)
    unknown = sorted(set(doc) - set(TABLES))
    if unknown:
        raise ConfigError(f"{f}: [{unknown[0]}]: unknown table (known: {', '.join(TABLES)})")
    if "controller" not in doc:
        raise ConfigError(f"{f}: [controller]: missing (name the controller to fly)")
    if not isinstance(doc["controller"], dict):
        raise ConfigError(f"{f}: [controller]: expected a table")
    controller = dict(doc["controller"])
    if "name" not in controller:
        raise ConfigError(f"{f}: [controller] name: missing")
    estimator = doc.get("estimator", {})
    if not isinstance(estimator, dict):
        raise ConfigError(f"{f}: [estimator]: expected a table")

    rt = Table(doc.get("rig", {}), f"{f}: [rig]")
    if rig_override is not None:
        rig_path = resolve_named_file(rig_override, RIG_DIR, "--rig", "rig file")
        rt.raw("config")
        sim_rig_path = rig_path
        rt.raw("sim_config")
    else:
        rig_path = _path(rt, "config", base, required=False)
        sim_rig_path = _path(rt, "sim_config", base, required=False) or rig_path
    if sim_rig_override is not None:
        sim_rig_path = resolve_named_file(sim_rig_override, RIG_DIR, "--sim-rig", "rig file")
        rt.raw("sim_config")
    rt.done()

    # The design's rig is its [rig] table (heli_plant's reader): a host flying a real rig needs nothing
    # of the simulator.  Only on sim is the whole rig file read, firmware and injection too, for the
    # embedded rig that flies it (the simulator's own loader and its checks).
    spec_is_sim = (bus if bus is not None else Table(doc.get("bus", {}), f"{f}: [bus]").raw("spec", "sim")) == "sim"
    if sim_rig_override is not None and not spec_is_sim:   # it would be read by nothing
        raise ConfigError("--sim-rig: only the embedded rig (bus sim) flies a rig file of its own; on another "
                          "bus the rig is whatever answers there (--rig names the rig the controller designs for)")
    try:
        sim_rig = None
        if spec_is_sim:
            from firmware_sim.rig_config import load_rig_config
            sim_rig = load_rig_config(str(sim_rig_path) if sim_rig_path else None)
        if sim_rig is not None and sim_rig_path == rig_path:
            rig = sim_rig
        else:
            rig = DesignRig(load_rig_file(rig_path) if rig_path else validate(RigParams()))
    except (RigConfigError, ValueError) as exc:
        raise ConfigError(str(exc)) from None

    # the encoders count from where the beam rests at power-on: the bottom stop on a rig that has stops
    ct = Table(doc.get("calibration", {}), f"{f}: [calibration]")
    def _sign(key: str, default: int) -> int:
        v = ct.integer(key, default)
        if v not in (-1, 1):
            raise ConfigError(f"{ct.where} {key}: must be 1 or -1, got {v}")
        return v
    calibration = Calibration(
        elevation_sign=_sign("elevation_sign", -1),
        elevation_zero=math.radians(ct.number("elevation_zero_deg", _rest_elevation_deg(sim_rig if spec_is_sim else rig),
                                              min=-90.0, max=90.0)),
        pitch_sign=_sign("pitch_sign", 1),
        travel_sign=_sign("travel_sign", 1))
    ct.done()

    sc = doc.get("scenario")
    don_where = f"{f}: [scenario] disturbances_on"
    don = None
    if isinstance(sc, dict) and "disturbances_on" in sc:   # the run's business, not the scenario's
        sc = dict(sc)
        don = sc.pop("disturbances_on")
    if disturbances_on is not None:
        don, don_where = disturbances_on, "--disturbances-on"
    if don is not None and don not in DISTURBANCES_ON:
        raise ConfigError(f"{don_where}: {don!r} is not one of {', '.join(map(repr, DISTURBANCES_ON))}")
    if scenario_override is not None:
        scenario = load_scenario(resolve_named_file(scenario_override, SCENARIO_DIR, "--scenario", "scenario"))
    elif sc is None:
        raise ConfigError(f"{f}: [scenario]: missing (file = \"scenarios/....toml\" or the scenario inline)")
    elif isinstance(sc, dict) and "file" in sc:
        if set(sc) != {"file"}:
            raise ConfigError(f"{f}: [scenario] {sorted(set(sc) - {'file'})[0]}: "
                              "unknown key beside file (put the scenario in its file)")
        st = Table(sc, f"{f}: [scenario]")
        scenario = load_scenario(_path(st, "file", base, required=True))
    else:
        scenario = scenario_from_table(sc, f)

    bt = Table(doc.get("bus", {}), f"{f}: [bus]")
    spec = bt.string("spec", "sim")
    if bus is not None:
        spec = bus
    try:
        parse_bus_spec(spec)
    except BusSpecError as exc:
        raise ConfigError(f"{'--bus' if bus is not None else bt.where + ' spec'}: {exc}") from None
    can_log = bt.string("can_log", "asc", choices=CAN_LOG_FORMATS)
    options = bt.raw("options", {})
    if not isinstance(options, dict):
        raise ConfigError(f"{bt.where} options: expected a table of python-can keyword arguments")
    reserved = sorted(set(options) & {"channel", "interface", "bustype", "can_listeners", "context"})
    if reserved:
        raise ConfigError(f"{bt.where} options.{reserved[0]}: set by the bus spec, not an option")
    _check_can_interface(spec, "--bus" if bus is not None else bt.where + " spec")
    bt.done()

    lt = Table(doc.get("loop", {}), f"{f}: [loop]")
    rate = lt.number("rate_hz", 500.0, min=40.0, max=10000.0)   # 40 Hz: half the rig's default 50 ms watchdog
    if rate_hz is not None:
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and 40.0 <= rate_hz <= 10000.0):
            raise ConfigError(f"--rate: must be from 40 to 10000 Hz, got {rate_hz!r}")
        rate = float(rate_hz)
    clk = lt.string("clock", "auto", choices=CLOCKS)
    if clock is not None:
        if clock not in CLOCKS:
            raise ConfigError(f"--clock: {clock!r} is not one of {', '.join(CLOCKS)}")
        clk = clock
    dur = lt.number("duration_s", min=0.0, exclusive_min=True) if lt.has("duration_s") else None
    if duration_s is not None:
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ConfigError(f"--duration: must be > 0 s, got {duration_s!r}")
        dur = float(duration_s)
    prio = lt.integer("priority", 80, min=0, max=99)
    spin_us = lt.number("spin_us", 200.0, min=0.0, max=1e6)
    if spin_us * 1e-6 > 0.5 / rate:
        raise ConfigError(f"{lt.where} spin_us: {spin_us:g} us is more than half the period at {rate:g} Hz "
                          f"(the loop would spin most of the time)")
    if scenario.shaper == "model" and scenario.shaper_wn / rate >= 0.5:
        raise ConfigError(f"{scenario.source} [scenario] shaper_wn: {scenario.shaper_wn:g} rad/s is too fast for "
                          f"{rate:g} Hz (needs shaper_wn / rate < 0.5 for the shaper to be stable)")
    if spec == "sim":
        wd = sim_rig.firmware.watchdog_ms * 1e-3
        if 1.0 / rate > 0.5 * wd:
            raise ConfigError(f"{lt.where} rate_hz: {rate:g} Hz cannot feed the rig's {wd * 1e3:g} ms watchdog "
                              f"(the period must be at most half of it: >= {2.0 / wd:g} Hz)")
    lock = lt.boolean("lock_memory", True)
    pin = lt.integer("cpu", min=0) if lt.has("cpu") else None
    if cpu is not None:
        pin = int(cpu)
    if pin is not None:
        from drivers.realtime import available_cpus
        cpus = available_cpus()
        if cpus and pin not in cpus:
            raise ConfigError(f"{lt.where + ' cpu' if cpu is None else '--cpu'}: {pin} is not a CPU this process may run on "
                              f"(available: {', '.join(map(str, cpus))})")
    cpu_latency = lt.raw("cpu_latency_us", 0)
    if cpu_latency is False:
        cpu_latency = None
    elif isinstance(cpu_latency, bool) or not isinstance(cpu_latency, int) or not 0 <= cpu_latency <= MAX_CPU_LATENCY_US:
        raise ConfigError(f"{lt.where} cpu_latency_us: expected a whole number of us from 0 (no CPU may halt) "
                          f"to {MAX_CPU_LATENCY_US}, or false (ask none), got {cpu_latency!r}")
    if cpu_latency_us is not None:
        try:
            cpu_latency = parse_cpu_latency(cpu_latency_us)
        except ValueError as exc:
            raise ConfigError(f"--cpu-latency-us: {exc}") from None
    trig = lt.string("trigger", "deadline", choices=TRIGGERS)
    if trigger is not None:
        if trigger not in TRIGGERS:
            raise ConfigError(f"--trigger: {trigger!r} is not one of {', '.join(TRIGGERS)}")
        trig = trigger
    status = lt.string("status_line", "auto", choices=("auto", "on", "off"))
    lt.done()

    s = Table(doc.get("safety", {}), f"{f}: [safety]")
    stops = _rig_stops(rig, rig_path, sim_rig if spec == "sim" else None, sim_rig_path)
    m = SOFT_LIMIT_MARGIN_DEG
    d = SafetyConfig(elevation_min=math.radians(stops.elevation_min - m),
                     elevation_max=math.radians(stops.elevation_max - m),
                     pitch_limit=math.radians(stops.pitch - m))
    safety = SafetyConfig(
        elevation_min=math.radians(s.number("elevation_min_deg", math.degrees(d.elevation_min), min=-90, max=90)),
        elevation_max=math.radians(s.number("elevation_max_deg", math.degrees(d.elevation_max), min=-90, max=90)),
        pitch_limit=math.radians(s.number("pitch_limit_deg", math.degrees(d.pitch_limit), min=0, max=180,
                                          exclusive_min=True)),
        elevation_rate_limit=math.radians(s.number("elevation_rate_limit_deg_s",
                                                   math.degrees(d.elevation_rate_limit), min=0, exclusive_min=True)),
        pitch_rate_limit=math.radians(s.number("pitch_rate_limit_deg_s", math.degrees(d.pitch_rate_limit),
                                               min=0, exclusive_min=True)),
        travel_rate_limit=math.radians(s.number("travel_rate_limit_deg_s", math.degrees(d.travel_rate_limit),
                                                min=0, exclusive_min=True)),
        v_max=s.number("v_max", d.v_max, min=0, max=24.0, exclusive_min=True),
        slew_v_per_s=s.number("slew_v_per_s", d.slew_v_per_s, min=0, exclusive_min=True),
        stale_ticks=s.integer("stale_ticks", d.stale_ticks, min=1, max=100000),
        arm_timeout_s=s.number("arm_timeout_s", d.arm_timeout_s, min=0, exclusive_min=True, max=600),
        startup_frames=s.integer("startup_frames", d.startup_frames, min=1, max=10000),
        max_missed_share=s.number("max_missed_share", d.max_missed_share, min=0, max=1.0, exclusive_min=True),
        missed_window_s=s.number("missed_window_s", d.missed_window_s, min=0, max=60.0, exclusive_min=True))
    if not safety.elevation_min < safety.elevation_max:
        raise ConfigError(f"{s.where} elevation_min_deg: must be below elevation_max_deg")
    _check_soft_limits(safety, stops, s.where)
    s.done()
    _check_references(scenario, safety, s.where)
    try:   # whatever the shaper: a rig that cannot hover under the clamp flies no reference (it faulted later)
        authority(rig.params, safety.v_max, safety.slew_v_per_s, 0.0)
    except ValueError as exc:
        shaper = f'{scenario.source} [scenario] shaper: "authority": ' if scenario.shaper == "authority" else ""
        raise ConfigError(f"{shaper}{s.where} v_max: {exc} of {rig.params.name or 'the rig'}") from None

    gt = Table(doc.get("log", {}), f"{f}: [log]")
    ldir_text = gt.string("dir", str(Path("runs") / path.stem))
    if log_dir is not None:
        ldir_text = log_dir
    mcap = gt.boolean("mcap", True)
    beside = gt.boolean("beside", True)
    gt.done()
    where_dir = "--log-dir" if log_dir is not None else gt.where + " dir"
    if not ldir_text.strip():   # Path("") is the current directory: a run's files would land among others
        raise ConfigError(f"{where_dir}: empty path (name the run's log directory)")
    ldir = Path(ldir_text)
    if ldir.exists() and not ldir.is_dir():
        raise ConfigError(f"{where_dir}: {str(ldir)!r} exists and is not a directory")
    probe = ldir
    while not probe.exists() and probe.parent != probe:
        probe = probe.parent
    if probe != ldir and not probe.is_dir():
        raise ConfigError(f"{where_dir}: {str(ldir)!r} cannot be made: {str(probe)!r} is not a directory")
    if not os.access(probe, os.W_OK):
        raise ConfigError(f"{where_dir}: {str(ldir)!r} cannot be written (no write permission on {str(probe)!r})")

    cfg = RunConfig(path=path, controller=controller, estimator=dict(estimator), rig_path=rig_path,
                    sim_rig_path=sim_rig_path, calibration=calibration, scenario=scenario, bus=spec,
                    can_log=can_log, bus_options=dict(options), rate_hz=rate, clock=clk, duration_s=dur,
                    priority=prio, spin_us=spin_us, lock_memory=lock, status_line=status, cpu=pin, safety=safety, log_dir=ldir,
                    mcap=mcap, log_beside=beside, rig=rig, sim_rig=sim_rig, cpu_latency_us=cpu_latency, trigger=trig)
    from .scope.config import scope_from_table
    cfg.scope = scope_from_table(doc.get("scope", {}), f"{f}: [scope]")
    from .operate.config import operate_from_table
    cfg.operate = operate_from_table(doc.get("operate", {}), f"{f}: [operate]")
    if cfg.effective_clock() == "lockstep" and spec != "sim":
        where_clock = "--clock lockstep" if clock is not None else f'{lt.where} clock = "lockstep"'
        raise ConfigError(f"{where_clock}: only the embedded rig (bus sim) can run in simulated time, not {spec!r}")
    cfg.disturbances_on = don
    n_inj = len(scenario.disturbances) + len(scenario.faults)
    if n_inj and spec != "sim" and don is None:
        raise ConfigError(f"{scenario.source}: the scenario injects {len(scenario.disturbances)} disturbances and "
                          f"{len(scenario.faults)} faults, which only the embedded rig (bus sim) injects by itself; "
                          f"on {spec} nothing would: run the rig as `heli-rig --scenario {scenario.source}` and set "
                          f"[scenario] disturbances_on = \"rig\" (or --disturbances-on rig), or fly without them: "
                          f"disturbances_on = \"none\"")
    # Injection of the scenario's disturbances must be valid too: the embedded rig's business on sim; with
    # disturbances_on = "rig" the heli-rig process's, which reads the scenario itself (checked here too
    # where the simulator is installed, so a bad table fails before the flight); "none" injects nothing.
    if (scenario.disturbances or scenario.faults) and don != "none":
        _check_injection(scenario, required=spec == "sim")
    build_controller(cfg)  # the design itself is part of the validation
    return cfg


def _check_injection(scenario: Scenario, required: bool) -> None:
    """The scenario's [[disturbances]] and [[faults]] as the virtual rig will read them; off ``sim``
    (``required`` false) only where the simulator is installed."""
    try:
        from firmware_sim.injection import Injection, InjectionError
    except ImportError:
        if required:
            raise
        return
    try:
        Injection.from_tables(scenario.disturbances, scenario.faults, f"{scenario.source} [scenario]")
    except InjectionError as exc:
        raise ConfigError(str(exc)) from None


def shapers_for(cfg: RunConfig) -> dict:
    """The scenario's reference shapers, for the rig the controller designs from and the supervisor's
    clamp and slew limit (heli_hil.reference.make_shapers); travel leans on the controller's own
    ``pitch_ref_limit_deg`` where it has one."""
    from .reference import DEFAULT_TRAVEL_PITCH_DEG, make_shapers
    lean = cfg.controller.get("pitch_ref_limit_deg", DEFAULT_TRAVEL_PITCH_DEG)
    return make_shapers(cfg.scenario, cfg.rig.params, cfg.safety.v_max, cfg.safety.slew_v_per_s,
                        1.0 / cfg.rate_hz, math.radians(lean))


def build_controller(cfg: RunConfig):
    """The configured controller and its rate differentiators, designed for this rig and rate."""
    from .controllers import make_controller
    from .controllers.base import ControllerConfigError
    from .differentiator import DifferentiatorConfigError, differentiator_from_table

    dt = 1.0 / cfg.rate_hz
    f = str(cfg.path)
    try:
        ctrl = make_controller(cfg.controller, cfg.rig.params, dt)
    except ControllerConfigError as exc:
        raise ConfigError(f"{f}: [controller] {exc}") from None
    try:
        diffs = tuple(differentiator_from_table(cfg.estimator, dt) for _ in range(3))
    except DifferentiatorConfigError as exc:
        raise ConfigError(f"{f}: [estimator] {exc}") from None
    return ctrl, diffs
