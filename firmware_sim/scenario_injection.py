"""``heli-rig --scenario FILE``: a scenario's disturbances and faults, for the rig process to inject.

On the ``sim`` bus the embedded rig injects a scenario's ``[[scenario.disturbances]]``
and ``[[scenario.faults]]``; a rig in another process knows nothing of the host's
scenario, so it is told here.  FILE is a scenario file (``[scenario]``), the name
of one in ``configs/scenarios``, or a run configuration whose ``[scenario]`` is
inline or ``file = ...`` (relative to it).  Only the injection tables are read:
the references are the host's business.  The rig runs them from each arming
(``RigFirmware(injection_clock="arm")``), as the host's flight starts there.
"""
from __future__ import annotations

from pathlib import Path

from .injection import Injection, InjectionError
from heli_plant.params import CONFIG_DIR, RigConfigError, read_toml, resolve_named_file

SCENARIO_DIR = CONFIG_DIR / "scenarios"


class ScenarioError(ValueError):
    """The scenario cannot be read or its injection tables are malformed (one line)."""


def _resolve(value: str) -> Path:
    """A scenario file, a run config, or the name of a shipped scenario."""
    return resolve_named_file(value, SCENARIO_DIR, "--scenario", "scenario", ScenarioError)


def load_scenario_injection(value: str) -> Injection:
    path = _resolve(value)
    try:
        doc = read_toml(path, RigConfigError, "scenario file")
        sc = doc.get("scenario")
        if isinstance(sc, dict) and "file" in sc:        # a run config naming its scenario file
            inner = Path(str(sc["file"]))
            path = inner if inner.is_absolute() else path.parent / inner
            sc = read_toml(path, RigConfigError, "scenario file").get("scenario")
    except RigConfigError as exc:
        raise ScenarioError(str(exc)) from None
    if not isinstance(sc, dict):
        raise ScenarioError(f"{path}: [scenario]: missing (a scenario file holds [scenario])")
    try:
        return Injection.from_tables(sc.get("disturbances", []), sc.get("faults", []), f"{path} [scenario]")
    except InjectionError as exc:
        raise ScenarioError(str(exc)) from None
