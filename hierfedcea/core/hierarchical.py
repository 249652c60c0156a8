"""The server side of one HierFedCEA round (paper Algorithm 1, lines 15-26), as a pure function.

:func:`arrays_for` gives what to send a facility; :func:`aggregate_round` turns the state and
the round's replies into the next state and a :class:`~hierfedcea.core.report.RoundReport`:

1. every reply is validated (:func:`~hierfedcea.core.validation.validate_reply`); a bad reply
   is rejected and recorded, never raised; several replies with one facility id are all
   rejected (``duplicate``), since none can be told to be the genuine one;
2. accepted replies are registered; a newcomer of an unknown crop family gets a new cluster,
   initialised as in :func:`~hierfedcea.core.cohort.new_cluster_tier`;
3. deltas are taken against what the state sent: ``Δ_G = θ_G,k - θ_G``,
   ``Δ_C = θ_C,k - θ_C[cluster of k]``; only *contributing* replies (founders, and newcomers
   past ``t_warm_steps``) enter the aggregates and the refinement;
4. tier 1: ``θ_G += Σ TS_k n_k Δ_G,k / Σ TS_i n_i`` (or n_k weights with trust off; with
   ``trust_normalize`` each Δ_G,k is first rescaled to ``||g_ref||``); if every trust score is
   0 the previous tier is kept (``no-trusted-update``);
5. tier 2: ``θ_Cj += Σ_{k∈C_j} n_k Δ_C,k / Σ n_i`` for each cluster with contributors;
6. refinement on cadence (:func:`~hierfedcea.core.clustering.should_refine`) with the round's
   tier-2 deltas; moved facilities are sent their new cluster's model from the next round.
   With ``params.refinement == "smoothed"`` (ours) every round after the warm-up adds its
   similarities to the state's memory and refinement decides on their mean, with hysteresis
   (:func:`~hierfedcea.core.clustering.refine_smoothed`).

Arithmetic is float64; results are cast back to each parameter's stored dtype.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from typing import overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hierfedcea.core.aggregation import trust_weighted_delta, weighted_mean
from hierfedcea.core.clustering import (
    cluster_for_family,
    flip_backs,
    refine,
    refine_smoothed,
    should_refine,
)
from hierfedcea.core.cohort import new_cluster_tier
from hierfedcea.core.params import HierFedCEAParams
from hierfedcea.core.report import FacilityOutcome, RoundReport
from hierfedcea.core.state import ArrayMap, HistoryEntry, StrategyState
from hierfedcea.core.validation import InvalidReplyError, Reply, ValidReply, validate_reply
from hierfedcea.errors import ConfigError
from hierfedcea.tiers import Tier, TierLayout, record_key

__all__ = ["aggregate_round", "arrays_for"]

G, C = Tier.GLOBAL, Tier.CLUSTER


@overload
def _cluster_of(state: StrategyState, facility_id: str | None, crop_family: str) -> str: ...
@overload
def _cluster_of(
    state: StrategyState, facility_id: str | None, crop_family: str | None
) -> str | None: ...
def _cluster_of(
    state: StrategyState, facility_id: str | None, crop_family: str | None
) -> str | None:
    """Cluster a facility trains with this round: its own if known, else its family's."""
    if facility_id is not None and facility_id in state.registry:
        return state.registry[facility_id].cluster
    return None if crop_family is None else cluster_for_family(crop_family)


def _tier_of(state: StrategyState, cluster: str | None, params: HierFedCEAParams) -> ArrayMap:
    """Tier-2 model of ``cluster``, or the model a new cluster would start from."""
    if cluster is not None and cluster in state.cluster_tiers:
        return state.cluster_tiers[cluster]
    return new_cluster_tier(
        state.cluster_tiers,
        state.registry.cluster_sizes(),
        state.initial_cluster_tier,
        params.new_cluster_init,
    )


def arrays_for(
    state: StrategyState,
    facility_id: str | None = None,
    crop_family: str | None = None,
    *,
    params: HierFedCEAParams,
) -> dict[str, NDArray[np.floating]]:
    """Record arrays to send a facility: the global tier and its cluster's tier.

    Parameters
    ----------
    state : StrategyState
        Current state (before the round is aggregated).
    facility_id : str, optional
        A known facility gets its current cluster's model.
    crop_family : str, optional
        For a facility not yet known: it gets the cluster of this family, or, if that cluster
        does not exist yet, the model the cluster will be created with (which is also what
        everyone gets in round 1 and what an unknown facility without a family gets).
    params : HierFedCEAParams
        Chooses how a new cluster starts.

    Returns
    -------
    dict of str to ndarray
        ``{"global/<name>": ..., "cluster/<name>": ...}``; fresh, writable copies.
    """
    tier2 = _tier_of(state, _cluster_of(state, facility_id, crop_family), params)
    out = {record_key(G, n): np.array(a, copy=True) for n, a in state.global_tier.items()}
    out.update({record_key(C, n): np.array(a, copy=True) for n, a in tier2.items()})
    return out


