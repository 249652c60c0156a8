"""The closed-form backprop fast path equals the generic autograd path (and Opacus)."""

from __future__ import annotations

import torch
from opacus.grad_sample import GradSampleModule

from hierfedcea.model import PAPER_TIER_MAP, PIDMLP
from hierfedcea.privacy.dpsgd import PerSampleGradients, mse_per_example
from hierfedcea.privacy.pidmlp_grads import PIDMLPSampleGradients


def test_fast_path_equals_autograd_and_gradsamplemodule():
    model = PIDMLP(torch.Generator().manual_seed(5))
    with torch.no_grad():
        model.out_d.bias.fill_(0.3)
    params = [dict(model.named_parameters())[n] for n in PAPER_TIER_MAP]
    g = torch.Generator().manual_seed(1)
    x, y = torch.randn(37, 7, generator=g), torch.randn(37, 3, generator=g)
    fast, fast_losses = PIDMLPSampleGradients(model, params)(x, y)
    slow, slow_losses = PerSampleGradients(model, params)(x, y, mse_per_example)
    torch.testing.assert_close(fast, slow, rtol=1e-5, atol=1e-7)
    torch.testing.assert_close(fast_losses, slow_losses)
    gsm = GradSampleModule(PIDMLP(torch.Generator().manual_seed(5)), loss_reduction="sum")
    with torch.no_grad():
        gsm._module.out_d.bias.fill_(0.3)
    mse_per_example(gsm(x), y).sum().backward()
    named = dict(gsm._module.named_parameters())
    opacus = torch.cat([named[n].grad_sample.reshape(37, -1) for n in PAPER_TIER_MAP], dim=1)
    torch.testing.assert_close(fast, opacus, rtol=1e-5, atol=1e-7)
