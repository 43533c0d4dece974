"""Receiver of the mock vehicles' ground-truth channel (JSON datagrams on UDP, 127.0.0.1)."""

from __future__ import annotations

import csv
import json
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np


class TruthReceiver:
    """Collects ground-truth samples in a thread; ``wait_for`` blocks on a condition with a
    timeout. Each sample gets ``rx``, the local monotonic receive time. With ``keep=False``
    only each vehicle's newest sample is kept (a long run reads the truth files at the end:
    a list of dicts grew ~43 MB a minute with six vehicles)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, keep: bool = True) -> None:
        self.keep = keep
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
                if self.keep:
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


@dataclass(frozen=True)
class Track:
    """One vehicle's ground truth as columns: wall-clock stamps (Unix s), ENU position (m),
    heading (rad, CCW from east), speed (m/s), turn rate (rad/s), mode, armed, landed,
    battery (fraction)."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    theta: np.ndarray
    v: np.ndarray
    w: np.ndarray
    mode: np.ndarray
    armed: np.ndarray
    landed: np.ndarray
    battery: np.ndarray

    def __len__(self) -> int:
        return int(self.t.size)


_FLOATS = ("t_s", "x_m", "y_m", "z_m", "theta_rad", "v_m_s", "w_rad_s", "battery")


def read_track(path: Path) -> Track:
    """A mock's truth CSV (``--truth-file``) as a Track, rows in file order."""
    cols: dict[str, list[str]] = {}
    with open(path, encoding="utf-8", newline="") as fh:
        rd = csv.reader(fh)
        head = next(rd, [])
        lists = [cols.setdefault(h, []) for h in head]
        for row in rd:
            if len(row) != len(head):  # a line cut by a killed writer
                continue
            for lst, cell in zip(lists, row):
                lst.append(cell)
    try:
        num = [np.array(cols.get(k, []), dtype=float) for k in _FLOATS]
    except ValueError:  # the last line cut inside a number by a killed writer
        for lst in lists:
            del lst[-1:]
        num = [np.array(cols.get(k, []), dtype=float) for k in _FLOATS]
    t, x, y, z, theta, v, w, battery = num
    return Track(t=t, x=x, y=y, z=z, theta=theta, v=v, w=w,
                 mode=np.array(cols.get("mode", []), dtype=str),
                 armed=np.array(cols.get("armed", []), dtype=str) == "1",
                 landed=np.array(cols.get("landed", []), dtype=str) == "1", battery=battery)


def read_tracks(logdir: Path) -> dict[int, Track]:
    """Every ``mock_<sysid-or-target>.truth.csv`` in ``logdir``, keyed by the sysid its rows
    carry."""
    out: dict[int, Track] = {}
    for p in sorted(Path(logdir).glob("mock_*.truth.csv")):
        with open(p, encoding="utf-8", newline="") as fh:
            rd = csv.DictReader(fh)
            first = next(rd, None)
        if first is None:
            continue
        out[int(first["sysid"])] = read_track(p)
    return out
