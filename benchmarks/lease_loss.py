"""Zenoh lease and liveliness on a lossy link: real kernel packet loss, measured.

Two mesh peers (TCP, as a secured fleet's TLS runs over TCP) in a network namespace of their
own, every packet on its loopback dropped at random with probability LOSS by an eBPF tc program
(this machine's kernel has no netem; ``swarm.field.netns.drop_program``, loaded with bpf(2)). Peer A
holds a liveliness token and publishes a 100-byte state at 20 Hz; peer B watches. Per (lease,
loss): how often B saw A leave (a liveliness flap: every neighbour would drop A's track and
hold), the longest gap between A's states at B, and the share of states received. Needs root
(it re-executes itself under ``unshare -n``).

    sudo .venv/bin/python benchmarks/lease_loss.py --seconds 30 --loss 0 0.05 0.1 0.2 0.3 \\
        --lease 1000 3000
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import threading
import time

from swarm.field.netns import drop_program, pin_program


def impair_loopback(loss: float, pin_dir: str) -> None:
    subprocess.run(["ip", "link", "set", "lo", "up"], check=True)
    subprocess.run(["tc", "qdisc", "replace", "dev", "lo", "clsact"], check=True)
    subprocess.run(["tc", "filter", "del", "dev", "lo", "egress"], check=False,
                   stderr=subprocess.DEVNULL)
    if loss > 0:
        pin = f"{pin_dir}/drop_{int(loss * 1000)}_{os.getpid()}"
        pin_program(drop_program(loss), pin)
        subprocess.run(["tc", "filter", "add", "dev", "lo", "egress", "bpf", "da", "pinned",
                        pin], check=True)
        os.unlink(pin)  # the filter holds the program


def measure(lease_ms: int, seconds: float, port: int) -> dict[str, float]:
    from swarm.mesh.zenoh_mesh import ZenohMesh, peer_config

    a_cfg = peer_config([f"tcp/127.0.0.1:{port}"], [], lease_ms)
    b_cfg = peer_config([], [f"tcp/127.0.0.1:{port}"], lease_ms)
    rx: list[float] = []
    left = 0
    with ZenohMesh(a_cfg) as a, ZenohMesh(b_cfg) as b:
        b.subscribe("bench/state", impaired=False)
        b.watch_alive("bench/alive/*")
        a.declare_alive("bench/alive/a")
        ev = threading.Event()
        t_end = time.monotonic() + seconds
        next_t = time.monotonic()
        payload = bytes(100)
        up = False
        while time.monotonic() < t_end:
            a.put("bench/state", payload)
            for _key, _ in b.poll():
                rx.append(time.monotonic())
            for _key, alive in b.alive_events():
                if up and not alive:
                    left += 1
                up = alive
            next_t += 0.05
            ev.wait(max(0.0, next_t - time.monotonic()))
    sent = int(round(seconds / 0.05))
    gaps = [y - x for x, y in zip(rx, rx[1:])]
    return {"received": len(rx) / sent, "max_gap_s": max(gaps) if gaps else seconds,
            "left": left}


def inside(args: argparse.Namespace) -> None:
    pin_dir = "/sys/fs/bpf"
    if not os.path.ismount(pin_dir):
        subprocess.run(["mount", "-t", "bpf", "bpf", pin_dir], check=True)
    print(f"{args.seconds:g} s per run, 20 Hz states, TCP on a loopback with random loss")
    print("lease (ms)  loss   states received  longest gap (s)  liveliness flaps")
    port = 17447
    for lease in args.lease:
        for loss in args.loss:
            impair_loopback(loss, pin_dir)
            port += 1
            r = measure(lease, args.seconds, port)
            print(f"{lease:10d}  {loss:4.2f}  {r['received']:15.3f}  {r['max_gap_s']:15.2f}"
                  f"  {r['left']:16d}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--loss", type=float, nargs="+", default=[0.0, 0.05, 0.1, 0.2, 0.3])
    ap.add_argument("--lease", type=int, nargs="+", default=[1000, 3000])
    ap.add_argument("--inside", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.inside:
        return inside(args)
    if os.geteuid() != 0 or not shutil.which("unshare") or not shutil.which("tc"):
        raise SystemExit("needs root, unshare and tc (iproute2)")
    os.execvp("unshare", ["unshare", "-n", sys.executable, __file__, "--inside",
                          *sys.argv[1:]])


if __name__ == "__main__":
    main()
