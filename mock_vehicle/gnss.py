"""The mock vehicle's GNSS receiver: a seeded error model and injected faults (pure).

Error per horizontal axis = bias (first-order Gauss-Markov, stationary std ``bias_m``,
correlation time ``bias_tau_s``) + white noise (``white_m``), drawn from the vehicle's own
``random.Random``. Faults, each active for ``[at_s, at_s + for_s)`` seconds after the vehicle
first armed (``--gnss-fault``):

* ``glitch:DX,DY`` a position jump of (DX, DY) m east, north (the EKF accepted a bad fix);
* ``degrade:H_ACC`` the reported accuracy and the white noise become H_ACC m (multipath, a
  fix dropping from RTK to float);
* ``loss`` no fix: fix type 1, no satellites; the autopilot's position is no longer valid.

A cold start (``--gnss-ttff``): no fix for the first ``ttff_s`` seconds after boot.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from swarm.gnss import FIX_NONE, Fault, Preset


@dataclass(frozen=True)
class Fix:
    """One receiver solution: the error added to the true position and what is reported."""

    dx_m: float
    dy_m: float
    valid: bool
    fix_type: int
    h_acc_m: float
    satellites: int
    hdop: float


class Receiver:
    def __init__(self, preset: Preset, rng: random.Random,
                 faults: tuple[Fault, ...] = (), ttff_s: float = 0.0) -> None:
        self.preset = preset
        self.ttff_s = ttff_s
        self.rng = rng
        self.faults = faults
        b = preset.bias_m
        self.bias = [rng.gauss(0.0, b) if b else 0.0, rng.gauss(0.0, b) if b else 0.0]
        self.t_s: float | None = None

    def sample(self, t_s: float, t_armed_s: float | None) -> Fix:
        """The solution at boot time ``t_s``; ``t_armed_s`` is the time since the first
        arming (None before it), which the faults are timed from."""
        p = self.preset
        if self.t_s is not None and p.bias_m > 0.0 and t_s > self.t_s:
            a = math.exp(-(t_s - self.t_s) / p.bias_tau_s)
            s = p.bias_m * math.sqrt(1.0 - a * a)
            self.bias = [a * b + self.rng.gauss(0.0, s) for b in self.bias]
        self.t_s = t_s
        white, h_acc, fix, sats = p.white_m, p.h_acc_m, p.fix_type, p.satellites
        jump = (0.0, 0.0)
        valid = True
        if t_s < self.ttff_s:  # no first fix yet
            return Fix(0.0, 0.0, False, FIX_NONE, 99.0, 0, 99.99)
        for f in self.faults:
            if not f.active(t_armed_s):
                continue
            if f.kind == "glitch":
                jump = (jump[0] + f.value[0], jump[1] + f.value[1])
            elif f.kind == "degrade":
                white = max(white, f.value[0])
                h_acc = max(h_acc, f.value[0])
                fix = min(fix, 3)
            else:
                valid, fix, sats, h_acc = False, FIX_NONE, 0, 99.0
        dx = self.bias[0] + jump[0] + (self.rng.gauss(0.0, white) if white else 0.0)
        dy = self.bias[1] + jump[1] + (self.rng.gauss(0.0, white) if white else 0.0)
        return Fix(dx, dy, valid, fix, h_acc, sats, p.hdop if valid else 99.99)
