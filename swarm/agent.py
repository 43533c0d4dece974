"""The onboard agent: composition root for one vehicle (``swarm agent CONFIG --agent i``).

Each control period: read the own vehicle over MAVLink, publish the own state on the mesh,
feed received neighbour states and target observations into their Kalman tracks, predict them
to the control instant, run the deployed controller, send (v, w). Safe behaviours (reason in
telemetry): a graph neighbour that leaves (liveliness) or goes stale is kept at its last known
position, standing still, so its edge stays protected while the agent keeps enclosing the
target (holding instead lets the target run into a stopped agent: measured in the kill test);
the target gone or stale makes the agent hold (zero setpoint); a lost vehicle link stops
commanding until heartbeats return; a controller fallback is sent as its own safe command. Mesh
commands: start, hold, stop, to one agent or all. SIGTERM/SIGINT: vehicle told to hold, mesh
closed, log flushed.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import math
import signal
import statistics
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from swarm import controller as ctl
from swarm.config import Scenario
from swarm.errors import LinkError, MessageError
from swarm.estimation import Track
from swarm.mesh import keys
from swarm.mesh import messages as msg
from swarm.mesh.zenoh_mesh import Impairment, ZenohMesh
from swarm.scenario import build

log = logging.getLogger("swarm.agent")

TELEMETRY_RATE_HZ = 5.0


@dataclass
class AgentOptions:
    scenario: Scenario
    agent: int  # 1..N
    vehicle_url: str
    zenoh: dict | str | Path
    backend: str = "pymavlink"
    sysid: int | None = None
    signing_key: bytes | None = None
    log_file: str | None = None
    impaired: bool = True  # apply [network] impairment to what this agent receives
    baud: int = 57600
    clock_offset_s: float = 0.0  # fault injection for tests: this agent's clock runs ahead


CLOCK_SYNC_PERIOD_S = 5.0


def scenario_hash(path: str) -> str:
    """sha256 of the scenario file's bytes: every vehicle of a run must show the same."""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return ""


@dataclass
class Peer:
    track: Track = field(default_factory=Track)
    last_seq: int = -1
    received: int = 0
    lost: int = 0
    left: bool = False
    mode: str = "unknown"


