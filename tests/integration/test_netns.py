"""The namespaced testbed (swarm.field.netns): real partitions and real packet loss between
vehicle namespaces (root only; skipped elsewhere)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from swarm.field import netns

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(netns.unavailable() is not None,
                                 reason=str(netns.unavailable()))]

RECEIVER = """
import socket, sys
r = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
r.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
r.bind((sys.argv[1], 9000))
print("ready", flush=True)
r.settimeout(1.0)
n = 0
try:
    while True:
        r.recv(16)
        n += 1
except socket.timeout:
    pass
print(n, flush=True)
"""
SENDER = """
import socket, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
for i in range(int(sys.argv[2])):
    s.sendto(b"x", (sys.argv[1], 9000))
    if i % 50 == 0:
        time.sleep(0.002)
"""


def _count(tb: netns.Testbed, n: int = 1000) -> int:
    """Of n datagrams from vehicle 2 to vehicle 1, how many arrive."""
    rx = subprocess.Popen(tb.exec_prefix(1) + [sys.executable, "-c", RECEIVER, tb.ip(1)],
                          stdout=subprocess.PIPE, text=True)
    try:
        assert rx.stdout.readline().strip() == "ready"
        subprocess.run(tb.exec_prefix(2) + [sys.executable, "-c", SENDER, tb.ip(1), str(n)],
                       check=True, timeout=20)
        return int(rx.communicate(timeout=10)[0].strip())
    finally:
        if rx.poll() is None:
            rx.kill()
            rx.wait()


def test_links_partitions_and_loss_between_vehicle_namespaces():
    with netns.Testbed(2) as tb:
        assert _count(tb) == 1000
        tb.partition({2})
        assert _count(tb) == 0  # nothing crosses
        tb.heal()
        tb.loss(0.3)
        got = _count(tb)  # healed, 30 % dropped
        assert 600 < got < 800, got
        tb.loss(0.0)
        assert _count(tb) == 1000
        names = tb.ns(1), tb.ns(2), tb.hub
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert not any(n in listed for n in names)  # every namespace is gone
