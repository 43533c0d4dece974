"""The compiled kernels (swarm.core.kernels) give bit for bit what the numpy path gives."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm.core import controller as ctl
from swarm.core import estimation as est
from swarm.core import kernels, law

pytest.importorskip("numba")  # the dev install has it; without it there is one path only

ROOT = Path(__file__).resolve().parents[2]


def both(f):
    """f() on the numpy path, then on the compiled one; the process's default restored."""
    out = []
    try:
        for compiled in (False, True):
            kernels.use(compiled)
            with np.errstate(all="ignore"):  # NaN and inf on purpose
                out.append(f())
    finally:
        kernels._state.clear()
    return out


class _Filter:
    """The parts of a BatchController the row checks read (its vehicles' braking)."""

    _rows_ok = ctl.BatchController._rows_ok
    _row_check = ctl.BatchController._row_check
    _room_to_stop = ctl.BatchController._room_to_stop
    horizon_s = 0.1

    def __init__(self, amax: np.ndarray) -> None:
        self.amax = amax


def _floats(rng, shape, scale, special, dyadic=False):
    """Normal floats; ``dyadic``: small multiples of 1/4, whose sums and products are exact
    (limits met with equality: where >= and > differ)."""
    x = np.round(rng.normal(0.0, scale, shape) * 4) / 4 if dyadic else rng.normal(0.0, scale,
                                                                                 shape)
    if special and x.size:  # NaN and inf where a garbled or lost neighbour would put them
        flat = x.reshape(-1)
        picks = rng.integers(0, flat.size, max(1, flat.size // 20))
        flat[picks] = rng.choice([np.nan, np.inf, -np.inf], picks.size)
    return x


def _same(a, b):
    np.testing.assert_array_equal(a, b)  # NaN in the same places, every other value the same
    assert a.dtype == b.dtype and a.shape == b.shape
    if a.dtype.kind == "f":  # and the zeros' signs (equal values above; a NaN's is no value)
        np.testing.assert_array_equal(np.signbit(a) & ~np.isnan(a), np.signbit(b) & ~np.isnan(b))


def _same_each(a, b):
    """_same for each pair of two tuples of outputs."""
    assert len(a) == len(b)
    for x, y in zip(a, b):
        _same(x, y)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), K=st.integers(1, 6), R=st.integers(0, 12),
       special=st.booleans(), upper=st.booleans(), dyadic=st.booleans())
def test_row_check_is_the_numpy_path_bit_for_bit(seed, K, R, special, upper, dyadic):
    rng = np.random.default_rng(seed)
    f, rows, ix, iy, cand, end = _random_rows(rng, K, R, special, dyadic)
    sel = np.flatnonzero(rng.random(R) < 0.8)
    (ok_n, dn2_n), (ok_c, dn2_c) = both(
        lambda: f._row_check(rows, sel, ix, iy, cand, end, upper))
    _same(ok_n, ok_c)
    if not upper:  # the fallback's squared distances (the first pass does not want them)
        _same(dn2_n, dn2_c)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), K=st.integers(1, 6), R=st.integers(0, 12),
       special=st.booleans(), dyadic=st.booleans())
def test_the_rows_near_their_limits_are_the_numpy_path_bit_for_bit(seed, K, R, special, dyadic):
    rng = np.random.default_rng(seed)
    f, rows, ix, iy, cand, end = _random_rows(rng, K, R, special, dyadic)
    live = rng.random(K) < 0.8
    a, b = both(lambda: f._rows_ok(rows, live, ix, iy, cand, end))
    _same(a, b)


def _random_rows(rng, K: int, R: int, special: bool, dyadic: bool):
    """A filter, R random limit rows of K agents, their arcs, candidate speeds, the cos and sin
    of their end headings;
    ``dyadic``: exact numbers, some rows standing exactly on their lower limit."""
    S, C = ctl.N_ARC_POINTS, ctl.N_SPEED_CANDIDATES + 1
    frac = np.linspace(0.025, 0.1, S) if not dyadic else np.arange(1, S + 1) / 8
    d = np.abs(_floats(rng, R, 5.0, False, dyadic)) + 0.25
    rows = ctl._Rows(own=rng.integers(0, K, R), rel=_floats(rng, (R, 2), 4.0, special, dyadic),
                     vel=_floats(rng, (R, 2), 1.0, special, dyadic), frac=frac, d=d,
                     lo=d - np.abs(_floats(rng, R, 0.5, False, dyadic)),
                     hi=np.where(rng.random(R) < 0.3, np.inf,
                                 d + np.abs(_floats(rng, R, 0.5, False, dyadic))),
                     d_min=np.zeros(R), d_max=np.full(R, np.inf),
                     travel=np.abs(_floats(rng, R, 0.2, special, dyadic)))
    theta, w = rng.uniform(-np.pi, np.pi, K), rng.normal(0, 1.0, K)
    if dyadic:  # the arc's integrals as exact numbers too (the check takes them as given)
        ix, iy = _floats(rng, (K, S), 0.1, False, True), _floats(rng, (K, S), 0.1, False, True)
    else:
        ix, iy = ctl.arc_integrals(theta, w, frac)
    cand = np.abs(_floats(rng, (K, C), 2.0, special, dyadic))
    if dyadic:  # rows standing on their lower limit: |rel| = lo exactly at speed 0
        cand[:, 0] = 0.0
        on = rng.random(R) < 0.4
        m = rng.integers(1, 8, R)
        rows.rel[on] = np.c_[0.75 * m, 1.0 * m][on]
        rows.vel[on] = 0.0
        rows.lo[on] = 1.25 * m[on]
    f = _Filter(np.abs(rng.normal(2.0, 1.0, K)) + 0.1)
    th_end = theta + w * f.horizon_s
    return f, rows, ix, iy, cand, (np.cos(th_end), np.sin(th_end))


