import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm.core import formation


def test_paper_desired_lengths():
    d = formation.desired_lengths(5.0, np.radians([65, 75, 75, 80, 65]))
    # the paper's Section VI values
    np.testing.assert_allclose(d[:4], [5.373, 6.0876, 6.0876, 6.4279], atol=5e-5)
    np.testing.assert_allclose(d[4:], 5.0)


def test_edge_order_and_names():
    e = formation.edge_list(5)
    assert e.tolist() == [[0, 1], [1, 2], [2, 3], [3, 4], [0, 5], [1, 5], [2, 5], [3, 5], [4, 5]]
    assert formation.edge_names(5) == ["1_2", "2_3", "3_4", "4_5", "1_0", "2_0", "3_0", "4_0",
                                       "5_0"]


def test_paper_framework_is_isostatic():
    sep = np.radians([65, 75, 75, 80, 65])
    p = formation.desired_framework(5.0, sep)
    rep = formation.rigidity(p, formation.edge_list(5))
    assert rep.rank == 9 == rep.expected_rank
    assert rep.isostatic
    assert rep.smallest_nonzero_sv > 1.0


@settings(max_examples=60, deadline=None)
@given(n=st.integers(3, 10), seed=st.integers(0, 2**31 - 1), r=st.floats(0.5, 50.0))
def test_henneberg_realises_every_desired_length(n, seed, r):
    rng = np.random.default_rng(seed)
    w = rng.uniform(0.2, 1.0, n)
    c = w / w.sum() * 2 * math.pi
    if np.any(c >= math.pi):
        c = np.full(n, 2 * math.pi / n)
    p = formation.desired_framework(r, c)
    E = formation.edge_list(n)
    np.testing.assert_allclose(formation.edge_lengths(p, E), formation.desired_lengths(r, c),
                               rtol=1e-9)
    # the fan goes counter-clockwise with the prescribed angles
    ang = np.unwrap(np.arctan2(p[:n, 1], p[:n, 0]))
    np.testing.assert_allclose(np.diff(ang), c[: n - 1], atol=1e-9)
    assert formation.rigidity(p, E).isostatic


def test_collinear_framework_is_not_isostatic():
    # three agents on a line through the target: the fan degenerates
    p = np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [0.0, 0.0]])
    rep = formation.rigidity(p, formation.edge_list(3))
    assert not rep.isostatic


def test_rigidity_matrix_matches_paper_layout():
    p = np.array([[1.0, 2.0], [3.0, 5.0], [0.0, 0.0]])
    R = formation.rigidity_matrix(p, formation.edge_list(2))
    # rows: (1,2), (1,0), (2,0); columns p1x p1y p2x p2y p0x p0y
    expected = np.array([[-2, -3, 2, 3, 0, 0], [1, 2, 0, 0, -1, -2], [0, 0, 3, 5, -3, -5.0]])
    np.testing.assert_array_equal(R, expected)


def test_feasibility_names_the_edge():
    d = np.array([5.0, 5.0])
    msgs = formation.feasibility_problems(d, np.array([0.5, 6.0]), np.array([10.0, 12.0]),
                                          np.array([90.0, 270.0]), ["1_0", "2_0"])
    assert any("edge 2_0" in m for m in msgs)
    assert any("outside (0, 180)" in m for m in msgs)


def test_too_few_agents():
    with pytest.raises(ValueError, match="at least 2"):
        formation.edge_list(1)
