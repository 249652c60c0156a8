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
   ``num-examples`` and each tier's update norm are bounded (:mod:`~hierfedcea.core.bounds`:
   clipped, or the reply rejected, per ``params.bounds``), so no single reply can move a
   tier by more than the round's bound or outweigh the others without limit;
4. tier 1: ``θ_G += Σ TS_k n_k Δ_G,k / Σ TS_i n_i`` (or n_k weights with trust off; with
   ``trust_normalize`` each Δ_G,k is first rescaled to ``||g_ref||``); if every trust score is
   0 the previous tier is kept (``no-trusted-update``), and so it is if the reference is
   unusable (``no-reference``: not finite, or 0);
5. tier 2: ``θ_Cj += Σ_{k∈C_j} n_k Δ_C,k / Σ n_i`` for each cluster with contributors;
6. refinement on cadence (:func:`~hierfedcea.core.clustering.should_refine`) with the round's
   tier-2 deltas; moved facilities are sent their new cluster's model from the next round.
   With ``params.refinement == "smoothed"`` (ours) every round after the warm-up adds its
   similarities to the state's memory and refinement decides on their mean, with hysteresis
   (:func:`~hierfedcea.core.clustering.refine_smoothed`).

Replies are aggregated in facility-id order (sums do not depend on arrival order).
Arithmetic is float64; results are cast back to each parameter's stored dtype.
:func:`skip_round` is the round of a failed aggregation: the state unchanged but its counter.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from typing import overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hierfedcea.core.aggregation import trust_weighted_delta, weighted_mean
from hierfedcea.core.bounds import bound_num_examples, bound_updates, exceeded_ids
from hierfedcea.core.clustering import (
    cluster_for_family,
    flip_backs,
    refine,
    refine_smoothed,
    should_refine,
)
from hierfedcea.core.cohort import Registry, new_cluster_tier
from hierfedcea.core.params import HierFedCEAParams
from hierfedcea.core.report import FacilityOutcome, RoundReport
from hierfedcea.core.state import ArrayMap, HistoryEntry, StrategyState
from hierfedcea.core.validation import InvalidReplyError, Reply, ValidReply, validate_reply
from hierfedcea.errors import ConfigError
from hierfedcea.tiers import Tier, TierLayout, record_key

__all__ = ["aggregate_round", "arrays_for", "skip_round"]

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


def _check_g_ref(g_ref: ArrayLike | None, size: int) -> NDArray[np.float64] | None:
    """``g_ref`` as a float64 vector; None if it is unusable this round (not finite, or 0).

    A missing or wrongly shaped ``g_ref`` is the caller's bug (ConfigError); a non-finite or
    zero one is what a reference computed from a poisoned model can give, so the round goes
    on without moving tier 1 (``no-reference``).
    """
    if g_ref is None:
        raise ConfigError("trust is on but g_ref is None; pass the reference update direction")
    ref = np.asarray(g_ref, dtype=np.float64)
    if ref.shape != (size,):
        raise ConfigError(
            f"g_ref must be a finite, non-zero vector of shape ({size},). Found shape {ref.shape}"
        )
    if not np.isfinite(ref).all() or not np.linalg.norm(ref) > 0:
        return None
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


def _bound_examples(
    state: StrategyState, valid: list[ValidReply], params: HierFedCEAParams
) -> tuple[dict[str, float], dict[str, str]]:
    """Each valid reply's bounded ``num-examples`` and the over-cap reasons."""
    previous = {
        r.facility_id: state.registry[r.facility_id].num_examples
        for r in valid
        if r.facility_id in state.registry
    }
    return bound_num_examples(
        {r.facility_id: r.num_examples for r in valid}, previous, params.bounds
    )


