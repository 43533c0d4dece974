"""argparse types for numbers on command lines: finite, and where it matters signed."""

from __future__ import annotations

import argparse
import math


def finite(text: str) -> float:
    """argparse type: a finite number."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(x):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return x


def nonneg(text: str) -> float:
    """argparse type: a finite number >= 0 (seconds, metres, rates)."""
    x = finite(text)
    if x < 0:
        raise argparse.ArgumentTypeError(f"must not be negative, got {text!r}")
    return x


def positive(text: str) -> float:
    """argparse type: a finite number > 0 (durations, timeouts, rates)."""
    x = finite(text)
    if x <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return x


def share(text: str) -> float:
    """argparse type: a fraction in [0, 1)."""
    x = finite(text)
    if not 0.0 <= x < 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1), got {text!r}")
    return x


def integer(lo: int, hi: int | None = None):
    """argparse type factory: an integer in [lo, hi] (no upper bound when hi is None)."""
    def parse(text: str) -> int:
        try:
            x = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if x < lo or (hi is not None and x > hi):
            span = f">= {lo}" if hi is None else f"in {lo}..{hi}"
            raise argparse.ArgumentTypeError(f"must be {span}, got {x}")
        return x

    return parse


SYSID = integer(1, 255)  # a MAVLink system id (0 is the broadcast address)
BAUD = integer(1)
