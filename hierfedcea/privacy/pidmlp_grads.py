"""Per-example gradients of the paper's 7-3-3 MLP with closed-form backprops (fast path).

The generic :class:`~hierfedcea.privacy.dpsgd.PerSampleGradients` records each layer's
activations with forward hooks and gets its backprops from ``torch.autograd.grad``; on a
36-parameter model autograd's bookkeeping is most of a DP step. For
:class:`hierfedcea.model.PIDMLP` under the per-example MSE loss the backprops have a closed
form::

    z = W_phys x[:, :5] + b_phys + W_err x[:, 5:],   h = sigmoid(z)
    o = [W_pi h + b_pi, W_d h + b_d],   l_i = mean_j (o_ij - y_ij)^2
    dl/do = 2 (o - y) / 3,   dl/dh = dl/do_pi W_pi + dl/do_d W_d,   dl/dz = dl/dh * h (1 - h)

and the per-example gradients are then computed from (activation, backprop) pairs by the
same Opacus layer function as in the generic path (``compute_linear_grad_sample``). A test
checks the two paths agree.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from opacus.grad_sample.linear import compute_linear_grad_sample
from torch import nn
from torch.nn import functional as F  # noqa: N812

from hierfedcea.model import PIDMLP

__all__ = ["PIDMLPSampleGradients"]


class PIDMLPSampleGradients:
    """Per-example gradients of ``params`` of a :class:`PIDMLP` under per-example MSE.

    Parameters
    ----------
    model : PIDMLP
        The model (its parameters are read at each call).
    params : sequence of nn.Parameter
        Parameters whose per-example gradients are wanted, in column order.
    """

    def __init__(self, model: PIDMLP, params: Sequence[nn.Parameter]) -> None:
        self.model = model
        self.params = list(params)

    @torch.no_grad()
    def __call__(self, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Return ``(grads (batch, D), per-example losses (batch,))``."""
        m = self.model
        x_env, x_err = x[:, :5], x[:, 5:]
        h = torch.sigmoid(
            F.linear(x_env, m.phys.weight, m.phys.bias) + F.linear(x_err, m.err.weight)
        )
        out = torch.cat(
            [
                F.linear(h, m.out_pi.weight, m.out_pi.bias),
                F.linear(h, m.out_d.weight, m.out_d.bias),
            ],
            dim=1,
        )
        diff = out - y
        losses = diff.square().mean(dim=1)
        d_out = diff * (2.0 / out.shape[1])
        d_pi, d_d = d_out[:, :2], d_out[:, 2:]
        d_z = (d_pi @ m.out_pi.weight + d_d @ m.out_d.weight) * h * (1.0 - h)
        grads: dict[int, torch.Tensor] = {}
        for layer, act, backprop in (
            (m.phys, x_env, d_z),
            (m.err, x_err, d_z),
            (m.out_pi, h, d_pi),
            (m.out_d, h, d_d),
        ):
            for p, gs in compute_linear_grad_sample(layer, [act], backprop).items():
                grads[id(p)] = gs
        n = x.shape[0]
        cols = [
            grads[id(p)].reshape(n, p.numel()) if id(p) in grads else x.new_zeros(n, p.numel())
            for p in self.params
        ]
        return torch.cat(cols, dim=1), losses
