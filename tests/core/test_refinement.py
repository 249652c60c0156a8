"""The smoothed refinement rule (ours): averaged similarities and hysteresis vs the paper's."""

from __future__ import annotations

import numpy as np
import pytest

from hierfedcea.core.clustering import (
    Move,
    SimilarityMemory,
    flip_backs,
    refine,
    refine_smoothed,
    similarity_matrix,
)
from hierfedcea.errors import ConfigError

A = np.array([1.0, 0.0, 0.0, 0.0])
B = np.array([0.0, 1.0, 0.0, 0.0])


def _fleet(rng: np.random.Generator, wobble: float) -> dict[str, np.ndarray]:
    """Three members of cluster a, three of b, and 'x' halfway between (plus noise)."""
    ups = {f"a{i}": A + 0.05 * rng.normal(size=4) for i in range(3)}
    ups |= {f"b{i}": B + 0.05 * rng.normal(size=4) for i in range(3)}
    mix = 0.5 + wobble
    ups["x"] = mix * B + (1 - mix) * A + 0.05 * rng.normal(size=4)
    return ups


ASSIGN = {**{f"a{i}": "a" for i in range(3)}, **{f"b{i}": "b" for i in range(3)}, "x": "a"}


def _run(rule: str, refinements: int = 8, rounds_between: int = 10) -> list[Move]:
    """Refine every ``rounds_between`` rounds; x's update swings around the threshold."""
    rng = np.random.default_rng(0)
    assignment = dict(ASSIGN)
    memory = SimilarityMemory()
    moves: list[Move] = []
    for k in range(refinements * rounds_between):
        wobble = 0.45 * np.sin(1.7 * k)  # one round's update says a, the next b, ...
        ups = _fleet(rng, wobble)
        if rule == "smoothed":
            memory = memory.observe(assignment, ups)
        if (k + 1) % rounds_between:
            continue
        if rule == "smoothed":
            ref, memory = refine_smoothed(assignment, memory, 0.15, 3, 0.1)
        else:
            ref = refine(assignment, ups, 0.15, 3)
        moves += ref.moves
        assignment = ref.assignment
    return moves


def test_near_the_threshold_the_paper_rule_flips_and_the_smoothed_rule_does_not() -> None:
    paper = _run("paper")
    smoothed = _run("smoothed")
    assert len(flip_backs([], paper)) == 0  # (no earlier history)
    x_paper = [m for m in paper if m.facility == "x"]
    assert len(x_paper) >= 3  # a -> b -> a -> ... on one round's noisy update
    assert len(flip_backs(x_paper[:1], x_paper[1:])) >= 1
    x_smoothed = [m for m in smoothed if m.facility == "x"]
    assert len(x_smoothed) <= 1  # the mean over the rounds sits near the middle: at most one move
    assert not flip_backs(x_smoothed[:1], x_smoothed[1:])


def test_a_facility_that_clearly_belongs_elsewhere_still_moves_once_and_stays() -> None:
    rng = np.random.default_rng(1)
    assignment = dict(ASSIGN)
    memory = SimilarityMemory()
    moves = []
    for k in range(30):
        ups = _fleet(rng, 0.45)  # x is b-like every round
        memory = memory.observe(assignment, ups)
        if (k + 1) % 10 == 0:
            ref, memory = refine_smoothed(assignment, memory, 0.15, 3, 0.1)
            assignment, moves = ref.assignment, moves + list(ref.moves)
    assert [(m.facility, m.source, m.target) for m in moves] == [("x", "a", "b")]
    assert memory.left == {"x": "a"}


def test_the_mean_of_the_memory_is_the_mean_of_each_rounds_similarity() -> None:
    rng = np.random.default_rng(2)
    memory = SimilarityMemory()
    mats = []
    for _ in range(4):
        ups = _fleet(rng, 0.1)
        memory = memory.observe(ASSIGN, ups)
        mats.append(similarity_matrix(ASSIGN, ups).values)
    np.testing.assert_allclose(memory.mean().values, np.mean(mats, axis=0))
    assert SimilarityMemory.from_dict(memory.to_dict()) == memory


def test_hysteresis_raises_the_bar_only_for_facilities_that_moved_before() -> None:
    rng = np.random.default_rng(3)
    ups = _fleet(rng, 0.3)
    fresh = SimilarityMemory().observe(ASSIGN, ups)
    gain = refine(ASSIGN, ups, 0.0, 3).moves[0].gain
    ref, _ = refine_smoothed(ASSIGN, fresh, gain - 0.01, 3, 0.05)
    assert [m.facility for m in ref.moves] == ["x"]
    moved_before = SimilarityMemory(fresh.sums, fresh.counts, {"x": "b"})
    ref, _ = refine_smoothed(ASSIGN, moved_before, gain - 0.01, 3, 0.05)
    assert ref.moves == ()
    with pytest.raises(ConfigError, match="hysteresis"):
        refine_smoothed(ASSIGN, fresh, 0.1, 3, 1.5)
