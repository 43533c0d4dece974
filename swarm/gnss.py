"""GNSS accuracy as data: receiver presets and the uncertainty margin rule (pure).

A preset is what one receiver class delivers, per horizontal axis: white noise, a slowly
wandering bias (first-order Gauss-Markov: multipath, atmosphere, orbit errors) and what the
receiver *reports* (GPS_RAW_INT ``h_acc``, fix type, satellites, HDOP). The mock vehicle draws its
errors from a preset; the scenario's ``[gnss]`` table names one (or gives the accuracy in
metres), and the controller's hard-limit margins, the filters' measurement noise and
``swarm check`` take the accuracy from it.

Figures: ``rtk`` is a fixed RTK solution (u-blox ZED-F9P class: about 1 cm + 1 ppm horizontal);
``gnss`` a plain single-frequency fix (about 1-3 m horizontal, the bias dominating and wandering
over minutes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# GPS_FIX_TYPE (common.xml)
FIX_NO_GPS, FIX_NONE, FIX_2D, FIX_3D, FIX_DGPS, FIX_RTK_FLOAT, FIX_RTK_FIXED = range(7)
FIX_NAMES = {0: "no GPS", 1: "no fix", 2: "2D", 3: "3D", 4: "DGPS", 5: "RTK float",
             6: "RTK fixed"}

# Distance error of one edge: both ends' position errors add; a planar per-axis-sigma error
# stays within 3.03 sigma with 99 % probability (Rayleigh), so 3 sigma per end.
MARGIN_SIGMAS = 3.0


@dataclass(frozen=True)
class Preset:
    name: str
    white_m: float  # per-axis std of the white noise, m
    bias_m: float  # per-axis stationary std of the Gauss-Markov bias, m
    bias_tau_s: float  # its correlation time, s
    h_acc_m: float  # the accuracy the receiver reports (taken as a per-axis 1-sigma), m
    fix_type: int
    satellites: int
    hdop: float

    @property
    def sigma_m(self) -> float:
        """Per-axis std of the whole error (white and bias), m."""
        return math.hypot(self.white_m, self.bias_m)


PRESETS = {
    "exact": Preset("exact", 0.0, 0.0, 60.0, 0.01, FIX_RTK_FIXED, 20, 0.6),
    "rtk": Preset("rtk", 0.008, 0.012, 120.0, 0.02, FIX_RTK_FIXED, 22, 0.6),
    "gnss": Preset("gnss", 0.3, 1.2, 300.0, 1.5, FIX_3D, 12, 0.9),
}


def preset(name: str) -> Preset:
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown GNSS preset {name!r}: one of {sorted(PRESETS)}") from None


FENCE_BUFFER_M = 1.0  # the least an agent keeps from its fence (room to give way inside it)


def fence_margin(acc_m: float) -> float:
    """Metres a vehicle of per-axis accuracy ``acc_m`` keeps inside its fence: 3 sigma, and
    never less than FENCE_BUFFER_M (like ArduPilot's FENCE_MARGIN, 2 m by default)."""
    return max(MARGIN_SIGMAS * acc_m, FENCE_BUFFER_M)


def edge_margin(acc_a_m: float, acc_b_m: float) -> float:
    """Metres the controller keeps between an edge's estimated distance and each hard limit
    when its ends' positions have per-axis accuracies ``acc_a_m`` and ``acc_b_m``."""
    return MARGIN_SIGMAS * (acc_a_m + acc_b_m)


@dataclass(frozen=True)
class Fault:
    kind: str  # glitch | degrade | loss
    at_s: float  # after the first arming
    for_s: float
    value: tuple[float, ...] = ()

    def active(self, t_armed_s: float | None) -> bool:
        return t_armed_s is not None and self.at_s <= t_armed_s < self.at_s + self.for_s


def parse_fault(text: str) -> Fault:
    """``KIND[:VALUES]@AT+FOR``, e.g. ``glitch:5,0@20+3``, ``degrade:2.5@10+5``, ``loss@30+4``."""
    try:
        what, _, when = text.partition("@")
        kind, _, vals = what.partition(":")
        at, _, dur = when.partition("+")
        values = tuple(float(v) for v in vals.split(",")) if vals else ()
        fault = Fault(kind.strip(), float(at), float(dur), values)
    except ValueError:
        raise ValueError(f"GNSS fault {text!r}: expected KIND[:VALUES]@AT+FOR, e.g. "
                         f"glitch:5,0@20+3") from None
    need = {"glitch": 2, "degrade": 1, "loss": 0}
    if fault.kind not in need:
        raise ValueError(f"GNSS fault {text!r}: kind must be one of {sorted(need)}")
    if len(values) != need[fault.kind] or not all(math.isfinite(v) for v in values) or \
            fault.for_s <= 0 or fault.at_s < 0:
        raise ValueError(f"GNSS fault {text!r}: {fault.kind} takes {need[fault.kind]} value(s), "
                         f"AT >= 0 and FOR > 0")
    return fault
