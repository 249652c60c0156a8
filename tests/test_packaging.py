"""pyproject.toml: what Flower's runtime dependency installation and pip each read."""

from __future__ import annotations

from pathlib import Path

import tomllib
from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))


def test_requires_python_is_flowers_floor():
    # flwr 1.42 needs Python >= 3.11; uv refuses to resolve a project that admits 3.10
    assert _pyproject()["project"]["requires-python"] == ">=3.11"


def test_uv_excludes_every_dependency_so_flowers_runtime_install_is_a_no_op():
    project = _pyproject()["project"]
    declared = [*project["dependencies"]]
    for extra in project.get("optional-dependencies", {}).values():
        declared += extra
    names = {Requirement(d).name.lower() for d in declared}
    excluded = {n.lower() for n in _pyproject()["tool"]["uv"]["exclude-dependencies"]}
    assert names == excluded
