"""``swarm monitor``: a live terminal view of the swarm over Zenoh (rich); no control logic.

One row per agent from its telemetry: phase, the autopilot's mode and arming, battery, GNSS fix
and accuracy (and what the own-fix gate does), autopilot link age and loss, status, reason,
position, the smallest edge margin, loop timing, the autopilot's newest STATUSTEXT, and the
telemetry's age (a row whose agent stopped reporting is dimmed). Above it the swarm: how long it
has been running, its smallest margin and the edge, its largest distance error, the target's
distances and estimate; below it the alerts: a small margin, GNSS (fix, gate), battery, an
autopilot mode change, a fallback, heading recovery, missed control periods, a member lost. It
works when started late: liveliness is read with history and telemetry repeats at 5 Hz; with
nothing heard it says so. With a scenario (``--config``) it also serves the swarm to Foxglove
(``--foxglove``, ``swarm.field.foxglove_view``) and records it to MCAP (``--mcap``).
"""

from __future__ import annotations

import contextlib
import signal
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from rich.console import Console, Group
from rich.live import Live
from rich.table import Table

from swarm.errors import MessageError, SwarmError
from swarm.mesh import keys, limits
from swarm.mesh import messages as msg
from swarm.mesh.zenoh_mesh import ZenohMesh

if TYPE_CHECKING:
    from swarm.field.foxglove_view import FoxgloveView

SMALL_MARGIN_M = 0.5
LOW_BATTERY_PCT = 30.0
STALE_ROW_S = 2.0  # telemetry older than this: the row is dimmed
ESTOP_TIMEOUT_S = 3.0
STATUS_LEGEND = ("status: nominal | saturated (a speed, turn or safety limit cut the command) | "
                 "funnel_relaxed (the error funnel's clock waits while the command is limited, "
                 "so the bound is not tightened beyond reach) | heading_recovery (turning back "
                 "inside the heading bound) | fallback (no law command: stopped, the speed with "
                 "the best margin, back inside a hard limit, or back across a triangle's line)")


