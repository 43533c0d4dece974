"""Fleet keys: a certificate authority, one certificate per vehicle (and the operator), and one
MAVLink 2 signing key per vehicle (``swarm keys init`` / ``swarm keys issue`` / ``swarm keys
renew``).

The CA lives ten years on the operator's laptop, never on a vehicle; a vehicle's certificate
lives ``CERT_VALID_DAYS`` (a campaign), and ``renew`` replaces a bundle's certificate and TLS key
without touching its MAVLink key (which sits in the autopilot). A vehicle's MAVLink key is made
once and kept by later issues: a new one would have to be provisioned into its autopilot again.
Private keys and signing keys are written owner-only (0600) and never logged or printed.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import re
import secrets
from pathlib import Path
from typing import Any

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from swarm.errors import ConfigError
from swarm.mesh import signed

CA_CERT, CA_KEY = "ca.pem", "ca.key"
VALID_DAYS = 3650  # the CA's
CERT_VALID_DAYS = 30  # a vehicle's, the operator's and the target's
RENEW_WITHIN_DAYS = 2.0  # preflight: a certificate that expires sooner is a no-go
# an identity is a file name, a certificate's DNS name and a systemd instance
# (swarm-agent@ID.service): a DNS label's letters, digits and hyphens, plus _ and .
IDENTITY = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,62}")


def check_identity(name: str, key: str = "name") -> str:
    """The name, or a ConfigError (under ``key``) when it cannot be an identity."""
    if not isinstance(name, str) or not IDENTITY.fullmatch(name):
        raise ConfigError(key, f"{name!r} is not a usable identity: 1 to 63 letters, digits, "
                               f"'-', '_' or '.', starting with a letter or digit (it names "
                               f"files, the certificate and the systemd unit)")
    return name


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
          signing_key: bool = True, valid_days: float = CERT_VALID_DAYS,
          not_before: dt.datetime | None = None, new_signing_key: bool = False,
          agent: int | None = None) -> dict[str, Path]:
    """Certificate with CN = name (SANs: name, localhost, the given IPs, and for a vehicle
    ``urn:swarm:agent:<agent>``, which signed answers are checked against) valid
    ``valid_days`` from ``not_before`` (default: five minutes ago), a new key, and a 32-byte
    MAVLink signing key (kept if the name already has one, unless ``new_signing_key``);
    returns the paths."""
    check_identity(name)
    try:
        ca_key = serialization.load_pem_private_key((directory / CA_KEY).read_bytes(), None)
        ca_cert = x509.load_pem_x509_certificate((directory / CA_CERT).read_bytes())
    except FileNotFoundError:
        raise ConfigError(str(directory), "no CA here: run `swarm keys init` first") from None
    if not valid_days > 0:
        raise ConfigError("valid_days", f"a certificate must be valid for some time, got "
                                        f"{valid_days} days")
    key = ec.generate_private_key(ec.SECP256R1())
    start = not_before or dt.datetime.now(dt.UTC) - dt.timedelta(minutes=5)
    sans: list[x509.GeneralName] = [x509.DNSName(name), x509.DNSName("localhost")]
    for a in ["127.0.0.1", *(addresses or [])]:
        ip = ipaddress.ip_address(a)
        if x509.IPAddress(ip) not in sans:
            sans.append(x509.IPAddress(ip))
    if agent is not None:
        sans.append(x509.UniformResourceIdentifier(signed.agent_uri(agent)))
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
            .issuer_name(ca_cert.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(start)
            .not_valid_after(start + dt.timedelta(days=valid_days))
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
        if new_signing_key or not out["mavlink_key"].exists():
            _write_private(out["mavlink_key"], secrets.token_hex(32).encode() + b"\n")
    return out


def bundle_certificate(bundle: Path) -> Path:
    """The one identity certificate in a bundle folder (not ca.pem)."""
    found = sorted(p for p in Path(bundle).glob("*.pem") if p.name != CA_CERT)
    if len(found) != 1:
        raise ConfigError(str(bundle), f"expected one certificate besides {CA_CERT}, found "
                                       f"{[p.name for p in found] or 'none'}: not a secured "
                                       f"bundle")
    return found[0]


def validity(cert_path: Path) -> tuple[dt.datetime, dt.datetime]:
    """(not valid before, not valid after) of a PEM certificate, UTC."""
    cert = x509.load_pem_x509_certificate(Path(cert_path).read_bytes())
    return cert.not_valid_before_utc, cert.not_valid_after_utc


def renew(directory: Path, bundle: Path, valid_days: float = CERT_VALID_DAYS) -> dict[str, Any]:
    """A new certificate and TLS key for a bundle's identity (same name, same addresses, the
    agent number of its agent.env), from the fleet CA in ``directory``, written into the
    bundle; its MAVLink key is not touched. Refuses a bundle of another CA. Returns the name,
    the new expiry and the written paths."""
    bundle = Path(bundle)
    old_path = bundle_certificate(bundle)
    old = x509.load_pem_x509_certificate(old_path.read_bytes())
    try:
        ca = x509.load_pem_x509_certificate((directory / CA_CERT).read_bytes())
    except FileNotFoundError:
        raise ConfigError(str(directory), "no CA here: the fleet key folder is the one "
                                          "`swarm deploy render --keys` used") from None
    if (bundle / CA_CERT).read_bytes() != (directory / CA_CERT).read_bytes() \
            or old.issuer != ca.subject:
        raise ConfigError(str(bundle), f"this bundle's certificate is of another CA "
                                       f"({old.issuer.rfc4514_string()}), not of {directory}")
    cn = old.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value
    try:
        ips = [str(ip) for ip in old.extensions.get_extension_for_class(
            x509.SubjectAlternativeName).value.get_values_for_type(x509.IPAddress)]
    except x509.ExtensionNotFound:
        ips = []
    agent = signed.agent_of(old)
    env = bundle / "agent.env"
    if env.exists():  # a vehicle's bundle: its agent number (certificates of before had none)
        for line in env.read_text(encoding="utf-8").splitlines():
            if line.startswith("SWARM_AGENT=") and line[12:].strip().isdigit():
                agent = int(line[12:].strip())
    issued = issue(directory, str(cn), ips, signing_key=False, valid_days=valid_days,
                   agent=agent)
    (bundle / f"{cn}.pem").write_bytes(issued["cert"].read_bytes())
    _write_private(bundle / f"{cn}.key", issued["key"].read_bytes())
    return {"name": str(cn), "not_after": validity(issued["cert"])[1],
            "cert": bundle / f"{cn}.pem", "key": bundle / f"{cn}.key"}


def read_signing_key(path: str | Path) -> bytes:
    """A MAVLink signing key file: 64 hex digits (as issued) or 32 raw bytes."""
    raw = Path(path).read_bytes().strip()
    key = bytes.fromhex(raw.decode()) if len(raw) == 64 else raw
    if len(key) != 32:
        raise ConfigError(str(path), "a MAVLink signing key must be 32 bytes (64 hex digits)")
    return key
