"""``swarm monitor``: a live terminal view of the swarm over Zenoh (rich); no control logic.

One row per agent from its telemetry: mode, status, reason, position, edge errors and margins,
funnel slack, estimate ages, link health; alerts when a margin gets small or a member leaves.
It works when started late: liveliness is read with history and telemetry repeats at 5 Hz.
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
                self.tel[m.agent] = {"t": time.time(), "m": m}
                for e in m.edges:
                    if e.margin_m < SMALL_MARGIN_M:
                        self._alert(f"agent {m.agent}: edge {e.name} margin {e.margin_m:.2f} m")
        for key, alive in mesh.alive_events():
            who = key.rsplit("/", 1)[-1]
            if self.alive.get(who) and not alive:
                self._alert(f"{who} left the mesh")
            self.alive[who] = alive

    def _alert(self, text: str) -> None:
        line = f"{time.strftime('%H:%M:%S')} {text}"
        if not self.alerts or self.alerts[-1][9:] != text:
            self.alerts.append(line)
            del self.alerts[:-8]

    def render(self) -> Group:
        t = Table(title="swarm agents", expand=False)
        for col in ("agent", "alive", "mode", "status", "reason", "x (m)", "y (m)",
                    "edge margins (m)", "funnel relaxed (s)", "est. age (s)", "link",
                    "loop (ms)"):
            t.add_column(col)
        ids = sorted({int(k) for k in self.alive if k.isdigit()} | set(self.tel))
        for i in ids:
            rec = self.tel.get(i)
            alive = self.alive.get(str(i), False)
            if rec is None:
                t.add_row(str(i), "yes" if alive else "no", "-", "-", "-", "", "", "", "", "", "",
                          "")
                continue
            m: msg.Telemetry = rec["m"]
            edges = " ".join(f"{e.name}:{e.margin_m:.1f}" for e in m.edges)
            ages = " ".join(f"{tr.source}:{tr.age_s:.2f}" for tr in m.tracks)
            t.add_row(str(i), "yes" if alive else "no", m.mode, m.status, m.reason[:30],
                      f"{m.x_m:.1f}", f"{m.y_m:.1f}", edges, f"{m.funnel_relaxed_s:.1f}", ages,
                      "ok" if m.link_ok else "LOST",
                      f"{1000 * m.loop_period_mean_s:.1f}±{1000 * m.loop_jitter_s:.1f}")
        alerts = Table.grid()
        for a in self.alerts:
            alerts.add_row(f"[red]ALERT[/red] {a}")
        return Group(t, alerts)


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
            Console(width=200).print(st.render())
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
