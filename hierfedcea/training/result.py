"""The outcome of one facility's local round."""

from __future__ import annotations

from dataclasses import dataclass, field

from hierfedcea.privacy.accounting import PrivacySpend
from hierfedcea.privacy.ledger import PrivacyLedger

__all__ = ["LocalTrainResult"]


@dataclass(frozen=True)
class LocalTrainResult:
    """Outcome of one local round.

    Parameters
    ----------
    steps : int
        SGD steps taken.
    examples_seen : int
        Sum of the drawn batch sizes.
    mean_loss : float
        Mean per-example training loss over the drawn batches, before each step (NaN if no
        example was drawn).  Computed from the data without noise: not private.
    batch_sizes : tuple of int
        Drawn size of each batch.
    sampling_rate : float
        q = min(1, B / n) (Poisson) or B / n (uniform).
    ledger : PrivacyLedger or None
        The facility's updated ledger (store it; pass it to the next round).
    spend : PrivacySpend or None
        Epsilons over the ledger (joint first) if accounting was requested.
    update_norms : dict of str to float
        ``"facility"`` mode: each tier's update norm before clipping (not private).
    """

    steps: int
    examples_seen: int
    mean_loss: float
    batch_sizes: tuple[int, ...]
    sampling_rate: float
    ledger: PrivacyLedger | None = None
    spend: PrivacySpend | None = None
    update_norms: dict[str, float] = field(default_factory=dict)
