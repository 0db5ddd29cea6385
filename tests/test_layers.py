"""The layers of docs/architecture.md, as import-linter contracts (pyproject.toml).

``lint-imports`` runs on this checkout (conftest puts it first on PYTHONPATH),
and on a copy with a forbidden import added, which it must refuse.
"""

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# The console script's own entry: importlinter has no ``__main__``.
LINT = [sys.executable, "-c",
        "import sys; from importlinter.cli import lint_imports_command; sys.exit(lint_imports_command())"]


def lint_imports(root: Path) -> subprocess.CompletedProcess:
    """``lint-imports`` on the packages and pyproject.toml under ``root``."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(root)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep)
                       if p and Path(p).resolve() != ROOT]))
    return subprocess.run([*LINT, "--no-cache", "--no-logo", "pyproject.toml"], cwd=root,
                          env=env, capture_output=True, text=True, timeout=120)


def contracts() -> dict[str, dict]:
    conf = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    return {c["name"]: c for c in conf["contracts"]}


def test_the_contracts_are_kept():
    p = lint_imports(ROOT)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "broken" in p.stdout and ", 0 broken" in p.stdout, p.stdout


def test_every_operators_package_is_in_a_contract():
    # A new concern left out of the lists would escape the simulator contract.
    packages = {f"operators.{d.name}" for d in (ROOT / "operators").iterdir()
                if (d / "__init__.py").exists()}
    c = contracts()
    concerns = set(c["the boat-side concerns never import the simulator"]["source_modules"])
    assert concerns == packages - {"operators.sim", "operators.domain"}
    domain = c["the domain (area, boat) imports no operators sub-package but geodesy"]
    assert set(domain["forbidden_modules"]) == concerns | {"operators.sim"}


@pytest.fixture
def copy(tmp_path):
    """This checkout's packages and pyproject.toml under tmp_path, to add imports to."""
    for pkg in ("oboat", "operators"):
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path)
    return tmp_path


def add_import(root: Path, module: str, imported: str) -> None:
    path = root.joinpath(*module.split(".")).with_suffix(".py")
    path.parent.mkdir(exist_ok=True)
    (path.parent / "__init__.py").touch()
    path.write_text((path.read_text() if path.exists() else "") + f"\nimport {imported}\n")


@pytest.mark.parametrize("module, imported", [
    ("oboat.keys", "operators.recorder.store"),
    ("operators.recorder.store", "operators.sim.world"),
    ("operators.habitat.model", "operators.sim.fish"),
    ("operators.domain.area", "operators.planner.coverage"),
])
def test_a_forbidden_import_breaks_a_contract(copy, module, imported):
    add_import(copy, module, imported)
    p = lint_imports(copy)
    assert p.returncode == 1, p.stdout + p.stderr
    assert f"{module} -> {imported}" in p.stdout, p.stdout
    assert ", 1 broken" in p.stdout, p.stdout
