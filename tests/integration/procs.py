"""Process and socket helpers for integration tests: every process started is stopped."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from contextlib import contextmanager


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def process(args: list[str], env: dict[str, str] | None = None, stop_timeout_s: float = 5.0):
    """Run args in its own process group; SIGTERM on exit, SIGKILL if it does not stop."""
    e = dict(os.environ)
    e.update(env or {})
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=e,
                         start_new_session=True)
    try:
        yield p
    finally:
        stop(p, stop_timeout_s)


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
                 start: str = "0,0,90", extra: list[str] | None = None):
    args = [sys.executable, "-m", "mock_vehicle", "--sysid", str(sysid), "--autopilot",
            autopilot, "--start", start]
    for url in mavlink:
        args += ["--mavlink", url]
    if truth_port is not None:
        args += ["--truth", f"udp:127.0.0.1:{truth_port}"]
    return process(args + (extra or []))


class Truth:
    """Collects the mock vehicles' ground-truth datagrams; waits on conditions with timeouts."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.samples: list[dict] = []
        self.cv = threading.Condition()
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            rec = json.loads(data)
            rec["rx"] = time.monotonic()
            with self.cv:
                self.samples.append(rec)
                self.cv.notify_all()

    def wait_for(self, pred, timeout_s: float) -> bool:
        with self.cv:
            return self.cv.wait_for(lambda: pred(self.samples), timeout=timeout_s)

    def of(self, sysid: int) -> list[dict]:
        with self.cv:
            return [s for s in self.samples if s["sysid"] == sysid]

    def close(self) -> None:
        self._stop.set()
        self._t.join(timeout=2)
        self.sock.close()
