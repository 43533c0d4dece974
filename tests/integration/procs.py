"""Process and socket helpers for integration tests: every process started is stopped."""

from __future__ import annotations

import contextlib
import math
import os
import signal
import socket
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

import pytest

from swarm.field.capacity import STEAL_LIMIT
from swarm.field.sitl import free_ports
from swarm.field.truth import TruthReceiver
from swarm.vehicle import flavours as fl
from swarm.vehicle.param_file import FAILSAFES


def judge_timing(steal: float, claims: list[tuple[bool, str]],
                 throttled: float = math.nan) -> None:
    """Claims that need the machine to hold real time, judged after every other claim of a
    test: failed, unless the host took more than STEAL_LIMIT of the CPU meanwhile (``steal``,
    from ``steal_share``, or ``throttled``: the share of the time a CPU quota held our cgroup
    back, ``capacity.throttled_s``; then reported as not judged, a skip with the figures: a
    starved machine misses periods and messages, whatever the tree; the hard claims, judged
    before, must hold all the same). Both are the host's, not our processes': a slower tree
    raises neither."""
    failed = [why for ok, why in claims if not ok]
    if not failed:
        return
    if steal > STEAL_LIMIT:  # NaN (unknown): judged
        pytest.skip(f"the host took {steal:.0%} of this machine's CPU meanwhile (steal time): "
                    f"not judged: {'; '.join(failed)}")
    if throttled > STEAL_LIMIT:
        pytest.skip(f"a CPU quota held this machine's processes back {throttled:.0%} of the "
                    f"time meanwhile (cgroup throttling): not judged: {'; '.join(failed)}")
    # the host's figures go with the failure: a CI log is all a later reader has
    pytest.fail(f"{'; '.join(failed)} (host steal {steal:.1%}, cgroup throttled "
                f"{throttled:.1%} meanwhile)")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_udp_ports(k: int) -> list[int]:
    """k distinct free UDP ports (bound at once: ports asked for one by one can repeat)."""
    return free_ports(socket.SOCK_DGRAM, k)


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def process(args: list[str], env: dict[str, str] | None = None, stop_timeout_s: float = 5.0,
            output: Path | None = None):
    """Run args in its own process group; SIGTERM on exit, SIGKILL if it does not stop. Its
    output goes to a pipe, or to the file ``output`` (a pipe nobody reads blocks a process
    that logs much once it is full)."""
    e = dict(os.environ)
    e.update(env or {})
    with contextlib.ExitStack() as files:
        sink = (files.enter_context(open(output, "wb")) if output is not None
                else subprocess.PIPE)
        p = subprocess.Popen(args, stdout=sink, stderr=subprocess.STDOUT, env=e,
                             start_new_session=True, preexec_fn=_terminal_signals)
    try:
        yield p
    finally:
        stop(p, stop_timeout_s)


def run_together(commands: list[list[str]], timeout_s: float) -> list[subprocess.CompletedProcess]:
    """Run independent commands at once (the machine's cores in parallel, not one after
    another) and return each one's result, in order; every one still running at the end (a
    timeout, a failure) is stopped."""
    procs = [subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              start_new_session=True) for c in commands]
    try:
        out = [p.communicate(timeout=timeout_s) for p in procs]
        return [subprocess.CompletedProcess(c, p.returncode, o, e)
                for c, p, (o, e) in zip(commands, procs, out)]
    finally:
        for p in procs:
            stop(p)


def _terminal_signals() -> None:
    """In the child before exec: SIGINT and SIGQUIT as a terminal's foreground process has
    them. A suite started as a background job (``make test &``) has them ignored, which its
    children would inherit, and then an operator's Ctrl-C sent by a test would do nothing."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGQUIT, signal.SIG_DFL)


def stop(p: subprocess.Popen, timeout_s: float = 5.0) -> None:
    if p.poll() is None:
        try:
            os.killpg(p.pid, signal.SIGTERM)
            p.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=timeout_s)
        except ProcessLookupError:
            pass
    if p.stdout:
        p.stdout.close()


def mock_vehicle(sysid: int, autopilot: str, mavlink: list[str], truth_port: int | None = None,
                 start: str | None = "0,0,90", extra: list[str] | None = None,
                 factory: bool = False):
    """A mock vehicle process carrying the failsafes a vehicle set up for the swarm has
    (param_file.FAILSAFES; ``factory``: the firmware's defaults); ``extra`` goes last, so its
    ``--param`` wins."""
    args = [sys.executable, "-m", "mock_vehicle", "--sysid", str(sysid), "--autopilot",
            autopilot]
    if not factory:
        args += [x for k, v in FAILSAFES[fl.flavour(autopilot).kind].items()
                 for x in ("--param", f"{k}={v:g}")]
    if start is not None:
        args += ["--start", start]
    for url in mavlink:
        args += ["--mavlink", url]
    if truth_port is not None:
        args += ["--truth", f"udp:127.0.0.1:{truth_port}"]
    return process(args + (extra or []))


Truth = TruthReceiver
