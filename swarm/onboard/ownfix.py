"""The own position the agent trusts: a gate on the autopilot's reported position (pure).

The autopilot's position follows its GNSS; when the receiver jumps (a glitch the autopilot's
estimator accepted) the reported position leaves where the vehicle can be. Per agent, the
trusted estimate is predicted with the reported velocity (the estimator's, IMU-aided) and a
report further than ``gate_m`` from the prediction is **rejected**: the agent goes on from the
prediction (dead reckoning) and publishes that, so neither its own controller nor its
neighbours' filters see the jump. Dead reckoning for longer than ``DEAD_RECKON_S`` makes the
agent **hold** (cause OWN_FIX) until a report agrees with the estimate again (the glitch ended)
or the operator acts. After the agent's own loop stood still (FREEZE_S) the reports of the
next SETTLE_S are taken as they are. A fix worse than 3D, or a reported accuracy beyond what
the scenario's limits were sized for, holds it too.

Arrays are (K,) per agent; no clock reads: times are arguments.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.core import kernels
from swarm.core.kernels import as_vector
from swarm.gnss import FIX_3D

GATE_FLOOR_M = 1.0  # never gate tighter: velocity lag and message jitter at 3 m/s
GATE_SIGMAS = 6.0  # a report beyond 6 sigma of the reported accuracy from the prediction
DEAD_RECKON_S = 2.0  # s of rejected reports before the agent holds
REANCHOR_S = 2.0  # s without reports (link loss) after which the next report is taken as is
# after our own loop did not run for FREEZE_S (a frozen process, an overloaded computer) the
# reports that arrive for SETTLE_S are taken as they are: the link delivers its backlog at once,
# and a prediction across the gap from a stale report's velocity is wrong (found in a chaos
# run: after a 3 s freeze the gate held on to a position 3.1 m behind the vehicle for good)
FREEZE_S = 0.5
SETTLE_S = 1.0
ACCURACY_FACTOR = 2.0  # hold when the reported accuracy exceeds this times the configured
ACCURACY_FLOOR_M = 0.05  # ... or this, whichever is larger
# a hold for the fix releases when the accuracy is back below this fraction of the threshold
ACCURACY_RELEASE = 0.8

OK, GLITCH, NO_FIX, DEGRADED = 0, 1, 2, 3
# the compiled step's (swarm.core.kernels.own_fix) constants, in its order
_CONSTANTS = np.array([FREEZE_S, SETTLE_S, REANCHOR_S, GATE_FLOOR_M, GATE_SIGMAS, DEAD_RECKON_S,
                       ACCURACY_FACTOR, ACCURACY_FLOOR_M, ACCURACY_RELEASE])
_CODES = np.array([FIX_3D, OK, GLITCH, NO_FIX, DEGRADED], dtype=np.int64)


@dataclass
class OwnFix:
    """The trusted own positions of K agents (created by the core, stepped every period)."""

    configured_m: np.ndarray  # (K,) the accuracy the scenario's margins assume, m

    def __post_init__(self) -> None:
        self.configured_m = np.ascontiguousarray(self.configured_m, dtype=float)
        K = self.configured_m.size
        self.xy = np.full((K, 2), np.nan)
        self.v = np.zeros((K, 2))  # the newest reported velocity, m/s
        self.t = np.full(K, -np.inf)
        self.rejecting_since = np.full(K, np.nan)
        self.jump_m = np.zeros(K)  # the newest rejected report's distance from the estimate
        self.rejected = np.zeros(K, dtype=np.int64)
        self.cause = np.zeros(K, dtype=np.int8)
        self.last_step = np.full(K, np.nan)  # our clock at the previous step
        self.settle_until = np.full(K, -np.inf)

    def limit_m(self) -> np.ndarray:
        """The reported accuracy beyond which each agent holds, m."""
        return np.maximum(ACCURACY_FACTOR * self.configured_m, ACCURACY_FLOOR_M)

    def step(self, t: np.ndarray, x: np.ndarray, y: np.ndarray, vx: np.ndarray,
             vy: np.ndarray, fix_type: np.ndarray, acc_m: np.ndarray,
             now: np.ndarray | None = None) -> np.ndarray:
        """Take this period's reports (stamped t, s); returns the hold cause (K,): OK,
        GLITCH (dead reckoning too long), NO_FIX or DEGRADED. ``fix_type`` < 0 and a NaN
        ``acc_m`` mean not reported (no gate on them); NaN positions (no telemetry) leave the
        estimate as it was. ``now`` (K,): our clock at this step (for the freeze rule)."""
        fast = kernels.get()
        if fast is not None and np.asarray(fix_type).dtype.kind in "iub":
            K = self.configured_m.size
            self.cause = fast.own_fix(
                *(as_vector(a, K, np.float64) for a in (t, x, y, vx, vy)),
                as_vector(fix_type, K, np.int64), as_vector(acc_m, K, np.float64),
                np.zeros(K) if now is None else as_vector(now, K, np.float64), now is not None,
                self.configured_m, self.xy, self.v, self.t, self.rejecting_since, self.jump_m,
                self.rejected, self.cause, self.last_step, self.settle_until, _CONSTANTS,
                _CODES)
            return self.cause
        if now is not None:
            frozen = np.isfinite(self.last_step) & (now - self.last_step > FREEZE_S)
            self.settle_until = np.where(frozen, now + SETTLE_S, self.settle_until)
            self.last_step = np.asarray(now, dtype=float).copy()
            settling = now < self.settle_until
        else:
            settling = np.zeros(np.shape(t), dtype=bool)
        z = np.stack([x, y], axis=-1)
        have = np.all(np.isfinite(z), axis=-1)
        dt = np.where(np.isfinite(self.t), t - self.t, np.inf)
        v = np.nan_to_num(np.stack([vx, vy], axis=-1))
        pred = self.xy + v * np.clip(dt, 0.0, REANCHOR_S)[:, None]
        acc = np.where(np.isfinite(acc_m), acc_m, self.configured_m)
        gate = np.maximum(GATE_FLOOR_M, GATE_SIGMAS * acc)
        with np.errstate(invalid="ignore"):
            d = np.hypot(*(z - pred).T)
        fresh_anchor = ~np.all(np.isfinite(self.xy), axis=-1) | (dt > REANCHOR_S) | settling
        accept = have & (fresh_anchor | (d <= gate))
        reject = have & ~accept
        self.xy = np.where(accept[:, None], z, np.where(reject[:, None], pred, self.xy))
        self.t = np.where(have, t, self.t)
        self.v = np.where(have[:, None], v, self.v)
        self.rejecting_since = np.where(
            accept, np.nan, np.where(reject & np.isnan(self.rejecting_since), t,
                                     self.rejecting_since))
        self.jump_m = np.where(reject, d, np.where(accept, 0.0, self.jump_m))
        self.rejected += reject
        glitch = reject & (t - self.rejecting_since > DEAD_RECKON_S)
        no_fix = (fix_type >= 0) & (fix_type < FIX_3D)
        limit = self.limit_m()
        # hysteresis: a hold for accuracy ends only when the accuracy is clearly back
        held = self.cause == DEGRADED
        degraded = np.isfinite(acc_m) & (acc_m > np.where(held, ACCURACY_RELEASE * limit, limit))
        cause = np.where(glitch, GLITCH, OK)
        cause = np.where(degraded, DEGRADED, cause)
        self.cause = np.where(no_fix, NO_FIX, cause).astype(np.int8)
        return self.cause

    def at(self, now: np.ndarray, max_s: float) -> np.ndarray:
        """The trusted positions (K, 2) carried from their stamps to ``now`` (s) with the
        reported velocity, at most ``max_s`` ahead (the neighbours' and the target's estimates
        are predicted to now: the own position must be of the same instant)."""
        with np.errstate(invalid="ignore"):  # np.clip's result, without its Python wrapper
            dt = np.minimum(np.maximum(np.where(np.isfinite(self.t), now - self.t, 0.0), 0.0),
                            max_s)
        return self.xy + self.v * dt[:, None]

    def dead_reckoning(self) -> np.ndarray:
        """Agents (K,) currently rejecting their reports."""
        return np.isfinite(self.rejecting_since)
