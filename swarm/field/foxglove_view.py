"""The swarm as Foxglove channels (``foxglove-sdk``): live over its WebSocket server, or to MCAP.

Fed with decoded mesh messages (what ``swarm monitor`` and the ``swarm sitl`` recording see);
positions become WGS-84 here, at the edge, about the scenario's site datum. Channels:

- ``/vehicle/<i>/fix``, ``/target/fix``: ``foxglove.LocationFix`` (Map panel), 5 Hz
- ``/formation``: ``foxglove.SceneUpdate`` in frame ``site`` (ENU m): the target, the ring of
  radius r, each vehicle with its heading, every edge coloured by its margin (3D panel), 5 Hz
- ``/edge/<name>``: JSON ``d_m``, ``margin_m``, ``err_m`` and the edge's ``d_min_m``,
  ``d_max_m``, ``d_star_m`` (one reporter per edge: its lower-numbered agent)
- ``/agent/<i>``: JSON phase, status, reason, autopilot mode, armed, battery, GNSS, heading
  error (deg), link, loop timing
- ``/swarm``: JSON smallest margin and its edge, largest |distance error|, agents reporting
- ``/log``: ``foxglove.Log``: acknowledgements, commands, autopilot STATUSTEXT, alerts
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import foxglove
from foxglove.channels import LocationFixChannel, LogChannel, SceneUpdateChannel
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    LinePrimitive,
    LinePrimitiveLineType,
    LocationFix,
    Log,
    LogLevel,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    Vector3,
)

from swarm.geodesy import enu_to_geodetic
from swarm.mesh import messages as msg
from swarm.scenario import ScenarioModel

FRAME = "site"
SCENE_PERIOD_S = 0.2
RING_POINTS = 72
GOOD_MARGIN_M = 1.0
SMALL_MARGIN_M = 0.5


def margin_rgba(margin_m: float) -> tuple[float, float, float, float]:
    """Green with a metre or more to a hard limit, amber from 0.5 m, red below."""
    if margin_m >= GOOD_MARGIN_M:
        return (0.1, 0.75, 0.2, 1.0)
    if margin_m >= SMALL_MARGIN_M:
        return (1.0, 0.65, 0.0, 1.0)
    return (0.9, 0.1, 0.1, 1.0)


def fix_heading_deg(heading_rad: float) -> float:
    """ENU heading (rad, counter-clockwise from east) -> LocationFix's (deg clockwise from
    north, [0, 360))."""
    return (90.0 - math.degrees(heading_rad)) % 360.0


def _stamp(t_s: float) -> Timestamp:
    sec = math.floor(t_s)
    return Timestamp(sec=int(sec), nsec=int((t_s - sec) * 1e9))


def _num(v: float) -> float | None:
    """JSON has no NaN: unknown values are null."""
    return float(v) if math.isfinite(v) else None


def edge_reporter(name: str) -> int:
    """The agent whose report of edge ``i_j`` is published: the lower-numbered agent end."""
    ends = [int(k) for k in name.split("_") if int(k) > 0]
    return min(ends)


class FoxgloveView:
    """Channels of one swarm in a Foxglove context; ``feed`` each message, ``tick`` often."""

    def __init__(self, model: ScenarioModel, context: foxglove.Context) -> None:
        self.model = model
        self.datum = model.scenario.site.datum
        self.ctx = context
        self.fix = {i: LocationFixChannel(f"/vehicle/{i}/fix", context=context)
                    for i in range(1, model.n + 1)}
        self.target_fix = LocationFixChannel("/target/fix", context=context)
        self.scene = SceneUpdateChannel("/formation", context=context)
        self.log_ch = LogChannel("/log", context=context)
        self.edge = {name: foxglove.Channel(f"/edge/{name}", context=context)
                     for name in model.names}
        self.agent = {i: foxglove.Channel(f"/agent/{i}", context=context)
                      for i in range(1, model.n + 1)}
        self.swarm = foxglove.Channel("/swarm", context=context)
        self._k = {name: k for k, name in enumerate(model.names)}
        self.states: dict[int, msg.AgentState] = {}
        self.target: msg.TargetObs | None = None
        self.margins: dict[str, tuple[float, float]] = {}  # edge -> (margin, |err|)
        self.reporting: set[int] = set()
        self._last_fix: dict[int, float] = {}
        self._last_scene = -math.inf
        self._statustext: dict[int, str] = {}

    @property
    def topics(self) -> list[str]:
        """Every channel this view advertises."""
        return ([c.topic() for c in self.fix.values()] + [self.target_fix.topic(),
                self.scene.topic(), self.log_ch.topic()]
                + [c.topic() for c in self.edge.values()]
                + [c.topic() for c in self.agent.values()] + [self.swarm.topic()])

    # ------------------------------------------------------------------ input
    def feed(self, m: msg.Message, t_s: float) -> None:
        """One decoded mesh message received at ``t_s`` (s since the epoch)."""
        ns = int(t_s * 1e9)
        if isinstance(m, msg.AgentState) and 1 <= m.agent <= self.model.n:
            self.states[m.agent] = m
            if t_s - self._last_fix.get(m.agent, -math.inf) >= SCENE_PERIOD_S:
                self._last_fix[m.agent] = t_s
                self.fix[m.agent].log(self._location(m.x_m, m.y_m, m.pos_std_m, t_s,
                                                     m.heading_rad), log_time=ns)
        elif isinstance(m, msg.TargetObs):
            first = self.target is None
            self.target = m
            if first or t_s - self._last_fix.get(0, -math.inf) >= SCENE_PERIOD_S:
                self._last_fix[0] = t_s
                self.target_fix.log(self._location(m.x_m, m.y_m, m.pos_std_m, t_s), log_time=ns)
        elif isinstance(m, msg.Telemetry) and 1 <= m.agent <= self.model.n:
            self._telemetry(m, t_s, ns)
        elif isinstance(m, msg.Ack):
            self.log(f"agent {m.agent}: {m.action} from {m.sender} "
                     f"{'accepted' if m.accepted else 'REFUSED'}"
                     f"{': ' + m.reason if m.reason else ''} (phase {m.phase})", t_s,
                     LogLevel.Info if m.accepted else LogLevel.Warning, f"agent {m.agent}")
        elif isinstance(m, msg.Command):
            self.log(f"command {m.action} to {'all' if m.agent == 0 else m.agent} "
                     f"from {m.sender} (seq {m.seq})", t_s, LogLevel.Info, "operator")
        self.tick(t_s)

    def log(self, text: str, t_s: float, level: LogLevel = LogLevel.Info,
            name: str = "swarm") -> None:
        self.log_ch.log(Log(timestamp=_stamp(t_s), level=level, message=text, name=name),
                        log_time=int(t_s * 1e9))

    def _telemetry(self, m: msg.Telemetry, t_s: float, ns: int) -> None:
        self.reporting.add(m.agent)
        for e in m.edges:
            k = self._k.get(e.name)
            if k is None or edge_reporter(e.name) != m.agent:
                continue
            self.margins[e.name] = (e.margin_m, abs(e.err_m))
            self.edge[e.name].log({
                "d_m": _num(e.d_m), "margin_m": _num(e.margin_m), "err_m": _num(e.err_m),
                "d_min_m": float(self.model.d_min[k]), "d_max_m": float(self.model.d_max[k]),
                "d_star_m": float(self.model.d_star[k])}, log_time=ns)
        self.agent[m.agent].log({
            "phase": m.mode, "status": m.status, "reason": m.reason,
            "autopilot_mode": m.autopilot_mode, "armed": m.armed,
            "battery_pct": _num(m.battery_pct) if m.battery_pct >= 0 else None,
            "battery_v": _num(m.battery_v) if m.battery_v > 0 else None,
            "fix_type": m.fix_type, "h_acc_m": _num(m.h_acc_m), "satellites": m.satellites,
            "own_fix": m.own_fix, "heading_err_deg": _num(math.degrees(m.heading_err_rad)),
            "link_ok": m.link_ok, "link_age_s": _num(m.link_age_s),
            "link_loss_pct": _num(m.link_loss_pct),
            "loop_period_ms": _num(1000 * m.loop_period_mean_s),
            "loop_jitter_ms": _num(1000 * m.loop_jitter_s), "missed_periods": m.missed_periods,
            "funnel_relaxed_s": _num(m.funnel_relaxed_s)}, log_time=ns)
        if m.statustext and m.statustext[-1] != self._statustext.get(m.agent):
            self._statustext[m.agent] = m.statustext[-1]
            self.log(f"autopilot {m.agent}: {m.statustext[-1]}", t_s, LogLevel.Info,
                     f"autopilot {m.agent}")
        if self.margins:
            name, (margin, _) = min(self.margins.items(), key=lambda kv: kv[1][0])
            self.swarm.log({"smallest_margin_m": _num(margin), "smallest_margin_edge": name,
                            "max_abs_distance_error_m": _num(max(v[1] for v in
                                                                 self.margins.values())),
                            "agents_reporting": len(self.reporting)}, log_time=ns)

    # ------------------------------------------------------------------ output
    def _location(self, x: float, y: float, std: float, t_s: float,
                  heading: float | None = None) -> LocationFix:
        lat, lon, alt = enu_to_geodetic(x, y, 0.0, self.datum)
        var = std * std
        kw: dict[str, Any] = {}
        if heading is not None:  # LocationFix.heading: degrees clockwise from north
            kw["heading"] = fix_heading_deg(heading)
        return LocationFix(timestamp=_stamp(t_s), frame_id=FRAME, latitude=lat, longitude=lon,
                           altitude=alt, position_covariance=[var, 0, 0, 0, var, 0, 0, 0, var],
                           **kw)

    def tick(self, t_s: float) -> None:
        """The formation's scene, at most every SCENE_PERIOD_S."""
        if t_s - self._last_scene < SCENE_PERIOD_S or not self.states:
            return
        self._last_scene = t_s
        stamp = _stamp(t_s)
        ents = []
        pos = {i: (s.x_m, s.y_m) for i, s in self.states.items()}
        if self.target is not None:
            tx, ty = self.target.x_m, self.target.y_m
            pos[0] = (tx, ty)
            r = self.model.scenario.formation.radius_m
            ring = [Point3(x=tx + r * math.cos(a), y=ty + r * math.sin(a), z=0.0)
                    for a in (2 * math.pi * k / RING_POINTS for k in range(RING_POINTS + 1))]
            ents.append(SceneEntity(
                timestamp=stamp, frame_id=FRAME, id="target",
                spheres=[SpherePrimitive(pose=_pose(tx, ty, 0.0), size=Vector3(x=1, y=1, z=1),
                                         color=Color(r=0.9, g=0.2, b=0.9, a=1.0))],
                lines=[LinePrimitive(type=LinePrimitiveLineType.LineStrip, thickness=0.05,
                                     points=ring, color=Color(r=0.6, g=0.6, b=0.6, a=0.8))]))
        for i, s in self.states.items():
            ents.append(SceneEntity(
                timestamp=stamp, frame_id=FRAME, id=f"vehicle {i}",
                arrows=[ArrowPrimitive(pose=_pose(s.x_m, s.y_m, s.heading_rad),
                                       shaft_length=1.0, shaft_diameter=0.15,
                                       head_length=0.5, head_diameter=0.4,
                                       color=Color(r=0.1, g=0.4, b=0.9, a=1.0))]))
        lines = []
        for name in self.model.names:
            a, b = (int(k) for k in name.split("_"))
            if a in pos and b in pos and name in self.margins:
                lines.append(LinePrimitive(
                    type=LinePrimitiveLineType.LineList, thickness=0.08,
                    points=[Point3(x=pos[a][0], y=pos[a][1], z=0.0),
                            Point3(x=pos[b][0], y=pos[b][1], z=0.0)],
                    color=Color(**dict(zip("rgba", margin_rgba(self.margins[name][0]))))))
        ents.append(SceneEntity(timestamp=stamp, frame_id=FRAME, id="edges", lines=lines))
        self.scene.log(SceneUpdate(entities=ents), log_time=int(t_s * 1e9))


