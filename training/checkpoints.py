"""Controller checkpoints: the file name of the policy after N learnt-model episodes, and the atomic save
that both SAC trainers (``training.agent``'s SB3 loop and ``training.sac``) write them with."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from safe_nav_core.io import atomic_write


def checkpoint_name(episodes: int) -> str:
    """``policy_ep{episodes}.zip``: the controller after ``episodes`` episodes in the learnt model."""
    return f"policy_ep{episodes}.zip"


def save_sb3_atomic(model: Any, path: str | os.PathLike[str]) -> Path:
    """``model.save`` to a temporary ``.zip`` next to ``path``, then rename onto ``path``."""
    return atomic_write(path, lambda tmp: model.save(tmp), suffix=".zip")
