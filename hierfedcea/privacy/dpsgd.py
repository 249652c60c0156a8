"""Tiered DP-SGD: per-example gradients from Opacus, clipped and noised per tier.

Opacus clips every example's whole gradient to one norm and adds one noise std to every
parameter (``clipping="per_layer"`` still shares one std).  Here each tier t is its own
group with its own clip norm C_t and noise multiplier z_t; one step of
:meth:`TieredDPSGD.privatize` is, for a Poisson batch b of expected size B::

    g_t = ( sum_{i in b} g_{t,i} * min(1, C_t / (||g_{t,i}|| + 1e-6)) + N(0, z_t^2 C_t^2 I) ) / B

which is Opacus's ``DPOptimizer`` step (same clip factor, same ``expected_batch_size``
normalisation) with a tier index on C and z.

Per-example gradients
---------------------
They are Opacus's: the layer functions of ``GradSampleModule.GRAD_SAMPLERS`` (exact
per-sample gradients of ``nn.Linear``, convolutions, embeddings, norms, ...), fed with the
activations a forward hook records and the backprops from one ``torch.autograd.grad`` call
on the layers' outputs.  This avoids ``GradSampleModule``'s full backward hooks, which cost
more than the whole rest of a step on the 36-parameter model (``benchmarks/dp_step.py``).
For the paper's :class:`~hierfedcea.model.PIDMLP` under MSE the backprops come in closed
form instead (:mod:`hierfedcea.privacy.pidmlp_grads`; same Opacus layer functions, tested equal).
A model with a trainable layer Opacus has no grad sampler for falls back to Opacus's
``GradSampleModule`` (functorch per-sample gradients), with the same results.  Models with
buffers (e.g. BatchNorm) are refused, as Opacus's ``ModuleValidator`` does.

All of a step is vectorised over the D trained coordinates: one concatenation to a
(batch, D) matrix, per-tier squared norms by one matrix product with a (D, tiers) indicator,
one clip-and-sum, one noise draw of D values.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from opacus.grad_sample import GradSampleModule
from opacus.layers import DPGRU, DPLSTM, DPRNN
from opacus.layers.dp_rnn import RNNLinear
from opacus.validators import ModuleValidator
from torch import nn

from hierfedcea.errors import ConfigError
from hierfedcea.model import PIDMLP
from hierfedcea.privacy.config import TierNoise
from hierfedcea.privacy.noise import RandomSource
from hierfedcea.privacy.pidmlp_grads import PIDMLPSampleGradients
from hierfedcea.tiers import TierMap

__all__ = [
    "CLIP_STABILIZER",
    "PerExampleLoss",
    "PerSampleGradients",
    "TieredDPSGD",
    "mse_per_example",
]

#: Added to a norm before dividing by it, as Opacus does.
CLIP_STABILIZER = 1e-6

PerExampleLoss = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def mse_per_example(output: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean squared error of each example over its outputs: shape (batch,)."""
    return (output - target).square().mean(dim=1)


#: Opacus's recurrent layers need its own hook bookkeeping: handled by GradSampleModule.
_RNN_TYPES = (DPRNN, DPLSTM, DPGRU, RNNLinear)