def _pose(x: float, y: float, yaw: float) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=0.0),
                orientation=Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))


def message_from_record(body: dict[str, Any]) -> msg.Message | None:
    """A ``swarm sitl`` recording line's message (``msgspec.to_builtins`` + its type name)."""
    import msgspec

    kind = getattr(msg, str(body.get("type", "")), None)
    if kind is None or kind not in msg.Message.__args__:
        return None
    return msgspec.convert({k: v for k, v in body.items() if k != "type"}, kind)


def recording_to_mcap(model: ScenarioModel, recording: Path, out: Path) -> int:
    """Every message of a ``swarm sitl`` recording through the same channels into an MCAP file;
    returns the number of messages fed."""
    import json

    ctx = foxglove.Context()
    view = FoxgloveView(model, ctx)
    fed = 0
    with foxglove.open_mcap(out, allow_overwrite=True, context=ctx):
        with open(recording, encoding="utf-8") as fh:
            for line in fh:
                rec = json.loads(line)
                if "msg" not in rec:
                    who = rec["key"].rsplit("/", 1)[-1]
                    view.log(f"{who} {'joined' if rec['alive'] else 'left'} the mesh",
                             rec["rx"], LogLevel.Info if rec["alive"] else LogLevel.Warning)
                    continue
                m = message_from_record(rec["msg"])
                if m is not None:
                    view.feed(m, rec["rx"])
                    fed += 1
    return fed