class Agent:
    def __init__(self, opt: AgentOptions) -> None:
        self.opt = opt
        sc = opt.scenario
        self.model = build(sc)
        self.name = sc.name
        self.i = opt.agent
        if not 1 <= self.i <= self.model.n:
            raise ValueError(f"--agent must be in 1..{self.model.n}, got {self.i}")
        self.view = self.model.local_view(self.i - 1)
        self.nbrs = [j + 1 for j in self.view.neighbours]  # 1-based agent numbers
        self.dt = 1.0 / sc.vehicle.control_rate_hz
        self.limits = ctl.Limits(sc.vehicle.max_speed_m_s, sc.vehicle.max_turn_rate_rad_s,
                                 self.dt)
        self.controller = self._new_controller()
        self.peers = {str(j): Peer() for j in self.nbrs}
        self.peers["target"] = Peer(Track(q_accel=1.0, r_pos_m=0.1))
        self.mode = "idle"
        self.reason = "waiting for start"
        self.status = "idle"
        self.start_epoch: float | None = None
        self.seq = 0
        self.tel_seq = 0
        self.invalid = 0
        self.periods: deque[float] = deque(maxlen=200)
        self.missed = 0
        self.running = True
        self.last_cmd: ctl.Command | None = None
        self.link = None
        self.logf = None
        self.sha256 = scenario_hash(sc.source)
        self.offsets: dict[str, tuple[float, float]] = {}  # neighbour -> (offset, jitter) s
        self._sync_stop = threading.Event()
        self._preflight_queries: list = []

    def clock(self) -> float:
        """This agent's clock (Unix seconds), with the test-only injected offset."""
        return time.time() + self.opt.clock_offset_s

    def _clock_sync(self) -> None:
        """Offsets to every graph neighbour's clock, re-estimated every few seconds; preflight
        queries answered from here (it may read autopilot parameters: never in a callback)."""
        next_sync = 0.0
        while not self._sync_stop.wait(0.2):
            self._answer_preflight()
            if time.monotonic() < next_sync:
                continue
            missing = len(self.offsets) < len(self.nbrs)  # retry soon until every one answered
            next_sync = time.monotonic() + (0.5 if missing else CLOCK_SYNC_PERIOD_S)
            for j in self.nbrs:
                try:
                    r = self.mesh.clock_offset(keys.time(self.name, j), self.clock)
                except Exception as exc:  # a failed query only leaves the old estimate
                    log.debug("agent %d: clock query to %d failed: %s", self.i, j, exc)
                    continue
                if r is not None:
                    self.offsets[str(j)] = (r[0], r[1])

    def _answer_preflight(self) -> None:
        from swarm import preflight

        with self.mesh._lock:
            queries, self._preflight_queries[:] = list(self._preflight_queries), []
        for q in queries:
            with q:  # dropping the query finalises it for the asker
                try:
                    body = preflight.agent_report(self)
                except Exception as exc:  # the report must answer, whatever fails inside it
                    body = {"agent": self.i, "sha256": self.sha256, "position": None,
                            "rows": [["agent report", f"failed: {exc}", "report", False]]}
                try:
                    q.reply(keys.preflight(self.name, self.i), json.dumps(body).encode())
                except Exception as exc:
                    log.warning("agent %d: preflight reply failed: %s", self.i, exc)

    def _new_controller(self) -> ctl.Controller:
        sc = self.opt.scenario
        return ctl.Controller(self.view, self.model.d_min, self.model.d_max, sc.control.mu_m,
                              self.limits)

    # ------------------------------------------------------------------ wiring
    def _open_link(self):
        sysid = self.opt.sysid or self.i
        if self.opt.backend == "mavsdk":
            from swarm.vehicle.mavsdk_link import MavsdkLink

            return MavsdkLink(self.opt.vehicle_url, sysid, self.opt.baud)
        from swarm.vehicle.mavlink_link import MavlinkLink

        return MavlinkLink(self.opt.vehicle_url, sysid, baud=self.opt.baud,
                           signing_key=self.opt.signing_key,
                           setpoint_rate_hz=max(10.0, self.opt.scenario.vehicle.control_rate_hz))

    def run(self) -> int:
        """The process's life: returns the exit code."""

        def stop(signum, frame) -> None:
            self.running = False

        signal.signal(signal.SIGTERM, stop)
        signal.signal(signal.SIGINT, stop)
        net = self.opt.scenario.network
        imp = Impairment(net.delay_ms, net.jitter_ms, net.loss, net.seed * 1000 + self.i) \
            if self.opt.impaired else Impairment()
        with contextlib.ExitStack() as stack:
            if self.opt.log_file:
                self.logf = stack.enter_context(open(self.opt.log_file, "w", encoding="utf-8"))
            mesh = stack.enter_context(ZenohMesh(self.opt.zenoh, imp))
            self.mesh = mesh
            for j in self.nbrs:
                mesh.subscribe(keys.state(self.name, j))
                mesh.watch_alive(keys.alive(self.name, j))
            mesh.subscribe(keys.target_obs(self.name))
            mesh.watch_alive(keys.alive(self.name, "target"))
            mesh.subscribe(keys.command(self.name, self.i), impaired=False)
            mesh.subscribe(keys.command(self.name, "all"), impaired=False)
            self.link = self._open_link()
            stack.callback(self._shutdown_vehicle)
            try:
                self.link.connect(timeout_s=20.0)
            except LinkError as exc:
                log.error("agent %d: %s", self.i, exc)
                return 1
            mesh.declare_alive(keys.alive(self.name, self.i))
            mesh.serve_clock(keys.time(self.name, self.i), self.clock)
            mesh.serve_deferred(keys.preflight(self.name, self.i), self._preflight_queries)
            sync = threading.Thread(target=self._clock_sync, name="clock-sync", daemon=True)
            sync.start()
            stack.callback(sync.join, 2.0)
            stack.callback(self._sync_stop.set)
            self._loop()
        return 0

    def _shutdown_vehicle(self) -> None:
        if self.link is None:
            return
        try:
            if self.mode == "running":
                self.link.hold()
        except (LinkError, ValueError) as exc:
            log.warning("agent %d: hold on shutdown failed: %s", self.i, exc)
        finally:
            self.link.close()

    # ------------------------------------------------------------------ loop
    def _loop(self) -> None:
        next_t = time.monotonic()
        next_tel = next_t
        last = None
        while self.running:
            now_m = time.monotonic()
            if last is not None:
                self.periods.append(now_m - last)
                if now_m - last > 1.5 * self.dt:
                    self.missed += 1
            last = now_m
            self._period(self.clock(), now_m)
            if now_m >= next_tel:
                self._telemetry(self.clock())
                next_tel += 1.0 / TELEMETRY_RATE_HZ
            next_t += self.dt
            wait = next_t - time.monotonic()
            if wait > 0:
                time.sleep(wait)  # the loop's own pacing
            else:
                next_t = time.monotonic()

    def _period(self, now: float, now_m: float) -> None:
        st = self.link.state()
        self._drain(now)
        if st is None or not st.link_ok:
            if self.mode == "running":
                self.mode = "link_lost"
            self.reason = "vehicle link lost (no heartbeat for 3 s)"
            self.status = "fallback"
            return
        if self.mode == "link_lost":
            self.mode = "running"
        # the own state, stamped with the telemetry's age
        t_state = now - max(0.0, now_m - st.t_s)
        self.seq += 1
        self.mesh.put(keys.state(self.name, self.i), msg.encode(msg.AgentState(
            msg.SCHEMA_VERSION, self.i, self.seq, t_state, st.x_m, st.y_m, st.vx_m_s, st.vy_m_s,
            st.heading_rad, self.mode)))
        if self.mode != "running":
            return
        problem, lost = self._neighbourhood_problem(now)
        if problem:
            self.reason = problem
            self.status = "holding"
            self.link.send_setpoint(0.0, 0.0)
            return
        p_n, v_n = [], []
        for j in self.nbrs:
            tr = self.peers[str(j)].track
            if str(j) in lost:
                # a lost neighbour is kept where it was last seen, standing still (its vehicle's
                # own failsafe stops it): its edge stays protected by the safety filter
                p_n.append(tr.predict(tr.last_time())[0])
                v_n.append(np.zeros(2))
            else:
                pos, vel, _ = tr.predict(now)
                p_n.append(pos)
                v_n.append(vel)
        p0, v0, _ = self.peers["target"].track.predict(now)
        cmd = self.controller.step(np.array([st.x_m, st.y_m]), st.heading_rad, np.array(p_n),
                                   np.array(v_n), p0, v0)
        self.last_cmd = cmd
        self.status = cmd.status.name.lower()
        self.reason = "; ".join([cmd.reason.name.lower()] + [lost[k] for k in sorted(lost)])
        self.link.send_setpoint(cmd.v_m_s, cmd.w_rad_s)
        if self.logf:
            used = {k: p.track.last_time() for k, p in self.peers.items()}
            self.logf.write(json.dumps({"t": now, "x": st.x_m, "y": st.y_m,
                                        "heading": st.heading_rad, "v": cmd.v_m_s,
                                        "w": cmd.w_rad_s, "status": self.status,
                                        "reason": self.reason, "newest_stamp": used}) + "\n")

    def _neighbourhood_problem(self, now: float) -> tuple[str, dict[str, str]]:
        """(reason to hold, {neighbour: why it is treated as lost}).

        The agent holds when it cannot follow the target (gone, stale, never seen) or has never
        seen a neighbour; a neighbour that leaves or goes stale is kept at its last position.
        """
        stale = self.opt.scenario.sensing.stale_after_s
        lost: dict[str, str] = {}
        for src, peer in self.peers.items():
            what = "target" if src == "target" else f"neighbour {src}"
            if not peer.track.initialised:
                return f"no estimate of {what} yet", lost
            why = ""
            if peer.left:
                why = f"{what} left the mesh"
            elif peer.track.age(now) > stale:
                why = f"{what} estimate stale ({peer.track.age(now):.1f} s)"
            if why and src == "target":
                return why, lost
            if why:
                lost[src] = why + ", kept at its last position"
        return "", lost

    def _drain(self, now: float) -> None:
        for key, data in self.mesh.poll():
            try:
                m = msg.decode(data)
            except MessageError as exc:
                self.invalid += 1
                log.warning("agent %d: dropped a message on %s: %s", self.i, key, exc,
                            extra={"agent": self.i})
                continue
            if isinstance(m, msg.AgentState) and str(m.agent) in self.peers:
                p = self.peers[str(m.agent)]
                if m.seq > p.last_seq + 1 and p.last_seq >= 0:
                    p.lost += m.seq - p.last_seq - 1
                p.last_seq = max(p.last_seq, m.seq)
                p.received += 1
                p.mode = m.mode
                p.left = False
                # the sender's stamp on our clock: minus its measured offset
                off = self.offsets.get(str(m.agent), (0.0, 0.0))[0]
                p.track.update(m.t_s - off, [m.x_m, m.y_m], [m.vx_m_s, m.vy_m_s])
            elif isinstance(m, msg.TargetObs):
                p = self.peers["target"]
                if m.seq > p.last_seq + 1 and p.last_seq >= 0:
                    p.lost += m.seq - p.last_seq - 1
                p.last_seq = max(p.last_seq, m.seq)
                p.received += 1
                p.left = False
                p.track.update(m.t_s, [m.x_m, m.y_m])
            elif isinstance(m, msg.Command) and m.agent in (0, self.i):
                self._command(m)
        for key, alive in self.mesh.alive_events():
            src = key.rsplit("/", 1)[-1]
            if src in self.peers and not alive:
                self.peers[src].left = True
                log.warning("agent %d: %s left the mesh", self.i, src)

    def _command(self, m: msg.Command) -> None:
        log.info("agent %d: command %s", self.i, m.action)
        try:
            if m.action == "start":
                self.start_epoch = m.start_epoch_s or self.clock()
                if not self.link.state().armed:
                    self.link.arm()
                self.link.start_guided()
                self.controller = self._new_controller()
                self.mode = "running"
                self.reason = "none"
            elif m.action == "hold":
                self.link.hold()
                self.mode = "holding"
                self.reason = "operator hold"
            elif m.action == "stop":
                if self.mode in ("running", "holding"):
                    self.link.hold()
                self.link.disarm()
                self.mode = "stopped"
                self.reason = "operator stop"
        except LinkError as exc:
            self.reason = f"command {m.action} failed: {exc}"
            log.error("agent %d: %s", self.i, self.reason)

    def _telemetry(self, now: float) -> None:
        st = self.link.state() if self.link else None
        edges = []
        if st is not None:
            own = np.array([st.x_m, st.y_m])
            for r, (a, b) in zip(self.view.edge_rows, zip(self.view.edges.a, self.view.edges.b)):
                other = b if a == 0 else a
                src = "target" if other == len(self.nbrs) + 1 else str(self.nbrs[other - 1])
                tr = self.peers[src].track
                if not tr.initialised:
                    continue
                d = float(np.linalg.norm(own - tr.predict(now)[0]))
                margin = min(d - self.model.d_min[r], self.model.d_max[r] - d)
                edges.append(msg.EdgeTelemetry(self.model.names[r], d, float(margin)))
        tracks = []
        for src, p in self.peers.items():
            if p.track.initialised:
                pos = p.track.predict(now)[0]
                tracks.append(msg.TrackTelemetry(src, float(p.track.age(now)),
                                                 float(p.track.position_std(now)),
                                                 float(pos[0]), float(pos[1]), now))
        per = list(self.periods)
        self.tel_seq += 1
        t = msg.Telemetry(
            msg.SCHEMA_VERSION, self.i, self.tel_seq, now, self.mode, self.status, self.reason,
            edges, tracks, self.controller.relaxed_s,
            statistics.fmean(per) if per else math.nan,
            statistics.pstdev(per) if len(per) > 1 else 0.0, self.missed,
            bool(st is not None and st.link_ok),
            {k: p.received for k, p in self.peers.items()},
            {k: p.lost for k, p in self.peers.items()}, self.invalid,
            st.x_m if st else 0.0, st.y_m if st else 0.0, self.sha256,
            {k: v[0] for k, v in self.offsets.items()}, {k: v[1] for k, v in self.offsets.items()})
        self.mesh.put(keys.telemetry(self.name, self.i), msg.encode(t))
