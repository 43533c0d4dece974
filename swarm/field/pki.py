"""Fleet keys: a certificate authority, one certificate per vehicle (and the operator), and one
MAVLink 2 signing key per vehicle (``swarm keys init`` / ``swarm keys issue``).

Private keys and signing keys are written owner-only (0600) and never logged or printed.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import secrets
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from swarm.errors import ConfigError

CA_CERT, CA_KEY = "ca.pem", "ca.key"
VALID_DAYS = 3650


def _write_private(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.chmod(path, 0o600)  # also when the file existed with looser permissions


def _key_pem(key) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def init_ca(directory: Path, fleet: str = "swarm fleet") -> Path:
    """Create the fleet CA in directory (refuses to overwrite an existing one)."""
    directory.mkdir(parents=True, exist_ok=True)
    if (directory / CA_KEY).exists():
        raise ConfigError(str(directory / CA_KEY), "a CA already exists here; not overwriting")
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"{fleet} CA")])
    now = dt.datetime.now(dt.UTC)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=VALID_DAYS))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(False, False, False, False, False, True, True, False,
                                         False), critical=True)
            .sign(key, hashes.SHA256()))
    _write_private(directory / CA_KEY, _key_pem(key))
    (directory / CA_CERT).write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return directory / CA_CERT


def issue(directory: Path, name: str, addresses: list[str] | None = None,
          signing_key: bool = True) -> dict[str, Path]:
    """Certificate with CN = name (SANs: name, localhost, the given IPs), its key, and a 32-byte
    MAVLink signing key; returns the written paths."""
    if not name or "/" in name or name.startswith("."):
        raise ConfigError("name", f"{name!r} is not a usable identity")
    try:
        ca_key = serialization.load_pem_private_key((directory / CA_KEY).read_bytes(), None)
        ca_cert = x509.load_pem_x509_certificate((directory / CA_CERT).read_bytes())
    except FileNotFoundError:
        raise ConfigError(str(directory), "no CA here: run `swarm keys init` first") from None
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.UTC)
    sans: list[x509.GeneralName] = [x509.DNSName(name), x509.DNSName("localhost")]
    for a in ["127.0.0.1", *(addresses or [])]:
        ip = ipaddress.ip_address(a)
        if x509.IPAddress(ip) not in sans:
            sans.append(x509.IPAddress(ip))
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
            .issuer_name(ca_cert.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=VALID_DAYS))
            .add_extension(x509.SubjectAlternativeName(sans), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([x509.oid.ExtendedKeyUsageOID.SERVER_AUTH,
                                                  x509.oid.ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .sign(ca_key, hashes.SHA256()))
    out = {"cert": directory / f"{name}.pem", "key": directory / f"{name}.key"}
    out["cert"].write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    _write_private(out["key"], _key_pem(key))
    if signing_key:
        out["mavlink_key"] = directory / f"{name}.mavlink.key"
        _write_private(out["mavlink_key"], secrets.token_hex(32).encode() + b"\n")
    return out


def read_signing_key(path: str | Path) -> bytes:
    """A MAVLink signing key file: 64 hex digits (as issued) or 32 raw bytes."""
    raw = Path(path).read_bytes().strip()
    key = bytes.fromhex(raw.decode()) if len(raw) == 64 else raw
    if len(key) != 32:
        raise ConfigError(str(path), "a MAVLink signing key must be 32 bytes (64 hex digits)")
    return key
