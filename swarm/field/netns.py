"""Vehicles in network namespaces of their own, on one machine (root, Linux).

Each vehicle's agent and mock run in a namespace with one address (``10.77.T.i``, their MAVLink
on that namespace's loopback); every namespace is joined by a veth link to a bridge in a hub
namespace, and the supervisor's side (the SITL recorder, the target source, the operator's
tools) is the host end of one more veth (``10.77.T.254``). What that gives the fault campaign
that the in-process impairment cannot: **real partitions** (the hub ports of one group moved to
a second bridge: no packet crosses, TCP and Zenoh's leases see it as they would in the field)
and **real packet loss** (an eBPF tc program on every hub port drops each packet with the
probability asked: the kernel's TCP retransmits, Zenoh's queues fill). Delay needs the netem
qdisc, which this machine's kernel lacks (``Specified qdisc kind is unknown``): delay stays the
in-process impairment's. Needs iproute2 (ip, tc), and bridge, veth, clsact and bpf support.
Every namespace and link is removed on exit, whatever happened.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import shutil
import struct
import subprocess
import tempfile
from pathlib import Path

from swarm.errors import SwarmError

SUBNET = "10.77"
HOST = 254  # the supervisor's side
_SYS_BPF = 321  # x86_64
_BPF_PROG_LOAD, _BPF_OBJ_PIN = 5, 6
_BPF_PROG_TYPE_SCHED_CLS = 3
_TC_ACT_OK, _TC_ACT_SHOT = 0, 2


def _insn(code: int, dst: int = 0, src: int = 0, off: int = 0, imm: int = 0) -> bytes:
    return struct.pack("<BBhi", code, (src << 4) | dst, off, imm)


def drop_program(loss: float) -> bytes:
    """eBPF (tc, direct action): drop each packet with probability ``loss``."""
    thr = min(int(loss * 2**32), 2**32 - 1)
    return b"".join([
        _insn(0x85, imm=7),  # r0 = bpf_get_prandom_u32()
        _insn(0x18, dst=1, imm=thr - 2**32 if thr >= 2**31 else thr), _insn(0, imm=0),  # r1
        _insn(0x3d, dst=0, src=1, off=2),  # if r0 >= r1 (unsigned) goto pass
        _insn(0xb7, dst=0, imm=_TC_ACT_SHOT),
        _insn(0x95),  # exit
        _insn(0xb7, dst=0, imm=_TC_ACT_OK),  # pass:
        _insn(0x95),
    ])


def _load(prog: bytes) -> int:
    """An eBPF tc program loaded with bpf(2): its fd (SwarmError if refused)."""
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    lic, code = ctypes.create_string_buffer(b"GPL"), ctypes.create_string_buffer(prog)
    log = ctypes.create_string_buffer(4096)
    attr = struct.pack("<IIQQIIQI", _BPF_PROG_TYPE_SCHED_CLS, len(prog) // 8,
                       ctypes.addressof(code), ctypes.addressof(lic), 1, len(log),
                       ctypes.addressof(log), 0).ljust(128, b"\0")
    a = ctypes.create_string_buffer(attr, len(attr))
    fd = libc.syscall(_SYS_BPF, _BPF_PROG_LOAD, a, len(attr))
    if fd < 0:
        raise SwarmError(f"cannot load the packet-loss program: "
                         f"{os.strerror(ctypes.get_errno())} {log.value.decode()[:200]}")
    return fd


def pin_program(prog: bytes, path: str) -> None:
    """Load an eBPF tc program with bpf(2) and pin it at ``path`` (on a bpffs)."""
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    fd = _load(prog)
    try:
        name = ctypes.create_string_buffer(path.encode())
        pattr = struct.pack("<QI", ctypes.addressof(name), fd).ljust(128, b"\0")
        p = ctypes.create_string_buffer(pattr, len(pattr))
        if libc.syscall(_SYS_BPF, _BPF_OBJ_PIN, p, len(pattr)) != 0:
            raise SwarmError(f"cannot pin the packet-loss program at {path}: "
                             f"{os.strerror(ctypes.get_errno())}")
    finally:
        os.close(fd)


_PROBED: list[str | None] = []


def unavailable() -> str | None:
    """Why the testbed cannot be built here, or None: tried once (a namespace with a bridge
    and a veth, and the loss program loaded), then remembered."""
    if _PROBED:
        return _PROBED[0]
    why = None
    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        why = "network namespaces need root"
    for tool in ("ip", "tc", "mount", "umount"):
        if why is None and shutil.which(tool) is None:
            why = f"network namespaces need {tool} (iproute2)"
    if why is None:
        ns = f"swprobe{os.getpid()}"
        try:
            _run("ip", "netns", "add", ns)
            _run("ip", "-n", ns, "link", "add", "b0", "type", "bridge")
            _run("ip", "-n", ns, "link", "add", "e0", "type", "veth", "peer", "name", "e1")
            _run("ip", "netns", "exec", ns, "tc", "qdisc", "add", "dev", "e0", "clsact")
            os.close(_load(drop_program(0.5)))
        except (SwarmError, OSError, subprocess.SubprocessError) as exc:
            why = f"no namespace testbed on this machine: {exc}"
        finally:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)
    _PROBED.append(why)
    return why


def _run(*cmd: str) -> None:
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=10)
    if r.returncode != 0:
        raise SwarmError(f"{' '.join(cmd)}: {r.stderr.strip() or r.returncode}")


class Testbed:
    """``with Testbed(n) as tb``: n vehicle namespaces, the hub and the host link."""

    def __init__(self, n: int, tag: int | None = None) -> None:
        why = unavailable()
        if why:
            raise SwarmError(why)
        self.n = n
        self.tag = (os.getpid() % 250) if tag is None else tag
        self.hub = f"sw{self.tag}h"
        self.host_if = f"sw{self.tag}r"
        self._made: list[str] = []
        self._bpffs: str | None = None
        self._lossy = False
        self.apart: set[int] = set()

    # -------------------------------------------------------------- names
    def ns(self, i: int) -> str:
        return f"sw{self.tag}v{i}"

    def ip(self, i: int) -> str:
        return f"{SUBNET}.{self.tag}.{i}"

    @property
    def host_ip(self) -> str:
        return self.ip(HOST)

    def exec_prefix(self, i: int) -> list[str]:
        """Run a command in vehicle i's namespace (``ip netns exec`` execs it: same pid)."""
        return ["ip", "netns", "exec", self.ns(i)]

    def _ports(self) -> list[str]:
        return [f"v{i}" for i in range(1, self.n + 1)] + ["r"]

    # -------------------------------------------------------------- life
    def __enter__(self) -> Testbed:
        try:
            self._up()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _up(self) -> None:
        h = self.hub
        _run("ip", "netns", "add", h)
        self._made.append(h)
        for br in ("br0", "br1"):
            _run("ip", "-n", h, "link", "add", br, "type", "bridge")
            _run("ip", "-n", h, "link", "set", br, "up")
        for i in range(1, self.n + 1):
            v = self.ns(i)
            _run("ip", "netns", "add", v)
            self._made.append(v)
            _run("ip", "link", "add", "eth0", "netns", v, "type", "veth", "peer", "name",
                 f"v{i}", "netns", h)
            _run("ip", "-n", v, "addr", "add", f"{self.ip(i)}/24", "dev", "eth0")
            for dev in ("lo", "eth0"):
                _run("ip", "-n", v, "link", "set", dev, "up")
            _run("ip", "-n", h, "link", "set", f"v{i}", "master", "br0", "up")
        _run("ip", "link", "add", self.host_if, "type", "veth", "peer", "name", "r", "netns", h)
        _run("ip", "addr", "add", f"{self.host_ip}/24", "dev", self.host_if)
        _run("ip", "link", "set", self.host_if, "up")
        _run("ip", "-n", h, "link", "set", "r", "master", "br0", "up")
        for port in self._ports():
            _run("ip", "netns", "exec", h, "tc", "qdisc", "add", "dev", port, "clsact")

    def close(self) -> None:
        """Remove every namespace (their links go with them) and the host link."""
        subprocess.run(["ip", "link", "del", self.host_if], capture_output=True, timeout=10)
        for ns in reversed(self._made):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)
        self._made.clear()
        if self._bpffs:
            subprocess.run(["umount", self._bpffs], capture_output=True, timeout=10)
            shutil.rmtree(self._bpffs, ignore_errors=True)
            self._bpffs = None

    # -------------------------------------------------------------- faults
    def partition(self, group: set[int] | frozenset[int]) -> None:
        """The vehicles in ``group`` on a bridge of their own: they hear each other only (the
        supervisor's side stays with the others: the operator and the target tracker are with
        the rest of the fleet)."""
        for i in range(1, self.n + 1):
            br = "br1" if i in group else "br0"
            _run("ip", "-n", self.hub, "link", "set", f"v{i}", "master", br)
        self.apart = set(group)

    def heal(self) -> None:
        self.partition(set())

    def loss(self, p: float) -> None:
        """Every link drops each packet with probability p (0: none), in both directions
        (every packet leaves the hub by exactly one port)."""
        for port in self._ports():
            if self._lossy:
                _run("ip", "netns", "exec", self.hub, "tc", "filter", "del", "dev", port,
                     "egress")
        self._lossy = False
        if p <= 0.0:
            return
        if self._bpffs is None:
            self._bpffs = tempfile.mkdtemp(prefix="swarm-bpf-")
            _run("mount", "-t", "bpf", "bpf", self._bpffs)
        pin = str(Path(self._bpffs) / f"drop{int(p * 1e6)}")
        if not Path(pin).exists():
            pin_program(drop_program(p), pin)
        for port in self._ports():
            _run("ip", "netns", "exec", self.hub, "tc", "filter", "add", "dev", port, "egress",
                 "bpf", "da", "pinned", pin)
        self._lossy = True