class MonitorState:
    def __init__(self, view: FoxgloveView | None = None) -> None:
        self.tel: dict[int, dict] = {}
        self.alive: dict[str, bool] = {}
        self.alerts: list[str] = []
        self.view = view
        self.target: msg.TargetObs | None = None
        self.running_since: float | None = None  # first telemetry in the running phase
        self.invalid = 0
        self._last_alert = ""

    def feed(self, mesh: ZenohMesh) -> None:
        for key, data in mesh.poll():
            self.sample(key, data)
        for key, alive in mesh.alive_events():
            who = key.rsplit("/", 1)[-1]
            if self.alive.get(who) and not alive:
                self.alert(f"{who} left the mesh")
            self.alive[who] = alive

    def sample(self, key: str, data: bytes) -> None:
        """One mesh sample (what ``feed`` polls; ``swarm.field.command.send_on`` observes)."""
        now = time.time()
        try:
            m = msg.decode(data)
        except MessageError:
            self.invalid += 1
            return
        if isinstance(m, msg.Telemetry):
            prev = self.tel.get(m.agent, {}).get("m")
            self.tel[m.agent] = {"t": now, "m": m}
            self._alerts_for(m, prev)
            if m.mode == "running" and self.running_since is None:
                self.running_since = now
        elif isinstance(m, msg.TargetObs):
            self.target = m
        if self.view is not None:
            self.view.feed(m, now)

    def _alerts_for(self, m: msg.Telemetry, prev: msg.Telemetry | None) -> None:
        a = m.agent
        # an agent that is not running keeps no limit to the target (its upper limit is
        # released while it holds or stands): only running agents' margins are alerts
        for e in m.edges if m.mode == "running" else ():
            if e.margin_m < SMALL_MARGIN_M:
                self.alert(f"agent {a}: edge {e.name} margin {e.margin_m:.2f} m")
        if 0 <= m.fix_type < 3:
            self.alert(f"agent {a}: GNSS fix {m.fix_type} (no 3D fix)")
        if m.own_fix != "ok":
            self.alert(f"agent {a}: own GNSS {m.own_fix}")
        if 0 <= m.battery_pct < LOW_BATTERY_PCT:
            self.alert(f"agent {a}: battery {m.battery_pct:.0f} %")
        if prev is not None and prev.autopilot_mode and m.autopilot_mode != prev.autopilot_mode:
            self.alert(f"agent {a}: autopilot {prev.autopilot_mode} -> {m.autopilot_mode}")
        if m.status == "fallback" and (prev is None or prev.status != "fallback"):
            self.alert(f"agent {a}: fallback ({m.reason[:40]})")
        if m.status == "heading_recovery" and (prev is None or
                                               prev.status != "heading_recovery"):
            self.alert(f"agent {a}: heading recovery")
        if prev is not None and m.missed_periods > prev.missed_periods:
            self.alert(f"agent {a}: missed control periods ({m.missed_periods} so far)")
        if m.overloaded and (prev is None or not prev.overloaded):
            self.alert(f"agent {a}: overloaded ({m.overloaded})")
        if m.mesh_flooded:
            self.alert(f"agent {a}: flooded by {', '.join(m.mesh_flooded)} (rate limited, "
                       f"{m.mesh_dropped} dropped)")

    def swarm_line(self) -> str:
        """The swarm's running time, smallest margin to a hard limit and its edge (running
        agents), largest distance error, and the target's distances, from every agent's newest
        telemetry."""
        worst = None
        err = None
        to_target = []
        for rec in self.tel.values():
            m = rec["m"]
            for e in m.edges:
                if m.mode == "running" and (worst is None or e.margin_m < worst[1]):
                    worst = (e.name, e.margin_m, m.agent)
                err = abs(e.err_m) if err is None else max(err, abs(e.err_m))
                if e.name.endswith("_0"):
                    to_target.append(e.d_m)
        parts = ["not running" if self.running_since is None else
                 f"running {time.time() - self.running_since:.0f} s"]
        parts.append("no running agent reports a margin" if worst is None else
                     f"smallest margin {worst[1]:.2f} m on edge {worst[0]} (agent {worst[2]})")
        if err is not None:
            parts.append(f"largest distance error {err:.2f} m")
        parts.append(f"{len(self.tel)} agent(s) reporting")
        line = "; ".join(parts)
        if to_target:
            line += f"; target at {min(to_target):.1f}-{max(to_target):.1f} m"
        if self.target is not None:
            line += (f", estimate ({self.target.x_m:.1f}, {self.target.y_m:.1f}) "
                     f"{time.time() - self.target.t_s:.1f} s old")
        return line

    def alert(self, text: str, label: str = "[red]ALERT[/red]") -> None:
        """A line under the table (the newest 8; a repeat of the last one is not added)."""
        if text == self._last_alert:
            return
        self._last_alert = text
        self.alerts.append(f"{label} {time.strftime('%H:%M:%S')} {text}")
        del self.alerts[:-8]

    def render(self, prompt: str = "") -> Group:
        t = Table(title="swarm agents", expand=False)
        for col in ("agent", "alive", "phase", "autopilot", "battery", "GNSS", "link",
                    "status", "reason", "x, y (m)", "min margin (m)", "loop (ms)",
                    "last STATUSTEXT", "age (s)"):
            t.add_column(col)
        ids = sorted({int(k) for k in self.alive if k.isdigit()} | set(self.tel))
        now = time.time()
        for i in ids:
            rec = self.tel.get(i)
            alive = self.alive.get(str(i), False)
            if rec is None:
                t.add_row(str(i), "yes" if alive else "[red]no[/red]", *[""] * 11, "never")
                continue
            m: msg.Telemetry = rec["m"]
            age = now - rec["t"]
            worst = min(m.edges, key=lambda e: e.margin_m, default=None)
            margin = "" if worst is None else f"{worst.margin_m:.2f} {worst.name}"
            if worst is not None and worst.margin_m < SMALL_MARGIN_M:
                margin = f"[red]{margin}[/red]"
            ap = f"{m.autopilot_mode or '?'} {'armed' if m.armed else 'disarmed'}"
            bat = "" if m.battery_pct < 0 else f"{m.battery_pct:.0f} %"
            if m.battery_v > 0:
                bat += f" {m.battery_v:.1f} V"
            if 0 <= m.battery_pct < LOW_BATTERY_PCT:
                bat = f"[red]{bat}[/red]"
            gnss = "" if m.fix_type < 0 else f"fix {m.fix_type} {m.h_acc_m:.2f} m"
            if m.own_fix != "ok" or 0 <= m.fix_type < 3:
                gnss = f"[red]{gnss} {m.own_fix}[/red]"
            link = ("[red]LOST[/red]" if not m.link_ok else
                    f"{m.link_age_s:.1f} s" + (f" {m.link_loss_pct:.0f}% loss"
                                               if m.link_loss_pct > 0 else ""))
            status = f"[red]{m.status}[/red]" if m.status == "fallback" else m.status
            row = [str(i), "yes" if alive else "[red]no[/red]", m.mode, ap, bat, gnss, link,
                   status, m.reason[:30], f"{m.x_m:.1f}, {m.y_m:.1f}", margin,
                   f"{1000 * m.loop_period_mean_s:.1f}±{1000 * m.loop_jitter_s:.1f}",
                   (m.statustext[-1] if m.statustext else "")[:30], f"{age:.1f}"]
            t.add_row(*row, style="dim" if age > STALE_ROW_S else None)
        alerts = Table.grid()
        for a in self.alerts:
            alerts.add_row(a)
        return Group(self.swarm_line(), t, f"[dim]{STATUS_LEGEND}[/dim]", alerts, prompt)


