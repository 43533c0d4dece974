"""The autopilot parameters a scenario needs, as the file its ground-station tools load.

``required_params`` is what a vehicle of a kind must carry to drive the scenario's [vehicle]
as the formation was simulated (its limits, ``Flavour.tuned_params``) and to fail safe as the
agent expects (the failsafe values preflight checks). A parameter that describes the vehicle
itself rather than a choice (a PX4 rover's RO_MAX_THR_SPEED, its speed at full throttle) is
left out: preflight checks it. Files: QGroundControl's typed ``.params`` for PX4 (PX4 takes
its INT32 parameters only with their type: an untyped REAL32 PARAM_SET of one is refused),
Mission Planner / MAVProxy ``NAME,VALUE`` lines for ArduPilot (which casts every value).
"""

from __future__ import annotations

import math
from pathlib import Path

from swarm.config import VehicleConfig
from swarm.errors import ConfigError
from swarm.vehicle import flavours as fl

# the vehicle's own figures: measured on the vehicle, never set for a scenario
CALIBRATION = ("RO_MAX_THR_SPEED",)
# the failsafe values preflight expects (swarm/field/preflight.py EXPECTED), per kind
FAILSAFES = {
    "px4-rover": {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 5.0, "COM_RCL_EXCEPT": 4.0,
                  "MAV_FWDEXTSP": 1.0},
    "px4-copter": {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 5.0, "COM_RCL_EXCEPT": 4.0,
                   "COM_LOW_BAT_ACT": 3.0},  # return (docs/field-guide.md: RTL above layers)
    "ardupilot-rover": {"GUID_TIMEOUT": 3.0, "FS_GCS_ENABLE": 0.0, "FS_ACTION": 0.0},
    # FS_OPTIONS 20: bit 2 (continue in Guided on RC loss) on Copter's default 16
    "ardupilot-copter": {"GUID_TIMEOUT": 3.0, "FS_GCS_ENABLE": 0.0, "FS_OPTIONS": 20.0,
                         "BATT_FS_LOW_ACT": 2.0},
}
COMPONENT = fl.MAV_COMP_ID_AUTOPILOT1
FILE_NAMES = {"px4": "autopilot.params", "ardupilot": "autopilot.param"}  # as their tools save
PARAM_ID_LEN = 16  # PARAM_SET.param_id: char[16], no terminator when full


def kind_of(flavour: str, vehicle_type: str) -> fl.Flavour:
    """The kind a fleet file's flavour names (px4, px4-copter, ...) for a scenario's vehicle
    type (rover or copter)."""
    base = fl.flavour(flavour)
    return fl.KINDS[f"{base.name}-{vehicle_type}"]


def required_params(f: fl.Flavour, veh: VehicleConfig) -> dict[str, float]:
    """NAME -> value (the autopilot's units) a vehicle of kind f needs for the scenario's
    [vehicle]."""
    tuned = f.tuned_params(veh.max_accel_m_s2, veh.max_speed_m_s, veh.max_turn_rate_rad_s,
                           veh.max_turn_accel_rad_s2)
    out = {k: v for k, v in tuned.items() if k not in CALIBRATION}
    out.update(FAILSAFES[f.kind])
    return dict(sorted(out.items()))


def bundle_file(bundle: Path) -> Path | None:
    """A bundle's parameter file (either autopilot's name), None if it has none."""
    return next((bundle / n for n in FILE_NAMES.values() if (bundle / n).exists()), None)


def render(f: fl.Flavour, sysid: int, params: dict[str, float], title: str) -> str:
    """The file's text for kind f (its autopilot's format)."""
    if f.name == "px4":
        lines = [f"# Onboard parameters for Vehicle {sysid}: {title}", "#",
                 "# Load with QGroundControl (Parameters > Tools > Load from file) or "
                 "`swarm preflight BUNDLE --apply-params`", "#",
                 "# Vehicle-Id\tComponent-Id\tName\tValue\tType"]
        for k, v in params.items():
            ptype = f.param_types.get(k, fl.PARAM_REAL32)
            text = str(int(v)) if ptype != fl.PARAM_REAL32 else repr(float(v))
            lines.append(f"{sysid}\t{COMPONENT}\t{k}\t{text}\t{ptype}")
    else:
        lines = [f"# {title}",
                 "# Load with Mission Planner (Config > Full Parameter List > Load), MAVProxy "
                 "`param load FILE` or `swarm preflight BUNDLE --apply-params`"]
        lines += [f"{k},{v:g}" for k, v in params.items()]
    return "\n".join(lines) + "\n"


def load(path: Path) -> dict[str, float]:
    """NAME -> value from either format (QGroundControl's tab-separated five columns, or
    NAME,VALUE / NAME VALUE lines); a clear error for a line that is neither."""
    out: dict[str, float] = {}
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(str(path), f"cannot read the parameter file: {exc}") from None
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        cols = line.split("\t") if "\t" in line else line.replace(",", " ").split()
        try:
            if len(cols) == 5:
                name, value = cols[2], float(cols[3])
            elif len(cols) == 2:
                name, value = cols[0], float(cols[1])
            else:
                raise ValueError(f"{len(cols)} columns")
        except ValueError as exc:
            raise ConfigError(f"{path}:{n}", f"not a parameter line ({exc}): {line!r}") from None
        if not math.isfinite(value):
            raise ConfigError(f"{path}:{n}", f"{name}: the value must be finite, got {value}")
        if not (name.isascii() and 0 < len(name) <= PARAM_ID_LEN):
            raise ConfigError(f"{path}:{n}", f"{name!r}: a parameter name is 1 to "
                                             f"{PARAM_ID_LEN} ASCII characters (MAVLink param_id)")
        out[name] = value
    return out
