"""What an install ships: every package of the repository, and the data files they read.

An editable install (``./dev``'s) maps whole top-level packages to their folders, so a subpackage
left out of the build's package list still imports there, and only a user's ``pip install .``
finds it missing (``heli_hil.operate`` was, once).  These tests read the build's own
configuration, pyproject.toml, as setuptools does.
"""
from __future__ import annotations

import fnmatch
import tomllib
from pathlib import Path

from setuptools import find_packages

REPO = Path(__file__).resolve().parents[1]
TOP = ("drivers", "heli_plant", "firmware_sim", "heli_hil")


def _config() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]


def _shipped_packages() -> set[str]:
    find = _config()["packages"]["find"]
    return set(find_packages(where=str(REPO), include=find["include"], exclude=find.get("exclude", ())))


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


def test_the_build_ships_nothing_outside_the_four_packages():
    extra = sorted(p for p in _shipped_packages() if p.split(".")[0] not in TOP)
    assert not extra, extra


def test_every_data_file_a_package_reads_is_package_data():
    """The DBC, the compiled plant's C sources and the scope's page: each matches a package-data pattern."""
    data = _config()["package-data"]
    needed = {"drivers": ["heli_rig.dbc"],
              "heli_plant": [f"csrc/{p.name}" for p in (REPO / "heli_plant" / "csrc").iterdir() if p.suffix in (".c", ".h")],
              "heli_hil.scope": [str(p.relative_to(REPO / "heli_hil" / "scope"))
                                 for p in (REPO / "heli_hil" / "scope" / "static").rglob("*") if p.is_file()]}
    for pkg, files in needed.items():
        assert files, pkg
        for name in files:
            assert any(fnmatch.fnmatch(name, pat) for pat in data.get(pkg, ())), f"{pkg}: {name} is not package data"
