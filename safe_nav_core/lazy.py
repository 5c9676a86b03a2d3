"""Lazy package exports (PEP 562): a package's public names, imported from their modules on first use.

``safe_nav``, ``training`` and ``verifier`` export their APIs this way, so that importing one submodule or
running ``safe-nav --help`` loads neither torch nor numba.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any


def lazy_exports(package: str, exports: Mapping[str, str], namespace: dict[str, Any],
                 aliases: Mapping[str, str] | None = None
                 ) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The ``__getattr__`` and ``__dir__`` of ``package``: ``exports`` maps a public name to the module that
    defines it (``aliases``: the name there, when it differs); a name is imported once and then kept in
    ``namespace`` (the package's ``globals()``)."""
    aliases = dict(aliases or {})

    def __getattr__(name: str) -> Any:
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), aliases.get(name, name))
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(namespace.get("__all__", ())))

    return __getattr__, __dir__
