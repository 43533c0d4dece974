"""A mesh peer that publishes as fast as it can: the flood fault of ``swarm chaos`` and the
flood test's attacker, as a process (unsecured mesh only: it has no certificate):

    python -m swarm.field.flood SWARM SECONDS [--rate HZ] ENDPOINT...

On agent 3's state key valid states, each one decoded and filtered by the receivers; garbage
on the target's and the commands' keys; valid states of an agent that does not exist. It
prints the number of messages it put, as JSON, when it is done.
"""

from __future__ import annotations

import json
import sys
import time

import zenoh

from swarm.mesh import keys
from swarm.mesh import messages as msg
from swarm.mesh.zenoh_mesh import peer_config

JUNK = b"\xff\x00garbage" * 8


def flood(name: str, seconds: float, endpoints: list[str], victim: int = 3,
          rate_hz: float = 0.0) -> int:
    """Publish for ``seconds``, ``rate_hz`` rounds a second (0: as fast as put() goes);
    returns the number of messages put."""
    cfg = zenoh.Config.from_json5(json.dumps(peer_config([], endpoints)))
    with zenoh.open(cfg) as s:
        pubs = [s.declare_publisher(k) for k in (
            keys.state(name, victim), keys.target_obs(name), keys.command(name, "all"),
            keys.state(name, 999))]
        n, seq = 0, 0
        t0 = time.monotonic()
        t_end = t0 + seconds
        while (now := time.monotonic()) < t_end:
            if rate_hz > 0 and seq >= (now - t0) * rate_hz:
                time.sleep(min(0.001, t_end - now))  # the flood's own pacing
                continue
            seq += 1
            state = msg.encode(msg.AgentState(msg.SCHEMA_VERSION, victim, seq, time.time(),
                                              1.0, 2.0, 0.0, 0.0, 0.0, "idle"))
            pubs[0].put(state)
            pubs[1].put(JUNK)
            pubs[2].put(JUNK)
            pubs[3].put(state)
            n += 4
    return n


def main(argv: list[str]) -> int:
    rate = 0.0
    if len(argv) > 3 and argv[2] == "--rate":
        rate, argv = float(argv[3]), argv[:2] + argv[4:]
    if len(argv) < 3:
        print("usage: python -m swarm.field.flood SWARM SECONDS [--rate HZ] ENDPOINT...",
              file=sys.stderr)
        return 2
    seconds = float(argv[1])
    n = flood(argv[0], seconds, argv[2:], rate_hz=rate)
    print(json.dumps({"put": n, "seconds": seconds}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
