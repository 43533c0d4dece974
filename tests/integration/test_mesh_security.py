"""mTLS and the ACL with real Zenoh sessions on 127.0.0.1."""

from __future__ import annotations

import stat
import threading
import time

import pytest

from swarm.field import pki
from swarm.mesh import keys
from swarm.mesh.security import acl, tls
from swarm.mesh.zenoh_mesh import ZenohMesh, _merge, peer_config
from tests.integration.procs import free_tcp_port

pytestmark = pytest.mark.integration
NAME = "sec"
VEHICLES = {"rover1": 1, "rover2": 2, "rover3": 3}


@pytest.fixture(scope="module")
def pkis(tmp_path_factory):
    fleet = tmp_path_factory.mktemp("fleet")
    other = tmp_path_factory.mktemp("other")
    pki.init_ca(fleet)
    pki.init_ca(other, "rogue fleet")
    for cn in [*VEHICLES, "operator", "rover9"]:  # rover9: issued, then left out of the fleet
        pki.issue(fleet, cn)
    pki.issue(other, "rover2")  # same name, wrong CA
    return fleet, other


def node(ca, cn, listen=None, connect=None, with_acl=True):
    cfg = peer_config([f"tls/127.0.0.1:{listen}"] if listen else [],
                      [f"tls/127.0.0.1:{connect}"] if connect else [])
    _merge(cfg, tls(ca / "ca.pem", ca / f"{cn}.pem", ca / f"{cn}.key"))
    if with_acl:
        _merge(cfg, acl(NAME, VEHICLES))
    cfg["connect"]["timeout_ms"] = 2000
    return cfg


def test_keys_are_owner_only(pkis):
    fleet, _ = pkis
    for f in ["ca.key", "rover1.key", "rover1.mavlink.key"]:
        assert stat.S_IMODE((fleet / f).stat().st_mode) == 0o600
    assert len(pki.read_signing_key(fleet / "rover1.mavlink.key")) == 32


class Inbox:
    def __init__(self, mesh: ZenohMesh) -> None:
        self.mesh = mesh
        self.got: list[str] = []

    def wait_key(self, key: str, timeout_s: float) -> bool:
        ev = threading.Event()
        deadline = timeout_s
        while deadline > 0:
            self.got += [k for k, _ in self.mesh.poll()]
            if key in self.got:
                return True
            ev.wait(0.05)
            deadline -= 0.05
        return False


def _listener(fleet, port):
    m = ZenohMesh(node(fleet, "rover1", listen=port))
    m.__enter__()
    m.subscribe(f"swarm/{NAME}/**", impaired=False)
    return m


def test_peer_without_certificate_cannot_connect(pkis):
    fleet, _ = pkis
    port = free_tcp_port()
    lst = _listener(fleet, port)
    try:
        cfg = peer_config([], [f"tls/127.0.0.1:{port}"])
        _merge(cfg, {"transport": {"link": {"tls": {"root_ca_certificate": str(fleet / "ca.pem"),
                                                    "verify_name_on_connect": False}}}})
        with ZenohMesh(cfg) as bad:
            bad.put(keys.state(NAME, 2), b"x")
            assert not Inbox(lst).wait_key(keys.state(NAME, 2), 1.5)
            assert list(bad.session.info.peers_zid()) == []
    finally:
        lst.close()


def test_peer_with_other_ca_cannot_connect(pkis):
    fleet, other = pkis
    port = free_tcp_port()
    lst = _listener(fleet, port)
    try:
        cfg = node(other, "rover2", connect=port)
        with ZenohMesh(cfg) as bad:
            bad.put(keys.state(NAME, 2), b"x")
            assert not Inbox(lst).wait_key(keys.state(NAME, 2), 1.5)
            assert list(bad.session.info.peers_zid()) == []
    finally:
        lst.close()


