"""Size limits of the files a policy or model loader reads, derived from what they must hold.

An SB3 zip's ``policy.pth`` holds the state dict of the policy network that its plain ``policy_kwargs``
describe; the safe loader rebuilds that network first, so the bytes the file may hold are known before
it is opened: the tensors' bytes plus a small allowance per tensor for torch's pickle and zip records.
The member is refused on its zip header when it would inflate past that (``safe_nav_core.limits``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from safe_nav_core.limits import read_member

TORCH_FILE_OVERHEAD = 64 * 2**10  # torch.save's zip records, version and byte-order entries
PER_TENSOR_OVERHEAD = 2 * 2**10  # its pickle entry, name and storage record (a few hundred bytes)


def state_dict_limit(state: Mapping[str, Any]) -> int:
    """The most bytes a ``torch.save`` of a state dict shaped like ``state`` can take."""
    data = sum(int(t.numel()) * int(t.element_size()) for t in state.values())
    return data + TORCH_FILE_OVERHEAD + PER_TENSOR_OVERHEAD * len(state)


__all__ = ["read_member", "state_dict_limit"]
