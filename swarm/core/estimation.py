"""Constant-velocity Kalman tracks of neighbours and the target, batched over K tracks.

Model per track, per axis (east, north): state [position, velocity] (m, m/s), transition
F = [[1, dt], [0, 1]], discrete white-noise acceleration Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]],
measurements of position (H = [1, 0]) or of position and velocity (H = I), R diagonal. F, Q, H,
R and the initial P are block-diagonal per axis, so the 4-state filter over [x, vx, y, vy] is
exactly two 2-state filters; they are written here in closed form with elementwise arithmetic
only (no matrix products, no reductions across tracks). A track computed alone and the same
track inside a batch of thousands therefore give bit-identical estimates, which is what lets the
deployed simulator and the onboard agent share this code. ``tests/unit/test_estimation.py``
checks every step against filterpy's ``KalmanFilter`` on the 4-state form (to 1e-9). Where numba
is installed, ``swarm.core.kernels`` runs the same arithmetic compiled (the filter, the gate,
the ring), bit for bit; the out-of-sequence replay stays here.

Each measurement carries its own timestamp (the sender's clock, corrected by the caller):
the filter predicts by the true dt; a measurement older than the newest one applied is
inserted in time order and the newer ones are replayed (out-of-sequence handling, exact); one
older than the whole history buffer is dropped (``too_old``). Innovations beyond the chi-square
gate are rejected; after ``MAX_CONSECUTIVE_REJECTS`` in a row the track restarts from the new
measurement (a real jump, not an outlier). No clock reads: time is an argument.

Array layout, stated once: x (K, 2, 2) = [track, axis, (position, velocity)];
P (K, 2, 3) = [track, axis, (P_pp, P_pv, P_vv)]; times (K,) seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm.core import kernels

GATE_POS = 18.42  # chi^2(2) at 99.99 %
GATE_POS_VEL = 23.51  # chi^2(4) at 99.99 %
MAX_CONSECUTIVE_REJECTS = 3  # then the track restarts from the new measurement
HISTORY = 16  # measurements kept per track for out-of-sequence replay


# ---------------------------------------------------------------- the filter equations


def predict(x: np.ndarray, P: np.ndarray, dt: np.ndarray,
            q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x' = F x, P' = F P F^T + Q for dt (K,) seconds, per axis; x (K, 2, 2), P (K, 2, 3)."""
    dt = np.asarray(dt, dtype=float)[:, None]
    q = np.asarray(q, dtype=float)[:, None]
    pp, pv, vv = P[..., 0], P[..., 1], P[..., 2]
    xn = np.empty_like(x)
    xn[..., 0] = x[..., 0] + dt * x[..., 1]  # p + dt v
    xn[..., 1] = x[..., 1]
    Pn = np.empty_like(P)
    Pn[..., 0] = pp + dt * (2.0 * pv + dt * vv) + q * dt * dt * dt / 3.0
    Pn[..., 1] = pv + dt * vv + q * dt * dt / 2.0
    Pn[..., 2] = vv + q * dt
    return xn, Pn