class _Batch(_Filter):
    """A BatchController over random vehicles, edges and lines: what ``_limit_rows`` and
    ``_orientation_ok`` read."""

    _orientation_ok = ctl.BatchController._orientation_ok
    _orient_rows = ctl.BatchController._orient_rows
    _limit_rows = ctl.BatchController._limit_rows

    def __init__(self, rng, K: int, M: int, special: bool, dyadic: bool) -> None:
        super().__init__(np.abs(rng.normal(2.0, 1.0, K)) + 0.1)
        V = 3 * K
        self_idx, target_idx = np.arange(K), K + np.arange(K)
        owner = rng.integers(0, K, M)
        other = rng.integers(2 * K, V, M)
        mine = rng.random(M) < 0.5  # the agent at either end of its edge row
        edges = type("Edges", (), {})()
        edges.a = np.where(mine, self_idx[owner], other)
        edges.b = np.where(mine, other, self_idx[owner])
        self.b = type("Batch", (), {})()
        self.b.edges, self.b.owner = edges, owner
        self.b.self_idx, self.b.target_idx = self_idx, target_idx
        self.b.orient = rng.choice([-1.0, 0.0, 1.0], M)
        self._released, self._lone = rng.random(M) < 0.2, rng.random(V) < 0.2
        self.mirrored = rng.random(K) < 0.2
        self.P = _floats(rng, (V, 2), 6.0, special, dyadic)
        self.Pdot = _floats(rng, (V, 2), 1.0, special, dyadic)
        if dyadic and M:  # an agent exactly on its line (height 0: neither side)
            e = rng.integers(0, M)
            k = owner[e]
            self.P[self_idx[k]] = (self.P[target_idx[k]] + self.P[other[e]]) / 2
        self.b.is_target_edge = rng.random(M) < 0.3
        self.b.d_min = np.abs(rng.normal(1.0, 0.5, M))
        self.b.d_max = self.b.d_min + np.abs(rng.normal(5.0, 2.0, M))
        Mc = int(rng.integers(0, 3 * K + 1))  # rule 10's pairs
        self.b.coll_owner = rng.integers(0, K, Mc)
        self.b.coll_a = self_idx[self.b.coll_owner]
        self.b.coll_b = rng.integers(2 * K, V, Mc)
        self.b.coll_dmin = np.abs(rng.normal(0.5, 0.2, Mc))
        self._coll_known = rng.random(Mc) < 0.7
        self.wmax = np.abs(rng.normal(1.5, 0.5, K)) + 0.1


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), K=st.integers(1, 5), M=st.integers(0, 14),
       special=st.booleans(), margins=st.booleans(), some=st.booleans(), dyadic=st.booleans())
def test_rule_11_whole_is_the_numpy_path_bit_for_bit(seed, K, M, special, margins, some,
                                                     dyadic):
    rng = np.random.default_rng(seed)
    S, C = ctl.N_ARC_POINTS, ctl.N_SPEED_CANDIDATES + 1
    f = _Batch(rng, K, M, special, dyadic)
    frac = np.linspace(0.025, 0.1, S)
    theta, w = rng.uniform(-np.pi, np.pi, K), rng.normal(0, 1.0, K)
    ix, iy = ctl.arc_integrals(theta, w, frac)
    cand = np.abs(_floats(rng, (K, C), 2.0, False))
    agents = rng.random(K) < 0.6 if some else None
    th_end = theta + w * f.horizon_s
    end = np.cos(th_end), np.sin(th_end)
    (ok_n, w_n), (ok_c, w_c) = both(lambda: f._orientation_ok(
        f.P, f.Pdot, ix, iy, cand, end, frac, agents, margins=margins))
    _same(ok_n, ok_c)
    _same(w_n, w_c)


class _Whole(_Batch):
    """A BatchController for ``_safety_filter`` whole: speeds, a fence around some agents."""

    _safety_filter = ctl.BatchController._safety_filter
    _safety_filter_compiled = ctl.BatchController._safety_filter_compiled
    _fence_ok = ctl.BatchController._fence_ok

    def __init__(self, rng, K: int, M: int, special: bool, dyadic: bool, fenced: bool) -> None:
        super().__init__(rng, K, M, special, dyadic)
        # dyadic: speeds that are multiples of 1/4 (the nominal one and the grid's), so that
        # two candidates can be equally near the nominal speed (the first one wins)
        self.vmax = (rng.integers(1, 16, K) / 4.0 if dyadic
                     else np.abs(rng.normal(2.0, 1.0, K)) + 0.1)
        self.fences = []
        if fenced:  # a square around the origin, for a random half of the agents
            half = float(rng.uniform(3.0, 12.0))
            poly = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
            self.fences = [(poly, np.flatnonzero(rng.random(K) < 0.5), 0.5)]
        self.fence_limited = np.zeros(K, dtype=bool)


def _whole_both_ways(seed: int, K: int, M: int, special: bool, dyadic: bool, fenced: bool,
                     nominal: bool):
    """``_safety_filter`` on random vehicles, edges, lines and fence, both ways: the outputs
    and the fence verdicts; asserted equal; also whether any agent needed the fallback."""
    rng = np.random.default_rng(seed)
    f = _Whole(rng, K, M, special, dyadic, fenced)
    frac = np.linspace(0.025, 0.1, ctl.N_ARC_POINTS)
    d = np.abs(_floats(rng, M, 4.0, special, dyadic)) + 0.1
    theta, w = rng.uniform(-np.pi, np.pi, K), rng.normal(0, 1.0, K)
    v_nom = np.abs(_floats(rng, K, 2.0, False, dyadic))
    skip = rng.random(K) < 0.2

    def run():
        f.fence_limited = np.zeros(K, dtype=bool)
        rows = f._limit_rows(f.P, f.Pdot, d, frac)
        out = f._safety_filter(f.P, f.Pdot, rows, frac, theta, v_nom, w, skip, nominal)
        return out, f.fence_limited.copy()

    (a, fa), (b, fb) = both(run)
    _same_each(a, b)
    _same(fa, fb)
    moving = ~skip & ~a[1]
    return bool(np.any(a[1])), bool(np.any(moving & (a[0] == v_nom))), \
        bool(np.any(moving & (a[0] != v_nom)))


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), K=st.integers(1, 5), M=st.integers(0, 14),
       special=st.booleans(), dyadic=st.booleans(), fenced=st.booleans(),
       nominal=st.booleans())
