"""The hidden layers of SAC's actor and critics for a task (``PolicyConfig.net_arch`` None: by the env).

Shared by the two SAC trainers (``training.agent`` with SB3's loop, ``training.sac`` with the batched
torch loop), so that neither imports the other for it.
"""

from __future__ import annotations

from typing import Any

DEFAULT_NET_ARCH = (64, 64)
# SafeDubinsNav-v0's critics must tell the worth of a turn apart over a 3-D pose: with the heading's shaping
# and 64 x 64 networks SAC reached its goal for one seed of two, with 256 x 256 for both (docs/training.md,
# "The Dubins controller")
HEADING_NET_ARCH = (256, 256)


def net_arch_for(config: Any, geometry: Any) -> tuple[int, ...]:
    """The hidden layers of the actor and the critics: ``config.net_arch``, or when None
    ``HEADING_NET_ARCH`` for a robot with a heading (``training.shaping.heading_dim``), else
    ``DEFAULT_NET_ARCH``."""
    if config.net_arch is not None:
        return tuple(int(n) for n in config.net_arch)
    from training.shaping import heading_dim

    return HEADING_NET_ARCH if heading_dim(geometry) is not None else DEFAULT_NET_ARCH