def _flat(layout: TierLayout, tier: Tier, arrays: ArrayMap) -> NDArray[np.float64]:
    return layout.flatten(tier, arrays)


def _apply(
    layout: TierLayout, tier: Tier, old: ArrayMap, delta: NDArray[np.float64]
) -> dict[str, NDArray[np.floating]]:
    """``old + delta`` in float64, split by parameter and cast to ``old``'s dtypes."""
    new = layout.unflatten(tier, _flat(layout, tier, old) + delta, dtype=np.float64)
    out = {n: a.astype(old[n].dtype) for n, a in new.items()}
    for a in out.values():
        a.flags.writeable = False  # fresh arrays: the state takes them without a copy
    return out


def _check_g_ref(g_ref: ArrayLike | None, size: int) -> NDArray[np.float64]:
    if g_ref is None:
        raise ConfigError("trust is on but g_ref is None; pass the reference update direction")
    ref = np.asarray(g_ref, dtype=np.float64)
    if ref.shape != (size,) or not np.isfinite(ref).all() or not np.linalg.norm(ref) > 0:
        raise ConfigError(
            f"g_ref must be a finite, non-zero vector of shape ({size},). "
            f"Found shape {ref.shape}, norm {float(np.linalg.norm(ref))!r}"
        )
    return ref


def _rejected(err: InvalidReplyError) -> FacilityOutcome:
    return FacilityOutcome(err.facility, False, err.code, str(err))


def _validate_all(
    replies: Sequence[Reply], layout: TierLayout
) -> list[ValidReply | FacilityOutcome]:
    """Phase 1: a ValidReply or a rejection outcome per reply, in reply order."""
    results: list[ValidReply | FacilityOutcome] = []
    for reply in replies:
        try:
            results.append(validate_reply(reply, layout))
        except InvalidReplyError as err:
            results.append(_rejected(err))
    counts = Counter(r.facility_id for r in results if isinstance(r, ValidReply))
    for i, r in enumerate(results):
        if isinstance(r, ValidReply) and counts[r.facility_id] > 1:
            detail = f"{counts[r.facility_id]} replies carry this id"
            results[i] = _rejected(InvalidReplyError(r.facility_id, "duplicate", detail))
    return results


def _weights(ids: list[str], n: NDArray[np.float64]) -> dict[str, float]:
    return dict(zip(ids, (n / n.sum()).tolist(), strict=True))