def test_vehicle_publishes_only_its_own_state_and_only_operator_commands(pkis):
    fleet, _ = pkis
    port = free_tcp_port()
    lst = _listener(fleet, port)
    inbox = Inbox(lst)
    try:
        with ZenohMesh(node(fleet, "rover2", connect=port)) as v2, \
                ZenohMesh(node(fleet, "operator", connect=port)) as op:
            assert list(v2.session.info.peers_zid())
            for _ in range(5):  # repeated: a first put may race the declarations
                v2.put(keys.state(NAME, 2), b"own")
                v2.put(keys.state(NAME, 3), b"forged")
                v2.put(keys.command(NAME, "all"), b"forged")
                op.put(keys.command(NAME, "all"), b"ok")
                if inbox.wait_key(keys.state(NAME, 2), 0.3) and \
                        inbox.wait_key(keys.command(NAME, "all"), 0.3):
                    break
            assert inbox.wait_key(keys.state(NAME, 2), 2.0)
            assert inbox.wait_key(keys.command(NAME, "all"), 2.0)  # the operator's
            inbox.wait_key("never", 0.5)
            assert keys.state(NAME, 3) not in inbox.got  # rover2 cannot forge rover3's state
    finally:
        lst.close()


def test_a_certificate_left_out_of_the_fleet_is_refused(pkis):
    """The field guide's revocation: a vehicle dropped from the fleet file keeps a certificate
    of the fleet CA, but its name is in no ACL subject: it hears nothing of the swarm, where a
    fleet member with the same kind of certificate hears everything."""
    fleet, _ = pkis
    port = free_tcp_port()
    lst = _listener(fleet, port)
    try:
        with ZenohMesh(node(fleet, "rover9", connect=port)) as v9, \
                ZenohMesh(node(fleet, "rover2", connect=port)) as v2:
            for m in (v9, v2):
                m.subscribe(f"swarm/{NAME}/**", impaired=False)
            member, left_out = Inbox(v2), Inbox(v9)
            for _ in range(8):
                lst.put(keys.state(NAME, 1), b"rover1")
                if member.wait_key(keys.state(NAME, 1), 0.25):
                    break
            assert keys.state(NAME, 1) in member.got
            left_out.wait_key(keys.state(NAME, 1), 0.5)
            assert left_out.got == []
    finally:
        lst.close()


def test_non_operator_command_refused(pkis):
    fleet, _ = pkis
    port = free_tcp_port()
    lst = _listener(fleet, port)
    inbox = Inbox(lst)
    try:
        with ZenohMesh(node(fleet, "rover3", connect=port)) as v3:
            assert list(v3.session.info.peers_zid())
            for _ in range(5):
                v3.put(keys.command(NAME, "all"), b"forged")
                v3.put(keys.state(NAME, 3), b"own")
                inbox.wait_key(keys.state(NAME, 3), 0.3)
            assert keys.state(NAME, 3) in inbox.got  # the link works ...
            assert keys.command(NAME, "all") not in inbox.got  # ... the command does not pass
    finally:
        lst.close()


def _answers(mesh: ZenohMesh, key: str, timeout_s: float = 1.0) -> list[bytes]:
    """Every answer that reaches the asker, not consolidated (Zenoh's default keeps one reply
    per key: either the forged or the real one, which is how the forged clock got in)."""
    import zenoh

    return [r.ok.payload.to_bytes() for r in mesh.session.get(
        key, consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout_s) if r.ok is not None]


def _answers_once_declared(mesh: ZenohMesh, key: str, want: bytes) -> list[bytes]:
    """The answers on key once ``want`` is among them (5 s at most): before a queryable's
    declaration arrives, a get returns at once, with nothing."""
    got: list[bytes] = []
    ev = threading.Event()
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        got = _answers(mesh, key)
        if want in got:
            break
        ev.wait(0.05)
    return got


