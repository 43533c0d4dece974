"""Mutual TLS and the access-control list of the mesh, as Zenoh config fragments.

Every peer carries the ACL (Zenoh enforces it on the node that holds it, on its own links;
zenoh#2137). Subjects are certificate common names, which mutual TLS authenticates. Ingress:
vehicle V may put only its own state, telemetry, command acks and liveliness keys, and may
serve and answer only its own clock and preflight queryables (``time/V``, ``preflight/V``); every
fleet member may ask them; only the operator may put commands; everyone may subscribe to the
swarm's keys. Egress is open (the receiving peer decides). Without the per-vehicle queryable
rule, rover2's certificate answered rover1's clock query for agent 3 with a clock 10 s ahead,
and the answer was taken (issue 13).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from swarm.mesh import keys


def tls(ca: Path | str, cert: Path | str, key: Path | str) -> dict[str, Any]:
    """transport/link/tls with mTLS: the same certificate on the listen and the connect side,
    and the listener's certificate checked against the address connected to (its SANs carry
    the vehicle's address: a fleet certificate cannot stand in for another vehicle's
    listener)."""
    return {"transport": {"link": {"tls": {
        "root_ca_certificate": str(ca),
        "listen_certificate": str(cert), "listen_private_key": str(key),
        "connect_certificate": str(cert), "connect_private_key": str(key),
        "enable_mtls": True, "verify_name_on_connect": True}}}}


def acl(name: str, vehicles: dict[str, int], operator: str = "operator",
        target: str = "target") -> dict[str, Any]:
    """access_control for swarm ``name``; vehicles maps certificate name -> agent number."""
    rules: list[dict[str, Any]] = [
        {"id": "egress", "permission": "allow", "flows": ["egress"],
         "messages": ["put", "delete", "declare_subscriber", "liveliness_token",
                      "declare_liveliness_subscriber", "liveliness_query", "query", "reply",
                      "declare_queryable"],
         "key_exprs": [keys.everything(name)]},
        {"id": "subscribe", "permission": "allow", "flows": ["ingress"],
         "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
         "key_exprs": [keys.everything(name)]},
        {"id": "ask", "permission": "allow", "flows": ["ingress"], "messages": ["query"],
         "key_exprs": [keys.time(name, "**"), keys.preflight(name, "**")]},
        {"id": "commands", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
         "key_exprs": [keys.command(name, "**")]},
        {"id": "target-obs", "permission": "allow", "flows": ["ingress"],
         "messages": ["put", "liveliness_token"],
         "key_exprs": [keys.target_obs(name), keys.alive(name, "target")]},
    ]
    subjects: list[dict[str, Any]] = [
        {"id": "fleet", "cert_common_names": sorted([*vehicles, operator, target])},
        {"id": "operator", "cert_common_names": [operator]},
        {"id": "target", "cert_common_names": [target]},
    ]
    policies: list[dict[str, Any]] = [
        {"rules": ["egress", "subscribe", "ask"], "subjects": ["fleet"]},
        {"rules": ["commands"], "subjects": ["operator"]},
        {"rules": ["target-obs"], "subjects": ["target"]},
    ]
    for cn, i in sorted(vehicles.items()):
        rid = f"own-{cn}"
        rules.append({"id": rid, "permission": "allow", "flows": ["ingress"],
                      "messages": ["put", "liveliness_token"],
                      "key_exprs": [keys.state(name, i), keys.telemetry(name, i),
                                    keys.ack(name, i), keys.alive(name, i)]})
        serve = f"serve-{cn}"
        rules.append({"id": serve, "permission": "allow", "flows": ["ingress"],
                      "messages": ["declare_queryable", "reply"],
                      "key_exprs": [keys.time(name, i), keys.preflight(name, i)]})
        subjects.append({"id": f"vehicle-{cn}", "cert_common_names": [cn]})
        policies.append({"rules": [rid, serve], "subjects": [f"vehicle-{cn}"]})
    return {"access_control": {"enabled": True, "default_permission": "deny", "rules": rules,
                               "subjects": subjects, "policies": policies}}