def run(name: str, zenoh_cfg: dict | str | Path, once_after_s: float | None = None,
        config: str | Path | None = None, foxglove_port: int | None = None,
        foxglove_host: str = "127.0.0.1", mcap: str | Path | None = None) -> int:
    """The live table (or one snapshot); with ``config`` also Foxglove and MCAP."""
    view, server, writer = None, None, None
    if foxglove_port is not None or mcap is not None:
        if config is None:
            raise SwarmError("--foxglove and --mcap need --config (the site datum and limits)")
        import foxglove

        from swarm.config import load_scenario
        from swarm.field.foxglove_view import FoxgloveView
        from swarm.scenario import build

        ctx = foxglove.Context()
        view = FoxgloveView(build(load_scenario(config)), ctx)
    ingress = None  # the swarm's size and rates are known from its config only
    if config is not None:
        from swarm.config import load_scenario

        sc = load_scenario(config)
        ingress = limits.for_swarm(name, len(sc.agents), sc.vehicle.control_rate_hz)
    running = True

    def stop(signum, frame) -> None:
        nonlocal running
        running = False

    signal.signal(signal.SIGTERM, stop)
    st = MonitorState(view)
    with contextlib.ExitStack() as stack:
        mesh = stack.enter_context(ZenohMesh(zenoh_cfg, limits=ingress))
        if view is not None:
            if mcap is not None:
                writer = foxglove.open_mcap(mcap, allow_overwrite=True, context=ctx)
                stack.callback(writer.close)  # flushed on every exit path
            if foxglove_port is not None:
                try:
                    server = foxglove.start_server(name=f"swarm {name}", host=foxglove_host,
                                                   port=foxglove_port, context=ctx)
                except Exception as exc:  # the SDK's error for a port in use or bad host
                    raise SwarmError(f"cannot serve Foxglove on {foxglove_host}:"
                                     f"{foxglove_port}: {exc}") from None
                stack.callback(server.stop)
                Console(stderr=True).print(
                    f"Foxglove: open ws://{foxglove_host}:{server.port} in Foxglove "
                    f"(Open connection -> Foxglove WebSocket); layout configs/foxglove-layout.json")
            mesh.subscribe(keys.everything(name), impaired=False)
        else:
            mesh.subscribe(keys.telemetry(name, "*"), impaired=False)
            mesh.subscribe(keys.ack(name, "*"), impaired=False)
        mesh.watch_alive(keys.alive(name, "*"))
        if once_after_s is not None:
            t_end = time.monotonic() + once_after_s
            while time.monotonic() < t_end and running:
                st.feed(mesh)
                time.sleep(0.05)
            if not st.tel and not st.alive:
                Console(width=200, stderr=True).print(
                    f"swarm monitor: no agent heard from swarm {name!r} in {once_after_s:g} s "
                    f"(wrong --swarm, or no Zenoh endpoint connected)")
                return 1
            Console(width=240).print(st.render())
            return 0
        board = stack.enter_context(Keyboard())
        with Live(st.render(board.prompt), refresh_per_second=4, screen=False) as live:
            try:
                while running:
                    st.feed(mesh)
                    action = board.action(board.read())
                    if action == "quit":
                        break
                    if action:
                        live.update(st.render(f"sending {action} ..."))
                        _command(st, mesh, name, action)
                    live.update(st.render(board.prompt))
                    time.sleep(0.25)
            except KeyboardInterrupt:
                pass
    return 0