def test_the_safety_filter_whole_is_the_numpy_path_bit_for_bit(seed, K, M, special, dyadic,
                                                               fenced, nominal):
    _whole_both_ways(seed, K, M, special, dyadic, fenced, nominal)


def test_the_safety_filter_cases_reach_the_fallback_and_the_choice():
    """The random cases above have agents with no safe speed (the fallback's ranking) and
    with one (the choice nearest the nominal speed), the nominal speed itself (the kernel
    evaluates it first, and the other candidates only for the agents it does not keep safe)
    and another: else they prove little."""
    cases = [_whole_both_ways(seed, 4, 10, False, False, seed % 2 == 0, True)
             for seed in range(40)]
    needed, nominal, other = (list(x) for x in zip(*cases))
    assert any(needed) and not all(needed), needed
    assert any(nominal) and any(other), (nominal, other)


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), K=st.integers(1, 5), M=st.integers(0, 14),
       special=st.booleans(), dyadic=st.booleans())
def test_the_input_checks_are_the_numpy_path_bit_for_bit(seed, K, M, special, dyadic):
    rng = np.random.default_rng(seed)
    f = _Batch(rng, K, M, special, dyadic)
    if dyadic and M:  # an edge of length 0 (coincident vehicles)
        e = int(rng.integers(0, M))
        f.P[f.b.edges.a[e]] = f.P[f.b.edges.b[e]]
    theta = np.where(rng.random(K) < 0.2, np.nan, rng.uniform(-np.pi, np.pi, K))
    a0 = _floats(rng, (K, 2), 0.5, special)

    def run():
        out = ctl.BatchController._validate(f, f.P, f.Pdot, theta, a0)
        return (*out, f._coll_known.copy())

    _same_each(*both(run))


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), K=st.integers(1, 5), M=st.integers(0, 14),
       special=st.booleans(), dyadic=st.booleans())
def test_the_mirror_test_is_the_numpy_path_bit_for_bit(seed, K, M, special, dyadic):
    rng = np.random.default_rng(seed)
    f = _Batch(rng, K, M, special, dyadic)
    f.b.restores = rng.random(M) < 0.7
    was = f.mirrored.copy()
    act, skip = rng.random(K) < 0.8, rng.random(K) < 0.2
    with np.errstate(all="ignore"):
        P = np.where(np.isfinite(f.P), f.P, 0.0)  # rule 13 sees the checked rows
    if special:  # coordinates so large that a height overflows to an infinity
        P[rng.random(P.shape[0]) < 0.3] *= 1e300

    def run():
        f.mirrored = was.copy()
        return (*ctl.BatchController._mirrored(f, P, act, skip), f.mirrored.copy())

    _same_each(*both(run))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), K=st.integers(1, 5), M=st.integers(0, 14),
       special=st.booleans(), dyadic=st.booleans())
def test_the_limit_rows_are_the_numpy_path_bit_for_bit(seed, K, M, special, dyadic):
    rng = np.random.default_rng(seed)
    f = _Batch(rng, K, M, special, dyadic)
    d = np.abs(_floats(rng, M, 4.0, special, dyadic))
    frac = np.linspace(0.025, 0.1, ctl.N_ARC_POINTS)
    a, b = both(lambda: f._limit_rows(f.P, f.Pdot, d, frac))
    for name in ("own", "rel", "vel", "frac", "d", "lo", "hi", "d_min", "d_max", "travel"):
        _same(getattr(a, name), getattr(b, name))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), K=st.integers(1, 8), special=st.booleans())
def test_the_kalman_step_is_predict_then_update_bit_for_bit(seed, K, special):
    rng = np.random.default_rng(seed)
    x = _floats(rng, (K, 2, 2), 10.0, special)
    P = np.abs(_floats(rng, (K, 2, 3), 0.5, special))
    dt, q = np.abs(rng.normal(0, 0.1, K)), np.abs(rng.normal(0, 1.0, K))
    z, hv = _floats(rng, (K, 2, 2), 10.0, special), rng.random(K) < 0.5
    r_pos, r_vel = np.abs(rng.normal(0.1, 0.05, K)), np.abs(rng.normal(0.2, 0.05, K))
    with np.errstate(all="ignore"):
        xp, Pp = est.predict(x, P, dt, q)
        want = est.update(xp, Pp, z, hv, r_pos, r_vel)
        got = kernels.MODULE.load().filter_step(x, P, dt, q, z, hv, r_pos, r_vel)
    for a, b in zip(want, got):
        _same(a, b)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), K=st.integers(1, 5), n=st.integers(1, 60))
def test_tracks_fed_the_same_measurements_end_the_same(seed, K, n):
    """In order, late (replayed), too old, gated, restarted, NaN: every array the same."""
    _tracks_both_ways(seed, K, n)


