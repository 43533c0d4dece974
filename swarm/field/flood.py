"""A mesh peer that publishes as fast as it can: the flood fault of ``swarm chaos`` and the
flood test's attacker, as a process (unsecured mesh only: it has no certificate):

    python -m swarm.field.flood SWARM SECONDS [--rate HZ] [--victim I] ENDPOINT...

Garbage on the target's and the commands' keys; valid states of an agent that does not exist;
and with ``--victim I`` (the flood test: 3) valid states on agent I's key, each one decoded
and filtered by the receivers. Those are forged (a fixed position): on an unsecured mesh the
receivers take them (agent I's neighbours saw it jump to them and fell back), on a secured
one the ACL refuses them (tests/integration/test_mesh_security.py), so the fault campaign
floods without a victim. It prints ``{"flooding": SECONDS}`` once its publishers are declared
and the number of messages it put, as JSON, when it is done.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable

import zenoh

from swarm.mesh import keys
from swarm.mesh import messages as msg
from swarm.mesh.zenoh_mesh import peer_config

JUNK = b"\xff\x00garbage" * 8


def flood(name: str, seconds: float, endpoints: list[str], victim: int = 0,
          rate_hz: float = 0.0, started: Callable[[], None] | None = None) -> int:
    """Publish for ``seconds``, ``rate_hz`` rounds a second (0: as fast as put() goes);
    returns the number of messages put. ``victim`` 0: no forged states of a real agent.
    ``started`` is called as the flood begins."""
    cfg = zenoh.Config.from_json5(json.dumps(peer_config([], endpoints)))
    with zenoh.open(cfg) as s:
        junk = [s.declare_publisher(k) for k in (keys.target_obs(name),
                                                  keys.command(name, "all"))]
        states = [s.declare_publisher(keys.state(name, j)) for j in (999, victim) if j]
        n, seq = 0, 0
        if started is not None:
            started()
        t0 = time.monotonic()
        t_end = t0 + seconds
        while (now := time.monotonic()) < t_end:
            if rate_hz > 0 and seq >= (now - t0) * rate_hz:
                time.sleep(min(0.001, t_end - now))  # the flood's own pacing
                continue
            seq += 1
            for j, pub in zip((999, victim), states):
                pub.put(msg.encode(msg.AgentState(msg.SCHEMA_VERSION, j, seq, time.time(),
                                                  1.0, 2.0, 0.0, 0.0, 0.0, "idle")))
            for pub in junk:
                pub.put(JUNK)
            n += len(junk) + len(states)
    return n


def main(argv: list[str]) -> int:
    opts = {"--rate": 0.0, "--victim": 0.0}
    while len(argv) > 3 and argv[2] in opts:
        opts[argv[2]], argv = float(argv[3]), argv[:2] + argv[4:]
    if len(argv) < 3:
        print("usage: python -m swarm.field.flood SWARM SECONDS [--rate HZ] [--victim I] "
              "ENDPOINT...", file=sys.stderr)
        return 2
    seconds = float(argv[1])
    n = flood(argv[0], seconds, argv[2:], int(opts["--victim"]), opts["--rate"],
              lambda: print(json.dumps({"flooding": seconds}), flush=True))
    print(json.dumps({"put": n, "seconds": seconds}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
