"""A target's position over MAVLink: a tracker or target vehicle's GLOBAL_POSITION_INT (with
GPS_RAW_INT's accuracy), or FOLLOW_TARGET from a ground station (pymavlink).

Latitude and longitude become site-plane ENU metres here (``swarm.vehicle.frames``). Each fix
is stamped with our wall clock at the instant it was measured: its ``time_boot_ms`` through
``swarm.vehicle.boot_clock`` (the sender's boot clock plus the smallest delay seen), so that a
backlog read after a freeze of this process keeps its old times; FOLLOW_TARGET's timestamp the
same way.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass

from swarm.errors import LinkError
from swarm.vehicle import flavours as fl
from swarm.vehicle import frames
from swarm.vehicle.boot_clock import BootClock
from swarm.vehicle.mavlink_env import mavutil

log = logging.getLogger("swarm.target")

STREAM_RETRY_S = 1.0
MAX_QUEUED = 256
# m: a target fix farther from the site datum than this is a wrong fix (or a wrong [site]),
# never a target to enclose: the formation's edges are metres, its site a few km across
MAX_SITE_RADIUS_M = 100_000.0


@dataclass(frozen=True)
class TargetFix:
    """One target position: ENU metres about the site, stamped on our wall clock (Unix s)."""

    t_s: float
    x_m: float
    y_m: float
    pos_std_m: float = 0.0  # per-axis accuracy, m; 0 = not known


class FixQueue:
    """The fixes a reader thread has queued (at most MAX_QUEUED, the oldest dropped first),
    taken by ``poll``; the base of every target source with a reader."""

    def __init__(self) -> None:
        self._fixes: deque[TargetFix] = deque(maxlen=MAX_QUEUED)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.received = 0
        self.implausible = 0  # fixes dropped: not finite, or beyond MAX_SITE_RADIUS_M
        self._last_ok = True

    def _push(self, fix: TargetFix) -> None:
        """Queue a fix unless no real target can be there (counted in ``implausible``; the
        first of each run of them logged)."""
        ok = (math.isfinite(fix.x_m) and math.isfinite(fix.y_m) and math.isfinite(fix.pos_std_m)
              and fix.pos_std_m >= 0.0 and math.hypot(fix.x_m, fix.y_m) <= MAX_SITE_RADIUS_M)
        with self._lock:
            if not ok:
                if self.implausible == 0 or self._last_ok:
                    log.warning("target source: implausible fix dropped (%.6g, %.6g) m from the "
                                "site datum, accuracy %.3g m: a wrong fix or a wrong [site]",
                                fix.x_m, fix.y_m, fix.pos_std_m)
                self.implausible += 1
            else:
                self._fixes.append(fix)
                self.received += 1
            self._last_ok = ok

    def poll(self) -> list[TargetFix]:
        with self._lock:
            out = list(self._fixes)
            self._fixes.clear()
        return out

    def _stop_reader(self, thread: threading.Thread) -> None:
        self._stop.set()
        thread.join(timeout=1.0)


class MavlinkTarget(FixQueue):
    """Fixes of system ``sysid`` on ``url`` (any pymavlink URL or serial device)."""

    def __init__(self, url: str, sysid: int, datum: frames.Datum, rate_hz: float = 10.0,
                 baud: int = 57600) -> None:
        super().__init__()
        self.url, self.sysid, self.datum, self.rate_hz = url, sysid, datum, rate_hz
        try:
            self.conn = mavutil.mavlink_connection(url, baud=baud, source_system=255,
                                                   source_component=190, autoreconnect=True)
        except OSError as exc:
            raise LinkError(f"target source {url}: {exc}") from None
        self._h_acc = math.nan
        self._boot = BootClock()
        self._last_fix_m = -math.inf
        self._next_req = -math.inf
        self._heard = False  # a message from the tracker came (its address known)
        self.heard = 0  # messages from the tracker, of any kind (what its streams cost here)
        self._asked_for = -1  # the tracker's boot (BootClock.reboots) the streams were asked of
        self._thread = threading.Thread(target=self._read, name="target-rx", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            now_m = time.monotonic()
            # asked once the tracker is heard and after its reboot (a PX4 tracker streams its
            # onboard set by itself: GLOBAL_POSITION_INT at 50 Hz, not this source's rate),
            # and while no fix comes (an ArduPilot port streams nothing until asked)
            if now_m >= self._next_req and (
                    now_m - self._last_fix_m > STREAM_RETRY_S
                    or (self._heard and self._asked_for != self._boot.reboots)):
                self._next_req = now_m + STREAM_RETRY_S
                if self._heard:
                    self._asked_for = self._boot.reboots
                self._request_streams()
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.1)
            except (OSError, ConnectionError) as exc:
                log.debug("target source: %s", exc)
                continue
            if msg is None or msg.get_srcSystem() != self.sysid:
                continue
            self._heard = True
            self.heard += 1
            t = msg.get_type()
            if t == "GPS_RAW_INT":
                self._h_acc = frames.mm_to_m(getattr(msg, "h_acc", 0))
            elif t in ("GLOBAL_POSITION_INT", "FOLLOW_TARGET"):
                boot_ms = msg.timestamp if t == "FOLLOW_TARGET" else msg.time_boot_ms
                self._fix(msg.lat, msg.lon, float(msg.alt) if t == "FOLLOW_TARGET"
                          else msg.alt / 1000.0, time.monotonic(), boot_ms)

    def _fix(self, lat_e7: int, lon_e7: int, alt_m: float, rx_m: float,
             boot_ms: float) -> None:
        if frames.no_position(lat_e7, lon_e7):
            return
        if not (abs(lat_e7) <= 900_000_000 and abs(lon_e7) <= 1_800_000_000
                and math.isfinite(alt_m)):
            with self._lock:
                self.implausible += 1  # a corrupted frame that passed the CRC
            return
        x, y, _ = frames.geodetic_to_enu(frames.e7_to_deg(lat_e7), frames.e7_to_deg(lon_e7),
                                         alt_m, self.datum)
        acc = self._h_acc if math.isfinite(self._h_acc) else 0.0
        # a sender without a boot clock (0: a ground station's FOLLOW_TARGET may leave it)
        measured_m = self._boot.measured_at(rx_m, boot_ms) if boot_ms > 0 else rx_m
        self._push(TargetFix(time.time() - (time.monotonic() - measured_m), x, y, acc))
        self._last_fix_m = time.monotonic()

    def _request_streams(self) -> None:
        """ArduPilot's REQUEST_DATA_STREAM groups POSITION and EXTENDED_STATUS, then
        SET_MESSAGE_INTERVAL (both autopilots; after the groups, which set each of their
        messages again on ArduPilot: MavlinkLink.request_streams), off for what it does not
        read and a PX4 tracker streams fast by itself (LOCAL_POSITION_NED, ATTITUDE at 100 Hz,
        flavours.PX4_UNREAD_STREAMS: the tracker's flavour is not known; an autopilot without
        one of them refuses that request); a tracker that streams by itself and ignores them
        is read as it comes."""
        try:
            m = self.conn.mav
            m.heartbeat_send(6, 8, 0, 0, 4)  # GCS, no autopilot: lets routers route to us
            for stream, hz in ((6, int(round(self.rate_hz))), (2, 5)):
                m.request_data_stream_send(self.sysid, 1, stream, hz, 1)
            off = (fl.MSG_LOCAL_POSITION_NED, fl.MSG_ATTITUDE, *fl.PX4_UNREAD_STREAMS)
            for msg_id, us in ((fl.MSG_GLOBAL_POSITION_INT, 1e6 / self.rate_hz),
                               (fl.MSG_GPS_RAW_INT, 2e5),
                               *((m_id, fl.MESSAGE_INTERVAL_OFF) for m_id in off)):
                m.command_long_send(self.sysid, 1, fl.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                    float(msg_id), float(us), 0, 0, 0, 0, 0)
        except OSError as exc:  # udpout peer not there yet
            log.debug("target source: stream request failed: %s", exc)

    def close(self) -> None:
        self._stop_reader(self._thread)
        try:
            self.conn.close()
        except OSError:
            pass
