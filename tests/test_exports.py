"""Every exported name is the documented object, even after every submodule has been imported.

Importing ``pkg.sub`` binds the module as the attribute ``sub`` of ``pkg``; a public name equal to a
submodule's name would then be shadowed by the module (``from verifier import verify`` once gave a module).
So: no public name is a submodule's name, and each public name resolves to the function, class or
constant its defining module holds, whichever submodules were imported first."""

from __future__ import annotations

import importlib
import pkgutil
import types

import pytest

PACKAGES = ("verifier", "training", "safe_nav", "safe_nav_envs", "safe_nav_core")


def _submodules(package: str) -> list[str]:
    pkg = importlib.import_module(package)
    return [m.name for m in pkgutil.walk_packages(pkg.__path__, prefix=f"{package}.")
            if not m.name.endswith("__main__")]  # safe_nav.__main__ runs the CLI


@pytest.fixture(scope="module", autouse=True)
def _everything_imported() -> None:
    for package in PACKAGES:
        for name in _submodules(package):
            importlib.import_module(name)


def _documented(package: str, name: str) -> object:
    """What the package documents ``name`` to be: the lazy export table's module attribute, else the
    object itself as its defining module holds it."""
    pkg = importlib.import_module(package)
    table = getattr(pkg, "_EXPORTS", None)
    if table is not None and name in table:
        aliases = getattr(pkg, "_ALIASES", {}) or {}
        return getattr(importlib.import_module(table[name]), aliases.get(name, name))
    obj = pkg.__dict__[name]
    owner = getattr(obj, "__module__", None)
    if isinstance(obj, (type, types.FunctionType)) and owner:
        return getattr(importlib.import_module(owner), obj.__qualname__)
    return obj


@pytest.mark.parametrize("package", PACKAGES)
def test_no_public_name_is_a_submodule_name(package: str) -> None:
    pkg = importlib.import_module(package)
    depth = package.count(".") + 1
    children = {name.rsplit(".", 1)[1] for name in _submodules(package) if name.count(".") == depth}
    assert children, package
    assert not set(pkg.__all__) & children, f"{package} exports submodule names {set(pkg.__all__) & children}"


@pytest.mark.parametrize("package", PACKAGES)
def test_every_exported_name_is_the_documented_object(package: str) -> None:
    pkg = importlib.import_module(package)
    assert pkg.__all__ and len(set(pkg.__all__)) == len(pkg.__all__), package
    for name in pkg.__all__:
        got = getattr(pkg, name)
        assert not isinstance(got, types.ModuleType), f"{package}.{name} is a module"
        assert got is _documented(package, name), f"{package}.{name}"
        namespace: dict = {}
        exec(f"from {package} import {name}", namespace)  # the import statement users write
        assert namespace[name] is got, f"from {package} import {name}"
        if isinstance(got, (type, types.FunctionType)):
            assert got.__name__ == name or name in (getattr(pkg, "_ALIASES", {}) or {}), f"{package}.{name}"
            assert got.__doc__ or name in (pkg.__doc__ or ""), f"{package}.{name} is documented nowhere"


def test_one_name_per_concept_disturbance_sets_and_obstacle_shapes() -> None:
    """The verifier's disturbance sets (error vectors about 0, a support function) and the envs' shapes
    (regions of the state space, a signed distance) are distinct classes with distinct names; the sets'
    old names ``verifier.Box`` / ``verifier.Ball`` still work, with a DeprecationWarning naming the new."""
    import numpy as np

    import safe_nav_envs
    import verifier
    from verifier.levelset import disturbance

    assert {"DisturbanceBox", "DisturbanceBall"} <= set(verifier.__all__)
    assert not {"Box", "Ball"} & set(verifier.__all__)
    assert {"Box", "Ball"} <= set(safe_nav_envs.__all__)
    assert verifier.DisturbanceBox is not safe_nav_envs.Box
    for module, where in ((verifier, "verifier"), (disturbance, "verifier.levelset.disturbance")):
        for old, new in (("Box", verifier.DisturbanceBox), ("Ball", verifier.DisturbanceBall)):
            match = rf"{where}\.{old} is deprecated: use .*{new.__name__}"
            with pytest.warns(DeprecationWarning, match=match):
                assert getattr(module, old) is new
    with pytest.warns(DeprecationWarning):
        from verifier import Box
    assert Box(0.1).support(np.array([[1.0, -2.0]]))[0] == pytest.approx(-0.3)
    with pytest.raises(AttributeError):
        verifier.Cuboid  # noqa: B018
