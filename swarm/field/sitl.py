"""``swarm sitl``: the whole swarm on one machine, as separate processes, and its recording.

Starts one mock vehicle (or uses an external MAVLink vehicle, ``--vehicle I=URL``) and one
agent per agent and the target source (real Zenoh on 127.0.0.1, real MAVLink over UDP),
records every mesh message, starts the swarm with a mesh command (copters arm and take off to
their layers), at the end of the duration sends the end command (land: copters land, rovers
stop and disarm) and waits until every vehicle is disarmed on the ground (with a timeout that
is reported), stops everything (SIGTERM, then SIGKILL after a watchdog timeout) and writes the
summary: computed from the mock vehicles' ground truth, or for an external vehicle from its
agent's own published states (which the summary says).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from array import array
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from swarm.config import Scenario, load_scenario
from swarm.core.geometry import edge_lengths, turn_around_travel
from swarm.errors import ConfigError, MessageError, SwarmError
from swarm.field import capacity, command, faults, lifeline, netns
from swarm.field.faults import Fault
from swarm.field.truth import Track, TruthReceiver, read_tracks
from swarm.mesh import keys, limits
from swarm.mesh import messages as msg
from swarm.mesh.zenoh_mesh import ZenohMesh, peer_config
from swarm.scenario import build
from swarm.sim.result import Checks, SimResult, Trajectory, funnel_margin
from swarm.vehicle import flavours as fl
from swarm.vehicle import param_file

STOP_TIMEOUT_S = 5.0
LOG_RATE_HZ = 50.0
# the mocks' truth datagrams: only each vehicle's newest is read while running (the end's
# disarmed check; the summary reads the truth files, every physics step); at every physics
# step (200 Hz) this process spent ~9 % of a core decoding them at 8 vehicles
TRUTH_RATE_HZ = 20.0
END_TIMEOUT_S = 90.0  # land / stop: every vehicle disarmed on the ground within this
# the faults that act on a vehicle's mock (sitl signals it, or the mock times them itself)
MOCK_FAULTS = ("one_way", "takeover", "gnss_glitch", "low_battery")
UP_TIMEOUT_S = 60.0  # every agent and the target up within this (plus a cold start's first fix)
START_REPEAT_S = 5.0  # a fault plan's operator start, put again for as long as `swarm command`


PORT_FLOOR = 20000  # free_ports draws from [PORT_FLOOR, the kernel's ephemeral range)


def _ephemeral_low() -> int:
    """The lowest port the kernel hands out by itself (ip_local_port_range; 32768 if unread)."""
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def free_ports(kind: int, k: int) -> list[int]:
    """k distinct free ports on 127.0.0.1, found by holding k sockets bound at once (ports
    asked for one at a time can repeat: the kernel may hand a released port out again, and
    two UDP sockets with SO_REUSEADDR on one port split its datagrams: found when agent 2 lost
    its autopilot for 40 s to the tracker's control socket). Drawn below the kernel's
    ephemeral range, so that no socket bound to port 0 (every udpout link of a run) can take
    one between here and its process binding it (found: an agent's udpin "address already in
    use" in a full test run); from the kernel if that fails."""
    import random

    socks: list[socket.socket] = []
    try:
        low = _ephemeral_low()
        pool = random.sample(range(PORT_FLOOR, low), min(max(low - PORT_FLOOR, 0), 64 * k))
        for port in pool:
            if len(socks) == k:
                break
            s = socket.socket(socket.AF_INET, kind)
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                s.close()
                continue
            socks.append(s)
        while len(socks) < k:  # the low range is full or too small: the kernel's choice
            s = socket.socket(socket.AF_INET, kind)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


@dataclass
class Proc:
    name: str
    popen: subprocess.Popen
    log_path: Path
    stopped_in_s: float | None = None
    killed: bool = False
    args: list[str] = field(default_factory=list)


@dataclass
class SitlOptions:
    config: str
    duration_s: float
    out: Path
    plots: bool = False
    autopilot: str = "px4"
    kill_agent: int | None = None  # fault injection for tests: SIGKILL this agent ...
    kill_at_s: float = 0.0  # ... this long after the start
    takeover: int | None = None  # fault injection: the pilot of this vehicle takes over ...
    takeover_at_s: float = 0.0  # ... this long after the start (SIGUSR1 to its mock)
    stall: tuple[int, float, float] | None = None  # (agent, after s, for s): its loop blocks
    sigstop: tuple[int, float, float] | None = None  # (agent, at s, for s): SIGSTOP, SIGCONT
    bundles: str | None = None  # run the processes of rendered bundles (secured mesh)
    start: bool = True  # False: the swarm stays idle (preflight demonstrations)
    extra_agent_args: list[str] = field(default_factory=list)
    external: dict[int, str] = field(default_factory=dict)  # agent -> MAVLink URL (no mock)
    end: str = "land"  # the end command: land, rtl or hold
    battery_drain: tuple[int, float] | None = None  # (vehicle, percent per armed minute)
    end_timeout_s: float = END_TIMEOUT_S
    mock_params: list[str] = field(default_factory=list)  # NAME=VALUE for every mock
    deafen: tuple[int, float, float] | None = None  # (vehicle, at s, for s): one-way link
    target: str = "mock"  # mock: a tracker mock over MAVLink; script: swarm target's motion
    target_config: str | None = None  # the target mock drives this scenario's motion instead
    gnss: str | None = None  # the mocks' receiver preset (default: the scenario's)
    gnss_faults: list[tuple[int, str]] = field(default_factory=list)  # (vehicle, fault)
    cold_starts: list[tuple[int, float]] = field(default_factory=list)  # (vehicle, TTFF s)
    progress: Callable[[str], None] | None = None  # a line every PROGRESS_S while it runs
    faults: list[Fault] = field(default_factory=list)  # a chaos plan's schedule (swarm chaos)
    netns: bool = False  # each vehicle in a network namespace of its own (root; swarm.field.netns)
    allow_late: bool = False  # run even if this machine cannot hold the swarm in real time

    def schedule(self) -> list[Fault]:
        """Every scheduled fault: the single-fault options' and the plan's."""
        out = list(self.faults)
        if self.kill_agent is not None:
            out.append(Fault("kill", self.kill_at_s, vehicle=self.kill_agent))
        if self.takeover is not None:
            out.append(Fault("takeover", self.takeover_at_s, vehicle=self.takeover))
        if self.stall:
            out.append(Fault("stall", self.stall[1], self.stall[2], vehicle=self.stall[0]))
        if self.sigstop:
            out.append(Fault("freeze", self.sigstop[1], self.sigstop[2],
                             vehicle=self.sigstop[0]))
        if self.deafen:
            out.append(Fault("one_way", self.deafen[1], self.deafen[2], vehicle=self.deafen[0]))
        return out


PROGRESS_S = 10.0
TARGET_SYSID = 200  # the target tracker mock's MAVLink system id
TAKEOFF_RATE_M_S = 1.0  # the slowest climb we plan for (PX4 MPC_TKO_SPEED is 1.5)


def takeoff_allowance_s(sc: Scenario) -> float:
    """Copters: the time to climb to the highest layer and enter the guided mode."""
    return max(sc.layers_m) / TAKEOFF_RATE_M_S + 3.0 if sc.copters else 0.0


def autopilots(spec: str, n: int) -> list[str]:
    """The mocks' autopilot per agent from --autopilot: px4, ardupilot, mixed or a list."""
    if spec == "mixed":
        return ["px4" if i % 2 else "ardupilot" for i in range(1, n + 1)]
    names = [x.strip() for x in spec.split(",")]
    bad = [x for x in names if x not in ("px4", "ardupilot")]
    if bad or len(names) not in (1, n):
        raise SwarmError(f"--autopilot: expected px4, ardupilot, mixed or {n} of them "
                         f"comma-separated, got {spec!r}")
    return names * n if len(names) == 1 else names


def tuned_params(autopilot: str, sc: Scenario) -> list[str]:
    """``--param`` arguments that tune a mock's autopilot to the scenario's [vehicle] braking,
    turning, turn ramp and speed and set its failsafes, as a vehicle set up for the swarm
    carries (docs/vehicle.md: a default ArduPilot rover brakes its setpoint at 1 m/s^2, the SIH
    PX4 rover drives at most 1.8 m/s, and the agent would fly either as if at the scenario's
    figures; a PX4 out of the box answers a setpoint loss with Position mode, not Hold)."""
    kind = fl.flavour(autopilot if "-" in autopilot else f"{autopilot}-{sc.vehicle.type}")
    veh = sc.vehicle
    tuned = kind.tuned_params(veh.max_accel_m_s2, veh.max_speed_m_s, veh.max_turn_rate_rad_s,
                              veh.max_turn_accel_rad_s2)
    return [x for k, v in {**tuned, **param_file.FAILSAFES[kind.kind]}.items()
            for x in ("--param", f"{k}={v:.10g}")]


def _spawn(name: str, args: list[str], logdir: Path, suffix: str = "") -> Proc:
    lp = logdir / f"{name}{suffix}.log"
    fh = open(lp, "wb")  # noqa: SIM115 - handed to the child, closed right after spawning
    try:
        p = subprocess.Popen(args, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True,
                             env={**os.environ, "PYTHONUNBUFFERED": "1",
                                  **lifeline.env_for_child()})
    finally:
        fh.close()
    return Proc(name, p, lp, args=args)


def _stop_all(procs: list[Proc]) -> None:
    """SIGTERM every process (agents first: they hold their vehicles), then SIGKILL stragglers."""
    procs = [p for p in procs if p.stopped_in_s is None]
    t0 = time.monotonic()
    for pr in procs:
        if pr.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(pr.popen.pid, signal.SIGTERM)
    for pr in procs:
        left = STOP_TIMEOUT_S - (time.monotonic() - t0)
        try:
            pr.popen.wait(timeout=max(0.1, left))
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(pr.popen.pid, signal.SIGKILL)
            pr.killed = True
            pr.popen.wait(timeout=STOP_TIMEOUT_S)
        pr.stopped_in_s = time.monotonic() - t0


@dataclass
class _Specs:
    """How to start each process: the scenario file, per-agent arguments, mesh configs."""

    config: str
    mock_args: list[list[str] | None]  # None: an external vehicle
    agent_args: list[list[str]]
    target: Path | dict
    recorder: Path | dict
    target_port: int = 0  # the tracker mock -> its target source (UDP)
    agent_endpoints: list[str] = field(default_factory=list)  # local mesh only (the flooder)
    prefix: list[list[str]] = field(default_factory=list)  # per vehicle: run it in its netns
    truth_host: str = "127.0.0.1"  # where the mocks send ground truth


def _local_specs(opt: SitlOptions, n: int, out: Path, sc: Scenario,
                 tb: netns.Testbed | None = None) -> _Specs:
    """Unsecured loopback mesh: every process its own port, linked to all others, each pair
    dialed from one side only (the recorder dials everyone, the target every agent, agent i
    the agents after it; see ``swarm.field.fleet.zenoh_config`` for why). With a testbed,
    vehicle i's agent listens on its namespace's address and the recorder and the target on
    the host's end of the testbed."""
    names = ["recorder", "target"] + [f"agent_{i}" for i in range(1, n + 1)]
    host = tb.host_ip if tb else "127.0.0.1"
    ports = free_ports(socket.SOCK_STREAM, len(names))
    eps = {nm: f"tcp/{host}:{p}" for nm, p in zip(names, ports)}
    if tb:
        eps.update({f"agent_{i}": f"tcp/{tb.ip(i)}:7447" for i in range(1, n + 1)})
    (out / "zenoh").mkdir(exist_ok=True)
    cfgs = {}
    for k, nm in enumerate(names):
        cfg = peer_config([eps[nm]], [eps[o] for o in names[k + 1:]])
        path = out / "zenoh" / f"{nm}.json5"
        path.write_text(json.dumps(cfg, indent=2) + "\n", encoding="utf-8")
        cfgs[nm] = path
    *mav, target_src = free_ports(socket.SOCK_DGRAM, n + 1)
    aps = autopilots(opt.autopilot, n)
    drain = opt.battery_drain
    mocks: list[list[str] | None] = []
    agents = []
    for i in range(1, n + 1):
        url = opt.external.get(i)
        if url is None:
            mocks.append(["--sysid", str(i), "--autopilot", aps[i - 1], "--mavlink",
                          f"udpout:127.0.0.1:{mav[i - 1]}",
                          *(["--battery-drain", str(drain[1])] if drain and drain[0] == i
                            else []),
                          *(["--gnss", opt.gnss] if opt.gnss else []),
                          *[x for v, f in opt.gnss_faults if v == i for x in ("--gnss-fault", f)],
                          *[x for v, t in opt.cold_starts if v == i
                            for x in ("--gnss-ttff", f"{t:g}")],
                          *faults.mock_args(opt.schedule(), i),
                          *tuned_params(aps[i - 1], sc),
                          *[x for p in opt.mock_params for x in ("--param", p)]])
            agents.append(["--vehicle", f"udpin:127.0.0.1:{mav[i - 1]}", "--kind", aps[i - 1],
                           "--zenoh", str(cfgs[f"agent_{i}"])])
        else:
            mocks.append(None)
            agents.append(["--vehicle", url, "--zenoh", str(cfgs[f"agent_{i}"])])
    return _Specs(opt.config, mocks, agents, cfgs["target"], cfgs["recorder"], target_src,
                  [eps[f"agent_{i}"] for i in range(1, n + 1)],
                  [tb.exec_prefix(i) if tb else [] for i in range(1, n + 1)], host)


def _bundle_specs(opt: SitlOptions, n: int, sc: Scenario) -> _Specs:
    """The processes of rendered bundles (``swarm deploy render --install-prefix DIR``): each
    agent with its own bundle's mesh config, certificate and MAVLink signing key; the recorder
    runs as the operator, the target source as the target identity."""
    from swarm.field.preflight import read_env

    root = Path(opt.bundles)
    by_agent = {}
    for b in sorted(p for p in root.iterdir() if (p / "agent.env").exists()):
        by_agent[int(read_env(b / "agent.env")["SWARM_AGENT"])] = b
    missing = sorted(set(range(1, n + 1)) - set(by_agent))
    if missing:
        raise SwarmError(f"no bundle for agent(s) {missing} in {root}")
    mocks, agents = [], []
    for i in range(1, n + 1):
        b = by_agent[i]
        e = read_env(b / "agent.env")
        url = e["SWARM_VEHICLE"]
        if not url.startswith("udpin:127.0.0.1:"):
            raise SwarmError(f"{b}: sitl needs a udpin:127.0.0.1 autopilot URL, got {url}")
        port = url.rsplit(":", 1)[1]
        signed = "SWARM_SIGNING_KEY" in e
        key = ["--signing-key", str(b / "mavlink.key")] if signed else []
        # the vehicle carries its bundle's parameter file, as one set up from it does
        pfile = param_file.bundle_file(b)
        params = ([x for k, v in param_file.load(pfile).items()
                   for x in ("--param", f"{k}={v:.10g}")] if pfile is not None
                  else tuned_params(e["SWARM_FLAVOUR"], sc))
        mocks.append(["--sysid", e["SWARM_SYSID"], "--autopilot", e["SWARM_FLAVOUR"],
                      "--mavlink", f"udpout:127.0.0.1:{port}", *key, *params])
        agents.append(["--vehicle", url, "--sysid", e["SWARM_SYSID"], "--backend",
                       e["SWARM_BACKEND"], "--zenoh", str(b / "zenoh.json5"), *key])
    used = {int(read_env(by_agent[i] / "agent.env")["SWARM_VEHICLE"].rsplit(":", 1)[1])
            for i in by_agent}
    src = next(p for p in free_ports(socket.SOCK_DGRAM, len(used) + 1) if p not in used)
    return _Specs(str(by_agent[1] / "scenario.toml"), mocks, agents,
                  root / "target" / "zenoh.json5", root / "operator" / "zenoh.json5", src)


def run(opt: SitlOptions) -> dict[str, Any]:
    """Run the swarm; SIGTERM or SIGINT ends the run early, still stopping every process."""
    stop_requested = threading.Event()

    def on_signal(signum, frame) -> None:
        stop_requested.set()

    old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        return _run(opt, stop_requested)
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


class _Recorder:
    """The operator-side recording: every mesh message and liveliness change, as JSON lines,
    and the newest telemetry of each agent."""

    def __init__(self, mesh: ZenohMesh, fh, external: frozenset[int] = frozenset()) -> None:
        self.mesh, self.fh = mesh, fh
        self.external = external  # whose every state is kept: their published states are
        # the summary's only track of them
        self.lines = 0
        self.first_seen: dict[str, float] = {}
        self.left_seen: dict[str, float] = {}
        self.alive_log: dict[str, list[tuple[float, bool]]] = {}  # who -> (when, alive)
        self.telemetry: dict[int, dict] = {}
        # each agent's published own states: every one of an external vehicle's, the phase
        # changes of the others (a 30-minute run kept 36000 dicts per agent otherwise)
        self.states: dict[int, list[dict]] = {}
        self.state_rx: dict[int, array] = {}  # when each agent's every state arrived
        self.own_fix: dict[int, dict[str, float]] = {}  # agent -> own-fix state -> first seen
        self.start_epoch: float | None = None  # of the newest start command seen on the mesh
        self.target_rx = array("d")  # when each target observation arrived

    def drain(self) -> None:
        now = time.time()
        for key, data in self.mesh.poll():
            try:
                m = msg.decode(data)
                body = {**msgspec.to_builtins(m), "type": type(m).__name__}
            except MessageError as exc:
                body = {"type": "invalid", "error": str(exc)}
            if body["type"] == "Telemetry":
                self.telemetry[body["agent"]] = body
                self.own_fix.setdefault(body["agent"], {}).setdefault(
                    body.get("own_fix", "ok"), now)
            elif body["type"] == "AgentState":
                self.state_rx.setdefault(body["agent"], array("d")).append(now)
                st = self.states.setdefault(body["agent"], [])
                if body["agent"] in self.external or not st or st[-1]["mode"] != body["mode"]:
                    st.append({**body, "rx": now})
            elif body["type"] == "TargetObs":
                self.target_rx.append(now)
            elif body["type"] == "Command" and body["action"] == "start":
                self.start_epoch = body["start_epoch_s"]
            self.fh.write(json.dumps({"rx": now, "key": key, "msg": body}) + "\n")
            self.lines += 1
        for key, alive in self.mesh.alive_events():
            who = key.rsplit("/", 1)[-1]
            (self.first_seen if alive else self.left_seen).setdefault(who, now)
            self.alive_log.setdefault(who, []).append((now, alive))
            self.fh.write(json.dumps({"rx": now, "key": key, "alive": alive}) + "\n")


def _spawn_swarm(opt: SitlOptions, specs: _Specs, n: int, truth_port: int, out: Path,
                 procs: list[Proc], tracker_port: int = 0) -> list[Proc]:
    """The mocks, the target source and the agents, each appended to ``procs`` as soon as it
    runs (so that a failure half-way still stops what started); returns the agents."""
    py = sys.executable
    for i in range(1, n + 1):
        if specs.mock_args[i - 1] is None:
            continue
        pre = specs.prefix[i - 1] if specs.prefix else []
        procs.append(_spawn(f"mock_{i}", [
            *pre, py, "-m", "mock_vehicle", "--config", specs.config, "--agent", str(i),
            "--truth", f"udp:{specs.truth_host}:{truth_port}", "--truth-rate",
            str(TRUTH_RATE_HZ), "--truth-file", str(out / "logs" / f"mock_{i}.truth.csv"),
            "--log-level", "INFO",
            *specs.mock_args[i - 1]],
            out / "logs"))
    if opt.target == "mock":
        src, ctl = specs.target_port, tracker_port
        procs.append(_spawn("mock_target", [
            py, "-m", "mock_vehicle", "--sysid", str(TARGET_SYSID), "--role", "target",
            "--config", opt.target_config or specs.config, "--autopilot", "px4",
            "--mavlink", f"udpout:127.0.0.1:{src}", "--mavlink", f"udpout:127.0.0.1:{ctl}",
            "--truth", f"udp:127.0.0.1:{truth_port}", "--truth-rate", str(TRUTH_RATE_HZ),
            "--truth-file", str(out / "logs" / "mock_target.truth.csv"), "--log-level", "INFO",
            *(["--gnss", opt.gnss] if opt.gnss else [])], out / "logs"))
        source = ["--source", f"mavlink:udpin:127.0.0.1:{src}", "--sysid", str(TARGET_SYSID)]
    else:
        source = []
    procs.append(_spawn("target", [py, "-m", "swarm", "target", specs.config, "--zenoh",
                                   str(specs.target), *source], out / "logs"))
    agents = []
    for i in range(1, n + 1):
        agents.append(_spawn(f"agent_{i}", [
            *(specs.prefix[i - 1] if specs.prefix else []), py, "-m", "swarm", "agent",
            specs.config, "--agent", str(i), "--record",
            str(out / "inputs" / f"agent_{i}.inputs"), "--tlog",
            str(out / "logs" / f"agent_{i}.tlog"), *specs.agent_args[i - 1],
            *opt.extra_agent_args,
            *faults.agent_args(opt.schedule(), i, out / "faults" / f"agent_{i}.json")],
            out / "logs"))
        procs.append(agents[-1])
    return agents


class _FaultRunner:
    """Carries out the schedule during the run: signals to the agents, mocks and the target
    source, a restarted agent, the flooder, the agents' fault files; ``events`` says what was
    done when (Unix s)."""

    def __init__(self, schedule: list[Fault], procs: list[Proc], agents: list[Proc],
                 out: Path, epoch: float, n: int, name: str, endpoints: list[str],
                 mesh: ZenohMesh, tb: netns.Testbed | None = None) -> None:
        self.procs, self.agents, self.out, self.epoch, self.n = procs, agents, out, epoch, n
        self.name, self.endpoints, self.mesh, self.tb = name, endpoints, mesh, tb
        self._seq = 10  # the operator's commands of the schedule (sender "chaos")
        # (until, [next put], key, payload): a start put again until its bound (an agent
        # restarted late came up after a single put and never ran again)
        self._repeats: list[tuple[float, list[float], str, bytes]] = []
        self.schedule = schedule
        self.todo: list[tuple[float, int, str]] = sorted(
            [(epoch + f.at_s, k, "start") for k, f in enumerate(schedule)]
            + [(epoch + f.at_s + f.for_s, k, "end") for k, f in enumerate(schedule)
               if f.for_s > 0 and f.kind != "clock_jump"])
        self.events: list[dict[str, Any]] = []
        if any(f.kind in faults.VIA_FILE for f in schedule):
            self._write_files(0.0)

    def _proc(self, name: str) -> Proc:
        return next(p for p in reversed(self.procs) if p.name == name)

    def _signal(self, name: str, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self._proc(name).popen.pid, sig)

    def _write_files(self, t: float) -> None:
        (self.out / "faults").mkdir(exist_ok=True)
        for i, st in faults.file_states(self.schedule, t, self.n,
                                        kernel=self.tb is not None).items():
            path = self.out / "faults" / f"agent_{i}.json"
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps(st.as_json()), encoding="utf-8")
            tmp.replace(path)  # the agent never reads half a file

    def _act(self, f: Fault, action: str) -> None:
        i = f.vehicle
        if f.kind in ("kill", "restart") and action == "start":
            self._signal(f"agent_{i}", signal.SIGKILL)
        elif f.kind == "restart":  # end: the same agent again, with files of its own
            old = self._proc(f"agent_{i}")
            args = [a.replace(f"agent_{i}.inputs", f"agent_{i}.restart.inputs")
                    .replace(f"agent_{i}.tlog", f"agent_{i}.restart.tlog") for a in old.args]
            again = _spawn(f"agent_{i}", args, self.out / "logs", suffix=".restart")
            self.procs.append(again)
            self.agents[i - 1] = again
        elif f.kind == "freeze":
            self._signal(f"agent_{i}", signal.SIGSTOP if action == "start" else signal.SIGCONT)
        elif f.kind == "one_way":
            self._signal(f"mock_{i}", signal.SIGUSR2)  # toggles: deaf, then hearing again
        elif f.kind == "takeover":
            self._signal(f"mock_{i}", signal.SIGUSR1)
        elif f.kind == "target_loss":
            self._signal("target", signal.SIGSTOP if action == "start" else signal.SIGCONT)
        elif f.kind == "flood" and action == "start":
            self.procs.append(_spawn("flood", [sys.executable, "-m", "swarm.field.flood",
                                               self.name, f"{f.for_s:g}", "--rate",
                                               f"{f.rate_hz:g}", *self.endpoints],
                                     self.out / "logs"))
        elif f.kind in faults.VIA_FILE:
            t = time.time() - self.epoch + 1e-3
            self._write_files(t)
            if self.tb is not None:  # partitions and loss on the namespaces' real links
                group, loss = faults.kernel_state(self.schedule, t)
                self.tb.partition(group)
                self.tb.loss(loss)
        elif f.kind == "start":  # repeated, as `swarm command` does (the agent acts once)
            self._seq += 1
            now = time.monotonic()
            self._repeats.append((now + START_REPEAT_S, [now], keys.command(
                self.name, i if i is not None else "all"), msg.encode(msg.Command(
                    msg.SCHEMA_VERSION, self._seq, time.time(), "start", i or 0, self.epoch,
                    "chaos"))))

    def step(self, now: float) -> None:
        mono = time.monotonic()
        for until, nxt, key, payload in self._repeats:
            if nxt[0] <= mono < until:
                self.mesh.put(key, payload)
                nxt[0] = mono + command.REPEAT_S
        self._repeats = [r for r in self._repeats if mono < r[0]]
        while self.todo and self.todo[0][0] <= now:
            _, k, action = self.todo.pop(0)
            f = self.schedule[k]
            self._act(f, action)
            self.events.append({"fault": f.name, "kind": f.kind, "vehicle": f.vehicle,
                                "action": action, "t": time.time()})

    def times(self, kind: str) -> list[float]:
        """When (Unix s) the faults of a kind started and ended, in order."""
        return [e["t"] for e in self.events if e["kind"] == kind]


class _Tracker:
    """The supervisor's MAVLink port to the tracker mock: MAV_CMD_MISSION_START at scenario
    time 0 (resent until acknowledged), as a mission would start the target moving."""

    def __init__(self) -> None:
        from swarm.vehicle.mavlink_env import mavutil

        # bound to a port of its own choosing now, before the processes get theirs
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255,
                                               source_component=190)
        self.port = self.conn.port.getsockname()[1]
        self.started: float | None = None
        self._next = 0.0

    def start_at(self, epoch: float) -> None:
        now = time.time()
        while (m := self.conn.recv_match(type="COMMAND_ACK", blocking=False)) is not None:
            if m.command == 300 and m.result == 0 and self.started is None:
                self.started = now
        if self.started is not None or now < epoch or now < self._next:
            return
        self._next = now + 0.2
        with contextlib.suppress(OSError):
            self.conn.mav.command_long_send(TARGET_SYSID, 1, 300, 0, 0, 0, 0, 0, 0, 0, 0)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.conn.close()


