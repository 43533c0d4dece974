"""Reductions over a short last axis (2-8 entries), by folding its slices elementwise.

numpy's ``reduce`` over a short contiguous last axis runs an inner loop per output element:
on (300, 25, 4) ``x.min(axis=-1)`` takes 400 us against 17 us for three ``np.minimum`` of
slices (numpy 2.4, this project's CI machine). min, max, all and any are exact in any order,
so these give bit-identical results.
"""

from __future__ import annotations

import numpy as np


def _fold(op, x: np.ndarray) -> np.ndarray:
    out = op(x[..., 0], x[..., 1]) if x.shape[-1] > 1 else x[..., 0].copy()
    for s in range(2, x.shape[-1]):
        op(out, x[..., s], out=out)
    return out


def min_last(x: np.ndarray) -> np.ndarray:
    """``x.min(axis=-1)``."""
    return _fold(np.minimum, x)


def max_last(x: np.ndarray) -> np.ndarray:
    """``x.max(axis=-1)``."""
    return _fold(np.maximum, x)


def all_last(x: np.ndarray) -> np.ndarray:
    """``x.all(axis=-1)`` of a boolean array."""
    return _fold(np.logical_and, x)


def finite_rows(x: np.ndarray) -> np.ndarray:
    """``np.isfinite(x).all(axis=-1)``."""
    return all_last(np.isfinite(x))
