"""Every run of a sweep, planned and checked on the client before anything flies.

A run is one lockstep ``heli-hil run`` of one controller config on one rig: the controller designs
from the nominal rig (``--rig``), the embedded rig flies the nominal rig or a drawn one
(``--sim-rig``, a rig file the sweep writes into its output directory).  A tuning point is a copy
of the controller's config with the point's ``[controller]`` values, written there too.  The files
travel to the workers as text (a worker on another machine need not see the output directory);
the checkout (configs, scenarios, the nominal rig) must be at the same path on every worker.
"""
from __future__ import annotations

import itertools
import os
import shlex
from dataclasses import dataclass, field
from pathlib import Path

from heli_plant.params import RigConfigError, params_from_table, read_toml

from ..config import load_config
from ..schema import ConfigError
from .draws import Draw, draw_rigs
from .spec import SweepSpec, bind
from .tomlw import dumps


@dataclass
class Run:
    id: str                   # "adrc/draw-0003", "adrc/p007/nominal"
    controller: str
    point: str | None
    rig: str                  # "nominal" or the draw's name
    draw: int | None
    task: dict
    reproduce: str


@dataclass
class Point:
    name: str                 # "p007"
    values: dict
    config_file: str          # relative to the output directory

    def to_dict(self) -> dict:
        return {"point": self.name, "params": self.values, "config_file": self.config_file}


@dataclass
class Plan:
    spec: SweepSpec
    out: Path
    nominal_path: Path
    nominal: object           # RigParams
    model: str
    duration_s: float
    index_axes: list[str]
    draws: list[Draw]
    points: list[Point]
    runs: list[Run]
    files: dict[str, str] = field(default_factory=dict)   # relative path -> text, written by write_files

    def write_files(self) -> None:
        for rel, text in self.files.items():
            p = self.out / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(text)


def _absolutise(doc: dict, base: Path) -> dict:
    """A config's file references made absolute (the copy lives elsewhere than the original)."""
    doc = {k: (dict(v) if isinstance(v, dict) else v) for k, v in doc.items()}
    for table, keys in (("rig", ("config", "sim_config")), ("scenario", ("file",))):
        t = doc.get(table)
        if isinstance(t, dict):
            for k in keys:
                if isinstance(t.get(k), str) and not Path(t[k]).is_absolute():
                    t[k] = str((base / t[k]).resolve())
    return doc


