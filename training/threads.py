"""torch's thread count, set in one place for every package and command (1 is the fastest on shared
cores: the project's machines run several jobs side by side)."""

from __future__ import annotations

__all__ = ["set_torch_threads"]


def set_torch_threads(threads: int | None) -> None:
    """Set torch's intra-op thread count (torch is imported here, on first use, so that ``safe-nav
    --help`` stays fast); None leaves it as it is."""
    if threads is None:
        return
    import torch

    torch.set_num_threads(int(threads))