def _tracks_both_ways(seed: int, K: int, n: int) -> est.Tracks:
    """K tracks fed n rounds of random measurements on each path: every array the same."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.exponential(0.05, (n, K)), axis=0) - rng.exponential(0.1, (n, K)) * (
        rng.random((n, K)) < 0.2)  # some late
    again = np.flatnonzero(rng.random(n) < 0.1)
    t[again[again > 0]] = t[again[again > 0] - 1]  # and some stamped as the one before
    z = rng.normal(0, 1.0, (n, K, 2, 2)) + np.where(rng.random((n, K, 1, 1)) < 0.05, 50.0, 0.0)
    z[rng.random((n, K)) < 0.02] = np.nan
    z[n // 2:, rng.random(K) < 0.5] += 100.0  # a real jump: rejected, then restarted
    hv = rng.random((n, K)) < 0.5

    def feed():
        tr = est.make_tracks(np.full(K, 1.0), np.full(K, 0.05), np.full(K, 0.1),
                             np.full(K, 3.0))
        seen = [tr.estimate(t[0].max())]  # before any measurement: NaN and inf
        for i in range(n):
            pick = np.flatnonzero(rng_pick[i])
            tr.add(pick, t[i, pick], z[i, pick], hv[i, pick])
            seen.append(tr.estimate(now[i]))  # per track, some before their newest, some NaN
        seen.append(tr.estimate(float(t.max()) + 0.3))  # one time for all
        return tr, seen

    rng_pick = rng.random((n, K)) < 0.7
    now = t + rng.normal(0.05, 0.1, (n, K))
    now[rng.random((n, K)) < 0.05] = np.nan
    (a, seen_a), (b, seen_b) = both(feed)
    for ea, eb in zip(seen_a, seen_b):
        for x, y in zip(ea, eb):
            _same(x, y)
    for f in dataclasses.fields(a):
        _same(getattr(a, f.name), getattr(b, f.name))
    for name in ("t", "x", "P", "ht", "hz", "hv", "hx", "hcov", "head", "n", "accepted",
                 "rejected", "replayed", "too_old", "restarts", "streak"):
        _same(getattr(a, name), getattr(b, name))
    return a


def test_the_track_histories_cover_every_branch():
    """The random histories above reach each branch at least once (else they prove little)."""
    seen = {"rejected": 0, "replayed": 0, "too_old": 0, "restarts": 0}
    for seed in range(30):
        tr = _tracks_both_ways(seed, 4, 60)
        for name in seen:
            seen[name] += int(getattr(tr, name).sum())
    assert all(v > 0 for v in seen.values()), seen


def _own_fix_both_ways(seed: int, K: int, n: int):
    """n periods of random own reports (steady motion, jumps, gaps, NaN and inf, freezes of
    our own loop, fix types, accuracies) through OwnFix both ways; every state after every
    step the same. Returns the causes seen and the reports rejected."""
    from swarm.onboard import ownfix

    rng = np.random.default_rng(seed)
    seen = set()
    configured = np.abs(rng.normal(0.3, 0.2, K))
    gates = [ownfix.OwnFix(configured.copy()) for _ in range(2)]
    pos, now = rng.normal(0.0, 5.0, (K, 2)), 100.0
    glitch_left, offset = 0, np.zeros((K, 2))
    for _ in range(n):
        now += 0.05 if rng.random() < 0.9 else float(rng.choice([0.6, 2.5, 0.0, -0.1]))
        vel = rng.normal(0.0, 1.5, (K, 2))
        pos = pos + vel * 0.05
        if glitch_left == 0 and rng.random() < 0.03:  # a receiver off by metres for 3 s
            glitch_left, offset = 60, rng.normal(0.0, 20.0, (K, 2))
        glitch_left = max(glitch_left - 1, 0)
        z = pos + np.where(rng.random((K, 1)) < 0.1, rng.normal(0.0, 20.0, (K, 2)), 0.0) + \
            (offset if glitch_left else 0.0)
        z = np.where(rng.random((K, 2)) < 0.05, rng.choice([np.nan, np.inf]), z)
        v = np.where(rng.random((K, 2)) < 0.05, rng.choice([np.nan, np.inf, -np.inf]), vel)
        age = np.where(rng.random(K) < 0.1, np.nan, rng.uniform(0.0, 0.1, K))
        t = now - np.where(np.isfinite(age), age, 0.0)
        fix = rng.choice([-1, 0, 2, 3, 3, 3, 6], K)
        acc = np.where(rng.random(K) < 0.3, np.nan, np.abs(rng.normal(0.4, 0.4, K)))
        use_now = rng.random() < 0.9
        causes = []
        for compiled, g in zip((False, True), gates):
            kernels.use(compiled)
            with np.errstate(all="ignore"):
                causes.append(g.step(t, z[:, 0], z[:, 1], v[:, 0], v[:, 1], fix, acc,
                                     np.full(K, now) if use_now else None))
        kernels._state.clear()
        _same(*causes)
        for name in ("xy", "v", "t", "rejecting_since", "jump_m", "rejected", "cause",
                     "last_step", "settle_until"):
            _same(getattr(gates[0], name), getattr(gates[1], name))
        seen |= set(causes[0].tolist())
    return seen, int(gates[0].rejected.sum())


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), K=st.integers(1, 6))
def test_the_own_fix_gate_is_the_numpy_path_bit_for_bit(seed, K):
    _own_fix_both_ways(seed, K, 60)


def test_the_own_fix_histories_reach_every_cause():
    seen, rejected = set(), 0
    for seed in range(10):
        s, r = _own_fix_both_ways(seed, 4, 80)
        seen |= s
        rejected += r
    assert seen == {0, 1, 2, 3} and rejected > 0, (seen, rejected)


class _Heading:
    """The parts of a BatchController that rule 4 reads: its agents' heading constants, limits
    and recovery memory."""

    _heading = ctl.BatchController._heading

    def __init__(self, rng, K: int) -> None:
        self.b = type("Batch", (), {})()
        self.b.heading = type("Heading", (), {})()
        self.b.heading.e_bar = rng.uniform(0.3, 1.5, K)
        self.b.heading.kh1 = rng.uniform(0.1, 2.0, K)
        self.b.heading.kh2 = rng.uniform(0.1, 2.0, K)
        self.wmax = rng.uniform(0.2, 3.0, K)
        self.vmax = rng.uniform(0.5, 5.0, K)
        self.wacc = np.where(rng.random(K) < 0.3, np.inf, rng.uniform(0.5, 10.0, K))
        self.recovering = rng.random(K) < 0.3


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), K=st.integers(1, 8), special=st.booleans())
def test_the_heading_law_is_the_numpy_path_bit_for_bit(seed, K, special):
    """Rule 4 from the commanded velocity on: inside the bound, in recovery, at the ramp's cap,
    saturated, u near zero; NaN and inf where a bad input would put them."""
    rng = np.random.default_rng(seed)
    f = _Heading(rng, K)
    u = _floats(rng, (K, 2), 2.0, special) * np.where(rng.random((K, 1)) < 0.1, 1e-13, 1.0)
    du = _floats(rng, (K, 2), 3.0, special)
    theta = np.where(rng.random(K) < 0.1 if special else np.zeros(K, bool), np.nan,
                     rng.uniform(-np.pi, np.pi, K))
    act = rng.random(K) < 0.8
    was = f.recovering.copy()

    def run():
        f.recovering = was.copy()
        return (*f._heading(u, du, theta, act), f.recovering.copy())

    _same_each(*both(run))


def test_the_kernels_divide_as_numpy_does_by_zero():
    """Compiled code raises ZeroDivisionError where numpy gives an infinity or NaN: the kernels'
    divisions that can meet a zero go through ``_div`` (plain Python, compiled as it is)."""
    values = [1.5, -1.5, 0.0, -0.0, np.inf, -np.inf, np.nan]
    for a in values:
        for b in [0.0, -0.0, 2.0, -2.0, np.inf, np.nan]:
            with np.errstate(all="ignore"):
                want = np.float64(a) / np.float64(b)
            got = kernels._div(a, b)
            assert (np.isnan(want) and np.isnan(got)) or (
                got == want and np.signbit(got) == np.signbit(want)), (a, b, got, want)


def test_the_kernels_maximum_minimum_clip_and_sign_are_numpys_on_zeros_and_nan():
    """numpy's maximum and minimum give the second argument where the two are equal (zeros of
    either sign), the first NaN; its clip keeps x where it equals a bound; its sign is 0 for
    either zero. The kernels' helpers (plain Python, compiled as they are) do the same."""
    values = [1.5, -1.5, 0.0, -0.0, np.inf, -np.inf, np.nan]

    def same(got, want):
        return (np.isnan(want) and np.isnan(got)) or (
            got == want and np.signbit(got) == np.signbit(want))

    for a in values:
        assert same(kernels._sign(a), np.sign(np.float64(a))), a
        for b in values:
            for mine, theirs in ((kernels._maximum, np.maximum), (kernels._minimum, np.minimum)):
                assert same(mine(a, b), theirs(np.float64(a), np.float64(b))), (mine, a, b)
            if not np.isnan(b):
                assert same(kernels._clip(a, -abs(b), abs(b)),
                            np.clip(np.float64(a), -abs(b), abs(b))), (a, b)


