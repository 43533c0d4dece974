"""Fence polygons: containment, clearance, validation, and the mission-item encoding."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from swarm.core import fence
from swarm.vehicle import fence_items

SQUARE = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], dtype=float)
L_SHAPE = np.array([[0, 0], [10, 0], [10, 4], [4, 4], [4, 10], [0, 10]], dtype=float)


def test_clearance_known_values():
    pts = np.array([[5, 5], [1, 5], [-1, 5], [5, 12], [10, 10]])
    assert fence.clearance(pts, SQUARE) == pytest.approx([5, 1, -1, -2, 0])
    # the L's notch is outside (3 m from both inner edges); (7, 3) is 1 m below one
    assert fence.clearance(np.array([[7, 7], [2, 7], [7, 3]]), L_SHAPE) == \
        pytest.approx([-3, 2, 1])


@given(st.floats(-20, 30), st.floats(-20, 30))
def test_clearance_sign_is_containment(x, y):
    c = float(fence.clearance(np.array([x, y]), L_SHAPE))
    inside = bool(fence.inside(np.array([x, y]), L_SHAPE))
    assert (c > 0) == inside or abs(c) < 1e-9


def test_bad_polygons_are_named():
    assert "at least 3" in fence.polygon_problem(np.array([[0, 0], [1, 1]]))
    assert "crosses itself" in fence.polygon_problem(
        np.array([[0, 0], [10, 0], [0, 5], [10, 10], [0, 10], [5, -5]]))
    assert "not a polygon" in fence.polygon_problem(np.array([[0, 0], [5, 0], [10, 0]]))
    assert fence.polygon_problem(L_SHAPE) == ""


@given(st.lists(st.tuples(st.floats(-89, 89), st.floats(-179, 179)), min_size=3, max_size=20))
def test_fence_items_round_trip_to_the_degE7(vertices):
    items = fence_items.to_items(vertices)
    assert all(it.command == 5001 and it.param1 == len(vertices) for it in items)
    assert fence_items.same_polygon(fence_items.from_items(items[::-1]), vertices)


def test_items_that_are_not_one_polygon_are_refused():
    items = fence_items.to_items([(47.0, 8.0), (47.0, 8.1), (47.1, 8.1)])
    with pytest.raises(ValueError, match="does not match"):
        fence_items.from_items(items[:2])
    other = [fence_items.FenceItem(0, 0, 5003, 50.0, 470000000, 80000000)]  # a circle
    with pytest.raises(ValueError, match="not an inclusion polygon"):
        fence_items.from_items(other)