KEYS = {"s": "start", "h": "hold", "l": "land", "r": "rtl", "x": "stop", "e": "estop"}
CONFIRM = ("start", "land")  # a key press alone does not start or land a swarm
HELP = "keys: s start  h hold  l land  r rtl  x stop  e ESTOP  q quit"


class Keyboard:
    """Single key presses from a terminal (cbreak mode, restored on exit); none without one."""

    def __init__(self) -> None:
        self.tty = sys.stdin.isatty()
        self.pending: str | None = None
        self.prompt = HELP if self.tty else ""
        self._saved = None

    def __enter__(self) -> Keyboard:
        if self.tty:
            import termios
            import tty

            self._saved = termios.tcgetattr(sys.stdin)
            tty.setcbreak(sys.stdin.fileno())
        return self

    def __exit__(self, *exc) -> None:
        if self._saved is not None:
            import termios

            termios.tcsetattr(sys.stdin, termios.TCSADRAIN, self._saved)

    def read(self) -> str:
        if not self.tty:
            return ""
        import select

        ready, _, _ = select.select([sys.stdin], [], [], 0)
        return sys.stdin.read(1) if ready else ""

    def action(self, key: str) -> str:
        """The action a key asks for ("" none, "quit"); start and land wait for a ``y``."""
        if not key:
            return ""
        if self.pending is not None:
            act, self.pending = (self.pending if key == "y" else ""), None
            self.prompt = HELP if act else f"cancelled. {HELP}"
            return act
        if key == "q":
            return "quit"
        act = KEYS.get(key.lower(), "")
        if act in CONFIRM:
            self.pending = act
            self.prompt = f"[bold]{act} the whole swarm? y to confirm, any other key cancels"
            return ""
        return act


def _command(st: MonitorState, mesh: ZenohMesh, name: str, action: str) -> None:
    """An action to every agent the monitor knows, answers into the alerts."""
    from swarm.field import command

    agents = sorted({int(k) for k, up in st.alive.items() if k.isdigit() and up}
                    | set(st.tel))
    if not agents:
        st.alert(f"{action}: no agent known, nothing sent")
        return
    try:
        ok, answers = command.send_on(mesh, name, action, expected=agents,
                                      timeout_s=ESTOP_TIMEOUT_S if action == "estop" else 5.0,
                                      observe=st.sample)
    except SwarmError as exc:
        st.alert(f"{action}: {exc}")
        return
    st.alert(command.render(action, ok, answers).splitlines()[-1],
             "[green]COMMAND[/green]" if ok else "[red]COMMAND[/red]")