def shown_path(p) -> str:
    """``p`` as a report shows it: relative to the working directory when it lies inside it (a report
    committed with the project names its own files, not the machine it was made on), else as given."""
    s = str(p)
    if not os.path.isabs(s):
        return s
    try:
        return str(Path(s).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return s


def _cmd(*parts) -> str:
    """A command line to fly a run again from the sweep's directory (its files' paths as they are)."""
    return " ".join(shlex.quote(str(p)) for p in parts if p is not None)


def make_plan(spec: SweepSpec, out: Path, keep_logs: bool = False) -> Plan:
    from firmware_sim.rig_config import load_rig_config
    from ..compare.runs import index_axes
    from ..controllers import make_controller
    from ..controllers.base import ControllerConfigError

    exp_label, exp_path = spec.experiment
    probe_logs = str(out / "runs")
    if spec.rig is not None:
        nominal_path = spec.rig[1]
    else:
        rigs = {}
        for label, path in spec.controllers:
            cfg = load_config(path, bus="sim", clock="lockstep", scenario_override=str(exp_path), log_dir=probe_logs)
            if cfg.rig_path is None:
                raise ConfigError(f"{path}: [rig] config: missing (the sweep needs a nominal rig file to draw around; "
                                  f"or name one with [sweep] rig)")
            rigs[label] = cfg.rig_path.resolve()
        if len(set(rigs.values())) > 1:
            raise ConfigError("controllers design from different rigs (" + ", ".join(
                f"{k}: {v}" for k, v in rigs.items()) + "): name the nominal one with [sweep] rig")
        nominal_path = next(iter(rigs.values()))
    try:
        setup = load_rig_config(str(nominal_path))
    except (RigConfigError, ValueError) as exc:
        raise ConfigError(str(exc)) from None
    nominal = setup.params
    bind(spec, nominal, str(nominal_path))

    cfgs = {}
    for label, path in spec.controllers:
        cfg = load_config(path, bus="sim", clock="lockstep", rig_override=str(nominal_path),
                          scenario_override=str(exp_path), duration_s=spec.duration_s, log_dir=probe_logs)
        if cfg.effective_duration() <= cfg.scenario.index_from_s:
            raise ConfigError(f"{spec.duration_from}: {cfg.effective_duration():g} s ends before {exp_label}'s index window "
                              f"opens ({cfg.scenario.index_from_s:g} s)")
        cfgs[label] = cfg
    first = next(iter(cfgs.values()))
    duration = first.effective_duration()
    axes = index_axes(first.scenario)

    fly_draws = spec.kind == "robustness" or spec.tuning.on_draws
    try:
        draws = draw_rigs(nominal, spec.params, spec.n_draws, spec.seed, setup.firmware.v_limit) if fly_draws else []
    except ConfigError as exc:   # (the spreads: --spread's, or the sweep file's)
        where = "--spread" if spec.spread_override is not None else spec.source or "the default sweep"
        raise ConfigError(f"{where}: {exc}") from None
    files: dict[str, str] = {}
    rig_doc = read_toml(nominal_path, ConfigError, "rig file")
    rig_files: dict[str, str] = {}
    for d in draws:
        doc = {k: (dict(v) if isinstance(v, dict) else v) for k, v in rig_doc.items()}
        doc["rig"] = dict(rig_doc.get("rig", {})) | d.values | {"name": f"{nominal.name}-{d.name}"}
        try:
            params_from_table(doc["rig"], f"{d.name}")
        except RigConfigError as exc:    # non_physical let it through: a bug, said as one
            raise ConfigError(f"[draws] {d.name}: {exc}") from None
        rel = f"rigs/{d.name}.toml"
        files[rel] = dumps(doc, f"heli-hil sweep {spec.name!r}, seed {spec.seed}: {d.name} around {nominal_path}\n"
                                f"(the embedded rig of its runs; the controllers design from the nominal rig)")
        rig_files[d.name] = rel

    points: list[Point] = []
    point_text: dict[str, str] = {}
    if spec.tuning is not None:
        label, cpath = spec.controllers[0]
        cfg = cfgs[label]
        base_table = dict(cfg.controller)
        tps = spec.tuning.params
        if spec.tuning.mode == "grid":
            combos = [dict(zip((p.name for p in tps), vals)) for vals in itertools.product(*(p.grid() for p in tps))]
        else:
            combos = [{p.name: p.sample(spec.seed, j) for p in tps} for j in range(spec.tuning.points)]
        width = max(3, len(str(len(combos) - 1)))
        src_doc = read_toml(cpath, ConfigError, "configuration file")
        for j, values in enumerate(combos):
            pname = f"p{j:0{width}d}"
            table = base_table | values
            try:
                make_controller(table, nominal, 1.0 / cfg.rate_hz)
            except ControllerConfigError as exc:
                known = sorted(k for k in base_table if k != "name")
                bad = next((k for k in values if k not in base_table), None)
                if bad is not None:
                    raise ConfigError(f"{spec.source}: [tuning.parameters] {bad}: not a parameter of controller "
                                      f"{base_table['name']!r} (known: {', '.join(known)})") from None
                raise ConfigError(f"{spec.source}: [tuning.parameters] point {pname} "
                                  f"({', '.join(f'{k} = {v:g}' if isinstance(v, float) else f'{k} = {v}' for k, v in values.items())}): "
                                  f"{exc}") from None
            doc = _absolutise(src_doc, cpath.parent)
            doc["controller"] = dict(src_doc["controller"]) | values
            rel = f"configs/{label}-{pname}.toml"
            files[rel] = dumps(doc, f"heli-hil sweep {spec.name!r}, seed {spec.seed}: tuning point {pname} of {cpath}")
            point_text[pname] = files[rel]
            points.append(Point(pname, values, rel))

    runs: list[Run] = []
    rig_cases = [("nominal", None)] + [(d.name, d) for d in draws]

    def add(label: str, cpath: Path, point: Point | None) -> None:
        for rig_name, d in rig_cases:
            rid = "/".join(x for x in (label, point.name if point else None, rig_name) if x)
            config_name = point.config_file if point else str(cpath)
            task = {"id": rid, "label": label,
                    "config_path": None if point else str(cpath),
                    "config_text": point_text[point.name] if point else None,
                    "config_name": config_name,
                    "rig_path": str(nominal_path), "rig_label": nominal_path.stem,
                    "sim_rig_text": files[rig_files[d.name]] if d else None,
                    "experiment": exp_label, "experiment_path": str(exp_path),
                    "duration_s": spec.duration_s,
                    "log_dir": str((out / "runs" / rid).resolve()) if keep_logs else None}
            rep = _cmd("heli-hil", "run", config_name, "--rig", nominal_path,
                       *(("--sim-rig", rig_files[d.name]) if d else ()), "--scenario", exp_path,
                       *(("--duration", f"{spec.duration_s:g}") if spec.duration_s is not None else ()),
                       "--bus", "sim", "--clock", "lockstep", "--log-dir", f"runs/{rid}")
            runs.append(Run(rid, label, point.name if point else None, rig_name, d.index if d else None, task, rep))

    if spec.tuning is None:
        for label, cpath in spec.controllers:
            add(label, cpath, None)
    else:
        label, cpath = spec.controllers[0]
        for pt in points:
            add(label, cpath, pt)
    return Plan(spec, out, nominal_path, nominal, nominal.model, duration, axes, draws, points, runs, files)