def _wait_up(rec: _Recorder, procs: list[Proc], n: int, stop: threading.Event,
             out: Path, first_fix_s: float = 0.0) -> bool:
    """Until every agent's and the target's liveliness token is seen (60 s at most, plus the
    longest first fix of a cold start: an agent comes up at its vehicle's first fix); False if
    the run was interrupted (SIGINT, SIGTERM) before."""
    deadline = time.monotonic() + UP_TIMEOUT_S + first_fix_s
    want = {str(i) for i in range(1, n + 1)} | {"target"}
    while not want <= set(rec.first_seen):
        rec.drain()
        if stop.is_set():
            return False
        dead = [p.name for p in procs if p.popen.poll() is not None]
        if dead or time.monotonic() > deadline:
            raise SwarmError(f"swarm did not come up (dead: {dead}, alive: "
                             f"{sorted(rec.first_seen)}); see {out / 'logs'}")
        time.sleep(0.05)  # the supervisor's own pacing
    return True


def monitor_command(config: str | Path, recorder: str | Path, secure: bool) -> str:
    """The exact ``swarm monitor`` command that watches a run: the recorder's Zenoh config
    (with bundles the operator's identity) with a listen port of its own."""
    return (f"swarm monitor --config {config} --zenoh {recorder} "
            f"--listen {'tls' if secure else 'tcp'}/127.0.0.1:0")


