"""Certificate lifetimes, renewal and the preflight's certificate check (files only)."""

from __future__ import annotations

import datetime as dt
import stat

import pytest
from cryptography import x509

from swarm.errors import ConfigError
from swarm.field import fleet, pki
from swarm.field.preflight import certificate_row


def _sans(path):
    cert = x509.load_pem_x509_certificate(path.read_bytes())
    return sorted(str(ip) for ip in cert.extensions.get_extension_for_class(
        x509.SubjectAlternativeName).value.get_values_for_type(x509.IPAddress))


def test_a_vehicle_certificate_lives_a_campaign_and_the_ca_ten_years(tmp_path):
    pki.init_ca(tmp_path)
    p = pki.issue(tmp_path, "rover1", ["10.42.0.11"])
    start, end = pki.validity(p["cert"])
    assert (end - start) == dt.timedelta(days=pki.CERT_VALID_DAYS)
    ca_start, ca_end = pki.validity(tmp_path / pki.CA_CERT)
    assert (ca_end - ca_start).days >= 3650
    with pytest.raises(ConfigError, match="valid for some time"):
        pki.issue(tmp_path, "rover2", valid_days=0)


def test_issuing_again_keeps_the_mavlink_key_unless_asked(tmp_path):
    """The MAVLink key sits in the autopilot: a second render must not change it."""
    pki.init_ca(tmp_path)
    first = pki.issue(tmp_path, "rover1")["mavlink_key"].read_bytes()
    assert pki.issue(tmp_path, "rover1")["mavlink_key"].read_bytes() == first
    assert pki.issue(tmp_path, "rover1", new_signing_key=True)["mavlink_key"].read_bytes() \
        != first


def _bundles(tmp_path):
    f = fleet.load_fleet("configs/fleet-local.toml")
    keys = tmp_path / "keys"
    fleet.render(f, tmp_path / "b", keys)
    return f, keys, tmp_path / "b"


def test_renew_replaces_the_certificate_and_tls_key_and_keeps_the_rest(tmp_path):
    f, keys, out = _bundles(tmp_path)
    v = f.vehicles[0]
    b = out / v.id
    cert, key = b / f"{v.id}.pem", b / f"{v.id}.key"
    old_cert, old_key, mav = cert.read_bytes(), key.read_bytes(), (b / "mavlink.key").read_bytes()
    old_end = pki.validity(cert)[1]
    r = pki.renew(keys, b, valid_days=60)
    assert r["name"] == v.id
    assert cert.read_bytes() != old_cert and key.read_bytes() != old_key
    assert (b / "mavlink.key").read_bytes() == mav
    assert _sans(cert) == sorted({"127.0.0.1", v.address})  # the same addresses
    assert pki.validity(cert)[1] > old_end + dt.timedelta(days=29)
    assert stat.S_IMODE(key.stat().st_mode) == 0o600
    r = pki.renew(keys, out / "operator")  # the operator's bundle has no MAVLink key
    assert r["name"] == "operator"


def test_renew_refuses_a_bundle_of_another_ca(tmp_path):
    _, _, out = _bundles(tmp_path)
    other = tmp_path / "other"
    pki.init_ca(other, "rogue")
    with pytest.raises(ConfigError, match="another CA"):
        pki.renew(other, out / "operator")
    with pytest.raises(ConfigError, match="no CA here"):
        pki.renew(tmp_path / "nowhere", out / "operator")
    with pytest.raises(ConfigError, match="not a secured bundle"):
        pki.renew(other, tmp_path)


def test_preflight_says_no_go_for_a_certificate_about_to_expire_or_not_yet_valid(tmp_path):
    pki.init_ca(tmp_path)
    b = tmp_path / "bundle"
    b.mkdir()
    (b / "ca.pem").write_bytes((tmp_path / "ca.pem").read_bytes())

    def put(**kw):
        p = pki.issue(tmp_path, "rover1", signing_key=False, **kw)
        (b / "rover1.pem").write_bytes(p["cert"].read_bytes())

    put()
    row = certificate_row(b)
    assert row.ok and "valid until" in row.value
    put(valid_days=1.0)
    row = certificate_row(b)
    assert not row.ok and "swarm keys renew" in row.value
    put(not_before=dt.datetime.now(dt.UTC) + dt.timedelta(hours=3))
    row = certificate_row(b)
    assert not row.ok and "not valid before" in row.value


def test_a_rendered_vehicle_certificate_names_its_agent_and_renew_keeps_it(tmp_path):
    from swarm.mesh.signed import agent_of

    f, keys, out = _bundles(tmp_path)
    for v in f.vehicles:
        cert = x509.load_pem_x509_certificate((out / v.id / f"{v.id}.pem").read_bytes())
        assert agent_of(cert) == v.agent
    v = f.vehicles[1]
    b = out / v.id
    # a certificate of before (no agent number): renew takes it from the bundle's agent.env
    old = pki.issue(keys, v.id, [v.address], signing_key=False)
    (b / f"{v.id}.pem").write_bytes(old["cert"].read_bytes())
    pki.renew(keys, b)
    assert agent_of(x509.load_pem_x509_certificate((b / f"{v.id}.pem").read_bytes())) == v.agent
    op = x509.load_pem_x509_certificate((out / "operator" / "operator.pem").read_bytes())
    assert agent_of(op) is None


@pytest.mark.parametrize("name", ["", "../x", ".hidden", "a b", "x/y", "-rf", "a" * 64,
                                  "r\u00f6ver"])
def test_a_name_that_cannot_be_a_file_a_certificate_and_a_unit_is_refused(tmp_path, name):
    pki.init_ca(tmp_path)
    with pytest.raises(ConfigError, match="is not a usable identity"):
        pki.issue(tmp_path, name)
    assert pki.check_identity("rover-1_a.b") == "rover-1_a.b"
