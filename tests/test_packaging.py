"""What an install ships: every package of the repository, and the data files inside them.

An editable install (``./dev``'s) maps whole top-level packages to their folders, so a subpackage
left out of the build's package list still imports there, and only a user's ``pip install .``
finds it missing (``heli_hil.operate`` was, once).  These tests read the build's own
configuration, pyproject.toml, through setuptools' own expansion of it.  (What lives outside the
packages, the shipped ``configs/`` and the C firmware in ``firmware/``, is a checkout's: the
project runs from its repository, ``./dev``.)
"""
from __future__ import annotations

import glob
import tomllib
from pathlib import Path

from setuptools.config.expand import find_packages

REPO = Path(__file__).resolve().parents[1]
TOP = ("drivers", "heli_plant", "firmware_sim", "heli_hil")


def _config() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]


def _shipped_packages() -> set[str]:
    return set(find_packages(**_config()["packages"]["find"], root_dir=str(REPO)))


def _package_dirs() -> set[str]:
    """Every folder under the top-level packages that holds an ``__init__.py``, as a dotted name."""
    out = set()
    for top in TOP:
        for init in (REPO / top).rglob("__init__.py"):
            if "__pycache__" in init.parts:
                continue
            out.add(".".join(init.parent.relative_to(REPO).parts))
    return out


def test_every_package_folder_of_the_repository_is_one_the_build_ships():
    missing = sorted(_package_dirs() - _shipped_packages())
    assert not missing, f"pyproject.toml's packages leave out {missing}"


def test_the_build_ships_no_data_folder_as_a_package():
    """A folder of data (the scope's static files) is package data of its package, not a package."""
    extra = sorted(_shipped_packages() - _package_dirs())
    assert not extra, f"pyproject.toml's packages take in folders with no __init__.py: {extra}"


def test_the_build_ships_nothing_outside_the_four_packages():
    extra = sorted(p for p in _shipped_packages() if p.split(".")[0] not in TOP)
    assert not extra, extra


def _shipped_data(pkg: str, patterns: list[str]) -> set[str]:
    """The files of ``pkg`` its package-data patterns take, as setuptools globs them (``*`` stops at a ``/``)."""
    where = REPO / pkg.replace(".", "/")
    return {str(Path(f).relative_to(where)) for pat in patterns for f in glob.glob(str(where / pat))}


def test_every_data_file_a_package_reads_is_package_data():
    """The DBC, the compiled plant's and the embedded rig's C sources and the scope's page: each one a
    package-data pattern takes."""
    data = _config()["package-data"]
    needed = {"drivers": ["heli_rig.dbc"],
              "heli_plant": [f"csrc/{p.name}" for p in (REPO / "heli_plant" / "csrc").iterdir() if p.suffix in (".c", ".h")],
              "firmware_sim": [f"csrc/{p.name}" for p in (REPO / "firmware_sim" / "csrc").iterdir()
                               if p.suffix in (".c", ".h")],
              "heli_hil.scope": [str(p.relative_to(REPO / "heli_hil" / "scope"))
                                 for p in (REPO / "heli_hil" / "scope" / "static").rglob("*") if p.is_file()]}
    for pkg, files in needed.items():
        assert files, pkg
        shipped = _shipped_data(pkg, data.get(pkg, []))
        missing = sorted(set(files) - shipped)
        assert not missing, f"{pkg}: {missing} are not package data"
