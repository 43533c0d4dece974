"""The shared pymavlink connection's udpin client set survives its reader adding a sender while
a writer walks it (pymavlink's mavudp is not thread-safe there)."""

from __future__ import annotations

import socket

import pytest

from swarm.vehicle.mavlink_link import MavlinkHub, _ClientSet


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_sender_added_while_the_clients_are_walked_breaks_nothing():
    plain, ours = {("127.0.0.1", 1)}, _ClientSet({("127.0.0.1", 1)})
    with pytest.raises(RuntimeError):  # what mavudp.write met in CI
        for _ in plain:
            plain.add(("127.0.0.1", 2))
    for _ in ours:  # the reader's add, between two steps of the writer's loop
        ours.add(("127.0.0.1", 2))
    assert ours == {("127.0.0.1", 1), ("127.0.0.1", 2)}
    ours -= {("127.0.0.1", 1)}  # mavudp.write drops timed-out clients in place
    assert isinstance(ours, _ClientSet) and ours == {("127.0.0.1", 2)}


def test_the_hub_writes_to_every_sender_through_the_safe_set():
    hub = MavlinkHub(f"udpin:127.0.0.1:{_free_port()}")
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert isinstance(hub.conn.clients, _ClientSet)
        for s in (a, b):
            s.bind(("127.0.0.1", 0))
            s.settimeout(2.0)
            hub.conn.clients.add(s.getsockname())  # as recv does for each new sender
            hub.conn.clients_last_alive[s.getsockname()] = float("inf")
        hub.send(7, lambda m: m.heartbeat_send(18, 8, 0, 0, 4))
        for s in (a, b):  # each sender got it
            assert len(s.recv(512)) > 0
    finally:
        a.close()
        b.close()
        hub.close()


def test_a_setpoint_past_its_time_when_the_connection_is_ours_is_not_sent():
    """The freshness of a setpoint is checked under the connection's lock, right before it is
    encoded: a thread frozen between its decision and the send sends nothing at the thaw."""
    import time

    from swarm.vehicle.mavlink_link import MavlinkLink

    hub = MavlinkHub(f"udpin:127.0.0.1:{_free_port()}")
    sent: list[str] = []
    hub.conn.mav.set_send_callback(lambda m: sent.append(m.get_type()))
    link = MavlinkLink(sysid=7, hub=hub, watchdog_s=0.1)
    try:
        peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        peer.bind(("127.0.0.1", 0))
        hub.conn.clients.add(peer.getsockname())  # somebody to send to
        hub.conn.clients_last_alive[peer.getsockname()] = float("inf")
        link._send_setpoint_now(1.0, 0.0, until=time.monotonic() - 1.0)
        assert "SET_POSITION_TARGET_LOCAL_NED" not in sent
        link._send_setpoint_now(1.0, 0.0, until=time.monotonic() + 10.0)
        assert sent.count("SET_POSITION_TARGET_LOCAL_NED") == 1
        peer.close()
    finally:
        link.close()
        hub.close()


@pytest.mark.parametrize("url", ["bogus://x", "udpin:127.0.0.1:port", "/dev/no-such-autopilot"])
def test_an_address_that_cannot_be_opened_is_a_link_error_naming_it(url):
    """A typo'd scheme was a ValueError traceback from inside pymavlink (found by fuzzing the
    agent's command line); a missing device an OSError."""
    from swarm.errors import LinkError

    with pytest.raises(LinkError, match=f"cannot open the autopilot link '?{url}"):
        MavlinkHub(url)