def progress_line(t_s: float, rec: _Recorder) -> str:
    """One line of how the run goes, from the agents' newest telemetry."""
    tel = rec.telemetry
    phases: dict[str, int] = {}
    worst, err = None, 0.0
    for body in tel.values():
        phases[body["mode"]] = phases.get(body["mode"], 0) + 1
        for e in body.get("edges", []):
            if worst is None or e["margin_m"] < worst[1]:
                worst = (e["name"], e["margin_m"])
            err = max(err, abs(e.get("err_m", 0.0)))
    ph = ", ".join(f"{v} {k}" for k, v in sorted(phases.items())) or "no telemetry"
    line = f"t = {t_s:5.0f} s: {ph}"
    if worst is not None:
        line += (f"; smallest margin {worst[1]:.2f} m ({worst[0]}), largest distance error "
                 f"{err:.2f} m")
    return line


def _check_options(opt: SitlOptions, n: int) -> None:
    """A ConfigError for an option that names no vehicle of the scenario or cannot reach a
    mock, before anything starts (found: ``--battery-drain 9 5`` on 5 vehicles ran and drained
    nothing; ``--mock-param FOO`` killed every mock at start)."""
    named = [("--vehicle", i) for i in opt.external] + \
        [("--gnss-fault", i) for i, _ in opt.gnss_faults] + \
        [("--cold-start", i) for i, _ in opt.cold_starts] + \
        ([("--battery-drain", opt.battery_drain[0])] if opt.battery_drain else [])
    for what, i in named:
        if not 1 <= i <= n:
            raise ConfigError(what, f"vehicle {i} is not one of the scenario's 1..{n}")
    # these act on a mock (its arguments or a signal to it): an external vehicle has none
    on_mock = [(what, i) for what, i in named if what != "--vehicle"] + \
        [(f"fault {f.kind}", f.vehicle) for f in opt.schedule() if f.kind in MOCK_FAULTS]
    for what, i in on_mock:
        if i in opt.external:
            raise ConfigError(what, f"vehicle {i} is external (--vehicle {i}=URL): there is no "
                                    "mock to act on")
    for p in opt.mock_params:
        name, sep, value = p.partition("=")
        try:
            ok = bool(sep and name.strip()) and math.isfinite(float(value))
        except ValueError:
            ok = False
        if not ok:
            raise ConfigError("--mock-param", f"expected NAME=NUMBER, got {p!r}")
    if opt.target_config is not None:
        load_scenario(opt.target_config)  # its own ConfigError, naming the file


