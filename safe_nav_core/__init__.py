"""What the SafeNav library packages share, so that none of them reaches into another's internals.

- ``io``: atomic file writes that honour the user's umask (``atomic_write``, ``atomic_write_text``,
  ``atomic_write_json``, ``atomic_path``, ``new_dir``);
- ``interfaces``: the ``StatePolicy``, ``DynamicsModel`` and ``ErrorBound`` protocols through which the
  verifier sees a controller, a learnt model and its error bound (anything of that shape works, trained
  by ``training`` or elsewhere);
- ``system``: the memory a computation may use (one cap rule) and the versions a report records;
- ``progress``: progress bars and phase lines.

It imports nothing beyond numpy and the standard library.
"""

from safe_nav_core.interfaces import ConstantBound, DynamicsModel, ErrorBound, StatePolicy
from safe_nav_core.io import atomic_path, atomic_write, atomic_write_json, atomic_write_text, new_dir

__all__ = [
    "ConstantBound",
    "DynamicsModel",
    "ErrorBound",
    "StatePolicy",
    "atomic_path",
    "atomic_write",
    "atomic_write_json",
    "atomic_write_text",
    "new_dir",
]