class _Command:
    """The parts of a BatchController that rules 1-3 read: its agents' edges, funnel clocks and
    bounds, speed limits and command memory."""

    _command = ctl.BatchController._command
    _feedforward = ctl.BatchController._feedforward
    _command_rate = ctl.BatchController._command_rate
    _managed_funnel = ctl.BatchController._managed_funnel
    _advance_clocks = ctl.BatchController._advance_clocks

    def __init__(self, rng, K: int, M: int, dyadic: bool) -> None:
        V = 3 * K
        owner = np.sort(rng.integers(0, K, M))
        other = rng.integers(K, V, M)  # a neighbour's or the target's row
        mine = rng.random(M) < 0.5
        self.b = type("Batch", (), {})()
        self.b.owner, self.b.n_vertices = owner, V
        self.b.self_idx, self.b.target_idx = np.arange(K), K + np.arange(K)
        a = np.where(mine, owner, other)
        bb = np.where(mine, other, owner)
        d_star = np.round(rng.uniform(1.0, 6.0, M) * 4) / 4 if dyadic else rng.uniform(1, 6, M)
        beta0 = np.round(rng.uniform(1.0, 4.0, M) * 4) / 4 if dyadic else rng.uniform(1, 4, M)
        self.params = law.EdgeParams(a, bb, d_star, rng.uniform(0.5, 20.0, M),
                                     rng.uniform(0.5, 20.0, M), rng.uniform(0.0, 2.0, M),
                                     beta0, beta0 / 8, rng.uniform(0.1, 2.0, M))
        self.lim = type("Limits", (), {"dt_s": float(rng.choice([0.05, 0.02, 0.1]))})()
        self.vmax = rng.uniform(0.5, 4.0, K)
        # at tau = 0 beta is beta0 exactly: an edge's error on the funnel's bound divides by 0
        self.funnel = type("Funnel", (), {})()
        self.funnel.tau = np.where(rng.random(M) < 0.5, 0.0, rng.uniform(0.0, 30.0, M))
        self.u_prev = np.where(rng.random((K, 1)) < 0.3, np.nan, rng.normal(0.0, 1.0, (K, 2)))
        self.du_rate = rng.normal(0.0, 0.5, (K, 2))
        self._released = rng.random(M) < 0.2


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), K=st.integers(1, 5), M=st.integers(0, 12),
       special=st.booleans(), dyadic=st.booleans())
