"""Signed answers to the mesh's queries (clock, preflight): the replier's certificate and an
ECDSA signature over (key, the asker's nonce, body), checked by the asker against the fleet CA
and against the agent number the certificate names.

The ACL already stops a forged answer at the receiving peer (``swarm.mesh.security``); the asker
checks it too, because a Zenoh reply names only the replier's session id, not its certificate:
a peer that runs without the ACL, or anything that relays, cannot slip one in. The nonce (16
random bytes sent with each query) keeps an old, genuine answer from being replayed: a clock
reading replayed later is a forged clock.

Wire format of a sealed answer: ``MAGIC | u16 len(cert DER) | u16 len(sig) | cert | sig | body``.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import struct
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec

from swarm.errors import ConfigError, MessageError

MAGIC = b"SWS1"
AGENT_URN = "urn:swarm:agent:"  # the URI SAN that names a vehicle's agent number
NONCE_BYTES = 16
_HEAD = struct.Struct("<HH")


def agent_uri(agent: int) -> str:
    return f"{AGENT_URN}{int(agent)}"


def agent_of(cert: x509.Certificate) -> int | None:
    """The agent number a certificate names (its ``urn:swarm:agent:N`` URI SAN), or None."""
    try:
        uris = cert.extensions.get_extension_for_class(
            x509.SubjectAlternativeName).value.get_values_for_type(
            x509.UniformResourceIdentifier)
    except x509.ExtensionNotFound:
        return None
    for u in uris:
        if u.startswith(AGENT_URN) and u[len(AGENT_URN):].isdigit():
            return int(u[len(AGENT_URN):])
    return None


def _signed_bytes(key: str, nonce: bytes, body: bytes) -> bytes:
    k = key.encode()
    return struct.pack("<H", len(k)) + k + struct.pack("<H", len(nonce)) + nonce + body


def _split(payload: bytes) -> tuple[bytes, bytes, bytes]:
    """(certificate DER, signature, body) of a sealed answer; MessageError if it is not one."""
    if not payload.startswith(MAGIC) or len(payload) < len(MAGIC) + _HEAD.size:
        raise MessageError("answer is not signed")
    n_cert, n_sig = _HEAD.unpack_from(payload, len(MAGIC))
    a = len(MAGIC) + _HEAD.size
    if len(payload) < a + n_cert + n_sig:
        raise MessageError("signed answer is truncated")
    return payload[a:a + n_cert], payload[a + n_cert:a + n_cert + n_sig], \
        payload[a + n_cert + n_sig:]


def unchecked_body(payload: bytes) -> bytes:
    """What an answer says, without any check: for a mesh with no identities (no mTLS), where
    a sealed answer from a secured replier is taken as its body and a plain one as it is."""
    try:
        return _split(payload)[2]
    except MessageError:
        return payload


class Signer:
    """Seals answers with this node's certificate and private key (PEM files)."""

    def __init__(self, cert_path: str | Path, key_path: str | Path) -> None:
        try:
            cert = x509.load_pem_x509_certificate(Path(cert_path).read_bytes())
            key = serialization.load_pem_private_key(Path(key_path).read_bytes(), None)
        except (OSError, ValueError) as exc:
            raise ConfigError(str(cert_path), f"cannot load the mesh identity: {exc}") from None
        if not isinstance(key, ec.EllipticCurvePrivateKey):
            raise ConfigError(str(key_path), "the mesh key must be an EC key (swarm keys issue)")
        self._cert = cert.public_bytes(serialization.Encoding.DER)
        self._key = key

    def seal(self, key: str, nonce: bytes, body: bytes) -> bytes:
        sig = self._key.sign(_signed_bytes(key, nonce, body), ec.ECDSA(hashes.SHA256()))
        return MAGIC + _HEAD.pack(len(self._cert), len(sig)) + self._cert + sig + body


class Verifier:
    """Opens sealed answers: the certificate issued by the fleet CA and valid now, naming the
    agent that was asked, and the signature over (key, nonce, body) by that certificate's key.
    Certificates already checked are remembered by their hash (each is checked once)."""

    def __init__(self, ca_path: str | Path) -> None:
        try:
            self._ca = x509.load_pem_x509_certificate(Path(ca_path).read_bytes())
        except (OSError, ValueError) as exc:
            raise ConfigError(str(ca_path), f"cannot load the fleet CA: {exc}") from None
        self._known: dict[bytes, x509.Certificate] = {}

    def _certificate(self, der: bytes, now: dt.datetime) -> x509.Certificate:
        h = hashlib.sha256(der).digest()
        cert = self._known.get(h)
        if cert is None:
            try:
                cert = x509.load_der_x509_certificate(der)
                cert.verify_directly_issued_by(self._ca)
            except (ValueError, TypeError, InvalidSignature) as exc:
                raise MessageError(f"answer's certificate is not of the fleet CA: {exc}") \
                    from None
            self._known[h] = cert
        if not cert.not_valid_before_utc <= now <= cert.not_valid_after_utc:
            raise MessageError(f"answer's certificate is not valid now (until "
                               f"{cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC)")
        return cert

    def open(self, key: str, nonce: bytes, payload: bytes, agent: int | None,
             now: dt.datetime | None = None) -> bytes:
        """The body of a sealed answer to our query ``nonce`` on ``key``; ``agent``: the agent
        number its certificate must name (None: any fleet certificate). Raises MessageError."""
        der, sig, body = _split(payload)
        cert = self._certificate(der, now or dt.datetime.now(dt.UTC))
        named = agent_of(cert)
        if agent is not None and named != agent:
            cn = cert.subject.rfc4514_string()
            raise MessageError(f"answer for agent {agent} signed by {cn} (agent {named})")
        pub = cert.public_key()
        if not isinstance(pub, ec.EllipticCurvePublicKey):
            raise MessageError("answer's certificate has no EC key")
        try:
            pub.verify(sig, _signed_bytes(key, nonce, body), ec.ECDSA(hashes.SHA256()))
        except InvalidSignature:
            raise MessageError("answer's signature does not match (altered, or replayed for "
                               "another query)") from None
        return body
