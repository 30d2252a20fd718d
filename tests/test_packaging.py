"""Packaging (issue 18, item 6): the daemon's install has no GPL or plotting dependency and imports none,
one SPDX license string, one version source, pinned constraints that deploy/install.sh uses."""
from __future__ import annotations

import importlib.util
import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

import rtmd
from rtmd.extras import EXTRA_OF

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
CONSTRAINTS = ROOT / "deploy" / "constraints.txt"
EXAMPLE = ROOT / "rtmd" / "data" / "config" / "example.toml"
#: The constraints file's header of the lint tools' section (deploy/ is a folder of scripts, not a package).
_FREEZE = importlib.util.spec_from_file_location("freeze_constraints", ROOT / "deploy" / "freeze_constraints.py")
assert _FREEZE is not None and _FREEZE.loader is not None
_freeze = importlib.util.module_from_spec(_FREEZE)
_FREEZE.loader.exec_module(_freeze)
LINT_HEADER: str = _freeze.LINT_HEADER
#: The packages the daemon must neither depend on nor import (GPL-3, plotting, progress bars).
OPTIONAL = ("cvxopt", "matplotlib", "rich")

#: Run in a fresh interpreter: the optional packages cannot be imported (as in the daemon's own
#: install), then the CLI parser is built (every command module), the daemon's service module is
#: imported, check-config runs on the shipped example, and `run`/`ctl` parse their --help.
_PROBE = r"""
import importlib.abc, json, sys
BLOCKED = set(sys.argv[1].split(","))
tried = []
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            f = sys._getframe(1)
            while f is not None and f.f_code.co_filename.startswith("<frozen"):
                f = f.f_back
            tried.append([name, f.f_code.co_filename if f is not None else "?"])
            raise ImportError(f"blocked for the test: {name}")
        return None
sys.meta_path.insert(0, Block())
from rtmd.cli import build_parser, main
build_parser()
import rtmd.daemon.service
code = main(["check-config", sys.argv[2]])
helps = []
for cmd in (["run", "--help"], ["ctl", "--help"], ["check-config", "--help"]):
    try:
        build_parser().parse_args(cmd)
    except SystemExit as e:
        helps.append(e.code)
loaded = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
print(json.dumps({"check_config": code, "helps": helps, "loaded": loaded,
                  "tried": tried}))
"""


