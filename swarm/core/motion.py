"""Target motion: v0(t) = offset + amplitude cos(omega t + phase), per axis, in closed form."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def axis_state(t: float, p_init: float, offset: float, amp: float, w: float,
               ph: float) -> tuple[float, float, float]:
    """(p0, v0, a0) of one axis at time t (s), floats only (numba compiles it for the exact
    simulator, ``swarm.sim.exact_kernel``): v0 = offset + amp cos(w t + ph)."""
    arg = w * t + ph
    c, s = math.cos(arg), math.sin(arg)
    osc = amp * math.cos(ph) * t if w == 0.0 else amp / w * (s - math.sin(ph))
    return p_init + offset * t + osc, offset + amp * c, -amp * w * s


@dataclass(frozen=True)
class TargetMotion:
    """Closed-form target trajectory; arrays are (2,) per axis, SI units, planar ENU."""

    p_init: np.ndarray  # m
    offset: np.ndarray  # m/s
    amplitude: np.ndarray  # m/s
    omega: np.ndarray  # rad/s
    phase: np.ndarray  # rad

    def position(self, t: float | np.ndarray) -> np.ndarray:
        """p0(t), shape (2,) for scalar t or (T, 2) for an array of times."""
        t = np.asarray(t, dtype=float)[..., None]
        w = self.omega
        safe_w = np.where(w == 0.0, 1.0, w)
        osc = np.where(w == 0.0, self.amplitude * np.cos(self.phase) * t,
                       self.amplitude / safe_w * (np.sin(w * t + self.phase) - np.sin(self.phase)))
        return self.p_init + self.offset * t + osc

    def velocity(self, t: float | np.ndarray) -> np.ndarray:
        """v0(t) in m/s."""
        t = np.asarray(t, dtype=float)[..., None]
        return self.offset + self.amplitude * np.cos(self.omega * t + self.phase)

    def acceleration(self, t: float | np.ndarray) -> np.ndarray:
        """dv0/dt in m/s^2."""
        t = np.asarray(t, dtype=float)[..., None]
        return -self.amplitude * self.omega * np.sin(self.omega * t + self.phase)

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p0, v0, a0) at one instant t, each (2,); scalar maths, for the integrator's hot path."""
        p = np.empty(2)
        v = np.empty(2)
        a = np.empty(2)
        for k in range(2):
            p[k], v[k], a[k] = axis_state(t, float(self.p_init[k]), float(self.offset[k]),
                                          float(self.amplitude[k]), float(self.omega[k]),
                                          float(self.phase[k]))
        return p, v, a

    def max_speed(self) -> float:
        """An upper bound of |v0(t)| over all t (m/s): per-axis worst case, combined."""
        per_axis = np.abs(self.offset) + np.abs(self.amplitude)
        return float(np.hypot(*per_axis))
