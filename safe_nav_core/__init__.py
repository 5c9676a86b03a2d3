"""What the SafeNav library packages share, so that none of them reaches into another's internals.

- ``io``: atomic file writes that honour the user's umask (``atomic_write``, ``atomic_write_text``,
  ``atomic_write_json``, ``atomic_path``, ``new_dir``);
- ``interfaces``: the ``StatePolicy`` and ``DynamicsModel`` protocols through which the verifier sees a
  controller and a learnt model (anything of that shape works, trained by ``training`` or elsewhere).

It imports nothing beyond numpy and the standard library.
"""

from safe_nav_core.interfaces import DynamicsModel, StatePolicy
from safe_nav_core.io import atomic_path, atomic_write, atomic_write_json, atomic_write_text, new_dir

__all__ = [
    "DynamicsModel",
    "StatePolicy",
    "atomic_path",
    "atomic_write",
    "atomic_write_json",
    "atomic_write_text",
    "new_dir",
]