class PerSampleGradients:
    """Per-example gradients of ``params`` of ``model``, flattened to a (batch, D) matrix.

    Parameters
    ----------
    model : nn.Module
        The model; forward hooks are added to the modules owning ``params`` (they record
        only inside :meth:`__call__`).
    params : sequence of nn.Parameter
        Parameters whose per-example gradients are wanted, in column order.
    """

    def __init__(self, model: nn.Module, params: Sequence[nn.Parameter]) -> None:
        errors = ModuleValidator.validate(model, strict=False)
        if errors:
            raise ConfigError(f"model cannot be trained with DP-SGD: {errors}")
        self.model = model
        self.params = list(params)
        wanted = {id(p) for p in self.params}
        owners: list[nn.Module] = []
        for module in model.modules():
            if any(id(p) in wanted for p in module.parameters(recurse=False)):
                owners.append(module)
        samplers = GradSampleModule.GRAD_SAMPLERS
        self.lean = all(type(m) in samplers and not isinstance(m, _RNN_TYPES) for m in owners)
        self._records: list[tuple[nn.Module, tuple[torch.Tensor, ...], torch.Tensor]] = []
        self._recording = False
        self._gsm: GradSampleModule | None = None
        if self.lean:
            for module in owners:
                module.register_forward_hook(self._record)
        else:
            self._gsm = GradSampleModule(model, loss_reduction="sum", strict=False)

    def _record(self, module: nn.Module, inputs: tuple[torch.Tensor, ...], output: object) -> None:
        if self._recording:
            if not isinstance(output, torch.Tensor):
                raise ConfigError(
                    f"{type(module).__name__} returns {type(output).__name__}, not a tensor"
                )
            self._records.append((module, inputs, output))

    def __call__(
        self, x: torch.Tensor, y: torch.Tensor, loss_fn: PerExampleLoss
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Return ``(grads (batch, D), per-example losses (batch,))`` at the current parameters."""
        if self._gsm is not None:
            return self._via_gsm(x, y, loss_fn)
        self._records.clear()
        self._recording = True
        try:
            losses = loss_fn(self.model(x), y)
        finally:
            self._recording = False
        outputs = [out for _, _, out in self._records]
        backprops = torch.autograd.grad(losses.sum(), outputs, allow_unused=True)
        samplers = GradSampleModule.GRAD_SAMPLERS
        grads: dict[int, torch.Tensor] = {}
        for (module, inputs, out), bp in zip(self._records, backprops, strict=True):
            if bp is None:
                bp = torch.zeros_like(out)
            acts = [t.detach() for t in inputs]
            for p, gs in samplers[type(module)](module, acts, bp).items():
                grads[id(p)] = grads[id(p)] + gs if id(p) in grads else gs
        self._records.clear()
        n = x.shape[0]
        cols = [
            grads[id(p)].reshape(n, p.numel()) if id(p) in grads else x.new_zeros(n, p.numel())
            for p in self.params
        ]
        return torch.cat(cols, dim=1), losses.detach()

    def _via_gsm(
        self, x: torch.Tensor, y: torch.Tensor, loss_fn: PerExampleLoss
    ) -> tuple[torch.Tensor, torch.Tensor]:
        assert self._gsm is not None
        losses = loss_fn(self._gsm(x), y)
        torch.autograd.backward(losses.sum())
        n = x.shape[0]
        cols = []
        for p in self.params:
            gs = getattr(p, "grad_sample", None)
            cols.append(gs.reshape(n, p.numel()) if gs is not None else x.new_zeros(n, p.numel()))
        for p in self.model.parameters():
            setattr(p, "grad_sample", None)  # noqa: B010  (Opacus's attribute)
            p.grad = None
        return torch.cat(cols, dim=1), losses.detach()


class TieredDPSGD:
    """DP-SGD gradients with one clip norm and one noise multiplier per tier.

    Parameters
    ----------
    model : nn.Module
        The model.  Parameters of tiers not in ``noise`` are not touched (not trained).
    tier_map : TierMap
        Parameter name -> tier; must cover the model's parameters.
    noise : TierNoise
        The noised tiers, their C_t and z_t; the column order is this tier order, then the
        tier map's name order inside a tier.
    loss_fn : callable, optional
        Per-example loss ``(output, target) -> (batch,)``; default :func:`mse_per_example`.
    """

    def __init__(
        self,
        model: nn.Module,
        tier_map: TierMap,
        noise: TierNoise,
        *,
        loss_fn: PerExampleLoss = mse_per_example,
    ) -> None:
        named = dict(model.named_parameters())
        tier_map.check_covers(named)
        self.noise = noise
        self.loss_fn = loss_fn
        self.names: list[str] = []
        group_of: list[int] = []
        for g, tier in enumerate(noise.tiers):
            for name in tier_map.names(tier):
                self.names.append(name)
                group_of += [g] * named[name].numel()
        if not self.names:
            raise ConfigError(f"no parameters in the noised tiers {noise.tiers}")
        self.params = [named[n] for n in self.names]
        dtype = self.params[0].dtype
        self.coord_group = torch.tensor(group_of, dtype=torch.int64)
        self.indicator = nn.functional.one_hot(self.coord_group, len(noise.tiers)).to(dtype)
        self.clip = torch.tensor(noise.clip_norms, dtype=dtype)
        std = torch.tensor(noise.noise_multipliers, dtype=dtype) * self.clip
        self.coord_std = std[self.coord_group]
        self.noisy = bool((std > 0).any())
        self.per_sample = PerSampleGradients(model, self.params)
        # the paper's MLP under MSE: closed-form backprops, same Opacus per-sample functions
        self.fast = (
            PIDMLPSampleGradients(model, self.params)
            if type(model) is PIDMLP and loss_fn is mse_per_example
            else None
        )

    @property
    def dim(self) -> int:
        """D, the number of trained (noised) coordinates."""
        return int(self.coord_group.numel())

    def clip_factors(self, grads: torch.Tensor) -> torch.Tensor:
        """Per-example, per-tier factors min(1, C_t / (||g_{t,i}|| + 1e-6)): (batch, tiers)."""
        norms = (grads.square() @ self.indicator.to(grads.dtype)).sqrt()
        return (self.clip.to(grads.dtype) / (norms + CLIP_STABILIZER)).clamp(max=1.0)

    def privatize(
        self, grads: torch.Tensor, source: RandomSource, expected_batch_size: float
    ) -> torch.Tensor:
        """Clip each example per tier, sum, add each tier's noise, divide by B: shape (D,).

        Parameters
        ----------
        grads : torch.Tensor
            Per-example gradients (batch, D) in column order.
        source : RandomSource
            Noise source.
        expected_batch_size : float
            B = q n, the divisor (Opacus's ``expected_batch_size``; not the drawn size).
        """
        if grads.shape[0]:
            factors = self.clip_factors(grads).index_select(1, self.coord_group)
            total = (factors * grads).sum(dim=0)
        else:
            total = grads.new_zeros(self.dim)
        if self.noisy:
            total = total + source.normal(self.dim).to(total.dtype) * self.coord_std
        return total / expected_batch_size

    def gradient(
        self, x: torch.Tensor, y: torch.Tensor, source: RandomSource, expected_batch_size: float
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One private gradient on the batch ``(x, y)``: ``(gradient (D,), losses (batch,))``."""
        if self.fast is not None:
            grads, losses = self.fast(x, y)
        else:
            grads, losses = self.per_sample(x, y, self.loss_fn)
        return self.privatize(grads, source, expected_batch_size), losses
