"""The package layout: the libraries never import the application, the shared core imports nothing of
ours, every package exports its public API with ``__all__`` and those names resolve, the solver core
(``verifier.levelset``) imports nothing else of the verifier, no import cycles (a function's imports
count), training and the verifier never import each other, no module imports another module's private
name, no public name is also a submodule's, and the CLI's command modules never import each other."""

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


# ------------------------------------------------------------------------------ the import graph
PACKAGES = (*LIBRARIES, "safe_nav")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for package in PACKAGES for p in sorted((ROOT / package).rglob("*.py"))}


def _type_checking_only(tree: ast.Module) -> set[int]:
    """The ids of the import nodes under ``if TYPE_CHECKING:`` (for type checkers, never executed)."""
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            skip |= {id(n) for stmt in node.body for n in ast.walk(stmt)}
    return skip


def _our_imports(path: Path) -> list[tuple[str, list[str]]]:
    """``(module, names)`` of every executed import of one of our modules in ``path`` (at any depth: a
    function's import counts), ``module`` resolved to the submodule when a name is one."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skip = _type_checking_only(tree)
    out: list[tuple[str, list[str]]] = []
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            out += [(alias.name, []) for alias in node.names if alias.name in MODULES]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0 and node.module in MODULES:
            names = [alias.name for alias in node.names]
            subs = [n for n in names if f"{node.module}.{n}" in MODULES]
            out += [(f"{node.module}.{n}", []) for n in subs]
            rest = [n for n in names if n not in subs]
            if rest:
                out.append((node.module, rest))
    return out


def _graph() -> dict[str, set[str]]:
    return {name: {m for m, _ in _our_imports(path) if m != name} for name, path in MODULES.items()}


def test_no_import_cycles() -> None:
    graph = _graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_training_and_the_verifier_never_import_each_other() -> None:
    for name, path in MODULES.items():
        top = name.split(".")[0]
        other = {"training": "verifier", "verifier": "training"}.get(top)
        if other is None:
            continue
        bad = sorted(m for m, _ in _our_imports(path) if m.split(".")[0] == other)
        assert not bad, f"{name} imports {bad}"


def test_no_module_imports_another_modules_private_name() -> None:
    for name, path in MODULES.items():
        for module, names in _our_imports(path):
            private = [n for n in names if n.startswith("_") and not n.startswith("__")]
            assert not private, f"{name} imports {private} from {module}"
            parent = module.rsplit(".", 1)[0]
            inside = name == parent or name.startswith(parent + ".")  # a package's own modules may
            assert not module.split(".")[-1].startswith("_") or inside, f"{name} imports the private {module}"


@pytest.mark.parametrize("package", [n for n, p in MODULES.items() if p.name == "__init__.py"])
def test_no_public_name_is_also_a_submodule(package: str) -> None:
    module = importlib.import_module(package)
    submodules = {m.rsplit(".", 1)[1] for m in MODULES if m.rsplit(".", 1)[0] == package and m != package}
    clash = sorted(set(getattr(module, "__all__", ())) & submodules)
    assert not clash, f"{package} exports {clash}, which are also its submodules' names"


def test_command_modules_never_import_each_other() -> None:
    commands = {n for n in MODULES if n.startswith("safe_nav.commands.")}
    for name in sorted(commands):
        bad = sorted(m for m, _ in _our_imports(MODULES[name]) if m in commands and m != name)
        assert not bad, f"{name} imports {bad}: shared code belongs in safe_nav.runs or safe_nav.options"


def test_test_modules_never_import_each_other() -> None:
    for path in sorted((ROOT / "tests").glob("test_*.py")):
        bad = sorted(n for n in _imports(path) if n.startswith("tests.test_"))
        assert not bad, f"{path.name} imports {bad}: shared helpers belong in tests/helpers.py"


@pytest.mark.parametrize("package", [*LIBRARIES, "safe_nav"])
def test_no_library_function_is_over_100_lines_without_saying_why(package: str) -> None:
    for path in sorted((ROOT / package).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                why = "over 100 lines" in (ast.get_docstring(node) or "")
                assert length <= 100 or why, f"{path.relative_to(ROOT)}: {node.name} has {length} lines"


def test_the_user_system_layer_imports_nothing_of_the_nav_envs_or_training() -> None:
    """``verifier.system`` (issue 27) works on any plant: no nav env, no training code, no nav verifier."""
    nav = {"verifier.verification", "verifier.verdict", "verifier.report", "verifier.problem"}
    for path in sorted((ROOT / "verifier" / "system").rglob("*.py")):
        names = _imports(path)
        bad = {n for n in names if n.split(".")[0] in ("safe_nav_envs", "training") or n in nav}
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"