@pytest.mark.parametrize("which", ["time", "preflight"])
def test_a_vehicle_cannot_answer_for_another(pkis, which):
    """Issue 13's attack: rover2's certificate, in a config without its own ACL, serves agent
    3's clock (or preflight report); rover1 asks and hears only rover3's own answer."""
    fleet, _ = pkis
    key = getattr(keys, which)(NAME, 3)
    port = free_tcp_port()
    asker = ZenohMesh(node(fleet, "rover1", listen=port))
    asker.__enter__()
    try:
        with ZenohMesh(node(fleet, "rover2", connect=port, with_acl=False)) as forger, \
                ZenohMesh(node(fleet, "rover3", connect=port)) as owner:
            forger.session.declare_queryable(key, lambda q: q.reply(q.key_expr, b"forged"))
            forger.session.declare_queryable(getattr(keys, which)(NAME, 2),
                                             lambda q: q.reply(q.key_expr, b"rover2's own"))
            owner.session.declare_queryable(key, lambda q: q.reply(q.key_expr, b"own"))
            got = _answers_once_declared(asker, key, b"own")
            assert b"own" in got and b"forged" not in got, got
            # the forger's certificate still answers for itself: the link works
            own2 = _answers_once_declared(asker, getattr(keys, which)(NAME, 2), b"rover2's own")
            assert own2 == [b"rover2's own"], own2
    finally:
        asker.close()


def test_a_vehicle_cannot_claim_another_vehicles_liveliness(pkis):
    fleet, _ = pkis
    port = free_tcp_port()
    lst = ZenohMesh(node(fleet, "rover1", listen=port))
    lst.__enter__()
    try:
        lst.watch_alive(keys.alive(NAME, "*"))  # as the agents watch: a subscriber
        with ZenohMesh(node(fleet, "rover2", connect=port, with_acl=False)) as forger:
            forger.session.liveliness().declare_token(keys.alive(NAME, 3))
            forger.session.liveliness().declare_token(keys.alive(NAME, 2))
            seen: set[str] = set()
            ev = threading.Event()
            for _ in range(60):  # until rover2's own token arrives (3 s at most)
                seen |= {k for k, up in lst.alive_events() if up}
                if keys.alive(NAME, 2) in seen:
                    break
                ev.wait(0.05)
            ev.wait(0.3)  # a forged token would have come with it
            seen |= {k for k, up in lst.alive_events() if up}
            assert keys.alive(NAME, 2) in seen and keys.alive(NAME, 3) not in seen, seen
    finally:
        lst.close()


def test_a_certificate_cannot_stand_in_for_another_vehicles_address(tmp_path):
    """Item 3 of issue 13: certificates carry their vehicle's address and names are verified on
    connect. rover2's certificate listening on rover3's address (127.0.0.13 here) is refused by
    rover1 dialing rover3; rover3's own certificate there is accepted."""
    pki.init_ca(tmp_path)
    pki.issue(tmp_path, "rover1", ["127.0.0.11"])
    pki.issue(tmp_path, "rover2", ["127.0.0.12"])
    pki.issue(tmp_path, "rover3", ["127.0.0.13"])

    def at(cn, listen=None, connect=None):
        cfg = peer_config([f"tls/127.0.0.13:{listen}"] if listen else [],
                          [f"tls/127.0.0.13:{connect}"] if connect else [])
        _merge(cfg, tls(tmp_path / "ca.pem", tmp_path / f"{cn}.pem", tmp_path / f"{cn}.key"))
        _merge(cfg, acl(NAME, VEHICLES))
        cfg["connect"]["timeout_ms"] = 2000
        return cfg

    for listener, accepted in (("rover2", False), ("rover3", True)):
        port = free_tcp_port()
        lst = ZenohMesh(at(listener, listen=port))
        lst.__enter__()
        lst.subscribe(f"swarm/{NAME}/**", impaired=False)
        try:
            with ZenohMesh(at("rover1", connect=port)) as r1:
                inbox, heard = Inbox(lst), False
                for _ in range(8):  # repeated: a first put may race the declarations
                    r1.put(keys.state(NAME, 1), b"x")
                    if heard := inbox.wait_key(keys.state(NAME, 1), 0.25):
                        break
                linked = bool(list(r1.session.info.peers_zid()))
                assert (heard, linked) == (accepted, accepted), listener
        finally:
            lst.close()