def test_the_law_and_its_command_are_the_numpy_path_bit_for_bit(seed, K, M, special, dyadic):
    """Rules 1-3 from the funnel's bounds on: inside the funnel, on its bound (a division by
    zero), beyond it, released edges, a target faster than the speed cap, the first period."""
    rng = np.random.default_rng(seed)
    f = _Command(rng, K, M, dyadic)
    V = 3 * K
    Pc = _floats(rng, (V, 2), 4.0, False, dyadic)
    Pdc = _floats(rng, (V, 2), 1.5, special, dyadic) * np.where(rng.random((V, 1)) < 0.2, 5, 1)
    p = f.params
    rel = Pc[p.a] - Pc[p.b]
    d = np.hypot(rel[:, 0], rel[:, 1])
    if dyadic and M:  # some edges exactly on the funnel's upper bound at tau = 0
        on = (f.funnel.tau == 0.0) & (rng.random(M) < 0.5)
        xo = np.where(on, (d * d - p.d_star * p.d_star) / p.beta0, p.xi_over)
        f.params = p = dataclasses.replace(p, xi_over=np.where(xo > 0, xo, p.xi_over))
    if np.any(f._released):
        f.params = p = dataclasses.replace(p, k=np.where(f._released, 0.0, p.k))
    act = rng.random(K) < 0.8
    was = f.u_prev.copy(), f.du_rate.copy()

    def run():
        f.u_prev, f.du_rate = was[0].copy(), was[1].copy()
        return (*f._command(Pc, Pdc, d, p, f._released, act), f.u_prev.copy(),
                f.du_rate.copy())

    _same_each(*both(run))


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), K=st.integers(1, 5), M=st.integers(0, 12),
       dyadic=st.booleans())
def test_the_funnels_guard_and_clocks_are_the_numpy_path_bit_for_bit(seed, K, M, dyadic):
    """Rule 1: first steps, edges at and beyond the guard (re-initialised), limited and
    inactive agents, released edges; ten periods in a row, every state after each the same."""
    rng = np.random.default_rng(seed)
    f = _Command(rng, K, M, dyadic)
    f.b.edges = f.params
    f.b.d_min = f.params.d_star * rng.uniform(0.2, 0.9, M)
    f.b.d_max = f.params.d_star * rng.uniform(1.1, 3.0, M)
    f.b.mu = 0.5
    f.funnel = ctl.FunnelState(np.ones(M), np.ones(M), np.zeros(M), rng.random(M) < 0.5)
    f.reinit_count, f.relaxed_s = np.zeros(K, dtype=int), np.zeros(K)
    steps = [(f.params.d_star * rng.uniform(0.5, 1.6, M), rng.random(K) < 0.8,
              rng.random(K) < 0.3, rng.random(K) < 0.8) for _ in range(10)]
    start = dataclasses.replace(f.funnel)

    def run():
        f.funnel = dataclasses.replace(start)
        f.reinit_count, f.relaxed_s = np.zeros(K, dtype=int), np.zeros(K)
        out = []
        for d, ok, limited, act in steps:
            reinit, params = f._managed_funnel(d, ok)
            paused = f._advance_clocks(d, limited, act)
            out += [reinit, params.xi_under, params.xi_over, paused, f.funnel.tau.copy(),
                    f.funnel.initialised.copy(), f.reinit_count.copy(), f.relaxed_s.copy()]
        return out

    _same_each(*both(run))


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), K=st.integers(1, 8), special=st.booleans())
def test_the_controllers_verdict_and_status_are_the_numpy_path_bit_for_bit(seed, K, special):
    """The step's end: each reason from before and from the filter, rules 12 and 13, the
    fallback's zero command, the limits, a speed scale of exactly 1, every status."""
    rng = np.random.default_rng(seed)
    reason = rng.choice(np.array(list(ctl.Reason), dtype=np.int64), K) * (rng.random(K) < 0.5)
    flags = [rng.random(K) < 0.3 for _ in range(8)]
    unsafe, back, mirror, turn_sat, v_sat, filtered, rec, paused = flags
    v, w, e = (_floats(rng, K, 2.0, special) for _ in range(3))
    s_speed = rng.choice([0.5, 1.0, 1.5, np.nan if special else 0.0], K)
    c = ctl.BatchController

    def run():
        r = reason.copy()
        out = c._verdict(None, r, unsafe, back, mirror, v, w, s_speed, turn_sat, v_sat,
                         filtered, rec)
        return (*out, r, *c._status(None, out[3], paused, rec, r, out[2], e))

    _same_each(*both(run))


def _core(seed: int, copters: bool = False):
    """A BatchCore of two scenarios (paper.toml, its field version; copters if asked), its
    flight phases, liveliness, departures and start times at random."""
    from swarm.config import load_scenario
    from swarm.onboard.core import BatchCore
    from swarm.scenario import build

    rng = np.random.default_rng(seed)
    models = []
    for name in ("paper.toml", "paper-field.toml"):
        sc = load_scenario(ROOT / "configs" / name)
        sc = dataclasses.replace(sc, vehicle=dataclasses.replace(sc.vehicle,
                                                                 control_rate_hz=20.0))
        models.append(build(sc))
    core = BatchCore([(m, list(range(m.n))) for m in models])
    K, T = core.K, core.tracks.size
    if copters:
        core.copter = rng.random(K) < 0.7
        core.layer = rng.uniform(0.0, 20.0, K)
        core.max_climb = rng.uniform(0.5, 3.0, K)
    core.phase = rng.integers(0, 7, K).astype(np.int8)
    core.left = rng.random(T) < 0.2
    core.departed = rng.random(T) < 0.2
    core.go_at = np.where(rng.random(K) < 0.5, -np.inf, rng.uniform(0.0, 20.0, K))
    core.track_coll_only = rng.random(T) < 0.3
    return core, rng


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), dyadic=st.booleans())
def test_the_onboard_policy_is_the_numpy_path_bit_for_bit(seed, dyadic):
    """Track states, hold causes, ages and the tracks coasted: never seen, stale at exactly
    its limit, left, coasting at exactly COAST_AFTER_S, the own fix's hold."""
    core, rng = _core(seed)
    K, T = core.K, core.tracks.size
    core.tracks.n = np.where(rng.random(T) < 0.2, 0, rng.integers(1, 5, T))
    # dyadic: stamps and ages multiples of 1/16 s, so that ages meet the limits exactly
    t = rng.integers(0, 160, T) / 16 if dyadic else rng.uniform(0.0, 10.0, T)
    core.tracks.t = np.where(rng.random(T) < 0.05, -np.inf, t)
    now_t = core.tracks.t + (rng.integers(0, 32, T) / 16 if dyadic else rng.exponential(0.5, T))
    now_t = np.where(rng.random(T) < 0.05, np.nan, now_t)
    own_fix = rng.integers(0, 4, K).astype(np.int8) * (rng.random(K) < 0.3)
    _same_each(*both(lambda: core._policy(now_t, own_fix.astype(np.int8))))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), aged=st.booleans())
