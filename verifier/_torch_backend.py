"""The tube PDE with torch tensor operations (any torch device: CUDA, or the CPU for testing).

Same formulation as the numba kernels, from the same formula source (``verifier.schemes``,
``verifier.boundary``, ``verifier.hamiltonian``), applied to whole tensors: per axis, pad with the
extrapolate-away-from-zero ghost cells, take the 2W divided differences as shifted slices, reconstruct
(p-, p+), accumulate the Lax-Friedrichs rate; then min{0, .} and the Shu-Osher RK combination. Nothing here
is device specific; tensors stay on ``device`` for the whole solve and come back to the host once.
"""

from __future__ import annotations

import numpy as np

from verifier.boundary import pad_axis
from verifier.hamiltonian import lf_axis_terms
from verifier.schemes import left_right

__all__ = ["TorchStepper"]


class TorchStepper:
    """Holds F, alpha and the scheme on a torch device and advances V by one RK step."""

    def __init__(self, field, alpha_extra, dbox, dball, ball, scheme, inv_dx, dtype, device):
        import torch

        self.torch = torch
        self.device = torch.device(device)
        self.dtype = {"float32": torch.float32, "float64": torch.float64}[np.dtype(dtype).name]
        n = field.shape[-1]
        f = torch.as_tensor(
            np.ascontiguousarray(np.moveaxis(field, -1, 0)), dtype=self.dtype, device=self.device
        )
        self.field = [f[i] for i in range(n)]
        self.alpha = [f[i].abs() + float(alpha_extra[i]) for i in range(n)]
        self.dbox = [float(x) for x in dbox]
        self.dball = float(dball)
        self.ball = bool(ball)
        self.scheme = scheme
        self.inv_dx = [float(x) for x in inv_dx]
        self.ndim = n

    def to_device(self, values):
        return self.torch.as_tensor(np.ascontiguousarray(values), dtype=self.dtype, device=self.device)

    def rate(self, u):
        """min{0, H(s, p_bar) + sum_i alpha_i (p+_i - p-_i)/2} on the whole grid (see hamiltonian.py)."""
        w = self.scheme.WIDTH
        acc = None
        pn2 = None
        for d in range(self.ndim):
            n = u.shape[d]
            padded = pad_axis(u, w, d)
            # D_k for k = i-W+1 .. i+W: differences of consecutive padded values, as shifted slices.
            diff = (padded.narrow(d, 1, n + 2 * w - 1) - padded.narrow(d, 0, n + 2 * w - 1)) * self.inv_dx[d]
            diffs = [diff.narrow(d, k, n) for k in range(2 * w)]
            pm, pp = left_right(self.scheme, diffs)
            lin, pbar = lf_axis_terms(self.field[d], self.alpha[d], pm, pp)
            if self.ball:
                sq = pbar * pbar
                pn2 = sq if pn2 is None else pn2 + sq
            else:
                lin = lin - self.dbox[d] * pbar.abs()
            acc = lin if acc is None else acc + lin
        if self.ball:
            acc = acc - self.dball * self.torch.sqrt(pn2)
        return self.torch.clamp(acc, max=0.0)

    def step(self, v, dt, stages):
        """One RK step V^n -> V^{n+1}: U_k = a_k V^n + b_k (U_{k-1} + dt L(U_{k-1}))."""
        u = v
        for a, b in stages:
            r = self.rate(u)
            new = u + dt * r
            if b != 1.0:
                new = b * new
            if a != 0.0:
                new = new + a * v
            u = new
        return u

    def first_nonfinite(self, v):
        """None if all finite, else (count, flat index of the first non-finite value)."""
        bad = ~self.torch.isfinite(v)
        count = int(bad.sum().item())
        if count == 0:
            return None
        first = int(self.torch.nonzero(bad.reshape(-1))[0].item())
        return count, first

    def to_host(self, v):
        return v.detach().to("cpu").numpy()
