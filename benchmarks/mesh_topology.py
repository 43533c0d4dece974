"""What the mesh costs a vehicle, full peer mesh against clients of one router. Prints its figures.

N processes each open the agent's Zenoh session (``swarm.mesh.zenoh_mesh.ZenohMesh``, scouting
off, explicit endpoints on 127.0.0.1), publish an AgentState at 20 Hz and take every other
vehicle's, polled once a period as the agent does; nothing else runs in them (no control step,
no autopilot link), so their CPU is the mesh's. Topologies: ``peer`` (every pair linked, each
pair dialed from one side, as ``swarm sitl`` and the fleet bundles do) and ``router`` (every
process a client of one ``swarm router``-style router, whose CPU is reported apart). For each N:
the mean CPU per vehicle process (share of a core), the router's, and the share of the states
each vehicle should have received that it got.

    python benchmarks/mesh_topology.py --sizes 5,10,20,30 --seconds 20
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RATE_HZ = 20.0
NAME = "bench"


def free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def child(i: int, n: int, cfg_path: str, seconds: float, go_at: float) -> None:
    """One vehicle's mesh: publish, take, poll, for ``seconds`` from ``go_at`` (epoch s)."""
    from swarm.mesh import keys
    from swarm.mesh import messages as msg
    from swarm.mesh.zenoh_mesh import ZenohMesh

    with ZenohMesh(json.loads(Path(cfg_path).read_text())) as mesh:
        for j in range(1, n + 1):
            if j != i:
                mesh.subscribe(keys.state(NAME, j))
        mesh.declare_alive(keys.alive(NAME, i))
        time.sleep(max(0.0, go_at - time.time()))  # a common start, the links up by then
        c0, got, seq = time.process_time(), 0, 0
        t, t_end = time.monotonic(), time.monotonic() + seconds
        while t < t_end:
            seq += 1
            mesh.put(keys.state(NAME, i), msg.encode(msg.AgentState(
                msg.SCHEMA_VERSION, i, seq, time.time(), 1.0, 2.0, 0.5, 0.0, 0.1, "running")))
            got += len(mesh.poll())
            t += 1.0 / RATE_HZ
            time.sleep(max(0.0, t - time.monotonic()))  # the loop's own pacing
        cpu = time.process_time() - c0
    print(json.dumps({"i": i, "cpu_s": cpu, "got": got, "sent": seq}), flush=True)


def _cpu_s(pid: int) -> float:
    stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(stat[11]) + int(stat[12])) / os.sysconf("SC_CLK_TCK")


def run(n: int, topology: str, seconds: float, tmp: Path) -> dict:
    from swarm.mesh.zenoh_mesh import peer_config

    ports = free_ports(n + 1)
    eps = [f"tcp/127.0.0.1:{p}" for p in ports]
    router = None
    cfgs = []
    for i in range(1, n + 1):
        if topology == "peer":
            cfg = peer_config([eps[i]], eps[i + 1:])
        else:
            cfg = peer_config([], [eps[0]])
            cfg["mode"] = "client"
            del cfg["listen"]
        path = tmp / f"{topology}-{n}-{i}.json5"
        path.write_text(json.dumps(cfg))
        cfgs.append(path)
    procs = []
    try:
        if topology == "router":
            rcfg = peer_config([eps[0]], [])
            rcfg["mode"] = "router"
            rpath = tmp / f"router-{n}.json5"
            rpath.write_text(json.dumps(rcfg))
            router = subprocess.Popen([sys.executable, "-m", "swarm", "router", "--zenoh",
                                       str(rpath)], stdout=subprocess.PIPE, text=True)
            assert "running" in router.stdout.readline()
        go_at = time.time() + 3.0 + 0.1 * n
        for i, path in enumerate(cfgs, start=1):
            procs.append(subprocess.Popen(
                [sys.executable, __file__, "--child", str(i), str(n), str(path), str(seconds),
                 str(go_at)], stdout=subprocess.PIPE, text=True))
        time.sleep(max(0.0, go_at - time.time()))
        r0 = _cpu_s(router.pid) if router is not None else 0.0
        rows = [json.loads(p.communicate(timeout=seconds + 60)[0]) for p in procs]
        router_cpu = (_cpu_s(router.pid) - r0) / seconds if router is not None else None
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
        if router is not None:
            router.send_signal(signal.SIGTERM)
            router.wait(10)
    expect = sum(r["sent"] for r in rows) * (n - 1)
    return {"cpu": sum(r["cpu_s"] for r in rows) / n / seconds,
            "router": router_cpu, "delivered": sum(r["got"] for r in rows) / max(1, expect)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="5,10,20,30")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--child", nargs=5, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        i, n, cfg, seconds, go_at = a.child
        child(int(i), int(n), cfg, float(seconds), float(go_at))
        return
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(x) for x in a.sizes.split(",")):
            for topology in ("peer", "router"):
                r = run(n, topology, a.seconds, Path(tmp))
                extra = (f", the router {r['router'] * 100:.1f} %"
                         if r["router"] is not None else "")
                print(f"N = {n:2d} {topology:6s}: the mesh {r['cpu'] * 100:5.2f} % of a core per "
                      f"vehicle{extra}; {r['delivered'] * 100:5.1f} % of the states delivered",
                      flush=True)


if __name__ == "__main__":
    main()
