"""Scenario TOML -> frozen, validated dataclasses.

This module is the only home of every default. Unknown keys are errors, and every error
names the key path and what is wrong (``ConfigError``). Angles are given in degrees in the
file (``*_deg`` keys) and stored in radians where the name says ``_rad``.
"""

from __future__ import annotations

import difflib
import hashlib
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from swarm.errors import ConfigError

# ---------------------------------------------------------------- table reader


class Table:
    """A TOML table being read: tracks the key path and rejects unknown keys."""

    def __init__(self, data: Any, path: str) -> None:
        if not isinstance(data, dict):
            raise ConfigError(path, f"expected a table, got {type(data).__name__}")
        self._data = dict(data)
        self._path = path
        self._asked: set[str] = set()  # every key this table was asked for (for suggestions)

    def key(self, name: str) -> str:
        return f"{self._path}.{name}" if self._path else name

    def has(self, name: str) -> bool:
        self._asked.add(name)
        return name in self._data

    def _misspelt(self, name: str) -> str:
        """', found X: a misspelling?' when an unread key here looks like ``name``."""
        close = difflib.get_close_matches(name, list(self._data), n=1, cutoff=0.75)
        return f" (found {close[0]!r}: a misspelling of {name!r}?)" if close else ""

    def raw(self, name: str, default: Any = ...) -> Any:
        self._asked.add(name)
        if name not in self._data:
            if default is ...:
                raise ConfigError(self.key(name), "missing key" + self._misspelt(name))
            return default
        return self._data.pop(name)

    def table(self, name: str, required: bool = True) -> Table:
        self._asked.add(name)
        if name not in self._data:
            if required:
                raise ConfigError(self.key(name), "missing table" + self._misspelt(name))
            return Table({}, self.key(name))
        return Table(self._data.pop(name), self.key(name))

    def number(self, name: str, default: Any = ..., *, positive: bool = False,
               nonneg: bool = False, at_most: float | None = None) -> float:
        return _number(self.raw(name, default), self.key(name), positive=positive, nonneg=nonneg,
                       at_most=at_most)

    def integer(self, name: str, default: Any = ..., *, minimum: int | None = None) -> int:
        v = self.raw(name, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise ConfigError(self.key(name), f"expected an integer, got {v!r}")
        if minimum is not None and v < minimum:
            raise ConfigError(self.key(name), f"must be >= {minimum}, got {v}")
        return v

    def string(self, name: str, default: Any = ...) -> str:
        v = self.raw(name, default)
        if not isinstance(v, str) or not v:
            raise ConfigError(self.key(name), f"expected a non-empty string, got {v!r}")
        return v

    def choice(self, name: str, options: tuple[str, ...], default: Any = ...) -> str:
        v = self.raw(name, default)
        if v not in options:
            raise ConfigError(self.key(name), f"expected one of {', '.join(options)}, got {v!r}")
        return v

    def boolean(self, name: str, default: Any = ...) -> bool:
        v = self.raw(name, default)
        if not isinstance(v, bool):
            raise ConfigError(self.key(name), f"expected true or false, got {v!r}")
        return v

    def vector(self, name: str, length: int, default: Any = ..., *, positive: bool = False,
               nonneg: bool = False, scalar_ok: bool = True,
               at_most: float | None = None) -> tuple[float, ...]:
        """A list of ``length`` numbers, or one scalar broadcast to that length."""
        v = self.raw(name, default)
        key = self.key(name)
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            if not scalar_ok:
                raise ConfigError(key, f"expected a list of {length} numbers, got a scalar")
            v = [v] * length
        if not isinstance(v, list):
            raise ConfigError(key, f"expected a list of {length} numbers, got {v!r}")
        if len(v) != length:
            raise ConfigError(key, f"wrong length: expected {length} values, got {len(v)}")
        return tuple(_number(x, f"{key}[{i}]", positive=positive, nonneg=nonneg, at_most=at_most)
                     for i, x in enumerate(v))

    def done(self) -> None:
        if self._data:
            names = []
            for k in sorted(self._data):
                close = difflib.get_close_matches(k, sorted(self._asked), n=1, cutoff=0.75)
                names.append(f"{k} (did you mean {close[0]}?)" if close else k)
            raise ConfigError(self._path or "<top>", f"unknown key(s): {', '.join(names)}")


def _number(v: Any, key: str, *, positive: bool = False, nonneg: bool = False,
            at_most: float | None = None) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(key, f"expected a number, got {v!r}")
    x = float(v)
    if not math.isfinite(x):
        raise ConfigError(key, f"must be finite, got {v!r}")
    if positive and x <= 0:
        raise ConfigError(key, f"must be positive, got {v!r}")
    if nonneg and x < 0:
        raise ConfigError(key, f"must not be negative, got {v!r}")
    if at_most is not None and x > at_most:
        raise ConfigError(key, f"must be at most {at_most:g}, got {v!r}")
    return x


# ---------------------------------------------------------------- dataclasses


# Hz, (above, at most): PX4 wants offboard setpoints at more than 2 Hz (docs, offboard mode);
# a 10 ms period is already 4x the agent's measured step and 3x PX4's default position stream
# on an onboard link (LOCAL_POSITION_NED 30 Hz, mavlink_main.cpp)
CONTROL_RATE_RANGE_HZ = (2.0, 100.0)
# the largest gain (k_ij, k_h1, k_h2; 1/s) and performance value (beta(0), beta(inf), gamma) read:
# at 1e308 the law's products overflow to inf and NaN near the barrier; up to 1e6 (six orders
# above the paper's) both simulators run clean, the deployed one saturated
CONTROL_MAX = 1e6


@dataclass(frozen=True)
class FormationConfig:
    radius_m: float
    separation_deg: tuple[float, ...]  # c_12, c_23, ..., c_N1

    @property
    def n_agents(self) -> int:
        return len(self.separation_deg)


@dataclass(frozen=True)
class LimitsConfig:
    """Hard distance limits in edge order: ring edges (i, i+1), then target edges (i, 0)."""

    neighbor_max_range_m: tuple[float, ...]
    neighbor_min_distance_m: tuple[float, ...]
    target_max_range_m: tuple[float, ...]
    target_min_distance_m: tuple[float, ...]

    @property
    def d_max(self) -> tuple[float, ...]:
        return self.neighbor_max_range_m + self.target_max_range_m

    @property
    def d_min(self) -> tuple[float, ...]:
        return self.neighbor_min_distance_m + self.target_min_distance_m


@dataclass(frozen=True)
class PerformanceConfig:
    initial: float  # beta(0)
    final: float  # beta(inf)
    rate: float  # gamma, 1/s


@dataclass(frozen=True)
class ControlConfig:
    edge_gain: tuple[float, ...]  # k_ij in edge order
    heading_gains: tuple[float, float]  # k_h1, k_h2
    heading_error_bound_rad: float
    mu_m: float
    performance: PerformanceConfig


@dataclass(frozen=True)
class TargetVelocityConfig:
    """v0(t) = offset + amplitude * cos(omega t + phase), per axis (m/s, rad/s, rad)."""

    offset: tuple[float, float]
    amplitude: tuple[float, float]
    omega: tuple[float, float]
    phase: tuple[float, float]


@dataclass(frozen=True)
class TargetConfig:
    position_m: tuple[float, float]
    velocity: TargetVelocityConfig


@dataclass(frozen=True)
class AgentConfig:
    position_m: tuple[float, float]
    heading_rad: float
    altitude_m: float | None = None  # a copter's layer, m above home (None: [vehicle] altitude)


@dataclass(frozen=True)
class VehicleConfig:
    max_speed_m_s: float = 3.0
    max_turn_rate_rad_s: float = math.radians(90.0)
    control_rate_hz: float = 20.0
    max_accel_m_s2: float = 3.0  # braking the safety filter keeps room for
    type: str = "rover"  # rover or copter
    altitude_m: float = 5.0  # copters: the default layer, m above home
    min_vertical_separation_m: float = 2.0  # copters in different layers: at least this apart
    max_climb_rate_m_s: float = 1.0  # copters: the altitude hold's climb/descent limit
    # how fast the vehicle's turn rate can change, rad/s^2: the heading law approaches its
    # desired heading with it, the simulators' vehicles turn with it, the autopilot must allow it
    max_turn_accel_rad_s2: float = math.radians(360.0)


@dataclass(frozen=True)
class SensingConfig:
    """What each agent knows of its neighbours and the target in deployed simulation."""

    position_noise_m: float = 0.0  # std of Gaussian noise on positions
    velocity_noise_m_s: float = 0.0  # std of Gaussian noise on velocities
    delay_s: float = 0.0  # age of every received state
    dropout: float = 0.0  # probability that a sample is lost (the last one is kept)
    stale_after_s: float = 1.0  # older estimates make the controller stop (reason STALE)


@dataclass(frozen=True)
class NetworkConfig:
    """Impairment of what agents receive over the mesh (software in the loop)."""

    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    loss: float = 0.0  # fraction of messages dropped
    seed: int = 0


@dataclass(frozen=True)
class SiteConfig:
    """The site's geodetic datum: every scenario position is ENU metres about it (WGS-84)."""

    latitude_deg: float = 47.397742  # the SITL default site; set your field's in [site]
    longitude_deg: float = 8.545594
    altitude_m: float = 488.0  # AMSL

    @property
    def datum(self) -> tuple[float, float, float]:
        return (self.latitude_deg, self.longitude_deg, self.altitude_m)


DEFAULT_DATUM = SiteConfig().datum  # the SITL default site (agents pass their scenario's)


@dataclass(frozen=True)
class GnssConfig:
    """The position accuracy the hard-limit margins, the filters and ``swarm check`` assume."""

    preset: str = "exact"  # a swarm.gnss preset: what the mocks' receivers do in SITL
    accuracy_m: float = 0.0  # per-axis 1-sigma of each vehicle's position (0: exact)
    target_accuracy_m: float = 0.0  # the same for the target's tracker


@dataclass(frozen=True)
class FenceConfig:
    """An inclusion polygon (and a ceiling for copters) every vehicle and the target stay in."""

    polygon_deg: tuple[tuple[float, float], ...] = ()  # (lat, lon) vertices, WGS-84
    polygon_m: tuple[tuple[float, float], ...] = ()  # the same in ENU metres about the site
    max_altitude_m: float = 0.0  # above home; 0: none

    @property
    def present(self) -> bool:
        return len(self.polygon_m) >= 3


@dataclass(frozen=True)
class SimConfig:
    duration_s: float = 50.0
    log_rate_hz: float = 100.0
    # exact mode: 1e-9 puts the final positions within 6e-8 m of the converged solution (1e-7:
    # 4e-6 m, the formation's free rotation about the target sums the local errors); docs/law.md
    rtol: float = 1e-9
    atol: float = 1e-11  # metres; the heading tolerance is sim.HEADING_ATOL_RAD
    integrator: str = "auto"  # exact mode: auto, dop853 (compiled, the fast extra) or lsoda


@dataclass(frozen=True)
class Scenario:
    name: str
    formation: FormationConfig
    limits: LimitsConfig
    control: ControlConfig
    target: TargetConfig
    agents: tuple[AgentConfig, ...]
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    sensing: SensingConfig = field(default_factory=SensingConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    source: str = ""
    site: SiteConfig = field(default_factory=SiteConfig)
    gnss: GnssConfig = field(default_factory=GnssConfig)
    fence: FenceConfig = field(default_factory=FenceConfig)

    @property
    def n_agents(self) -> int:
        return len(self.agents)

    @property
    def copters(self) -> bool:
        return self.vehicle.type == "copter"

    @property
    def layers_m(self) -> tuple[float, ...]:
        """Each agent's flight height above home (m): its own altitude or the vehicle's;
        rovers 0."""
        if not self.copters:
            return (0.0,) * len(self.agents)
        return tuple(a.altitude_m if a.altitude_m is not None else self.vehicle.altitude_m
                     for a in self.agents)


# ---------------------------------------------------------------- parsing

_V = VehicleConfig()
_S = SimConfig()
_N = SensingConfig()
_W = NetworkConfig()


def parse_scenario(data: dict[str, Any], source: str = "") -> Scenario:
    """Validate a TOML document (already parsed) into a ``Scenario``."""
    top = Table(data, "")
    name = top.string("name")
    formation = _formation(top.table("formation"))
    n = formation.n_agents
    limits = _limits(top.table("limits"), n)
    control = _control(top.table("control"), n)
    site = _site(top.table("site", required=False))
    target = _target(top.table("target"), site)
    agents = _agents(top.raw("agents"), n, site)
    vehicle = _vehicle(top.table("vehicle", required=False))
    s = top.table("sim", required=False)
    sim = SimConfig(s.number("duration", _S.duration_s, positive=True),
                    s.number("log_rate_hz", _S.log_rate_hz, positive=True),
                    s.number("rtol", _S.rtol, positive=True),
                    s.number("atol", _S.atol, positive=True),
                    s.choice("integrator", ("auto", "dop853", "lsoda"), _S.integrator))
    s.done()
    sensing = _sensing(top.table("sensing", required=False))
    network = _network(top.table("network", required=False))
    gnss_cfg = _gnss(top.table("gnss", required=False))
    fence = _fence(top.table("fence", required=False), site)
    top.done()
    return Scenario(name, formation, limits, control, target, agents, vehicle, sim, sensing,
                    network, source, site, gnss_cfg, fence)


def _gnss(t: Table) -> GnssConfig:
    """``preset`` names the receivers (swarm.gnss.PRESETS); ``accuracy`` (m, per-axis 1-sigma)
    defaults to what the preset reports (0 for exact); ``target_accuracy`` to ``accuracy``."""
    from swarm import gnss

    name = t.string("preset", "exact")
    try:
        p = gnss.preset(name)
    except ValueError as exc:
        raise ConfigError(t.key("preset"), str(exc)) from None
    acc = t.number("accuracy", 0.0 if name == "exact" else p.h_acc_m, nonneg=True)
    out = GnssConfig(name, acc, t.number("target_accuracy", acc, nonneg=True))
    t.done()
    return out


def with_gnss_preset(sc: Scenario, name: str) -> Scenario:
    """The scenario for receivers of preset ``name`` (its reported accuracy for every vehicle
    and the target; 0 for exact)."""
    import dataclasses

    from swarm import gnss

    acc = 0.0 if name == "exact" else gnss.preset(name).h_acc_m
    return dataclasses.replace(sc, gnss=GnssConfig(name, acc, acc))


def _fence(t: Table, site: SiteConfig) -> FenceConfig:
    """``polygon = [[lat, lon], ...]`` (deg) or ``polygon_m = [[east, north], ...]`` (m about
    the site), at least 3 vertices, not self-intersecting; ``max_altitude`` m above home."""
    import numpy as np

    from swarm.core import fence as fence_math
    from swarm.geodesy import enu_to_geodetic, geodetic_to_enu

    has_deg, has_m = t.has("polygon"), t.has("polygon_m")
    if not (has_deg or has_m):
        t.done()
        return FenceConfig()
    if has_deg and has_m:
        raise ConfigError(t.key("polygon"), "give polygon (lat, lon) or polygon_m, not both")
    key = "polygon" if has_deg else "polygon_m"
    raw = t.raw(key)
    if not isinstance(raw, list) or len(raw) < 3 or not all(
            isinstance(v, list) and len(v) == 2 for v in raw):
        raise ConfigError(t.key(key), "expected at least 3 vertices, each a pair of numbers")
    pts = [(_number(v[0], t.key(key)), _number(v[1], t.key(key))) for v in raw]
    if has_deg:
        deg = tuple(pts)
        met = tuple(tuple(geodetic_to_enu(la, lo, site.altitude_m, site.datum)[:2])
                    for la, lo in deg)
    else:
        met = tuple(pts)
        deg = tuple(tuple(enu_to_geodetic(e, n, 0.0, site.datum)[:2]) for e, n in met)
    problem = fence_math.polygon_problem(np.array(met))
    if problem:
        raise ConfigError(t.key(key), problem)
    out = FenceConfig(deg, met, t.number("max_altitude", 0.0, nonneg=True))
    t.done()
    return out


def _site(t: Table) -> SiteConfig:
    d = SiteConfig()
    out = SiteConfig(t.number("latitude", d.latitude_deg), t.number("longitude", d.longitude_deg),
                     t.number("altitude", d.altitude_m))
    if not (-90.0 < out.latitude_deg < 90.0 and -180.0 <= out.longitude_deg <= 180.0):
        raise ConfigError(t.key("latitude"), f"not a position on Earth: "
                                             f"({out.latitude_deg}, {out.longitude_deg})")
    t.done()
    return out


ANGLE_SUM_TOL_DEG = 1e-3  # separations written with a few decimals still close the circle


def _formation(f: Table) -> FormationConfig:
    radius = f.number("radius", positive=True)
    sep_raw = f.raw("separation_deg")
    if not isinstance(sep_raw, list) or len(sep_raw) < 3:
        raise ConfigError(f.key("separation_deg"), "expected a list of at least 3 angles (deg)")
    sep = tuple(_number(x, f"{f.key('separation_deg')}[{i}]") for i, x in enumerate(sep_raw))
    for i, c in enumerate(sep):
        if not 0.0 < c < 180.0:
            raise ConfigError(f"{f.key('separation_deg')}[{i}]",
                              f"angle {c:g} deg is outside (0, 180)")
    if abs(sum(sep) - 360.0) > ANGLE_SUM_TOL_DEG:
        raise ConfigError(f.key("separation_deg"),
                          f"angles must sum to 360 deg (within {ANGLE_SUM_TOL_DEG:g}), they sum "
                          f"to {sum(sep):.6f}")
    f.done()
    return FormationConfig(radius, sep)


def _limits(lim: Table, n: int) -> LimitsConfig:
    nmax = lim.vector("neighbor_max_range", n - 1, positive=True)
    nmin = lim.vector("neighbor_min_distance", n - 1, nonneg=True)
    tmax = lim.vector("target_max_range", n, positive=True)
    tmin = lim.vector("target_min_distance", n, nonneg=True)
    for lo_name, hi_name, lo, hi in (("neighbor_min_distance", "neighbor_max_range", nmin, nmax),
                                     ("target_min_distance", "target_max_range", tmin, tmax)):
        for i, (a, b) in enumerate(zip(lo, hi)):
            if a >= b:
                raise ConfigError(lim.key(f"{lo_name}[{i}]"),
                                  f"min {a:g} m >= max {b:g} m ({hi_name}[{i}])")
    lim.done()
    return LimitsConfig(nmax, nmin, tmax, tmin)


def _control(c: Table, n: int) -> ControlConfig:
    gains = c.vector("edge_gain", 2 * n - 1, positive=True, at_most=CONTROL_MAX)
    hg = c.vector("heading_gains", 2, positive=True, scalar_ok=False, at_most=CONTROL_MAX)
    ebar = c.number("heading_error_bound_deg", positive=True)
    if ebar >= 90.0:
        raise ConfigError(c.key("heading_error_bound_deg"),
                          f"must be below 90 deg (v = |u|/cos e is singular at 90), got {ebar:g}")
    mu = c.number("mu", positive=True)
    perf_t = c.table("performance")
    perf = PerformanceConfig(*(perf_t.number(k, positive=True, at_most=CONTROL_MAX)
                               for k in ("initial", "final", "rate")))
    if perf.final > perf.initial:
        raise ConfigError(perf_t.key("final"),
                          f"beta(inf) = {perf.final:g} must not exceed beta(0) = {perf.initial:g}")
    perf_t.done()
    c.done()
    return ControlConfig(gains, (hg[0], hg[1]), math.radians(ebar), mu, perf)


def _position(t: Table, site: SiteConfig) -> tuple[float, float]:
    """``position = [east, north]`` (m about the site) or ``latlon = [lat, lon]`` (deg, WGS-84,
    converted about the site datum), exactly one of them."""
    if t.has("latlon") == t.has("position"):
        raise ConfigError(t.key("position"), "give exactly one of position = [east_m, north_m] "
                                             "or latlon = [lat_deg, lon_deg]")
    if t.has("position"):
        return _pair(t.vector("position", 2, scalar_ok=False))
    lat, lon = t.vector("latlon", 2, scalar_ok=False)
    if not (-90.0 < lat < 90.0 and -180.0 <= lon <= 180.0):
        raise ConfigError(t.key("latlon"), f"not a position on Earth: ({lat}, {lon})")
    from swarm.geodesy import geodetic_to_enu

    e, n, _ = geodetic_to_enu(lat, lon, site.altitude_m, site.datum)
    return e, n


def _target(t: Table, site: SiteConfig) -> TargetConfig:
    tpos = _position(t, site)
    tv = t.table("velocity", required=False)
    vel = TargetVelocityConfig(
        _pair(tv.vector("offset", 2, [0.0, 0.0], scalar_ok=False)),
        _pair(tv.vector("amplitude", 2, [0.0, 0.0], scalar_ok=False)),
        _pair(tv.vector("omega", 2, [0.0, 0.0], nonneg=True, scalar_ok=False)),
        _pair(tv.vector("phase", 2, [0.0, 0.0], scalar_ok=False)),
    )
    tv.done()
    t.done()
    return TargetConfig(tpos, vel)


def _agents(agents_raw: Any, n: int, site: SiteConfig) -> tuple[AgentConfig, ...]:
    if not isinstance(agents_raw, list):
        raise ConfigError("agents", "expected an array of [[agents]] tables")
    if len(agents_raw) != n:
        raise ConfigError("agents", f"wrong length: formation.separation_deg has {n} angles, "
                                    f"so {n} [[agents]] tables are needed, got {len(agents_raw)}")
    agents = []
    for i, a_raw in enumerate(agents_raw):
        a = Table(a_raw, f"agents[{i}]")
        pos = _position(a, site)
        hdg = a.number("heading_deg")
        alt = a.number("altitude", positive=True) if a.has("altitude") else None
        a.done()
        agents.append(AgentConfig(pos, math.radians(hdg), alt))
    return tuple(agents)


def _vehicle(v: Table) -> VehicleConfig:
    out = VehicleConfig(
        v.number("max_speed", _V.max_speed_m_s, positive=True),
        math.radians(v.number("max_turn_rate_deg", math.degrees(_V.max_turn_rate_rad_s),
                              positive=True)),
        v.number("control_rate_hz", _V.control_rate_hz, positive=True),
        v.number("max_accel", _V.max_accel_m_s2, positive=True),
        v.string("type", _V.type),
        v.number("altitude", _V.altitude_m, positive=True),
        v.number("min_vertical_separation", _V.min_vertical_separation_m, nonneg=True),
        v.number("max_climb_rate", _V.max_climb_rate_m_s, positive=True),
        math.radians(v.number("max_turn_accel_deg", math.degrees(_V.max_turn_accel_rad_s2),
                              positive=True)),
    )
    if out.type not in ("rover", "copter"):
        raise ConfigError(v.key("type"), f"expected \"rover\" or \"copter\", got {out.type!r}")
    lo, hi = CONTROL_RATE_RANGE_HZ
    if not lo < out.control_rate_hz <= hi:
        raise ConfigError(v.key("control_rate_hz"),
                          f"must be above {lo:g} Hz (PX4 leaves offboard on slower setpoints) and "
                          f"at most {hi:g} Hz, got {out.control_rate_hz:g}")
    v.done()
    return out


def _sensing(se: Table) -> SensingConfig:
    sensing = SensingConfig(se.number("position_noise_m", _N.position_noise_m, nonneg=True),
                            se.number("velocity_noise_m_s", _N.velocity_noise_m_s, nonneg=True),
                            se.number("delay_s", _N.delay_s, nonneg=True),
                            se.number("dropout", _N.dropout, nonneg=True),
                            se.number("stale_after_s", _N.stale_after_s, positive=True))
    if sensing.dropout >= 1.0:
        raise ConfigError(se.key("dropout"), f"must be below 1, got {sensing.dropout:g}")
    se.done()
    return sensing


def _network(nw: Table) -> NetworkConfig:
    network = NetworkConfig(nw.number("delay_ms", _W.delay_ms, nonneg=True),
                            nw.number("jitter_ms", _W.jitter_ms, nonneg=True),
                            nw.number("loss", _W.loss, nonneg=True),
                            nw.integer("seed", _W.seed, minimum=0))
    if network.loss >= 1.0:
        raise ConfigError(nw.key("loss"), f"must be below 1, got {network.loss:g}")
    nw.done()
    return network


def _pair(v: tuple[float, ...]) -> tuple[float, float]:
    return (v[0], v[1])


def scenario_sha256(path: str | Path) -> str:
    """sha256 of a scenario file's bytes ('' if unreadable): every vehicle must show the same."""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return ""


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file; every problem is a ``ConfigError``."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError("", f"cannot read {p}: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("", f"{p}: not valid TOML: {exc}") from None
    return parse_scenario(data, str(p))