def update(x: np.ndarray, P: np.ndarray, z: np.ndarray, has_vel: np.ndarray,
           r_pos: np.ndarray, r_vel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Kalman update with z (K, 2, 2) = [axis, (position, velocity)]; where ``has_vel`` is
    False only the position is used. Returns (x+, P+, d2) with d2 (K,) the squared Mahalanobis
    distance of the innovation (summed over the independent axes)."""
    hv = np.asarray(has_vel, dtype=bool)[:, None]
    rp2 = (np.asarray(r_pos, dtype=float) ** 2)[:, None]
    rv2 = (np.asarray(r_vel, dtype=float) ** 2)[:, None]
    pp, pv, vv = P[..., 0], P[..., 1], P[..., 2]
    yp = z[..., 0] - x[..., 0]
    yv = np.where(hv, z[..., 1] - x[..., 1], 0.0)
    # S = H P H^T + R; position only: S = pp + rp2; position and velocity: 2x2
    s00 = pp + rp2
    s01 = np.where(hv, pv, 0.0)
    s11 = np.where(hv, vv + rv2, 1.0)
    det = s00 * s11 - s01 * s01
    i00, i01, i11 = s11 / det, -s01 / det, s00 / det  # S^-1
    d2 = yp * (i00 * yp + i01 * yv) + yv * (i01 * yp + i11 * yv)
    # K = P H^T S^-1 (columns for the position and the velocity innovation)
    k_pp = pp * i00 + pv * i01
    k_pv = np.where(hv, pp * i01 + pv * i11, 0.0)
    k_vp = pv * i00 + vv * i01
    k_vv = np.where(hv, pv * i01 + vv * i11, 0.0)
    xn = np.empty_like(x)
    xn[..., 0] = x[..., 0] + k_pp * yp + k_pv * yv
    xn[..., 1] = x[..., 1] + k_vp * yp + k_vv * yv
    # P+ = (I - K H) P, with H = [1 0] or I
    Pn = np.empty_like(P)
    Pn[..., 0] = pp - (k_pp * pp + k_pv * pv)
    Pn[..., 1] = pv - (k_pp * pv + k_pv * vv)
    Pn[..., 2] = vv - (k_vp * pv + k_vv * vv)
    return xn, Pn, d2[:, 0] + d2[:, 1]


def initial_state(z: np.ndarray, has_vel: np.ndarray, r_pos: np.ndarray, r_vel: np.ndarray,
                  init_vel_std: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A track started from its first measurement: x = z (velocity 0 if not measured),
    P = diag(r_pos^2, r_vel^2 or init_vel_std^2) per axis."""
    hv = np.asarray(has_vel, dtype=bool)[:, None]
    x = np.empty_like(z)
    x[..., 0] = z[..., 0]
    x[..., 1] = np.where(hv, z[..., 1], 0.0)
    P = np.zeros(z.shape[:-1] + (3,))
    P[..., 0] = (np.asarray(r_pos, dtype=float) ** 2)[:, None]
    vstd = np.where(hv[:, 0], r_vel, init_vel_std)
    P[..., 2] = (vstd**2)[:, None]
    return x, P


# ---------------------------------------------------------------- tracks with history


@dataclass
class Tracks:
    """K tracks: the newest posterior of each, and a ring of its last ``HISTORY`` measurements
    with the posterior after each (for out-of-sequence replay), oldest at ``head``."""

    q: np.ndarray  # (K,) acceleration noise intensity, m^2/s^3
    r_pos: np.ndarray  # (K,) position measurement std, m
    r_vel: np.ndarray  # (K,) velocity measurement std, m/s
    init_vel_std: np.ndarray  # (K,) velocity std of a track started from a position, m/s

    def __post_init__(self) -> None:
        K, L = self.q.size, HISTORY
        self.t = np.full(K, -math.inf)  # newest posterior: time, state, covariance
        self.x = np.zeros((K, 2, 2))
        self.P = np.zeros((K, 2, 3))
        self.ht = np.full((K, L), -math.inf)  # ring: measurement times, values, kinds,
        self.hz = np.zeros((K, L, 2, 2))  # and the posterior after each
        self.hv = np.zeros((K, L), dtype=bool)
        self.hx = np.zeros((K, L, 2, 2))
        self.hcov = np.zeros((K, L, 2, 3))
        self.head = np.zeros(K, dtype=np.intp)
        self.n = np.zeros(K, dtype=np.intp)
        z = np.zeros(K, dtype=np.int64)
        self.accepted, self.rejected, self.replayed = z.copy(), z.copy(), z.copy()
        self.too_old, self.restarts, self.streak = z.copy(), z.copy(), z.copy()

    @property
    def size(self) -> int:
        return self.q.size

    @property
    def initialised(self) -> np.ndarray:
        return self.n > 0

    def age(self, now) -> np.ndarray:
        """Seconds since the newest measurement (inf before the first), (K,)."""
        return np.asarray(now, dtype=float) - self.t

    def estimate(self, now) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (K, 2), velocity (K, 2) and position std sqrt(P_xx + P_yy) (K,) at ``now``
        (scalar or (K,)), the tracks unchanged; NaN for tracks without a measurement."""
        now = np.broadcast_to(np.asarray(now, dtype=float), self.t.shape)
        fast = kernels.get()
        if fast is not None:
            return fast.estimate(np.ascontiguousarray(now), self.t, self.x, self.P, self.q,
                                 self.n)
        dt = np.maximum(now - self.t, 0.0)
        dt = np.where(np.isfinite(dt), dt, 0.0)
        xp, Pp = predict(self.x, self.P, dt, self.q)
        ok = (self.n > 0)[:, None]
        pos = np.where(ok, xp[..., 0], np.nan)
        vel = np.where(ok, xp[..., 1], np.nan)
        std = np.where(ok[:, 0], np.sqrt(Pp[:, 0, 0] + Pp[:, 1, 0]), np.inf)
        return pos, vel, std

    # -------------------------------------------------------------- measurements
    def add(self, idx: np.ndarray, t: np.ndarray, z: np.ndarray, has_vel: np.ndarray) -> None:
        """Apply one measurement to each track in ``idx`` (unique indices), stamped t (s).

        z (J, 2, 2) as in ``update``; non-finite measurements are rejected. Measurements in
        time order are applied vectorised; late ones are replayed track by track.
        """
        idx = np.asarray(idx, dtype=np.intp)
        if idx.size == 0:
            return
        t = np.asarray(t, dtype=float)
        has_vel = np.asarray(has_vel, dtype=bool)
        zz = z.copy()
        zz[..., 1] = np.where(has_vel[:, None], z[..., 1], 0.0)
        fast = kernels.get()
        if fast is not None:
            idx, t, has_vel = (np.ascontiguousarray(a) for a in (idx, t, has_vel))
            late = fast.add(idx, t, zz, has_vel, self.q, self.r_pos, self.r_vel,
                            self.init_vel_std, GATE_POS, GATE_POS_VEL, MAX_CONSECUTIVE_REJECTS,
                            self.head, self.n, self.streak, self.accepted, self.rejected,
                            self.restarts, self.t, self.x, self.P, self.ht, self.hz, self.hv,
                            self.hx, self.hcov)
            for j in np.flatnonzero(late):
                self._late(int(idx[j]), float(t[j]), zz[j], bool(has_vel[j]))
            return
        finite = np.isfinite(t) & np.all(np.isfinite(zz), axis=(1, 2))
        self.rejected[idx[~finite]] += 1
        idx, t, zz, has_vel = idx[finite], t[finite], zz[finite], has_vel[finite]
        new = self.n[idx] == 0
        late = ~new & (t < self.t[idx])
        if new.any():
            self._start(idx[new], t[new], zz[new], has_vel[new])
            self.accepted[idx[new]] += 1
        cur = ~new & ~late
        self._in_order(idx[cur], t[cur], zz[cur], has_vel[cur])
        for j in np.flatnonzero(late):
            self._late(int(idx[j]), float(t[j]), zz[j], bool(has_vel[j]))

    def _start(self, idx: np.ndarray, t: np.ndarray, z: np.ndarray, hv: np.ndarray) -> None:
        x, P = initial_state(z, hv, self.r_pos[idx], self.r_vel[idx], self.init_vel_std[idx])
        self.n[idx] = 0
        self.head[idx] = 0
        self.streak[idx] = 0
        self._append(idx, t, z, hv, x, P)

    def _append(self, idx, t, z, hv, x, P) -> None:
        fast = kernels.get()
        if fast is not None:
            fast.append(idx, t, z, hv, x, P, self.head, self.n, self.t, self.x, self.P, self.ht,
                        self.hz, self.hv, self.hx, self.hcov)
            return
        full = self.n[idx] >= HISTORY
        slot = (self.head[idx] + self.n[idx]) % HISTORY
        self.head[idx] = np.where(full, (self.head[idx] + 1) % HISTORY, self.head[idx])
        self.n[idx] = np.minimum(self.n[idx] + 1, HISTORY)
        self.ht[idx, slot], self.hz[idx, slot], self.hv[idx, slot] = t, z, hv
        self.hx[idx, slot], self.hcov[idx, slot] = x, P
        self.t[idx], self.x[idx], self.P[idx] = t, x, P

    def _filter(self, idx, t, z, hv, t0, x0, P0):
        dt = np.maximum(t - t0, 0.0)
        fast = kernels.get()
        if fast is not None:
            return fast.filter_step(x0, P0, dt, self.q[idx], z, hv, self.r_pos[idx],
                                    self.r_vel[idx])
        x, P = predict(x0, P0, dt, self.q[idx])
        return update(x, P, z, hv, self.r_pos[idx], self.r_vel[idx])

    def _in_order(self, idx: np.ndarray, t: np.ndarray, z: np.ndarray, hv: np.ndarray) -> None:
        if idx.size == 0:
            return
        x, P, d2 = self._filter(idx, t, z, hv, self.t[idx], self.x[idx], self.P[idx])
        ok = d2 <= np.where(hv, GATE_POS_VEL, GATE_POS)
        self._append(idx[ok], t[ok], z[ok], hv[ok], x[ok], P[ok])
        self.accepted[idx[ok]] += 1
        self.streak[idx[ok]] = 0
        bad = idx[~ok]
        if bad.size == 0:
            return
        self.rejected[bad] += 1
        self.streak[bad] += 1
        jump = self.streak[idx] > MAX_CONSECUTIVE_REJECTS
        if jump.any():
            self.restarts[idx[jump]] += 1
            self._start(idx[jump], t[jump], z[jump], hv[jump])

    def _late(self, k: int, t: float, z: np.ndarray, hv: bool) -> None:
        """Insert a measurement older than the newest into track k's history and replay."""
        n = int(self.n[k])
        ring = (int(self.head[k]) + np.arange(n)) % HISTORY  # oldest first
        pos = int(np.searchsorted(self.ht[k, ring], t, side="right"))
        if pos == 0:
            self.too_old[k] += 1  # older than the history: dropped
            return
        one = np.array([k])
        base = ring[pos - 1]
        x, P, d2 = self._filter(one, np.array([t]), z[None], np.array([hv]),
                                self.ht[one, base], self.hx[one, base], self.hcov[one, base])
        if not d2[0] <= (GATE_POS_VEL if hv else GATE_POS):
            self.rejected[k] += 1
            return
        self.accepted[k] += 1
        newer = ring[pos:]
        keep = [a[k, newer].copy() for a in (self.ht, self.hz, self.hv)]
        self.n[k] = pos  # drop the newer entries, append the late one, replay the rest
        self._append(one, np.array([t]), z[None], np.array([hv]), x, P)
        for tt, zz, vv in zip(*keep):
            x, P, _ = self._filter(one, np.array([tt]), zz[None], np.array([vv]), self.t[one],
                                   self.x[one], self.P[one])
            self._append(one, np.array([tt]), zz[None], np.array([vv]), x, P)
        self.replayed[k] += n - pos


def make_tracks(q: np.ndarray, r_pos: np.ndarray, r_vel: np.ndarray,
                init_vel_std: np.ndarray) -> Tracks:
    """K tracks with per-track noise parameters (arrays of shape (K,))."""
    f = [np.asarray(a, dtype=float).copy() for a in (q, r_pos, r_vel, init_vel_std)]
    return Tracks(*f)
