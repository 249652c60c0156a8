"""Fake facilities for the core tests: deterministic, seeded, derived only from the state."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from hierfedcea.core import HierFedCEAParams, Reply, StrategyState, arrays_for
from hierfedcea.tiers import TierMap

#: A non-paper model: three tensors, one per tier, one name with a '/' in it.
GENERIC_SHAPES: dict[str, tuple[int, ...]] = {"encoder/w": (4, 2), "head.w": (2, 3), "head.b": (3,)}
GENERIC_MAP = TierMap.from_dict({"encoder/w": "global", "head.w": "cluster", "head.b": "local"})


def generic_arrays(seed: int = 0, dtype: type = np.float64) -> dict[str, NDArray[np.floating]]:
    rng = np.random.default_rng(seed)
    return {n: rng.normal(size=s).astype(dtype) for n, s in GENERIC_SHAPES.items()}


def returned(
    sent: Mapping[str, NDArray[np.floating]],
    target: Mapping[str, NDArray[np.floating]],
    lr: float,
    rng: np.random.Generator | None = None,
    noise: float = 0.0,
) -> dict[str, NDArray[np.floating]]:
    """Parameters after 'training': a step of size lr towards the target, plus noise."""
    out = {}
    for k, v in sent.items():
        step = v + lr * (np.asarray(target[k]) - v)
        if rng is not None and noise:
            step = step + noise * rng.normal(size=v.shape)
        out[k] = step.astype(v.dtype)
    return out


class FakeFleet:
    """Facilities pulling towards family targets; replies depend only on (state, seed, round)."""

    def __init__(
        self,
        state: StrategyState,
        facilities: Mapping[str, str],
        seed: int = 0,
        steps_per_round: int = 5,
        noise: float = 0.01,
    ) -> None:
        self.facilities = dict(facilities)
        self.seed = seed
        self.steps = steps_per_round
        self.noise = noise
        rng = np.random.default_rng(seed)
        shapes = {k: v.shape for k, v in arrays_for(state, params=HierFedCEAParams()).items()}
        keys = list(shapes)
        fam_targets = {
            f: {k: rng.normal(size=s) for k, s in shapes.items()}
            for f in sorted(set(self.facilities.values()))
        }
        self.targets = {
            fid: {k: fam_targets[fam][k] + 0.1 * rng.normal(size=shapes[k]) for k in keys}
            for fid, fam in self.facilities.items()
        }
        self.num_examples = {fid: float(rng.integers(500, 5000)) for fid in self.facilities}

    def replies(
        self, state: StrategyState, params: HierFedCEAParams, present: list[str] | None = None
    ) -> list[Reply]:
        rnd = state.round + 1
        out = []
        for i, fid in enumerate(present if present is not None else list(self.facilities)):
            fam = self.facilities[fid]
            sent = arrays_for(state, fid, fam, params=params)
            rng = np.random.default_rng([self.seed, rnd, i])
            prev = state.registry[fid].local_steps if fid in state.registry else 0
            arrays = returned(sent, self.targets[fid], 0.3, rng, self.noise)
            out.append(Reply.make(fid, fam, self.num_examples[fid], prev + self.steps, arrays))
        return out


def assert_tree_equal(a: object, b: object, path: str = "") -> None:
    """Deep equality of nested dict/list/tuple data with arrays compared bitwise and by dtype."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        assert isinstance(a, np.ndarray), path
        assert isinstance(b, np.ndarray), path
        assert a.dtype == b.dtype, path
        assert a.shape == b.shape, path
        assert a.tobytes() == b.tobytes(), path
    elif isinstance(a, Mapping):
        assert isinstance(b, Mapping), path
        assert list(a) == list(b), path
        for k in a:
            assert_tree_equal(a[k], b[k], f"{path}/{k}")
    elif isinstance(a, (list, tuple)):
        assert type(a) is type(b), path
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_tree_equal(x, y, f"{path}[{i}]")
    else:
        assert type(a) is type(b), f"{path}: {a!r} vs {b!r}"
        assert a == b, f"{path}: {a!r} != {b!r}"


def fleet_g_ref(fleet: FakeFleet, state: StrategyState) -> NDArray[np.float64]:
    """Reference update: from the current global tier towards the mean facility target."""
    layout = state.layout
    mean = {
        k.partition("/")[2]: np.mean([t[k] for t in fleet.targets.values()], axis=0)
        for k in next(iter(fleet.targets.values()))
        if k.startswith("global/")
    }
    return layout.flatten("global", mean) - layout.flatten("global", state.global_tier)
