"""``swarm target CONFIG``: the target's position on the mesh, from a tracker or a script.

Sources (``--source``):

* ``mavlink:URL`` with ``--sysid S``: a target vehicle's or tracker's GLOBAL_POSITION_INT (its
  GPS_RAW_INT accuracy attached), or FOLLOW_TARGET from a ground station
  (``swarm.vehicle.target_link``);
* ``nmea:udp:HOST:PORT`` / ``nmea:tcp:HOST:PORT`` / ``nmea:DEVICE_OR_FILE``: a GNSS receiver's
  NMEA stream (``swarm.field.nmea_source``);
* ``script`` (default): the scenario's configured motion, with Gaussian position noise and
  dropout (seeded); its scenario time starts with the operator's ``start`` command (its
  ``start_epoch_s``), and before that the target sits at its initial position.

Every fix becomes a ``TargetObs`` on ``swarm/<name>/target/obs`` with its accuracy. A tracker
that goes quiet is reported once a second in the log; the agents' own staleness policy holds
them (docs/onboard.md).
"""

from __future__ import annotations

import contextlib
import logging
import random
import signal
import time
from pathlib import Path

from swarm.config import Scenario
from swarm.errors import ConfigError, MessageError
from swarm.mesh import keys
from swarm.mesh import messages as msg
from swarm.mesh.zenoh_mesh import ZenohMesh
from swarm.scenario import build
from swarm.vehicle.target_link import TargetFix

log = logging.getLogger("swarm.target")

QUIET_WARN_S = 1.0


class ScriptedTarget:
    """The configured motion as a tracker would report it (noise, dropout, seeded)."""

    def __init__(self, sc: Scenario, rate_hz: float, noise_m: float, dropout: float,
                 seed: int) -> None:
        self.model = build(sc)
        self.rng = random.Random(seed)
        self.period = 1.0 / rate_hz
        self.noise, self.dropout = noise_m, dropout
        self.epoch: float | None = None
        self.next_t = time.time()

    def poll(self) -> list[TargetFix]:
        now = time.time()
        if now < self.next_t:
            return []
        self.next_t = max(self.next_t + self.period, now - self.period)
        if self.rng.random() < self.dropout:
            return []
        t = 0.0 if self.epoch is None else max(0.0, now - self.epoch)
        p = self.model.target.position(t)
        n = self.noise
        return [TargetFix(now, float(p[0]) + self.rng.gauss(0, n),
                          float(p[1]) + self.rng.gauss(0, n), n)]

    def close(self) -> None:
        pass


def open_source(sc: Scenario, source: str, sysid: int | None, rate_hz: float, noise_m: float,
                dropout: float, seed: int, baud: int = 57600):
    """The fix source named by ``--source`` (see the module docstring)."""
    if source == "script":
        return ScriptedTarget(sc, rate_hz, noise_m, dropout, seed)
    kind, _, rest = source.partition(":")
    if kind == "mavlink" and rest:
        if sysid is None:
            raise ConfigError("--sysid", "a mavlink target source needs the tracker's system id")
        from swarm.vehicle.target_link import MavlinkTarget

        return MavlinkTarget(rest, sysid, sc.site.datum, rate_hz, baud)
    if kind == "nmea" and rest:
        from swarm.field.nmea_source import NmeaTarget

        return NmeaTarget(rest, sc.site.datum)
    raise ConfigError("--source", f"expected script, mavlink:URL or nmea:SOURCE, got {source!r}")


def run(sc: Scenario, zenoh_cfg: dict | str | Path, rate_hz: float = 10.0,
        noise_m: float = 0.0, dropout: float = 0.0, seed: int = 0, source: str = "script",
        sysid: int | None = None, baud: int = 57600) -> int:
    running = True

    def stop(signum, frame) -> None:
        nonlocal running
        running = False

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    seq = 0
    with contextlib.ExitStack() as stack:
        src = open_source(sc, source, sysid, rate_hz, noise_m, dropout, seed, baud)
        stack.callback(src.close)
        mesh = stack.enter_context(ZenohMesh(zenoh_cfg))
        mesh.subscribe(keys.command(sc.name, "all"), impaired=False)
        mesh.declare_alive(keys.alive(sc.name, "target"))
        last_fix = time.monotonic()
        next_warn = last_fix + QUIET_WARN_S
        while running:
            for _, data in mesh.poll():
                try:
                    m = msg.decode(data)
                except MessageError:
                    continue
                if isinstance(src, ScriptedTarget) and isinstance(m, msg.Command) and \
                        m.action == "start" and src.epoch is None:
                    src.epoch = m.start_epoch_s or time.time()
            for f in src.poll():
                seq += 1
                last_fix = time.monotonic()
                mesh.put(keys.target_obs(sc.name), msg.encode(msg.TargetObs(
                    msg.SCHEMA_VERSION, seq, f.t_s, f.x_m, f.y_m, f.pos_std_m)))
            now = time.monotonic()
            if now - last_fix > QUIET_WARN_S and now >= next_warn:
                next_warn = now + QUIET_WARN_S
                log.warning("target source %s: no fix for %.1f s", source, now - last_fix)
            time.sleep(0.01)  # the source's own pacing (fixes queue in the readers)
    return 0
