"""The house, drawn from the imports: each package imports only those below it.

``drivers`` (frames, transports) at the bottom; ``heli_plant`` (the rig's description and
physics) beside it; ``firmware_sim`` (the virtual rig) on those two; ``heli_hil`` (the host) on
top, and above its runtime the rooms that use it (``bench``, ``compare``, ``sweep``), which the
runtime never imports.  Every import statement counts, those inside functions too (a lazy import
is still an arrow).
"""
from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
OURS = ("drivers", "heli_plant", "firmware_sim", "heli_hil")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """Every module of ours that ``path`` imports, absolute, relative ones resolved."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.add(target)
            found |= {f"{target}.{a.name}" for a in node.names}   # `from pkg import submodule`
    return {m for m in found if m.split(".")[0] in OURS}


def _modules(top: str) -> dict[str, set[str]]:
    return {_module_name(p): _imports(p) for p in (REPO / top).rglob("*.py") if "__pycache__" not in p.parts}


def _arrows(top: str, forbidden: tuple[str, ...], skip: tuple[str, ...] = ()) -> list[str]:
    bad = []
    for mod, deps in sorted(_modules(top).items()):
        if any(mod == s or mod.startswith(s + ".") for s in skip):
            continue
        for d in sorted(deps):
            if any(d == f or d.startswith(f + ".") for f in forbidden):
                bad.append(f"{mod} imports {d}")
    return bad


def test_the_resolver_sees_relative_and_lazy_imports():
    """The scan itself can fail: each kind of import the arrows below rely on is found."""
    assert "heli_hil.telemetry" in _imports(REPO / "heli_hil" / "runner.py")               # from .x, top level
    assert "heli_plant.params" in _imports(REPO / "firmware_sim" / "rig_config.py")        # absolute
    assert "firmware_sim.rig_config" in _imports(REPO / "heli_hil" / "config.py")          # inside a function
    assert "firmware_sim.rig_config" in _imports(REPO / "firmware_sim" / "identify" / "cli.py")   # from ..x
    assert "firmware_sim.identify.batch" in _imports(REPO / "firmware_sim" / "identify" / "__init__.py")
    assert "heli_hil.scope.config" in _imports(REPO / "heli_hil" / "scope" / "__init__.py")        # from . in a package


def test_drivers_import_nothing_above_them():
    assert _arrows("drivers", ("heli_plant", "firmware_sim", "heli_hil")) == []


def test_the_rigs_description_and_physics_import_neither_side():
    assert _arrows("heli_plant", ("drivers", "firmware_sim", "heli_hil")) == []


def test_the_virtual_rig_never_imports_the_host():
    assert _arrows("firmware_sim", ("heli_hil",)) == []


def test_the_runtime_never_imports_the_rooms_above_it():
    """bench, compare and sweep use the runtime through its run path; only the command line, which
    offers them, and the rooms themselves import them."""
    rooms = ("heli_hil.bench", "heli_hil.compare", "heli_hil.sweep")
    assert _arrows("heli_hil", rooms, skip=rooms + ("heli_hil.cli",)) == []


def test_nothing_below_the_benchmarks_imports_them():
    assert _arrows("heli_hil", ("heli_hil.bench",), skip=("heli_hil.bench", "heli_hil.cli")) == []
    for top in ("drivers", "heli_plant", "firmware_sim"):
        assert _arrows(top, ("heli_hil",)) == []


def test_a_control_channel_client_loads_neither_the_channel_nor_the_controllers():
    """``heli-hil ctl`` and the scope's server process (which passes the page's requests on) reach a
    flight through heli_hil.operate.ctl: loading the controllers behind the channel (scipy) made the
    page's first change wait 0.2 s.  Imported in a fresh interpreter, it brings in neither."""
    code = ("import sys, heli_hil.operate.ctl, heli_hil.scope.server; "
            "print(sorted(m for m in sys.modules if m.startswith(('heli_hil.controllers', 'heli_hil.operate.channel',"
            " 'scipy'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(REPO)})
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def _real_rig_config(tmp_path: Path, spec: str) -> Path:
    cfg = tmp_path / "real-rig.toml"
    cfg.write_text(f'[controller]\nname = "adrc"\n\n[rig]\nconfig = "{REPO / "configs" / "rigs" / "quanser.toml"}"\n\n'
                   f'[scenario]\nfile = "{REPO / "configs" / "scenarios" / "quanser-elevation-square.toml"}"\n\n[bus]\nspec = "{spec}"\n')
    return cfg


# the interpreter with the simulator's package made unimportable, then the command line
NO_SIMULATOR = ("import sys; sys.modules['firmware_sim'] = None; from heli_hil.cli import main; "
                "sys.exit(main(sys.argv[1:]))")


@pytest.mark.parametrize("spec", ["serial:/dev/ttyUSB7@1000000", "can:socketcan:can0"])
def test_a_host_for_a_real_rig_needs_nothing_of_the_simulator(tmp_path, spec):
    """A configuration flying a real rig checks (and designs its controller) with firmware_sim absent."""
    cfg = _real_rig_config(tmp_path, spec)
    out = subprocess.run([sys.executable, "-c", NO_SIMULATOR, "check-config", str(cfg)], capture_output=True,
                         text=True, cwd=REPO, timeout=120, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert out.returncode == 0, out.stderr
    assert ": ok (controller adrc, rig quanser" in out.stdout


def test_a_scenario_the_rig_process_injects_needs_nothing_of_the_simulator_either(tmp_path):
    """disturbances_on = "rig": heli-rig reads the scenario's disturbances itself; the host, without the
    simulator, flies on (with it, it checks them too: tests/test_config_errors.py)."""
    cfg = _real_rig_config(tmp_path, "serial:/dev/ttyUSB7@1000000")
    text = cfg.read_text().replace("quanser-elevation-square.toml", "paper-attitude.toml")
    cfg.write_text(text.replace("[bus]", 'disturbances_on = "rig"\n\n[bus]'))
    out = subprocess.run([sys.executable, "-c", NO_SIMULATOR, "check-config", str(cfg)], capture_output=True,
                         text=True, cwd=REPO, timeout=120, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert out.returncode == 0, out.stderr


def test_the_embedded_rig_does_need_it(tmp_path):
    """The same check on bus sim reads the whole rig file through the simulator: the test above can fail."""
    cfg = _real_rig_config(tmp_path, "sim")
    out = subprocess.run([sys.executable, "-c", NO_SIMULATOR, "check-config", str(cfg)], capture_output=True,
                         text=True, cwd=REPO, timeout=120, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert out.returncode != 0
    assert "firmware_sim" in out.stderr