def layout(model: ScenarioModel) -> str:
    """A Foxglove layout (JSON) for this view's channels: the map and the 3D formation, the
    edges' distances and margins, the agents' phases and heading errors, and the log."""
    import foxglove.layouts as fl

    tgt = [n for n in model.names if n.endswith("_0")]
    mutual = [n for n in model.names if not n.endswith("_0")]

    def plot(title: str, paths: list[tuple[str, str]], y_label: str) -> fl.PlotPanel:
        return fl.PlotPanel(title=title, config=fl.PlotConfig(
            paths=[fl.PlotSeries(value=v, label=lab) for v, lab in paths], show_legend=True,
            y_axis_label=y_label))

    def split(direction: str, *items: Any) -> fl.SplitContainer:
        return fl.SplitContainer(direction=direction,
                                 items=[fl.SplitItem(content=c) for c in items])

    agents = range(1, model.n + 1)
    view = split(
        "row",
        split("column",
              fl.MapPanel(title="vehicles and target", config=fl.MapConfig(
                  follow_topic="/target/fix")),
              fl.ThreeDeePanel(title="formation (site ENU, edges by margin)",
                               config=fl.ThreeDeeConfig(follow_tf=FRAME))),
        split("column",
              plot("distance to the target (m)",
                   [(f"/edge/{n}.d_m", n) for n in tgt], "m"),
              plot("smallest margin to a hard limit (m)",
                   [("/swarm.smallest_margin_m", "swarm")]
                   + [(f"/edge/{n}.margin_m", n) for n in mutual], "m"),
              plot("heading error e_theta (deg)",
                   [(f"/agent/{i}.heading_err_deg", str(i)) for i in agents], "deg")),
        split("column",
              fl.StateTransitionsPanel(title="phases", config=fl.StateTransitionsConfig(
                  paths=[fl.StateTransitionsSeries(value=f"/agent/{i}.phase", label=str(i))
                         for i in agents])),
              fl.LogPanel(title="acks, commands, STATUSTEXT", config=fl.LogConfig(
                  topic_to_render="/log"))))
    return fl.Layout(content=view).to_json()
