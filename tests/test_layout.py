"""The package layout: the libraries never import the application, the shared core imports nothing of
ours, every package exports its public API with ``__all__`` and those names resolve."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LIBRARIES = ("safe_nav_core", "safe_nav_envs", "training", "verifier")


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


@pytest.mark.parametrize("package", LIBRARIES)
def test_libraries_never_import_the_application(package: str) -> None:
    for path in sorted((ROOT / package).rglob("*.py")):
        bad = {n for n in _imports(path) if n == "safe_nav" or n.startswith("safe_nav.")}
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_the_core_imports_only_numpy_and_the_standard_library() -> None:
    import sys

    for path in sorted((ROOT / "safe_nav_core").rglob("*.py")):
        for name in _imports(path):
            top = name.split(".")[0]
            allowed = top in sys.stdlib_module_names or top in ("numpy", "safe_nav_core", "__future__")
            assert allowed, (path, name)


def test_the_envs_know_nothing_of_training_or_the_verifier() -> None:
    for path in sorted((ROOT / "safe_nav_envs").rglob("*.py")):
        assert not {n.split(".")[0] for n in _imports(path)} & {"training", "verifier"}, path


@pytest.mark.parametrize("package", [*LIBRARIES, "safe_nav"])
def test_every_package_exports_its_api(package: str) -> None:
    module = importlib.import_module(package)
    assert module.__all__, package
    for name in module.__all__:
        assert getattr(module, name) is not None, f"{package}.{name}"


def test_the_solver_core_imports_nothing_else_of_the_verifier() -> None:
    for path in sorted((ROOT / "verifier" / "levelset").rglob("*.py")):
        ours = {n for n in _imports(path) if n == "verifier" or n.startswith("verifier.")}
        bad = {n for n in ours if not n.startswith("verifier.levelset")}
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"