def test_the_onboard_gate_is_the_numpy_path_bit_for_bit(seed, aged):
    """Who is commanded: every hold cause, the start time's, an own state at exactly its age
    limit, NaN and inf ages, every phase, departed neighbours' released edges."""
    import types

    from swarm.onboard.core import OWN_STALE_S

    core, rng = _core(seed)
    K = core.K
    hold = rng.integers(0, 6, K).astype(np.int8) * (rng.random(K) < 0.5).astype(np.int8)
    now = rng.uniform(0.0, 20.0, K)
    core.go_at = np.where(rng.random(K) < 0.3, now, core.go_at)  # starting exactly now
    age = rng.choice([0.0, 0.01, OWN_STALE_S, 0.7, np.nan, np.inf], K)
    inp = types.SimpleNamespace(link_ok=rng.random(K) < 0.8, own_age=age if aged else None)
    own_fix = rng.integers(0, 4, K).astype(np.int8)
    _same_each(*both(lambda: core._gate(inp, hold.copy(), now, own_fix)))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), special=st.booleans())
def test_the_onboard_setpoints_are_the_numpy_path_bit_for_bit(seed, special):
    """What is sent: the controller's or the hold's command, copters' climb within its limit
    (at exactly it, NaN heights), streamed in the phases that stream."""
    core, rng = _core(seed, copters=True)
    K = core.K
    out = ctl.BatchOutput(_floats(rng, K, 2.0, special), _floats(rng, K, 1.0, special),
                          rng.integers(0, 4, K), rng.integers(0, 8, K),
                          _floats(rng, K, 1.0, special), np.zeros(K, bool), np.zeros(K, bool),
                          np.zeros(K, bool))
    active = rng.random(K) < 0.5
    held = ~active & (rng.random(K) < 0.5)
    fresh = rng.random(K) < 0.8
    hv, hw = _floats(rng, K, 1.0, special), _floats(rng, K, 1.0, special)
    z = core.layer - np.where(rng.random(K) < 0.2, core.max_climb, rng.normal(0.0, 3.0, K))
    z = np.where(special & (rng.random(K) < 0.2), np.nan, z)
    _same_each(*both(lambda: core._setpoints(out, active, held, fresh, hv, hw, z)))


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 6), pilot=st.booleans())
def test_the_flight_cycle_is_the_numpy_path_bit_for_bit(seed, n, pilot):
    """n periods of every operator action in every phase, rovers and copters on the ground and
    in the air, at their layer or not (at exactly its tolerance), armed, guided, refused
    requests and their retries, a pilot's mode (or none reported)."""
    from swarm.onboard import phase as ph
    from swarm.onboard.core import BatchInputs

    rng = np.random.default_rng(seed)
    core, _ = _core(seed, copters=True)
    K = core.K
    first = core.phase.copy()
    periods = []
    for _ in range(n):
        z = core.layer - rng.choice([0.0, ph.LAYER_TOLERANCE_M, 1.0, 5.0], K)
        periods.append(dict(
            action=rng.integers(0, 6, K) * (rng.random(K) < 0.4), failed=rng.random(K) < 0.3,
            z=z, landed=rng.random(K) < 0.5, armed=rng.random(K) < 0.7,
            guided=rng.random(K) < 0.7, pilot=(rng.random(K) < 0.2) if pilot else None))

    def run():
        core.phase = first.copy()
        core.engage_left = np.zeros(K, dtype=np.int8)
        out = []
        for p in periods:
            inp = BatchInputs(now=0.0, x=np.zeros(K), y=np.zeros(K), heading=np.zeros(K),
                              link_ok=np.ones(K, bool), armed=p["armed"], guided=p["guided"],
                              pilot=p["pilot"])
            out += [*core._flight_cycle(inp, p["action"], p["failed"], p["z"], p["landed"]),
                    core.phase.copy(), core.engage_left.copy()]
        return out

    _same_each(*both(run))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 4), given_all=st.booleans())
def test_the_onboard_observations_are_the_numpy_path_bit_for_bit(seed, n, given_all):
    """n periods of messages into the tracks: several to one track in a period (rounds), late
    ones, clock offsets, reported accuracies (NaN: none), departures, liveliness; or only
    what must be given."""
    from swarm.onboard.core import BatchInputs

    rng = np.random.default_rng(seed)
    T = _core(seed)[0].tracks.size
    periods = []
    for p in range(n):
        J = int(rng.integers(0, 2 * T))
        k = rng.integers(0, T, J)
        kw = dict(obs_track=k, obs_t=p + rng.uniform(-0.3, 0.05, J),
                  obs_z=rng.normal(0.0, 5.0, (J, 2, 2)), obs_has_vel=rng.random(J) < 0.7,
                  left=rng.integers(0, T, int(rng.integers(0, 3))),
                  joined=rng.integers(0, T, int(rng.integers(0, 3))))
        if given_all:
            kw.update(offsets=rng.normal(0.0, 0.01, T), obs_formation=rng.random(J) < 0.8,
                      obs_std=np.where(rng.random(J) < 0.3, np.nan, rng.uniform(0.0, 0.2, J)))
        periods.append(kw)

    def run():
        core, _ = _core(seed)
        none = np.zeros(core.K)
        for kw in periods:
            core._observe(BatchInputs(now=0.0, x=none, y=none, heading=none, armed=none,
                                      guided=none, link_ok=none, **kw))
        tr = core.tracks
        return (tr.t, tr.x, tr.P, tr.n, tr.accepted, tr.rejected, tr.replayed, tr.too_old,
                tr.r_pos, core.left, core.departed)

    _same_each(*both(run))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), carry=st.booleans(), special=st.booleans())