def aggregate_round(
    state: StrategyState,
    replies: Sequence[Reply],
    g_ref: ArrayLike | None,
    params: HierFedCEAParams,
) -> tuple[StrategyState, RoundReport]:
    """Aggregate server round ``state.round + 1`` (see the module docstring).

    Parameters
    ----------
    state : StrategyState
        The state the round's models were sent from (:func:`arrays_for`).
    replies : sequence of Reply
        Raw replies; bad ones are rejected and reported, never raised.
    g_ref : array_like, shape (global tier size,), or None
        Reference update direction for the trust scores; unused (may be None) when
        ``params.trust`` is False or the tier map has no global parameters.
    params : HierFedCEAParams

    Returns
    -------
    (StrategyState, RoundReport)

    Raises
    ------
    ConfigError
        Only for caller errors: a missing or malformed ``g_ref`` while trust is on.
    """
    layout = state.layout
    rnd = state.round + 1
    size_g = layout.size(G)
    ref = _check_g_ref(g_ref, size_g) if params.trust and size_g > 0 else None

    results = _validate_all(replies, layout)
    valid = [r for r in results if isinstance(r, ValidReply)]

    # register, create clusters for new families, take deltas against what was sent
    clusters: dict[str, ArrayMap] = dict(state.cluster_tiers)
    created: list[str] = []
    sent_cluster: dict[str, str] = {}
    deltas: dict[str, dict[Tier, NDArray[np.float64]]] = {}
    g_old = _flat(layout, G, state.global_tier)
    c_old: dict[str, NDArray[np.float64]] = {}  # flattened tier-2 model each facility was sent
    for r in valid:
        cid = _cluster_of(state, r.facility_id, r.crop_family)
        if cid not in clusters:
            clusters[cid] = _tier_of(state, cid, params)
            created.append(cid)
        if cid not in c_old:
            c_old[cid] = _flat(layout, C, clusters[cid])
        sent_cluster[r.facility_id] = cid
        deltas[r.facility_id] = {G: r.vectors[G] - g_old, C: r.vectors[C] - c_old[cid]}
    registry = state.registry.observe_many(
        (r.facility_id, r.crop_family, rnd, r.local_steps, r.num_examples) for r in valid
    )
    contrib = [
        r.facility_id for r in valid if registry[r.facility_id].contributes(params.t_warm_steps)
    ]
    contrib_set = set(contrib)
    n = {r.facility_id: r.num_examples for r in valid}

    # tier 1: trust- (or data-) weighted over every contributing facility
    global_tier: ArrayMap = state.global_tier
    scores: dict[str, float] = {}
    g_weights: dict[str, float] = {}
    if size_g == 0:
        status = "no-global-tier"
    elif not contrib:
        status = "no-contributors"
    else:
        upd = np.stack([deltas[f][G] for f in contrib])
        nk = np.array([n[f] for f in contrib])
        delta: NDArray[np.float64] | None
        if ref is not None:
            agg = trust_weighted_delta(upd, nk, ref, normalize=params.trust_normalize)
            scores = dict(zip(contrib, agg.scores.tolist(), strict=True))
            g_weights = dict(zip(contrib, agg.weights.tolist(), strict=True))
            delta = agg.delta
        else:
            g_weights = _weights(contrib, nk)
            delta = weighted_mean(upd, nk)
        status = "no-trusted-update" if delta is None else "aggregated"
        if delta is not None:
            global_tier = _apply(layout, G, state.global_tier, delta)

    # tier 2: data-weighted inside each cluster
    c_weights: dict[str, float] = {}
    updated = sorted({sent_cluster[f] for f in contrib}) if layout.size(C) > 0 else []
    for cid in updated:
        ids = [f for f in contrib if sent_cluster[f] == cid]
        nk = np.array([n[f] for f in ids])
        cdelta = weighted_mean(np.stack([deltas[f][C] for f in ids]), nk)
        clusters[cid] = _apply(layout, C, clusters[cid], cdelta)
        c_weights.update(_weights(ids, nk))

    # refinement on cadence, with this round's tier-2 deltas (or, smoothed, their memory)
    refinement = None
    memory = state.similarity
    can_refine = params.refine and layout.size(C) > 0
    smoothed = params.refinement == "smoothed"
    tier2 = {f: deltas[f][C] for f in contrib}
    if can_refine and smoothed and rnd > params.t_warm and tier2:
        memory = memory.observe(registry.assignment(), tier2)
    if can_refine and should_refine(rnd, params.t_warm, params.refine_every):
        if smoothed:
            refinement, memory = refine_smoothed(
                registry.assignment(),
                memory,
                params.tau,
                params.min_cluster_size,
                params.hysteresis,
            )
        else:
            refinement = refine(registry.assignment(), tier2, params.tau, params.min_cluster_size)
        registry = registry.reassign(refinement.assignment)
    moves = refinement.moves if refinement is not None else ()
    flipped = flip_backs((m for h in state.history for m in h.moves), moves)

    outcomes = tuple(
        r
        if isinstance(r, FacilityOutcome)
        else FacilityOutcome(
            r.facility_id,
            True,
            cluster=sent_cluster[r.facility_id],
            newcomer=registry[r.facility_id].newcomer,
            contributing=r.facility_id in contrib_set,
            num_examples=r.num_examples,
            trust_score=scores.get(r.facility_id),
            global_weight=g_weights.get(r.facility_id, 0.0),
            cluster_weight=c_weights.get(r.facility_id, 0.0),
        )
        for r in results
    )
    new_state = StrategyState(
        layout,
        rnd,
        global_tier,
        state.initial_cluster_tier,
        clusters,
        registry,
        (*state.history, HistoryEntry(rnd, status, moves)),
        memory,
    )
    report = RoundReport(
        rnd,
        outcomes,
        status,
        registry.cluster_sizes(),
        tuple(updated),
        tuple(created),
        refinement is not None,
        moves,
        None if refinement is None else refinement.similarity,
        flipped,
    )
    return new_state, report