def _bound_norms(
    layout: TierLayout,
    contrib: list[str],
    deltas: dict[str, dict[Tier, NDArray[np.float64]]],
    params: HierFedCEAParams,
) -> tuple[dict[str, dict[str, float]], dict[str, list[str]], dict[str, float]]:
    """Bound each shared tier's update norms over ``contrib`` (in place in ``clip`` mode).

    Returns ``({tier: {facility: norm}}, {facility: [tiers over the bound]},
    {tier: bound})`` (a tier without a finite bound is absent from the last).
    """
    norms: dict[str, dict[str, float]] = {G.value: {}, C.value: {}}
    over: dict[str, list[str]] = {f: [] for f in contrib}
    bounds_out: dict[str, float] = {}
    b = params.bounds
    for tier, max_norm in ((G, b.max_norm_global), (C, b.max_norm_cluster)):
        if layout.size(tier) == 0 or not contrib:
            continue
        rows, nb = bound_updates(np.stack([deltas[f][tier] for f in contrib]), b, max_norm)
        norms[tier.value] = dict(zip(contrib, nb.norms, strict=True))
        if np.isfinite(nb.bound):
            bounds_out[tier.value] = nb.bound
        for f in exceeded_ids(contrib, nb):
            over[f].append(tier.value)
        if b.mode == "clip":
            for f, row in zip(contrib, rows, strict=True):
                deltas[f][tier] = row
    return norms, over, bounds_out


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
        Raw replies; bad ones are rejected and reported, never raised.  They are
        aggregated in facility-id order, so the result does not depend on arrival order.
    g_ref : array_like, shape (global tier size,), or None
        Reference update direction for the trust scores; unused (may be None) when
        ``params.trust`` is False or the tier map has no global parameters.  A non-finite
        or zero ``g_ref`` keeps tier 1 as it was (``no-reference``).
    params : HierFedCEAParams

    Returns
    -------
    (StrategyState, RoundReport)

    Raises
    ------
    ConfigError
        Only for caller errors: a missing or wrongly shaped ``g_ref`` while trust is on.
    """
    layout = state.layout
    rnd = state.round + 1
    size_g = layout.size(G)
    use_trust = params.trust and size_g > 0
    ref = _check_g_ref(g_ref, size_g) if use_trust else None

    results = _validate_all(replies, layout)
    valid = sorted((r for r in results if isinstance(r, ValidReply)), key=lambda r: r.facility_id)

    # bound num-examples: a cap, growth over the facility's previous report, the round median
    n, n_over = _bound_examples(state, valid, params)
    if params.bounds.mode == "reject" and n_over:
        for i, r in enumerate(results):
            if isinstance(r, ValidReply) and r.facility_id in n_over:
                err = InvalidReplyError(r.facility_id, "num-examples-bound", n_over[r.facility_id])
                results[i] = _rejected(err)
        valid = [r for r in valid if r.facility_id not in n_over]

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

    # contributors: founders, and newcomers past their warm-up (counting this round's steps)
    def observe(replies: list[ValidReply]) -> Registry:
        return state.registry.observe_many(
            (r.facility_id, r.crop_family, rnd, r.local_steps, n[r.facility_id]) for r in replies
        )

    registry = observe(valid)
    contrib = [
        r.facility_id for r in valid if registry[r.facility_id].contributes(params.t_warm_steps)
    ]

    # bound each tier's update norms over the round's contributors
    norms, clipped, norm_bounds = _bound_norms(layout, contrib, deltas, params)
    if params.bounds.mode == "reject":
        over = {f for f, tiers in clipped.items() if tiers}
        for i, r in enumerate(results):
            if isinstance(r, ValidReply) and r.facility_id in over:
                detail = ", ".join(
                    f"{t} update norm {norms[t][r.facility_id]:.3g} > {norm_bounds[t]:.3g}"
                    for t in clipped[r.facility_id]
                )
                results[i] = _rejected(InvalidReplyError(r.facility_id, "norm-bound", detail))
        valid = [r for r in valid if r.facility_id not in over]
        contrib = [f for f in contrib if f not in over]
        registry = observe(valid)
        kept = {sent_cluster[r.facility_id] for r in valid}
        for cid in [c for c in created if c not in kept]:
            created.remove(cid)
            del clusters[cid]
    for f in n_over:
        clipped.setdefault(f, []).append("num-examples")
    contrib_set = set(contrib)

    # tier 1: trust- (or data-) weighted over every contributing facility
    global_tier: ArrayMap = state.global_tier
    scores: dict[str, float] = {}
    g_weights: dict[str, float] = {}
    if size_g == 0:
        status = "no-global-tier"
    elif not contrib:
        status = "no-contributors"
    elif use_trust and ref is None:
        status = "no-reference"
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
            num_examples=n[r.facility_id],
            trust_score=scores.get(r.facility_id),
            global_weight=g_weights.get(r.facility_id, 0.0),
            cluster_weight=c_weights.get(r.facility_id, 0.0),
            norm_global=norms[G.value].get(r.facility_id),
            norm_cluster=norms[C.value].get(r.facility_id),
            clipped=tuple(clipped.get(r.facility_id, ())),
            reported_examples=r.num_examples,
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
        norm_bounds,
    )
    return new_state, report


def skip_round(state: StrategyState, error: str) -> tuple[StrategyState, RoundReport]:
    """Round ``state.round + 1`` without any change: its aggregation failed with ``error``.

    The tiers, clusters and registry stay exactly as they were; only the round counter
    moves on (so the next round is numbered as the server numbers it) and the history
    records ``aggregation-failed``.
    """
    rnd = state.round + 1
    new_state = StrategyState(
        state.layout,
        rnd,
        state.global_tier,
        state.initial_cluster_tier,
        state.cluster_tiers,
        state.registry,
        (*state.history, HistoryEntry(rnd, "aggregation-failed")),
        state.similarity,  # the smoothed rule's memory is kept too
    )
    report = RoundReport(rnd, (), "aggregation-failed", state.registry.cluster_sizes(), error=error)
    return new_state, report
