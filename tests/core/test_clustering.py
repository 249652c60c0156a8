import numpy as np
import pytest
from numpy.testing import assert_allclose

from hierfedcea.core import Move, cluster_for_family, initial_assignment, refine, should_refine
from hierfedcea.errors import ConfigError

E1, E2, E3 = np.eye(3)


def _cos(a, b):
    return float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))


def _two_clusters(phi):
    """A = a1..a3 (e2) + x (angle phi from e1); B = b1..b3 (e1)."""
    x = np.array([np.cos(phi), np.sin(phi), 0.0])
    assignment = {**{f"a{i}": "A" for i in range(3)}, "x": "A", **{f"b{i}": "B" for i in range(3)}}
    updates = {**{f"a{i}": E2 for i in range(3)}, "x": x, **{f"b{i}": E1 for i in range(3)}}
    c_a = (3 * E2 + x) / 4  # centroid of A includes x itself (eq. (3))
    gain = _cos(x, E1) - _cos(x, c_a)
    return assignment, updates, gain, c_a


def test_initial_assignment_is_by_crop_family():
    fams = {"f1": "cannabis", "f2": "leafy-greens", "f3": "cannabis"}
    assert initial_assignment(fams) == fams
    with pytest.raises(ConfigError, match="''"):
        cluster_for_family("")


def test_cadence_paper_values():
    assert [t for t in range(0, 61) if should_refine(t, 20, 10)] == [30, 40, 50, 60]
    assert [t for t in range(0, 6) if should_refine(t, 0, 1)] == [1, 2, 3, 4, 5]
    assert [t for t in range(0, 13) if should_refine(t, 4, 3)] == [6, 9, 12]
    with pytest.raises(ConfigError, match="0"):
        should_refine(5, 1, 0)


def test_similarity_matrix_matches_eq_3():
    assignment, updates, _gain, c_a = _two_clusters(0.3)
    res = refine(assignment, updates, tau=0.0, min_size=1)
    sim = res.similarity
    assert sim.clusters == ("A", "B")
    assert sim.get("x", "A") == pytest.approx(_cos(updates["x"], c_a), abs=1e-14)
    assert sim.get("x", "B") == pytest.approx(np.cos(0.3), abs=1e-14)
    assert sim.get("a0", "B") == pytest.approx(0.0, abs=1e-15)


def test_moves_only_when_gain_exceeds_tau():
    assignment, updates, gain, _ = _two_clusters(0.3)
    assert gain > 0.15
    res = refine(assignment, updates, tau=gain - 1e-9, min_size=3)
    assert res.moves == (Move("x", "A", "B", pytest.approx(gain, abs=1e-12)),)
    assert res.assignment["x"] == "B"
    assert {f: c for f, c in res.assignment.items() if f != "x"} == {
        f: c for f, c in assignment.items() if f != "x"
    }
    assert assignment["x"] == "A"  # the input is not mutated

    stay = refine(assignment, updates, tau=gain + 1e-9, min_size=3)
    assert stay.moves == ()
    assert stay.assignment == assignment


def test_gain_equal_to_tau_does_not_move():
    assignment, updates, _, _ = _two_clusters(0.3)
    sim = refine(assignment, updates, tau=0.0, min_size=1).similarity
    exact_gain = sim.get("x", "B") - sim.get("x", "A")  # the same float the rule compares
    assert refine(assignment, updates, tau=exact_gain, min_size=1).moves == ()


def test_small_target_refuses_a_move():
    assignment, updates, _gain, _ = _two_clusters(0.3)
    assert refine(assignment, updates, tau=0.1, min_size=4).moves == ()  # B has 3
    assert len(refine(assignment, updates, tau=0.1, min_size=3).moves) == 1


def test_non_reporting_members_count_for_size_not_for_the_centroid():
    assignment, updates, _, _ = _two_clusters(0.3)
    del updates["b2"]  # b2 did not report this round: B still has 3 members
    res = refine(assignment, updates, tau=0.1, min_size=3)
    assert [m.facility for m in res.moves] == ["x"]
    assert "b2" not in res.similarity.facilities


def test_simultaneous_moves_in_decreasing_gain_with_size_recheck():
    # U = u0..u2 (e1); T = t1 (near e1, wants U), t2, t3 (e2); A = a0..a2 (e3) + y (wants T).
    assignment = {
        **{f"u{i}": "U" for i in range(3)},
        **{"t1": "T", "t2": "T", "t3": "T"},
        **{f"a{i}": "A" for i in range(3)},
        "y": "A",
    }
    updates = {
        **{f"u{i}": E1 for i in range(3)},
        "t1": E1,
        "t2": E2,
        "t3": E2,
        **{f"a{i}": E3 for i in range(3)},
        "y": np.array([1.0, 2.0, 0.3]),
    }
    both = refine(assignment, updates, tau=0.15, min_size=2)
    assert [(m.facility, m.target) for m in both.moves] == [("t1", "U"), ("y", "T")]
    assert both.moves[0].gain > both.moves[1].gain
    # with min_size 3, t1 leaving leaves T with 2 members: y's later move is refused
    rechecked = refine(assignment, updates, tau=0.15, min_size=3)
    assert [(m.facility, m.target) for m in rechecked.moves] == [("t1", "U")]
    assert rechecked.assignment["y"] == "A"


def test_a_cluster_may_empty():
    assignment = {"s1": "S", "s2": "S", **{f"u{i}": "U" for i in range(3)}}
    assignment.update({f"w{i}": "W" for i in range(3)})
    updates = {"s1": E1, "s2": E3, **{f"u{i}": E1 for i in range(3)}}
    updates.update({f"w{i}": E3 for i in range(3)})
    res = refine(assignment, updates, tau=0.15, min_size=3)
    assert {m.facility: m.target for m in res.moves} == {"s1": "U", "s2": "W"}
    assert "S" not in res.assignment.values()


def test_tied_candidates_go_to_the_first_cluster_in_sorted_order():
    assignment = {"p": "A", "a1": "A", **{f"{c}{i}": c.upper() for c in "cb" for i in range(3)}}
    updates = {"p": E1, "a1": E2, **{f"{c}{i}": E1 for c in "cb" for i in range(3)}}
    res = refine(assignment, updates, tau=0.15, min_size=3)
    assert [(m.facility, m.target) for m in res.moves] == [("p", "B")]


def test_refine_rejects_bad_arguments():
    with pytest.raises(ConfigError, match="'ghost'"):
        refine({"a": "A"}, {"ghost": E1}, 0.1, 1)
    with pytest.raises(ConfigError, match=r"1\.5"):
        refine({"a": "A"}, {"a": E1}, 1.5, 1)
    with pytest.raises(ConfigError, match="0"):
        refine({"a": "A"}, {"a": E1}, 0.1, 0)


def test_refine_with_no_reports_or_empty_vectors_moves_nobody():
    assert refine({"a": "A"}, {}, 0.1, 1).moves == ()
    res = refine({"a": "A", "b": "B"}, {"a": np.zeros(0), "b": np.zeros(0)}, 0.0, 1)
    assert res.moves == ()
    assert_allclose(res.similarity.values, np.zeros((2, 2)))
