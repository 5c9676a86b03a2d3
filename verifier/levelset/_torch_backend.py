"""The tube PDE with torch tensor operations (any torch device: CUDA, or the CPU for testing).

Same formulation as the numba kernels, from the same formula source (``verifier.schemes``,
``verifier.boundary``, ``verifier.hamiltonian``), applied to whole tensors: per axis, pad with the
extrapolate-away-from-zero ghost cells, take the 2W divided differences as shifted slices, reconstruct
(p-, p+), accumulate the Lax-Friedrichs rate; then min{0, .} and the Shu-Osher RK combination. Nothing here
is device specific; tensors stay on ``device`` for the whole solve and come back to the host once.

Per-node box: the half-widths delta_i(s) are tensors in place of the per-axis constants (alpha_i = |F_i| +
delta_i(s), - delta_i(s) |p_bar_i|). Control stack (K, *shape, n): per axis the dissipation
alpha_i (p+ - p-)/2 - hd_i |p_bar_i| (alpha_i = max_k |F_k,i| + delta_i, hd = +delta "max", -delta "min") and
p_bar_i are kept, then H = max_k (min_k) sum_i F_k,i p_bar_i is added, as in the numba kernels. Periodic
axes pad with the values from the other end.
"""

from __future__ import annotations

import numpy as np

from verifier.levelset.boundary import pad_axis
from verifier.levelset.hamiltonian import lf_axis_terms, lf_dissipation
from verifier.levelset.schemes import left_right

__all__ = ["TorchStepper"]


class TorchStepper:
    """Holds F, alpha and the scheme on a torch device and advances V by one RK step."""

    def __init__(self, field, alpha_extra, dbox, dball, ball, scheme, inv_dx, dtype, device, periodic=None,
                 control=None):
        import torch

        self.torch = torch
        self.device = torch.device(device)
        self.dtype = {"float32": torch.float32, "float64": torch.float64}[np.dtype(dtype).name]
        n = field.shape[-1]
        self.ndim = n
        self.control = control
        self.periodic = [False] * n if periodic is None else [bool(p) for p in periodic]
        self.dball = float(dball)
        self.ball = bool(ball)
        self.scheme = scheme
        self.inv_dx = [float(x) for x in inv_dx]
        per_node = np.ndim(dbox) > 1
        if control is not None:
            # fields (K, *shape, n) -> K lists of n tensors; alpha and signed half-widths per axis
            sign = 1.0 if control == "max" else -1.0
            stack = np.moveaxis(field, -1, 1)  # (K, n, *shape)
            self.fields = [[self._tensor(stack[k, i]) for i in range(n)] for k in range(stack.shape[0])]
            mag = np.abs(field).max(axis=0)
            alpha = mag + alpha_extra
            self.alpha = [self._tensor(alpha[..., i]) for i in range(n)]
            hd = sign * np.broadcast_to(dbox, field.shape[1:])
            self.dbox = [self._tensor(hd[..., i]) for i in range(n)]
            self.dball = sign * self.dball
            return
        f = torch.as_tensor(
            np.ascontiguousarray(np.moveaxis(field, -1, 0)), dtype=self.dtype, device=self.device
        )
        self.field = [f[i] for i in range(n)]
        if per_node:
            dn = [self._tensor(dbox[..., i]) for i in range(n)]
            self.alpha = [f[i].abs() + dn[i] for i in range(n)]
            self.dbox = dn
        else:
            self.alpha = [f[i].abs() + float(alpha_extra[i]) for i in range(n)]
            self.dbox = [float(x) for x in dbox]

    def _tensor(self, a):
        return self.torch.as_tensor(np.ascontiguousarray(a), dtype=self.dtype, device=self.device)

    def to_device(self, values):
        return self.torch.as_tensor(np.ascontiguousarray(values), dtype=self.dtype, device=self.device)

    def _axis_derivatives(self, u, d):
        """(p-, p+) along axis d of the whole grid."""
        w = self.scheme.WIDTH
        n = u.shape[d]
        padded = pad_axis(u, w, d, self.periodic[d])
        # D_k for k = i-W+1 .. i+W: differences of consecutive padded values, as shifted slices.
        diff = (padded.narrow(d, 1, n + 2 * w - 1) - padded.narrow(d, 0, n + 2 * w - 1)) * self.inv_dx[d]
        diffs = [diff.narrow(d, k, n) for k in range(2 * w)]
        return left_right(self.scheme, diffs)

    def rate(self, u):
        """min{0, H(s, p_bar) + sum_i alpha_i (p+_i - p-_i)/2} on the whole grid (see hamiltonian.py)."""
        if self.control is not None:
            return self._control_rate(u)
        acc = None
        pn2 = None
        for d in range(self.ndim):
            pm, pp = self._axis_derivatives(u, d)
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

    def _control_rate(self, u):
        """The control-stack rate: min{0, max_k (min_k) p_bar . F_k + sum_i [dissipation_i - hd_i |p_bar_i|]
        - dball |p_bar|}."""
        acc = None
        pn2 = None
        pbars = []
        for d in range(self.ndim):
            pm, pp = self._axis_derivatives(u, d)
            diss, pbar = lf_dissipation(self.alpha[d], pm, pp)
            term = diss - self.dbox[d] * pbar.abs()
            acc = term if acc is None else acc + term
            sq = pbar * pbar
            pn2 = sq if pn2 is None else pn2 + sq
            pbars.append(pbar)
        dots = []
        for fk in self.fields:
            dot = fk[0] * pbars[0]
            for d in range(1, self.ndim):
                dot = dot + fk[d] * pbars[d]
            dots.append(dot)
        stacked = self.torch.stack(dots)
        best = stacked.amax(dim=0) if self.control == "max" else stacked.amin(dim=0)
        acc = acc + best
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