def test_an_expired_certificate_is_refused_at_the_handshake(tmp_path):
    """Certificates live a campaign (``swarm keys renew``): one past its end, of the fleet CA
    and with the fleet's name, gets no link; the same name renewed does."""
    import datetime as dt

    pki.init_ca(tmp_path)
    pki.issue(tmp_path, "rover1")
    port = free_tcp_port()
    lst = _listener(tmp_path, port)
    try:
        pki.issue(tmp_path, "rover2", signing_key=False, valid_days=1.0,
                  not_before=dt.datetime.now(dt.UTC) - dt.timedelta(days=2))
        with ZenohMesh(node(tmp_path, "rover2", connect=port)) as old:
            old.put(keys.state(NAME, 2), b"x")
            assert not Inbox(lst).wait_key(keys.state(NAME, 2), 1.5)
            assert list(old.session.info.peers_zid()) == []
        pki.issue(tmp_path, "rover2", signing_key=False)
        inbox = Inbox(lst)
        with ZenohMesh(node(tmp_path, "rover2", connect=port)) as new:
            for _ in range(8):
                new.put(keys.state(NAME, 2), b"x")
                if inbox.wait_key(keys.state(NAME, 2), 0.25):
                    break
            assert keys.state(NAME, 2) in inbox.got
    finally:
        lst.close()


def test_the_asker_refuses_a_signed_answer_from_another_vehicle(tmp_path):
    """Issue 13, item 1, the asker's own check: with the ACL taken off the asker too (so that
    nothing filters on the way), rover2 serving agent 3's clock 10 s ahead and agent 3's
    preflight, signed with its own certificate, is refused by rover1's check of the signature
    and the agent number in the certificate; rover3's own answers are taken."""
    import json

    pki.init_ca(tmp_path / "ca")
    d = tmp_path / "ca"
    for name, agent in (("rover1", 1), ("rover2", 2), ("rover3", 3)):
        pki.issue(d, name, agent=agent, signing_key=False)
    port = free_tcp_port()
    t_key, p_key = keys.time(NAME, 3), keys.preflight(NAME, 3)
    with ZenohMesh(node(d, "rover1", listen=port, with_acl=False)) as asker, \
            ZenohMesh(node(d, "rover2", connect=port, with_acl=False)) as forger:
        forger.serve_clock(t_key, lambda: time.time() + 10.0)
        forger.session.declare_queryable(p_key, lambda q: forger.reply(q, p_key, b'"forged"'))
        ev = threading.Event()
        for _ in range(60):  # until the forger's queryables are declared at the asker
            if asker.refused_answers:
                break
            asker.clock_offset(t_key, time.time, samples=1, timeout_s=0.2, agent=3)
            ev.wait(0.05)
        assert asker.refused_answers > 0 and "signed by CN=rover2" in asker.last_refusal
        assert asker.clock_offset(t_key, time.time, samples=3, agent=3) is None  # alone: none
        assert asker.ask(p_key, 3, 0.5) is None
        with ZenohMesh(node(d, "rover3", connect=port, with_acl=False)) as owner:
            owner.serve_clock(t_key, time.time)
            owner.session.declare_queryable(p_key, lambda q: owner.reply(q, p_key, b'"own"'))
            got = None
            for _ in range(60):
                got = asker.ask(p_key, 3, 0.5)
                if got is not None:
                    break
                ev.wait(0.05)
            assert got is not None and json.loads(got[0]) == "own"
            off = asker.clock_offset(t_key, time.time, samples=5, agent=3)
            assert off is not None and abs(off[0]) < 0.5, off  # rover3's clock, not +10 s
