"""The base of the integer codes kept in the onboard core's arrays (phases, requests, reasons).

numpy asks the type of every non-array operand for ``__array_ufunc__`` and
``__array_function__``; an ``IntEnum`` member on Python 3.11 (Raspberry Pi OS's Python) answers
through ``EnumType.__getattr__``, which raises AttributeError from Python code: ``codes ==
Phase.RUNNING`` took 4.7 us against 1.0 us with a plain int, and the one-agent step makes ~70
such comparisons (issue 14). Naming ndarray's own methods here makes the lookup succeed in C,
and numpy ignores an ``__array_ufunc__`` or ``__array_function__`` identical to ndarray's (its
sources: numpy/_core/src/common/ufunc_override.c, multiarray/arrayfunction_override.c), so it
proceeds exactly as for an int (tests/unit/test_codes.py).
"""

from __future__ import annotations

import enum

import numpy as np


class Code(enum.IntEnum):
    """An IntEnum that numpy compares, selects and fills as fast as a plain int."""

    __array_ufunc__ = np.ndarray.__array_ufunc__
    __array_function__ = np.ndarray.__array_function__