def _run(opt: SitlOptions, stop_requested: threading.Event) -> dict[str, Any]:
    sc = load_scenario(opt.config)
    model = build(sc)
    n = model.n
    out = opt.out
    schedule = opt.schedule()
    for f in schedule:  # a bad fault is a clear error before anything starts
        faults.check(f, n, opt.duration_s)
    _check_options(opt, n)
    if opt.bundles and any(f.kind == "flood" for f in schedule):
        raise SwarmError("the flood fault needs the unsecured local mesh (the flooder has no "
                         "certificate): run it without --bundles")
    verdict, why = capacity.check(model, n)
    if verdict == "over" and not opt.allow_late:
        raise SwarmError(why)
    if verdict != "ok":
        (opt.progress or (lambda line: print(f"sitl: {line}", file=sys.stderr)))(why)
    for sub in ("", "logs", "inputs", "zenoh"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    if opt.netns and (opt.bundles or opt.external):
        raise SwarmError("--netns runs the local mesh's mocks in namespaces: not with "
                         "--bundles or an external vehicle")
    procs: list[Proc] = []
    record_path = out / "recording.jsonl"
    target_started = None
    runner: _FaultRunner | None = None
    cpu_up: list[int] = []  # the machine's CPU ticks when the swarm came up (host steal)
    t_up = math.nan
    tb: netns.Testbed | None = None
    truth: TruthReceiver | None = None
    tracker: _Tracker | None = None
    try:
        tb = netns.Testbed(n).__enter__() if opt.netns else None
        # the supervisor's own sockets are bound before any port is handed out to the
        # processes; the summary reads the mocks' truth files (no samples kept here)
        truth = TruthReceiver(tb.host_ip if tb else "127.0.0.1", keep=False)
        tracker = _Tracker() if opt.target == "mock" else None
        specs = (_bundle_specs(opt, n, sc) if opt.bundles
                 else _local_specs(opt, n, out, sc, tb))
        ingress = limits.for_swarm(sc.name, n, sc.vehicle.control_rate_hz)
        with ZenohMesh(specs.recorder, limits=ingress) as mesh, \
                open(record_path, "w", encoding="utf-8") as fh:
            rec = _Recorder(mesh, fh, frozenset(opt.external))
            mesh.subscribe(keys.everything(sc.name), impaired=False)
            mesh.watch_alive(keys.alive(sc.name, "*"))
            agents = _spawn_swarm(opt, specs, n, truth.port, out, procs,
                                  tracker.port if tracker else 0)
            say = opt.progress or (lambda line: None)
            say(f"starting {n} agents, {n} mock vehicles and the target; logs in {out / 'logs'}")
            if not _wait_up(rec, procs, n, stop_requested, out,
                            max((t for _, t in opt.cold_starts), default=0.0)):
                say("interrupted before the swarm came up: stopping every process")
                _stop_all(procs)
                return _interrupted_summary(out, procs)
            say(f"swarm up; watch it with: "
                f"{monitor_command(specs.config, specs.recorder, bool(opt.bundles))}")
            cpu_up, t_up, held_up = capacity.cpu_times(), time.time(), capacity.throttled_s()
            # arming and the prestream come first; copters climb to their layers before
            # the target starts moving (scenario time 0)
            epoch = time.time() + command.START_LEAD_S + takeoff_allowance_s(sc)
            if opt.start:
                mesh.put(keys.command(sc.name, "all"), msg.encode(msg.Command(
                    msg.SCHEMA_VERSION, 1, time.time(), "start", 0, epoch, "sitl")))
            next_say = epoch + PROGRESS_S
            runner = _FaultRunner(schedule, procs, agents, out, epoch, n, sc.name,
                                  specs.agent_endpoints, mesh, tb)
            while time.time() < epoch + opt.duration_s and not stop_requested.is_set():
                rec.drain()
                if time.time() >= next_say:
                    say(progress_line(time.time() - epoch, rec))
                    next_say += PROGRESS_S
                if tracker is not None and opt.start:
                    tracker.start_at(epoch)
                elif tracker is not None and rec.start_epoch:  # idle: the operator's start
                    tracker.start_at(rec.start_epoch)
                runner.step(time.time())
                time.sleep(0.02)
            t_end = time.time()
            steal = capacity.steal_share(cpu_up, capacity.cpu_times())
            throttled = capacity.throttled_share(held_up, t_end - t_up)
            interrupted = stop_requested.is_set()
            if interrupted:
                say(f"interrupted at t = {t_end - epoch:.1f} s: ending the run ({opt.end})")
            if tracker is not None:
                target_started = tracker.started
            rec.drain()
            ending = _end(opt, mesh, rec, truth, sc.name, agents) if opt.start else None
            _stop_all(agents)  # first: they hold their vehicles
            _stop_all(procs)
    finally:
        _stop_all(procs)
        if truth is not None:
            truth.close()
        if tracker is not None:
            tracker.close()
        if tb is not None:
            tb.close()
    summary = summarize_sitl(model, sc, read_tracks(out / "logs"), epoch, t_end, rec, opt, out)
    summary["end"] = ending
    summary["interrupted"] = interrupted
    summary["target_source"] = ("tracker mock over MAVLink (GLOBAL_POSITION_INT)"
                                if opt.target == "mock" else "scripted motion (swarm target)")
    if opt.target == "mock":
        summary["target_started_s"] = None if target_started is None else target_started - epoch
    summary.update({
        "processes": {p.name: {"stopped_in_s": p.stopped_in_s, "killed": p.killed,
                               "returncode": p.popen.returncode} for p in procs},
        "all_stopped_within_s": max(p.stopped_in_s or 0.0 for p in procs),
        "start_epoch_s": epoch, "recording": str(record_path), "recorded_messages": rec.lines,
        "inputs": str(out / "inputs"),
        "left_seen_s": {k: v - epoch for k, v in rec.left_seen.items()}})
    # did this machine hold real time: the agents' missed periods (from their telemetry) over
    # the periods since the swarm came up, and what the hypervisor took (a VM's steal)
    missed = [a["missed_periods"] or 0 for a in summary.get("agents", {}).values()]
    periods = (t_end - t_up) * sc.vehicle.control_rate_hz * len(missed)
    summary["missed_period_share"] = sum(missed) / periods if periods > 0 else None
    summary["host_steal"] = None if math.isnan(steal) else steal
    # ... and what a CPU quota on our cgroup held back (a container's throttling), as a share
    # of the run's time
    summary["host_throttled"] = None if math.isnan(throttled) else throttled
    def at(kind: str) -> list[float]:
        return [t - epoch for t in runner.times(kind)] if runner else []

    if opt.kill_agent:
        summary["killed_agent"] = opt.kill_agent
        summary["killed_at_s"] = (at("kill") or [None])[0]
    if opt.deafen:
        summary["deafened_vehicle"] = opt.deafen[0]
        summary["deafened_s"] = at("one_way")
    if opt.sigstop:
        summary["sigstop_agent"] = opt.sigstop[0]
        summary["sigstop_s"] = at("freeze")
    if opt.takeover:
        summary["takeover_vehicle"] = opt.takeover
        summary["takeover_at_s"] = (at("takeover") or [None])[0]
    if runner is not None and runner.events:
        summary["faults"] = [{**e, "t_s": e["t"] - epoch} for e in runner.events]
    from swarm.field.foxglove_view import recording_to_mcap

    summary["mcap"] = str(out / "run.mcap")  # the recording as Foxglove channels
    summary["mcap_messages"] = recording_to_mcap(model, record_path, out / "run.mcap")
    with open(out / "summary.json", "w", encoding="utf-8") as fh:
        json.dump(summary, fh, indent=2, default=float)
        fh.write("\n")
    return summary


def _interrupted_summary(out: Path, procs: list[Proc]) -> dict[str, Any]:
    """What a run interrupted before the swarm came up leaves: no result, every process
    stopped."""
    summary = {"interrupted": True, "hard_constraints_ok": None, "converged": None,
               "message": "interrupted before the swarm came up",
               "processes": {p.name: {"stopped_in_s": p.stopped_in_s, "killed": p.killed,
                                      "returncode": p.popen.returncode} for p in procs}}
    with open(out / "summary.json", "w", encoding="utf-8") as fh:
        json.dump(summary, fh, indent=2, default=float)
        fh.write("\n")
    return summary


def _down(i: int, opt: SitlOptions, rec: _Recorder, truth: TruthReceiver) -> bool:
    """Vehicle i disarmed on the ground: its mock's truth, or (external) its agent's phase."""
    if i in opt.external:
        st = rec.states.get(i)
        return bool(st) and st[-1]["mode"] == "stopped"
    last = truth.latest.get(i)
    return last is not None and not last["armed"] and bool(last.get("landed", True))


def _end(opt: SitlOptions, mesh: ZenohMesh, rec: _Recorder, truth: TruthReceiver,
         name: str, agents: list[Proc]) -> dict[str, Any]:
    """The end command to every agent, then wait (bounded) until every vehicle whose agent
    still runs is disarmed on the ground; the times are in the summary."""
    n = len(agents)
    t0 = time.time()
    mesh.put(keys.command(name, "all"), msg.encode(msg.Command(
        msg.SCHEMA_VERSION, 2, t0, opt.end, 0, 0.0, "sitl")))
    res: dict[str, Any] = {"command": opt.end, "timeout_s": opt.end_timeout_s, "vehicles": {}}
    if opt.end == "hold":
        res["all_disarmed_on_ground"] = None
        return res
    down: dict[int, float] = {}
    gone = {i for i in range(1, n + 1) if agents[i - 1].popen.poll() is not None}
    deadline = time.monotonic() + opt.end_timeout_s
    while len(down) + len(gone) < n and time.monotonic() < deadline:
        rec.drain()
        for i in range(1, n + 1):
            if i not in down and i not in gone and _down(i, opt, rec, truth):
                down[i] = time.time() - t0
        time.sleep(0.05)  # the supervisor's own pacing
    rec.drain()
    res["vehicles"] = {str(i): {"disarmed_on_ground_after_s": down.get(i),
                                "agent_running": i not in gone} for i in range(1, n + 1)}
    res["all_disarmed_on_ground"] = len(down) == n
    res["within_s"] = max(down.values()) if len(down) == n else None
    return res


def _interp_truth(tracks: dict[int, Track], sysid: int, t: np.ndarray,
                  epoch: float) -> dict[str, Any]:
    r = tracks.get(sysid)
    if r is None or len(r) < 2:
        raise SwarmError(f"no ground truth from vehicle {sysid}")
    order = np.argsort(r.t, kind="stable")
    ts = r.t[order] - epoch
    th = np.unwrap(r.theta[order])
    x, y, z = r.x[order], r.y[order], r.z[order]
    return {"x": np.interp(t, ts, x), "y": np.interp(t, ts, y), "z": np.interp(t, ts, z),
            "theta": np.interp(t, ts, th), "v": np.interp(t, ts, r.v[order]),
            "w": np.interp(t, ts, r.w[order]), "raw_t": ts, "raw_x": x, "raw_y": y,
            "raw_z": z, "raw_mode": r.mode[order]}


def _telemetry_track(states: list[dict]) -> Track:
    """An external vehicle's 'truth': its agent's published own states (the autopilot's own
    estimate, not ground truth; turn rate unknown)."""
    def col(f) -> np.ndarray:
        return np.array([f(s) for s in states], dtype=float)

    k = len(states)
    return Track(t=col(lambda s: s["t_s"]), x=col(lambda s: s["x_m"]),
                 y=col(lambda s: s["y_m"]), z=col(lambda s: s.get("z_m", 0.0)),
                 theta=col(lambda s: s["heading_rad"]),
                 v=col(lambda s: math.hypot(s["vx_m_s"], s["vy_m_s"])), w=np.zeros(k),
                 mode=np.array([s["mode"] for s in states], dtype=str),
                 armed=np.zeros(k, dtype=bool), landed=np.zeros(k, dtype=bool),
                 battery=np.full(k, np.nan))


def _altitudes(sc: Scenario, tr: list[dict], start_s: float) -> dict[str, Any]:
    """Copters: each vehicle's height error against its layer while enclosing (in the guided
    mode from scenario time 0), and how long after the start command (at start_s, scenario
    time) it reached the layer."""
    out = {}
    for i, (x, layer) in enumerate(zip(tr, sc.layers_m), start=1):
        t, z = x["raw_t"], x["raw_z"]
        guided = np.array([m in ("OFFBOARD", "GUIDED", "running") for m in x["raw_mode"]])
        started = t >= start_s
        reached = np.flatnonzero((z >= layer - 0.5) & started)
        win = guided & (t >= 0)
        if win.any():
            first = np.flatnonzero(win)[0]
            win &= t >= t[first] + 2.0  # after entering the guided mode and settling
        err = np.abs(z[win] - layer) if win.any() else np.array([])
        out[str(i)] = {"layer_m": layer,
                       "reached_layer_after_start_s": float(t[reached[0]] - start_s)
                       if reached.size else None,
                       "max_altitude_error_enclosing_m": float(err.max()) if err.size else None}
    return out


# the phase in which an agent steers its vehicle: while STARTING (again) it streams zero
# setpoints and engages, the vehicle stands where it is
DRIVING = frozenset({"running"})


def _newest(ts: np.ndarray, flags: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The newest of ``flags`` stamped ``ts`` (sorted) at each instant t; False before any."""
    k = np.searchsorted(ts, t, side="right") - 1
    return np.where(k >= 0, flags[np.maximum(k, 0)], False)


def _released(model, states: dict[int, list[dict]], t: np.ndarray, epoch: float,
              alive_log: dict[str, list[tuple[float, bool]]] | None = None,
              target_rx: Sequence[float] | None = None,
              state_rx: dict[int, Sequence[float]] | None = None
              ) -> tuple[np.ndarray, dict[str, float], np.ndarray, dict[str, float]]:
    """Which edges the swarm answers for at each instant, as (released, when first, nobody's,
    when first): ``released`` (K, M): one end's agent had published a phase that left the
    formation (the agents release these edges too: no upper limit then, the lower one still
    holds); ``nobody`` (K, M): target edges whose agent had been running and no longer drives
    its vehicle (handed off, holding, restarted idle, engaging again), had left the mesh
    (killed), or had published no state for stale_after_s (frozen, its loop stalled: its
    neighbours see it so at once, its liveliness only after the lease): the
    target is nobody's to steer and that vehicle no agent's (its autopilot holds it where it
    is), so neither limit is the swarm's (found: a target driving onto a vehicle its pilot had
    taken over, 0.794 m against 0.8; a restarted agent, idle, whose vehicle the target left
    behind); and every target edge while the target is not observed (no observation for the
    scenario's stale_after_s: the agents hold, they cannot follow what they do not see; found:
    3_0 at 15.01 m against 15 after a 3 s target blackout). Times in s from the epoch."""
    from swarm.field.inbox import DEPARTED

    gone = np.zeros((t.size, model.n + 1), dtype=bool)  # column n: the target, never gone
    undriven = np.zeros_like(gone)  # it had run, and now does not drive its vehicle
    dead = np.zeros_like(gone)
    for i in range(1, model.n + 1):
        # by when the operator's side heard it (a state's own stamp is its telemetry's time,
        # which may precede the command that changed the phase)
        st = sorted(states.get(i, []), key=lambda x: x["rx"])
        if st:
            ts = np.array([x["rx"] for x in st]) - epoch
            gone[:, i - 1] = _newest(ts, np.array([x["mode"] in DEPARTED for x in st]), t)
            ran = np.maximum.accumulate([x["mode"] == "running" for x in st])
            drives = np.array([x["mode"] in DRIVING for x in st])
            undriven[:, i - 1] = _newest(ts, ran & ~drives, t)
        ev = (alive_log or {}).get(str(i), [])
        if ev:
            dead[:, i - 1] = _newest(np.array([e[0] for e in ev]) - epoch,
                                     np.array([not e[1] for e in ev]), t)
        rx_i = np.sort(np.asarray((state_rx or {}).get(i, ()), dtype=float)) - epoch
        runs = [x["rx"] - epoch for x in st if x["mode"] == "running"] if st else []
        if rx_i.size and runs:
            k = np.searchsorted(rx_i, t, side="right") - 1
            age = np.where(k >= 0, t - rx_i[np.maximum(k, 0)], np.inf)
            dead[:, i - 1] |= (age > model.scenario.sensing.stale_after_s) & (t > min(runs))
    a, b = model.edges[:, 0], model.edges[:, 1]
    rel = gone[:, a] | gone[:, b]
    unseen = np.zeros(t.size, dtype=bool)
    if target_rx:
        rx = np.sort(np.asarray(target_rx)) - epoch
        k = np.searchsorted(rx, t, side="right") - 1
        age = np.where(k >= 0, t - rx[np.maximum(k, 0)], np.inf)
        unseen = (age > model.scenario.sensing.stale_after_s) & (t > rx[0])
    nobody = (undriven[:, a] | dead[:, a] | unseen[:, None]) & (b == model.n)[None, :]

    def first(mask: np.ndarray) -> dict[str, float]:
        return {model.names[e]: float(t[np.argmax(mask[:, e])]) for e in range(mask.shape[1])
                if mask[:, e].any()}

    return rel, first(rel), nobody, first(nobody)


def _handed_back(model, nobody: np.ndarray, d: np.ndarray, v0: np.ndarray,
                 max_turn_rate_rad_s: float) -> np.ndarray:
    """``nobody`` (K, M) carried on until each edge is back inside the room the safety filter
    keeps on a target edge: the target's travel (v0 (K, 2), m/s) while a forward-only vehicle
    turns around (controller rule 5). A target edge handed back to its agent (its vehicle
    undriven, unheard or its target unseen, then driven again) nearer a limit than that cannot
    be kept by a vehicle that stood facing away (found: vehicle 4 unfrozen at 14.0 m facing away
    from a target leaving at 1.5 m/s, its ArduPilot having driven the last setpoint, a full
    turn, for GUID_TIMEOUT: 4_0 at 15.015 m 0.8 s later)."""
    room = turn_around_travel(np.hypot(v0[:, 0], v0[:, 1]), max_turn_rate_rad_s)[:, None]
    return _until_inside(nobody, (d > model.d_min + room) & (d < model.d_max - room))


def _until_inside(mask: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """``mask`` (K, M) with each run of True carried on until ``inside`` holds again."""
    out = mask.copy()
    for e in np.flatnonzero(mask.any(axis=0)):
        carry = False
        for k in range(mask.shape[0]):
            carry = bool(mask[k, e]) or (carry and not inside[k, e])
            out[k, e] = carry
    return out


def _fence_report(sc: Scenario, model, t: np.ndarray, p: np.ndarray, p0: np.ndarray,
                  released: np.ndarray, released_at: dict[str, float]) -> dict[str, Any]:
    """With a fence: when the target (ground truth) came closer to it than the enclosing ring
    needs (the agents hold there, giving way: from then on the target edges' upper limits are
    released, as the agents release them) and when it left; how close each vehicle came to the
    fence (clearance on ground truth, negative = outside)."""
    from swarm.core import fence

    if not sc.fence.present:
        return {}
    poly = np.array(sc.fence.polygon_m)
    c0 = fence.clearance(p0, poly)
    ended = float(t[np.argmax(c0 < model.fence_ring_m)]) if np.any(c0 < model.fence_ring_m) \
        else None
    left = float(t[np.argmax(c0 < 0.0)]) if np.any(c0 < 0.0) else None
    if ended is not None:
        tgt = np.flatnonzero(model.edges[:, 1] == model.n)
        released[:, tgt] |= (t >= ended)[:, None]
        for e in tgt:
            released_at.setdefault(model.names[e], ended)
    clear = fence.clearance(p, poly)  # (T, N)
    return {"ring_m": model.fence_ring_m, "enclosure_ended_s": ended,
            "target_left_fence_s": left,
            "min_clearance_m": {str(i + 1): float(clear[:, i].min()) for i in range(model.n)},
            "vehicles_inside": bool(np.all(clear > 0.0))}


def _phase_times(states: list[dict], epoch: float) -> dict[str, float]:
    """When (s after the start) each agent first published each phase."""
    first: dict[str, float] = {}
    for st in states:
        first.setdefault(st["mode"], st["t_s"] - epoch)
    return first


def summarize_sitl(model, sc: Scenario, tracks: dict[int, Track], epoch: float, t_end: float,
                   rec: _Recorder, opt: SitlOptions, out: Path) -> dict[str, Any]:
    """The sim summary keys from ground truth (external vehicles: their agents' published
    states), plus altitudes, loop timing, loss and estimate errors."""
    from swarm.sim import summary as results

    n = model.n
    telemetry = rec.telemetry
    rows = {i: r for i, r in tracks.items() if i not in opt.external}
    for i in opt.external:
        rows[i] = _telemetry_track(rec.states.get(i, []))
    t = np.arange(0.0, t_end - epoch, 1.0 / LOG_RATE_HZ)
    tr = [_interp_truth(rows, i, t, epoch) for i in range(1, n + 1)]
    p = np.stack([np.c_[x["x"], x["y"]] for x in tr], axis=1)
    theta = np.stack([x["theta"] for x in tr], axis=1)
    target_truth = opt.target == "mock"

    def target_at(tt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The target's true position and velocity at scenario times tt: the tracker mock's
        ground truth, or the scripted motion."""
        if not target_truth:
            return model.target.position(tt), model.target.velocity(tt)
        g = _interp_truth(rows, TARGET_SYSID, tt, epoch)
        return (np.c_[g["x"], g["y"]],
                np.c_[g["v"] * np.cos(g["theta"]), g["v"] * np.sin(g["theta"])])

    p0, v0 = target_at(t)
    P = np.concatenate([p, p0[:, None, :]], axis=1)
    d = edge_lengths(P, model.edges[:, 0], model.edges[:, 1])
    released, released_at, nobody, nobody_at = _released(model, rec.states, t, epoch,
                                                         rec.alive_log, rec.target_rx,
                                                         rec.state_rx)
    # an edge handed back to the swarm beyond its limit is the swarm's again once it is back
    # inside (controller rule 12 drives it there): the agent cannot undo the gap at once
    released = _until_inside(released, d < model.d_max)
    nobody = _handed_back(model, nobody, d, v0, sc.vehicle.max_turn_rate_rad_s)
    fence_report = _fence_report(sc, model, t, p, p0, released, released_at)
    checks = Checks()
    checks.update(t, d, funnel_margin(model, t, d), np.where(nobody, -np.inf, model.d_min),
                  np.where(released | nobody, np.inf, model.d_max), model.names)
    # heading error in SITL: heading against the target's velocity direction (what the law's
    # theta_id tends to once the formation has converged); the agents' own e_theta is telemetry
    e_theta = np.mod(theta - np.arctan2(v0[:, 1], v0[:, 0])[:, None] + np.pi, 2 * np.pi) - np.pi
    traj = Trajectory(t=t, p=p, theta=np.mod(theta + np.pi, 2 * np.pi) - np.pi, p0=p0, v0=v0,
                      v=np.stack([x["v"] for x in tr], 1), w=np.stack([x["w"] for x in tr], 1),
                      d=d, e_theta=e_theta)
    res = SimResult("sitl", model, traj, checks, True, "", {})
    s = results.summarize(res)
    results.write_outputs(res, out, s)
    if opt.plots:
        from swarm.sim import plot

        plot.write_figures(res, out)
    # per-agent figures from telemetry
    per_agent = {}
    for i in range(1, n + 1):
        tm = telemetry.get(i, {})
        err = []
        for trk in tm.get("tracks", []):
            if trk["source"] == "target":
                truth_xy = target_at(np.array([trk["t_s"] - epoch]))[0][0]
            else:
                j = int(trk["source"])
                tj = _interp_truth(rows, j, np.array([trk["t_s"] - epoch]), epoch)
                truth_xy = np.array([tj["x"][0], tj["y"][0]])
            err.append(float(np.hypot(trk["x_m"] - truth_xy[0], trk["y_m"] - truth_xy[1])))
        recv = sum(tm.get("received", {}).values())
        lost = sum(tm.get("lost", {}).values())
        per_agent[str(i)] = {
            "mode": tm.get("mode"), "status": tm.get("status"), "reason": tm.get("reason"),
            "loop_period_mean_s": tm.get("loop_period_mean_s"),
            "loop_jitter_s": tm.get("loop_jitter_s"), "missed_periods": tm.get("missed_periods"),
            "message_loss": (lost / (recv + lost)) if recv + lost else None,
            "estimate_error_m": max(err) if err else None,
            "dropped_invalid": tm.get("dropped_invalid"),
            "gnss": {"fix_type": tm.get("fix_type"), "h_acc_m": tm.get("h_acc_m"),
                     "satellites": tm.get("satellites"),
                     "own_reports_rejected": tm.get("own_rejected"),
                     # what the own-fix gate did: rejected a jump and went on, or held
                     "own_fix_states_s": {k: v - epoch
                                          for k, v in rec.own_fix.get(i, {}).items()}},
        }
    s["agents"] = per_agent
    s["network"] = {"delay_ms": sc.network.delay_ms, "jitter_ms": sc.network.jitter_ms,
                    "loss": sc.network.loss, "seed": sc.network.seed}
    s["released_edges_s"] = released_at  # edge -> when it was released (an end departed)
    s["unowned_edges_s"] = nobody_at  # target edge -> when its vehicle left the swarm's hands
    if fence_report:
        s["fence"] = fence_report
    s["truth_samples"] = sum(len(r) for r in rows.values())
    s["truth_source"] = {str(i): ("agent telemetry: external vehicle, no ground truth"
                                  if i in opt.external else "mock ground truth")
                         for i in range(1, n + 1)}
    s["truth_source"]["target"] = ("tracker mock ground truth" if target_truth
                                   else "scripted motion")
    if sc.copters:
        s["altitude"] = _altitudes(sc, tr, -(command.START_LEAD_S + takeoff_allowance_s(sc)))
    s["phases"] = {str(i): _phase_times(rec.states.get(i, []), epoch) for i in range(1, n + 1)}
    if not math.isfinite(s.get("min_hard_margin_m") or math.nan):
        s["min_hard_margin_m"] = None
    return s
