"""``swarm target CONFIG``: target observations from the configured motion, as a tracker would.

Publishes ``TargetObs`` on ``swarm/<name>/target/obs`` at ``rate_hz`` with Gaussian position
noise and dropout (seeded). Scenario time starts with the operator's ``start`` command (its
``start_epoch_s``); before that the target sits at its initial position.
"""

from __future__ import annotations

import contextlib
import random
import signal
import time
from pathlib import Path

from swarm.config import Scenario
from swarm.errors import MessageError
from swarm.mesh import keys
from swarm.mesh import messages as msg
from swarm.mesh.zenoh_mesh import ZenohMesh
from swarm.scenario import build


def run(sc: Scenario, zenoh_cfg: dict | str | Path, rate_hz: float = 10.0,
        noise_m: float = 0.0, dropout: float = 0.0, seed: int = 0) -> int:
    model = build(sc)
    rng = random.Random(seed)
    running = True

    def stop(signum, frame) -> None:
        nonlocal running
        running = False

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    epoch: float | None = None
    seq = 0
    with contextlib.ExitStack() as stack:
        mesh = stack.enter_context(ZenohMesh(zenoh_cfg))
        mesh.subscribe(keys.command(sc.name, "all"), impaired=False)
        mesh.declare_alive(keys.alive(sc.name, "target"))
        next_t = time.monotonic()
        while running:
            for _, data in mesh.poll():
                try:
                    m = msg.decode(data)
                except MessageError:
                    continue
                if isinstance(m, msg.Command) and m.action == "start" and epoch is None:
                    epoch = m.start_epoch_s or time.time()
            now = time.time()
            t = 0.0 if epoch is None else max(0.0, now - epoch)
            p = model.target.position(t)
            seq += 1
            if rng.random() >= dropout:
                mesh.put(keys.target_obs(sc.name), msg.encode(msg.TargetObs(
                    msg.SCHEMA_VERSION, seq, now, float(p[0]) + rng.gauss(0, noise_m),
                    float(p[1]) + rng.gauss(0, noise_m))))
            next_t += 1.0 / rate_hz
            time.sleep(max(0.0, next_t - time.monotonic()))  # the source's own pacing
    return 0