def _probe() -> dict:
    r = subprocess.run([sys.executable, "-c", _PROBE, ",".join(OPTIONAL), str(EXAMPLE)], capture_output=True,
                       text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_the_daemon_commands_run_without_and_import_none_of_the_optional_packages() -> None:
    res = _probe()
    assert res["check_config"] == 0 and res["helps"] == [0, 0, 0]
    assert res["loaded"] == []
    # what was tried (and refused) is only structlog's optional probe for rich tracebacks
    importers = {Path(f).parts[-2] for _, f in res["tried"]}
    assert importers <= {"structlog"}, res["tried"]


def test_the_daemon_dependencies_have_no_gpl_or_plotting_package() -> None:
    deps = {canonicalize_name(Requirement(d).name) for d in PYPROJECT["project"]["dependencies"]}
    assert not deps & set(OPTIONAL)
    extras = PYPROJECT["project"]["optional-dependencies"]
    for pkg, extra in EXTRA_OF.items():
        assert pkg in {canonicalize_name(Requirement(r).name) for r in extras[extra]}, (pkg, extra)
    test_extra = [Requirement(r) for r in extras["test"]]
    assert any(r.name == "rtmd" and {"sim", "plots"} <= r.extras for r in test_extra)


def test_dev_py_installs_every_extra_the_readme_commands_need() -> None:
    text = (ROOT / "dev.py").read_text()
    assert '[test,sim,plots,lint]"' in text and "CONSTRAINTS" in text


def test_the_lint_tools_are_pinned_after_the_daemon_closure() -> None:
    """ruff, mypy and import-linter: pinned (dev.py installs with the constraints) within the lint extra's
    ranges, in their own section, so the daemon's section stays its closure alone."""
    daemon_section, _, lint_section = CONSTRAINTS.read_text().partition(LINT_HEADER)
    lint_pins = dict(line.split("==") for line in lint_section.splitlines())
    for text in PYPROJECT["project"]["optional-dependencies"]["lint"]:
        req = Requirement(text)
        name = canonicalize_name(req.name)
        assert name in lint_pins and name not in daemon_section, name
        assert req.specifier.contains(lint_pins[name]), (name, lint_pins[name], str(req.specifier))


def test_the_license_is_an_spdx_expression_and_setuptools_supports_it() -> None:
    assert PYPROJECT["project"]["license"] == "LicenseRef-Proprietary"  # PEP 639: a string, not a table
    build = [Requirement(r) for r in PYPROJECT["build-system"]["requires"]]
    setuptools = next(r for r in build if r.name == "setuptools")
    assert setuptools.specifier.contains("77.0") and not setuptools.specifier.contains("76.9")


def test_the_version_is_written_once() -> None:
    assert "version" not in PYPROJECT["project"] and PYPROJECT["project"]["dynamic"] == ["version"]
    assert PYPROJECT["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "rtmd.__version__"}
    assert re.fullmatch(r"\d+\.\d+\.\d+", rtmd.__version__)
    written = [p for p in [*ROOT.glob("rtmd/**/*.py"), ROOT / "pyproject.toml"]
               if re.search(r"""(__version__|^version)\s*=\s*["']\d""", p.read_text(), flags=re.M)]
    assert written == [ROOT / "rtmd" / "__init__.py"]


def test_the_constraints_pin_the_daemon_closure_within_the_declared_ranges() -> None:
    pins: dict[str, str] = {}
    daemon_section = CONSTRAINTS.read_text().split(LINT_HEADER)[0]  # the lint tools' pins follow it
    for line in daemon_section.splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        m = re.fullmatch(r"([A-Za-z0-9][A-Za-z0-9._-]*)==([0-9][0-9A-Za-z.+!-]*)", line)
        assert m, f"not a pin: {line!r}"
        pins[canonicalize_name(m.group(1))] = m.group(2)
    for text in PYPROJECT["project"]["dependencies"]:
        req = Requirement(text)
        name = canonicalize_name(req.name)
        assert name in pins, f"{name} is not pinned"
        assert req.specifier.contains(pins[name], prereleases=True), (name, pins[name], str(req.specifier))
    assert "pyserial" in pins  # pymodbus[serial]'s extra is followed
    assert not set(pins) & set(OPTIONAL)
    assert "setuptools" not in pins  # it would constrain the build of rtmd itself
    install = (ROOT / "deploy" / "install.sh").read_text()
    assert 'CONSTRAINTS="$SRC/deploy/constraints.txt"' in install and '-c "$CONSTRAINTS"' in install


def test_an_offline_command_without_its_extra_says_what_to_install(monkeypatch: pytest.MonkeyPatch,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    from rtmd.cli import EXIT_USER_ERROR, main

    monkeypatch.setitem(sys.modules, "rich", None)
    monkeypatch.setitem(sys.modules, "rich.progress", None)
    assert main(["plant", "--duration", "1", "--out", "unused/plant"]) == EXIT_USER_ERROR
    err = capsys.readouterr().err
    assert "rtmd plant needs rich" in err and "pip install 'rtmd[sim]'" in err


def test_the_constraints_file_is_the_closure_of_this_environment() -> None:
    """deploy/freeze_constraints.py --check: the pins are what the dev venv (installed with them) resolved;
    after a dependency change it fails until the file is regenerated."""
    r = subprocess.run([sys.executable, str(ROOT / "deploy" / "freeze_constraints.py"), "--check"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "up to date" in r.stdout, r.stdout + r.stderr


def test_the_readme_layout_table_names_every_package_and_the_layers_doc_is_the_contract() -> None:
    """README's "What is where" names every installed package and top-level module; docs/architecture.md
    draws the layers of the import-linter contract, each in its order."""
    readme = (ROOT / "README.md").read_text()
    table = readme[readme.index("## What is where"):readme.index("## Commands")]
    packages = [p for p in PYPROJECT["tool"]["setuptools"]["packages"] if p not in ("rtmd", "rtmd.data")]
    modules = [f"rtmd.{p.stem}" for p in (ROOT / "rtmd").glob("*.py") if p.stem not in ("__init__",)]
    missing = [name for name in [*packages, *modules] if f"`{name}`" not in table]
    assert missing == []
    contract = next(c for c in PYPROJECT["tool"]["importlinter"]["contracts"] if c["type"] == "layers")
    doc = (ROOT / "docs" / "architecture.md").read_text()
    diagram = doc[doc.index("## Layers"):].split("```")[1]
    drawn = [re.split(r"\s{2,}", line.strip())[0] for line in diagram.strip().splitlines()]
    assert [d.strip() for d in drawn] == [layer.strip() for layer in contract["layers"]]