def test_the_onboard_vertices_are_the_numpy_path_bit_for_bit(seed, carry, special):
    """The controller's vertex arrays: own positions carried to now (at exactly the limit, from
    no fix yet, stamps ahead of now), the tracks' estimates, coasted tracks (their intents
    said or not)."""
    import types

    from swarm.onboard.core import OWN_STALE_S

    core, rng = _core(seed)
    K, T = core.K, core.tracks.size
    tr = core.tracks
    tr.n = np.where(rng.random(T) < 0.2, 0, 1)
    tr.t = rng.integers(0, 160, T) / 16
    tr.x = _floats(rng, (T, 2, 2), 5.0, False)  # finite: the tracks take finite messages only
    tr.P = np.abs(_floats(rng, (T, 2, 3), 0.5, False))
    core.intent = np.where(rng.random((T, 5)) < 0.3, np.nan, rng.uniform(0.0, 2.0, (T, 5)))
    own = core.own
    own.xy = _floats(rng, (K, 2), 10.0, special)
    own.v = _floats(rng, (K, 2), 2.0, special)
    own.t = np.where(rng.random(K) < 0.2, -np.inf, rng.integers(0, 160, K) / 16)
    now = own.t + rng.choice([0.0, 1 / 16, OWN_STALE_S, 1.0, -0.25], K)
    now = np.where(np.isfinite(now), now, 5.0)
    now_t = now[core.track_owner]
    age = now_t - tr.t
    coasting = rng.random(T) < 0.3
    inp = types.SimpleNamespace(own_age=np.zeros(K) if carry else None)
    _same_each(*both(lambda: core._vertices(inp, coasting, age, now_t, now)))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 12), special=st.booleans())
def test_the_own_heading_carried_to_now_is_the_numpy_path_bit_for_bit(seed, n, special):
    """n periods of own reports: turning through +-pi (at exactly pi), repeated stamps (gap 0),
    reports TURN_RATE_GAP_S apart, NaN and inf headings and ages."""
    import types

    from swarm.onboard.core import TURN_RATE_GAP_S

    rng = np.random.default_rng(seed)
    K = 5
    steps = []
    now = np.zeros(K)
    for _ in range(n):
        now = now + rng.choice([0.0, 1 / 16, TURN_RATE_GAP_S, 1.0], K)  # exact sums
        h = rng.choice([np.pi, -np.pi, 0.0, 3.0, -3.0, 7.0], K) + (
            0.0 if rng.random() < 0.5 else rng.normal(0.0, 1.0, K))
        age = rng.choice([0.0, 1 / 32, 0.5, 0.75], K)
        if special:
            h = np.where(rng.random(K) < 0.2, rng.choice([np.nan, np.inf, -np.inf], K), h)
            age = np.where(rng.random(K) < 0.2, rng.choice([np.nan, np.inf], K), age)
        steps.append((types.SimpleNamespace(heading=h, own_age=age), now.copy()))

    def run():
        core, _ = _core(seed)
        core.K = K
        core._head, core._head_t, core._head_w = (np.full(K, np.nan), np.full(K, -np.inf),
                                                  np.zeros(K))
        out = [core._own_now(inp, t) for inp, t in steps]
        return (*out, core._head, core._head_t, core._head_w)

    _same_each(*both(run))


def test_the_deployed_simulator_runs_the_same_both_ways():
    """Random scenarios (3-10 vehicles, every vehicle response), 15 s as one batch."""
    import tempfile

    from swarm.config import load_scenario
    from swarm.scenario import build
    from swarm.sim import deployed, montecarlo

    with tempfile.TemporaryDirectory() as tmp:
        scenarios = [load_scenario(p) for p in montecarlo.generate(12, 7, Path(tmp))]
    models = [build(dataclasses.replace(
        sc, vehicle=dataclasses.replace(sc.vehicle, control_rate_hz=20.0))) for sc in scenarios]
    for response in deployed.VEHICLES.values():
        a, b = both(lambda r=response: deployed.simulate_deployed_many(models, 15.0,
                                                                         response=r))
        for ra, rb in zip(a, b):
            _same(ra.traj.p, rb.traj.p)
            _same(ra.traj.v, rb.traj.v)
            assert ra.checks == rb.checks


def test_swarm_kernels_numpy_forces_the_numpy_path():
    code = "from swarm.core import kernels; print(kernels.get() is None)"
    run = lambda env: subprocess.run(  # noqa: E731
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120,
        check=True, env=env).stdout.strip()
    import os

    assert run({**os.environ, "SWARM_KERNELS": "numpy"}) == "True"
    assert run({k: v for k, v in os.environ.items() if k != "SWARM_KERNELS"}) == "False"


def test_kernels_that_cannot_be_loaded_leave_the_numpy_path_and_say_so(monkeypatch, caplog):
    def broken():
        raise OSError("read-only file system")

    monkeypatch.setattr(kernels.MODULE, "load", broken)
    monkeypatch.setattr(kernels.compiled, "numba_installed", lambda: True)
    kernels._state.clear()
    try:
        with caplog.at_level("WARNING", logger="swarm.core.kernels"):
            assert kernels.get() is None
        assert "read-only file system" in caplog.text and "numpy computes the same" in caplog.text
    finally:
        kernels._state.clear()
