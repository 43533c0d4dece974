"""The core's integer codes: numpy treats a member exactly as its int, without asking the enum."""

from __future__ import annotations

import enum

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from swarm.core.controller import Reason, Status
from swarm.onboard.inputs import Action, Phase, Request, TrackState

CODES = [Phase, Action, Request, TrackState, Status, Reason]


@given(st.lists(st.integers(0, 9), min_size=1, max_size=8), st.sampled_from(CODES),
       st.data())
def test_numpy_gives_a_member_the_same_results_as_its_int(values, code, data):
    a = np.array(values, dtype=np.int8)
    m = data.draw(st.sampled_from(list(code)))
    i = int(m)
    assert np.array_equal(a == m, a == i) and np.array_equal(a < m, a < i)
    assert np.array_equal(np.where(a == i, m, a), np.where(a == i, i, a))
    assert np.array_equal(np.full(a.size, m, dtype=int), np.full(a.size, i, dtype=int))
    b = a.copy()
    b[a > i] = m
    assert np.array_equal(b, np.where(a > i, i, a))


def test_numpy_never_asks_the_enum_for_an_override(monkeypatch):
    """What makes them fast (Python 3.11: EnumType.__getattr__ raising for each probe)."""
    asked = []
    meta = type(Phase)
    orig = meta.__getattr__ if hasattr(meta, "__getattr__") else None

    def spy(cls, name):
        asked.append(name)
        if orig is None:
            raise AttributeError(name)
        return orig(cls, name)

    monkeypatch.setattr(meta, "__getattr__", spy, raising=False)
    a = np.array([0, 2, 7], dtype=np.int8)
    _ = (a == Phase.RUNNING, np.where(a > 0, Request.HOLD, a), np.full(3, Status.SATURATED),
         a != Reason.NONE, np.clip(a, TrackState.FRESH, TrackState.LEFT))
    assert asked == []


def test_they_stay_enums():
    assert isinstance(Phase.RUNNING, enum.IntEnum) and Phase(2) is Phase.RUNNING
    assert Phase.RUNNING.name == "RUNNING" and Phase.RUNNING + 1 == 3
    assert "__array_ufunc__" not in Phase.__members__ and len(Phase) == 9
