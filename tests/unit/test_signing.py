"""MAVLink signing shared by a link's threads (swarm.vehicle.signing), with pymavlink itself."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from swarm.vehicle import signing  # noqa: E402

KEY = bytes(range(32))


class _Wire:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.sent.append(bytes(buf))


def _pair(forward_only: bool):
    wire = _Wire()
    ours = mavutil.mavlink.MAVLink(wire, srcSystem=255, srcComponent=191)
    ours.signing.secret_key, ours.signing.sign_outgoing = KEY, True
    ours.signing.timestamp = 1_000_000
    if forward_only:
        signing.share_between_threads(ours)
    peer = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    peer.signing.secret_key = KEY
    peer.signing.timestamp = 1
    return wire, ours, peer


def _race(forward_only: bool) -> list[str]:
    """The receiving thread reads the timestamp for its max(), the sender sends, then the
    receiver writes its max(): what the peer makes of the next two messages."""
    wire, ours, peer = _pair(forward_only)
    ours.heartbeat_send(6, 8, 0, 0, 0)
    stale = max(ours.signing.timestamp, 900_000)  # check_signature, an older peer stamp
    ours.heartbeat_send(6, 8, 0, 0, 0)  # another thread sends in between
    ours.signing.timestamp = stale  # ... then the receiver's write lands
    ours.heartbeat_send(6, 8, 0, 0, 0)
    kinds = []
    for buf in wire.sent:
        try:
            m = peer.parse_char(buf)
            kinds.append(m.get_type() if m is not None else "none")
        except Exception as exc:  # pymavlink raises on a rejected signature
            kinds.append(type(exc).__name__)
    return kinds


def test_a_stale_write_from_the_receiving_thread_repeats_a_stamp_without_the_fix():
    # the third repeats the second's stamp: "old timestamp", pymavlink rejects it
    assert _race(forward_only=False) == ["HEARTBEAT", "HEARTBEAT", "MAVError"]


def test_the_timestamp_only_moves_forward_and_every_message_is_accepted():
    assert _race(forward_only=True) == ["HEARTBEAT"] * 3
    _, ours, _ = _pair(True)
    ours.signing.timestamp = 5  # an older value is ignored; a newer one is taken
    assert ours.signing.timestamp == 1_000_000
    ours.signing.timestamp = 2_000_000
    assert ours.signing.timestamp == 2_000_000
    signing.share_between_threads(ours)  # idempotent
    assert ours.signing.timestamp == 2_000_000
