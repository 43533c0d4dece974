"""Receiver of the mock vehicles' ground-truth channel (JSON datagrams on UDP, 127.0.0.1)."""

from __future__ import annotations

import json
import socket
import threading
import time


class TruthReceiver:
    """Collects ground-truth samples in a thread; ``wait_for`` blocks on a condition with a
    timeout. Each sample gets ``rx``, the local monotonic receive time."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.samples: list[dict] = []
        self.latest: dict[int, dict] = {}  # sysid -> its newest sample
        self.cv = threading.Condition()
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, name="truth-rx", daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            try:
                rec = json.loads(data)
            except ValueError:
                continue
            rec["rx"] = time.monotonic()
            with self.cv:
                self.samples.append(rec)
                self.latest[rec.get("sysid", -1)] = rec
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
