"""``swarm monitor``: a live terminal view of the swarm over Zenoh (rich); no control logic.

One row per agent from its telemetry: phase, the autopilot's mode and arming, battery, GNSS fix
and accuracy (and what the own-fix gate does), autopilot link age and loss, status, reason,
position, the smallest edge margin, loop timing, the autopilot's newest STATUSTEXT, and the
telemetry's age (a row whose agent stopped reporting is dimmed). Above it the swarm's smallest
margin and its edge; below it the alerts: a small margin, GNSS (fix, gate), battery, an
autopilot mode change, a fallback, a member lost. It works when started late: liveliness is
read with history and telemetry repeats at 5 Hz; with nothing heard it says so.
"""

from __future__ import annotations

import contextlib
import signal
import time
from pathlib import Path

from rich.console import Console, Group
from rich.live import Live
from rich.table import Table

from swarm.errors import MessageError
from swarm.mesh import keys
from swarm.mesh import messages as msg
from swarm.mesh.zenoh_mesh import ZenohMesh

SMALL_MARGIN_M = 0.5
LOW_BATTERY_PCT = 30.0
STALE_ROW_S = 2.0  # telemetry older than this: the row is dimmed


class MonitorState:
    def __init__(self) -> None:
        self.tel: dict[int, dict] = {}
        self.alive: dict[str, bool] = {}
        self.alerts: list[str] = []

    def feed(self, mesh: ZenohMesh) -> None:
        for _, data in mesh.poll():
            try:
                m = msg.decode(data)
            except MessageError:
                continue
            if isinstance(m, msg.Telemetry):
                prev = self.tel.get(m.agent, {}).get("m")
                self.tel[m.agent] = {"t": time.time(), "m": m}
                self._alerts_for(m, prev)
        for key, alive in mesh.alive_events():
            who = key.rsplit("/", 1)[-1]
            if self.alive.get(who) and not alive:
                self._alert(f"{who} left the mesh")
            self.alive[who] = alive

    def _alerts_for(self, m: msg.Telemetry, prev: msg.Telemetry | None) -> None:
        a = m.agent
        for e in m.edges:
            if e.margin_m < SMALL_MARGIN_M:
                self._alert(f"agent {a}: edge {e.name} margin {e.margin_m:.2f} m")
        if 0 <= m.fix_type < 3:
            self._alert(f"agent {a}: GNSS fix {m.fix_type} (no 3D fix)")
        if m.own_fix != "ok":
            self._alert(f"agent {a}: own GNSS {m.own_fix}")
        if 0 <= m.battery_pct < LOW_BATTERY_PCT:
            self._alert(f"agent {a}: battery {m.battery_pct:.0f} %")
        if prev is not None and prev.autopilot_mode and m.autopilot_mode != prev.autopilot_mode:
            self._alert(f"agent {a}: autopilot {prev.autopilot_mode} -> {m.autopilot_mode}")
        if m.status == "fallback" and (prev is None or prev.status != "fallback"):
            self._alert(f"agent {a}: fallback ({m.reason[:40]})")

    def swarm_line(self) -> str:
        """The swarm's smallest margin to a hard limit and its edge, from every agent."""
        worst = None
        for rec in self.tel.values():
            for e in rec["m"].edges:
                if worst is None or e.margin_m < worst[1]:
                    worst = (e.name, e.margin_m, rec["m"].agent)
        if worst is None:
            return "no edge reported yet"
        return (f"smallest margin {worst[1]:.2f} m on edge {worst[0]} (agent {worst[2]}); "
                f"{len(self.tel)} agent(s) reporting")

    def _alert(self, text: str) -> None:
        line = f"{time.strftime('%H:%M:%S')} {text}"
        if not self.alerts or self.alerts[-1][9:] != text:
            self.alerts.append(line)
            del self.alerts[:-8]

    def render(self) -> Group:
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
            alerts.add_row(f"[red]ALERT[/red] {a}")
        return Group(self.swarm_line(), t, alerts)


def run(name: str, zenoh_cfg: dict | str | Path, once_after_s: float | None = None) -> int:
    st = MonitorState()
    running = True

    def stop(signum, frame) -> None:
        nonlocal running
        running = False

    signal.signal(signal.SIGTERM, stop)
    with contextlib.ExitStack() as stack:
        mesh = stack.enter_context(ZenohMesh(zenoh_cfg))
        mesh.subscribe(keys.telemetry(name, "*"), impaired=False)
        mesh.watch_alive(keys.alive(name, "*"))
        if once_after_s is not None:
            t_end = time.monotonic() + once_after_s
            while time.monotonic() < t_end and running:
                st.feed(mesh)
                time.sleep(0.05)
            if not st.tel and not st.alive:
                Console(width=200, stderr=True).print(
                    f"swarm monitor: nothing heard from swarm {name!r} in {once_after_s:g} s "
                    f"(wrong --swarm, or no Zenoh endpoint connected)")
                return 1
            Console(width=240).print(st.render())
            return 0
        with Live(st.render(), refresh_per_second=4, screen=False) as live:
            try:
                while running:
                    st.feed(mesh)
                    live.update(st.render())
                    time.sleep(0.25)
            except KeyboardInterrupt:
                pass
    return 0
