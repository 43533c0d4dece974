"""A target's position from a GNSS receiver's NMEA 0183 stream (parsed with pynmea2).

Sources: ``udp:HOST:PORT`` (datagrams sent to us; we bind HOST:PORT), ``tcp:HOST:PORT`` (a
receiver or ntrip caster serving NMEA), or a path: a serial device already set to its baud rate
(``stty -F /dev/ttyUSB0 115200 raw``) or a file. GGA gives the position, fix quality and HDOP;
GST, when the receiver sends it, the position error's standard deviations. Without GST the
accuracy follows the fix quality (``QUALITY_ACCURACY_M``). Latitude and longitude become site
ENU metres here, once.
"""

from __future__ import annotations

import logging
import math
import socket
import threading
import time

import pynmea2

from swarm.errors import LinkError
from swarm.geodesy import Datum, geodetic_to_enu
from swarm.vehicle.target_link import FixQueue, TargetFix

log = logging.getLogger("swarm.target")

# GGA fix quality -> per-axis accuracy (m) when no GST arrives: 1 GPS, 2 DGPS, 4 RTK fixed,
# 5 RTK float; HDOP scales the plain fix (a 1.5 m user range error)
QUALITY_ACCURACY_M = {2: 0.7, 4: 0.02, 5: 0.3}
UERE_M = 1.5
REOPEN_S = 1.0  # a device that failed (unplugged) is opened again this often


def _std(*fields) -> float:
    """A GST sentence's per-axis accuracy (m): the larger standard deviation; NaN unless both
    are finite and not negative (the accuracy then follows the fix quality)."""
    try:
        v = [float(f) for f in fields]
    except (TypeError, ValueError):
        return math.nan
    return max(v) if all(math.isfinite(x) and x >= 0.0 for x in v) else math.nan


def accuracy(gga, gst_std_m: float) -> float:
    """Per-axis accuracy (m) of a GGA fix: GST's if known, else from quality and HDOP."""
    if math.isfinite(gst_std_m):
        return gst_std_m
    q = int(gga.gps_qual or 0)
    if q in QUALITY_ACCURACY_M:
        return QUALITY_ACCURACY_M[q]
    try:
        return UERE_M * float(gga.horizontal_dil)
    except (TypeError, ValueError):
        return 0.0


class NmeaTarget(FixQueue):
    """Fixes from an NMEA stream (see the module docstring for the source forms)."""

    def __init__(self, source: str, datum: Datum) -> None:
        super().__init__()
        self.source, self.datum = source, datum
        self._gst = math.nan
        self.bad_lines = 0
        self._lines = self._open(source)
        self._thread = threading.Thread(target=self._read, name="nmea-rx", daemon=True)
        self._thread.start()

    def _open(self, source: str):
        try:
            self._connect()
        except (OSError, ValueError) as exc:
            raise LinkError(f"NMEA source {source!r}: {exc}") from None
        return self._socket_lines() if source.startswith(("udp:", "tcp:")) else \
            self._file_lines()

    def _connect(self) -> None:
        """Open the source: bind the UDP port, connect the TCP server, or open the device."""
        kind, _, rest = self.source.partition(":")
        if kind in ("udp", "tcp"):
            host, _, port = rest.rpartition(":")
            if kind == "udp":
                self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._sock.bind((host, int(port)))
            else:
                self._sock = socket.create_connection((host, int(port)), timeout=5.0)
            self._sock.settimeout(0.2)
        else:
            self._fh = open(self.source, "rb")  # noqa: SIM115 - closed in close()

    def _reconnect(self) -> None:
        """Open the source again (a TCP server that closed, a device unplugged), once a second
        until it is back or the source is closed."""
        for h in (getattr(self, "_sock", None), getattr(self, "_fh", None)):
            if h is not None:
                h.close()
        while not self._stop.wait(REOPEN_S):
            try:
                self._connect()
                log.warning("NMEA source %s: open again", self.source)
                return
            except OSError:
                continue

    def _socket_lines(self):
        buf = b""
        tcp = self.source.startswith("tcp")
        while not self._stop.is_set():
            try:
                data = self._sock.recv(4096)
            except TimeoutError:
                continue
            except OSError as exc:
                data = None
                log.warning("NMEA source %s: %s", self.source, exc)
            if tcp and not data:  # the server closed, or the link failed: connect again
                log.warning("NMEA source %s: connection lost; connecting again", self.source)
                buf = b""
                self._reconnect()
                continue
            if data is None:
                self._stop.wait(REOPEN_S)  # a failing socket: not a busy loop of warnings
                continue
            buf += data if tcp else data + b"\n"
            *lines, buf = buf.split(b"\n")
            yield from lines

    def _file_lines(self):
        while not self._stop.is_set():
            try:
                line = self._fh.readline()
            except OSError as exc:  # a USB receiver unplugged: wait for it to come back
                log.warning("NMEA source %s: %s; reopening", self.source, exc)
                self._reconnect()
                continue
            if not line:
                time.sleep(0.05)  # a serial device or a growing file: wait for more
                continue
            yield line

    def _read(self) -> None:
        for raw in self._lines:
            try:
                self.line(raw.decode("ascii", errors="replace").strip())
            except Exception:  # one sentence must never end the source (and the target)
                self.bad_lines += 1
                log.exception("NMEA source: a sentence could not be handled")

    def line(self, text: str) -> None:
        """Take one NMEA sentence (checksummed); anything unparsable, or with a value no
        receiver reports (a latitude beyond 90 deg, an infinite altitude), is counted in
        ``bad_lines`` and dropped."""
        if not text.startswith("$"):
            return
        try:
            s = pynmea2.parse(text, check=True)
            if isinstance(s, pynmea2.types.talker.GST):
                self._gst = _std(s.std_dev_latitude, s.std_dev_longitude)
            elif isinstance(s, pynmea2.types.talker.GGA):
                fix = self._fix(s)
                if fix is not None:
                    self._push(fix)
        except (pynmea2.ParseError, ValueError, TypeError, AttributeError):
            self.bad_lines += 1

    def _fix(self, gga) -> TargetFix | None:
        """A GGA sentence's fix in site ENU (None: no fix); ValueError for impossible values."""
        if not gga.gps_qual or not gga.lat:
            return None  # no fix
        lat, lon = float(gga.latitude), float(gga.longitude)
        alt = float(gga.altitude) if gga.altitude not in (None, "") else self.datum[2]
        if not (abs(lat) <= 90.0 and abs(lon) <= 180.0 and math.isfinite(alt)):
            raise ValueError(f"impossible fix ({lat}, {lon}, {alt})")
        x, y, _ = geodetic_to_enu(lat, lon, alt, self.datum)
        return TargetFix(time.time(), x, y, accuracy(gga, self._gst))  # judged by _push

    def close(self) -> None:
        self._stop_reader(self._thread)
        for h in (getattr(self, "_sock", None), getattr(self, "_fh", None)):
            if h is not None:
                h.close()
