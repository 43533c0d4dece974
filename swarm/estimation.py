"""Constant-velocity Kalman tracks of neighbours and the target (filterpy), no clock reads.

State x = [x, vx, y, vy] (m, m/s, planar ENU), filterpy's ``order_by_dim`` layout. Each
measurement carries its own timestamp (the sender's clock): the filter predicts by the true dt,
replays the newer measurements when a late (out-of-order) one arrives, gates innovations by
Mahalanobis distance, and predicts to the control instant without changing its state.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter

GATE_POS = 18.42  # chi^2(2) at 99.99 %
GATE_POS_VEL = 23.51  # chi^2(4) at 99.99 %
MAX_CONSECUTIVE_REJECTS = 3  # then the track restarts from the new measurement

H_POS = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
H_POS_VEL = np.eye(4)


def F_of(dt: float) -> np.ndarray:
    """Constant-velocity transition for dt seconds."""
    return np.array([[1.0, dt, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, dt], [0, 0, 0, 1.0]])


def Q_of(dt: float, q: float) -> np.ndarray:
    """Discrete white-noise acceleration, variance q (m^2/s^3 ... per axis), built by hand."""
    # Q_discrete_white_noise costs 71 us per call (zenoh-notes 6.3); the closed form is the same
    a = np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]]) * q
    Q = np.zeros((4, 4))
    Q[:2, :2] = a
    Q[2:, 2:] = a
    return Q


@dataclass
class _Entry:
    t: float
    z: np.ndarray
    H: np.ndarray
    R: np.ndarray
    x: np.ndarray  # posterior after this entry
    P: np.ndarray


class Track:
    """One neighbour's or the target's CV estimate with out-of-sequence replay."""

    def __init__(self, q_accel: float = 1.0, r_pos_m: float = 0.05, r_vel_m_s: float = 0.1,
                 buffer: int = 64, init_vel_std_m_s: float = 3.0) -> None:
        self.q = q_accel
        self.r_pos = r_pos_m
        self.r_vel = r_vel_m_s
        self.init_vel_std = init_vel_std_m_s
        self.buffer = buffer
        self.kf = KalmanFilter(dim_x=4, dim_z=2)
        self.t: float | None = None  # time of the filter state
        self.history: list[_Entry] = []
        self.accepted = 0
        self.rejected = 0
        self.replayed = 0
        self.too_old = 0
        self.restarts = 0
        self._consecutive_rejects = 0

    @property
    def initialised(self) -> bool:
        return self.t is not None

    def _R(self, H: np.ndarray) -> np.ndarray:
        if H.shape[0] == 2:
            return np.eye(2) * self.r_pos**2
        return np.diag([self.r_pos**2, self.r_vel**2, self.r_pos**2, self.r_vel**2])

    def _start(self, t: float, z: np.ndarray, H: np.ndarray) -> None:
        x = np.zeros(4)
        if H.shape[0] == 2:
            x[[0, 2]] = z
            P = np.diag([self.r_pos**2, self.init_vel_std**2] * 2)
        else:
            x[:] = z
            P = self._R(H)
        self.kf.x = x
        self.kf.P = P
        self.t = t
        self.history = [_Entry(t, z, H, self._R(H), x.copy(), P.copy())]
        self._consecutive_rejects = 0

    def _step(self, t: float, z: np.ndarray, H: np.ndarray, gate: bool) -> bool:
        dt = t - self.t
        if dt > 0:
            self.kf.predict(F=F_of(dt), Q=Q_of(dt, self.q))
        R = self._R(H)
        y = z - H @ self.kf.x
        S = H @ self.kf.P @ H.T + R
        d2 = float(y @ np.linalg.solve(S, y))
        limit = GATE_POS if H.shape[0] == 2 else GATE_POS_VEL
        if gate and d2 > limit:
            self.t = max(self.t, t)
            return False
        self.kf.update(z, R=R, H=H)
        self.t = t
        return True

    def update(self, t: float, pos: np.ndarray, vel: np.ndarray | None = None) -> bool:
        """Add a measurement stamped t (s): position (2,), optionally velocity (2,).

        In-order, late (replayed) and gated measurements are all handled; returns whether the
        measurement was accepted.
        """
        pos = np.asarray(pos, dtype=float)
        if vel is None:
            z, H = pos.copy(), H_POS
        else:
            z, H = np.array([pos[0], vel[0], pos[1], vel[1]], dtype=float), H_POS_VEL
        if not np.all(np.isfinite(z)) or not math.isfinite(t):
            self.rejected += 1
            return False
        if self.t is None:
            self._start(t, z, H)
            self.accepted += 1
            return True
        if self.history and t < self.history[-1].t:
            return self._late(t, z, H)
        self.kf.x, self.kf.P = self.history[-1].x.copy(), self.history[-1].P.copy()
        self.t = self.history[-1].t
        ok = self._step(t, z, H, gate=True)
        if ok:
            self._record(t, z, H)
            self.accepted += 1
            self._consecutive_rejects = 0
        else:
            self.rejected += 1
            self._consecutive_rejects += 1
            if self._consecutive_rejects > MAX_CONSECUTIVE_REJECTS:
                self.restarts += 1
                self._start(t, z, H)
        return ok

    def _record(self, t: float, z: np.ndarray, H: np.ndarray) -> None:
        self.history.append(_Entry(t, z, H, self._R(H), self.kf.x.copy(), self.kf.P.copy()))
        if len(self.history) > self.buffer:
            self.history.pop(0)

    def _late(self, t: float, z: np.ndarray, H: np.ndarray) -> bool:
        times = [e.t for e in self.history]
        k = bisect.bisect_right(times, t)
        if k == 0:
            self.too_old += 1  # older than the buffer: dropped
            return False
        base = self.history[k - 1]
        newer = self.history[k:]
        self.kf.x, self.kf.P, self.t = base.x.copy(), base.P.copy(), base.t
        ok = self._step(t, z, H, gate=True)
        del self.history[k:]
        if ok:
            self._record(t, z, H)
            self.accepted += 1
        else:
            self.rejected += 1
            self.kf.x, self.kf.P, self.t = base.x.copy(), base.P.copy(), base.t
        for e in newer:  # replay in time order
            self._step(e.t, e.z, e.H, gate=False)
            self._record(e.t, e.z, e.H)
        self.replayed += len(newer)
        return ok

    def predict(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position (2,), velocity (2,), covariance (4, 4)) at t, the filter unchanged."""
        if self.t is None:
            raise ValueError("track has no measurement yet")
        e = self.history[-1]
        dt = t - e.t
        if dt > 0:
            F = F_of(dt)
            x = F @ e.x
            P = F @ e.P @ F.T + Q_of(dt, self.q)
        else:
            x, P = e.x, e.P
        return np.array([x[0], x[2]]), np.array([x[1], x[3]]), P

    def last_time(self) -> float | None:
        return self.history[-1].t if self.history else None

    def age(self, t: float) -> float:
        """Seconds since the newest measurement (inf before the first)."""
        lt = self.last_time()
        return math.inf if lt is None else t - lt

    def position_std(self, t: float) -> float:
        """sqrt of the trace of the predicted position covariance at t (m)."""
        if self.t is None:
            return math.inf
        _, _, P = self.predict(t)
        return math.sqrt(P[0, 0] + P[2, 2])
