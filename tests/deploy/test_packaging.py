"""The package list of pyproject.toml against the source tree (setuptools is given it explicitly)."""
from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _tree_packages() -> set[str]:
    """Every folder with an __init__.py under rtmd/ and drivers/, named as it installs."""
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "rtmd").rglob("__init__.py")}
    found |= {"rtmd." + ".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "drivers").rglob("__init__.py")}
    return found


def test_every_package_in_the_tree_is_listed_and_nothing_else() -> None:
    tool = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert set(tool["packages"]) == _tree_packages()


def test_drivers_install_under_the_rtmd_namespace_only() -> None:
    tool = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert tool["package-dir"]["rtmd.drivers"] == "drivers"
    assert not any(name == "drivers" or name.startswith("drivers.") for name in tool["packages"])
    import rtmd.drivers.station as station
    assert Path(station.__file__).resolve().parent == ROOT / "drivers"
