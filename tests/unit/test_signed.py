"""Signed answers (swarm.mesh.signed): known good, and every way a forged one is refused."""

from __future__ import annotations

import datetime as dt

import pytest
from cryptography import x509

from swarm.errors import MessageError
from swarm.field import pki
from swarm.mesh.signed import Signer, Verifier, agent_of, unchecked_body

KEY = "swarm/sec/time/3"
NONCE = bytes(range(16))


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    d = tmp_path_factory.mktemp("fleet")
    other = tmp_path_factory.mktemp("other")
    pki.init_ca(d)
    pki.init_ca(other, "rogue")
    for name, agent in (("rover2", 2), ("rover3", 3)):
        pki.issue(d, name, agent=agent, signing_key=False)
    pki.issue(d, "operator", signing_key=False)
    pki.issue(other, "rover3", agent=3, signing_key=False)
    return d, other


def _signer(d, name):
    return Signer(d / f"{name}.pem", d / f"{name}.key")


def test_the_certificate_names_the_agent(fleet):
    d, _ = fleet
    cert = x509.load_pem_x509_certificate((d / "rover3.pem").read_bytes())
    assert agent_of(cert) == 3
    assert agent_of(x509.load_pem_x509_certificate((d / "operator.pem").read_bytes())) is None


def test_a_genuine_answer_opens(fleet):
    d, _ = fleet
    sealed = _signer(d, "rover3").seal(KEY, NONCE, b"\x01\x02")
    assert Verifier(d / "ca.pem").open(KEY, NONCE, sealed, agent=3) == b"\x01\x02"
    assert Verifier(d / "ca.pem").open(KEY, NONCE, sealed, agent=None) == b"\x01\x02"
    assert unchecked_body(sealed) == b"\x01\x02"
    assert unchecked_body(b"plain") == b"plain"


@pytest.mark.parametrize("case, match", [
    ("other vehicle", "signed by CN=rover2"),
    ("other CA", "not of the fleet CA"),
    ("altered", "does not match"),
    ("replayed", "does not match"),
    ("other key", "does not match"),
    ("unsigned", "not signed"),
    ("truncated", "truncated"),
    ("expired", "not valid now"),
])
def test_a_forged_answer_is_refused(fleet, case, match):
    d, other = fleet
    v = Verifier(d / "ca.pem")
    good = _signer(d, "rover3").seal(KEY, NONCE, b"\x01\x02")
    payload, key, nonce, now = good, KEY, NONCE, None
    if case == "other vehicle":  # rover2's certificate answering for agent 3
        payload = _signer(d, "rover2").seal(KEY, NONCE, b"forged")
    elif case == "other CA":  # the right name and agent from another CA
        payload = _signer(other, "rover3").seal(KEY, NONCE, b"forged")
    elif case == "altered":
        payload = good[:-1] + b"\xff"
    elif case == "replayed":  # a genuine answer to an earlier query
        nonce = bytes(16)
    elif case == "other key":  # a genuine answer on another key
        key = "swarm/sec/preflight/3"
    elif case == "unsigned":
        payload = b"\x00" * 8
    elif case == "truncated":
        payload = good[:40]
    elif case == "expired":
        now = dt.datetime.now(dt.UTC) + dt.timedelta(days=pki.CERT_VALID_DAYS + 1)
    with pytest.raises(MessageError, match=match):
        v.open(key, nonce, payload, agent=3, now=now)
