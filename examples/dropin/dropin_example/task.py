"""The example's own task: sites predict two outputs from four sensor readings.

Every site shares the same input physics (``body``), sites of the same *group* share an
output mapping (``head``), and each site has its own offset (``site_bias``) that must never
leave it. The tier map says exactly that.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from hierfedcea.tiers import TierMap

TIER_MAP = TierMap.from_groups(
    {
        "global": ["body.weight", "body.bias"],
        "cluster": ["head.weight", "head.bias"],
        "local": ["site_bias"],
    }
)
GROUPS = ("north", "south")


class SiteNet(nn.Module):
    """4 -> 8 (tanh) -> 2, plus a per-site output offset."""

    def __init__(self, seed: int = 0) -> None:
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        self.body = nn.Linear(4, 8)
        self.head = nn.Linear(8, 2)
        self.site_bias = nn.Parameter(torch.zeros(2))
        with torch.no_grad():
            for p in (self.body.weight, self.body.bias, self.head.weight, self.head.bias):
                p.copy_(torch.randn(p.shape, generator=g) * 0.3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Predict the two outputs."""
        return self.head(torch.tanh(self.body(x))) + self.site_bias


def site_data(site: int, n: int = 256) -> tuple[torch.Tensor, torch.Tensor, str]:
    """A site's private data and its group (deterministic per site)."""
    group = GROUPS[site % len(GROUPS)]
    rng = np.random.default_rng(site)
    truth = np.random.default_rng(1234)  # physics shared by all sites
    w_body = truth.normal(size=(4, 8))
    w_head = np.random.default_rng(GROUPS.index(group) + 10).normal(size=(8, 2))
    x = rng.normal(size=(n, 4))
    y = (
        np.tanh(x @ w_body) @ w_head
        + rng.normal(scale=0.1, size=2)
        + 0.05 * rng.normal(size=(n, 2))
    )
    return torch.tensor(x, dtype=torch.float32), torch.tensor(y, dtype=torch.float32), group


def train_steps(model: nn.Module, x: torch.Tensor, y: torch.Tensor, steps: int, lr: float) -> float:
    """Plain full-batch gradient steps; returns the final loss."""
    opt = torch.optim.SGD(model.parameters(), lr=lr)
    loss = torch.zeros(())
    for _ in range(steps):
        opt.zero_grad()
        loss = ((model(x) - y) ** 2).mean()
        loss.backward()
        opt.step()
    return float(loss.detach())
