"""Fleet file (TOML) -> validated fleet, and ``swarm deploy render`` of per-vehicle bundles.

A bundle is everything one companion computer needs: the scenario, its Zenoh JSON5 config (its
own listen endpoint, its peers, mTLS and the ACL unless ``secure = false``), its certificate and
key, its MAVLink signing key, and a systemd environment file for ``swarm-agent@.service``.
"""

from __future__ import annotations

import ipaddress
import json
import shutil
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from swarm.config import Scenario, Table, load_scenario
from swarm.errors import ConfigError
from swarm.field import pki
from swarm.mesh.security import acl, tls
from swarm.mesh.zenoh_mesh import _merge, peer_config
from swarm.scenario import build
from swarm.vehicle import param_file
from swarm.vehicle.flavours import FLAVOURS


@dataclass(frozen=True)
class Vehicle:
    id: str
    agent: int
    sysid: int
    connection: str  # pymavlink URL or serial device
    baud: int
    flavour: str
    backend: str
    address: str
    port: int
    peers: tuple[str, ...]


@dataclass(frozen=True)
class Fleet:
    path: Path
    scenario_path: Path
    scenario: Scenario
    secure: bool
    listen_all: bool
    operator_address: str
    operator_port: int
    vehicles: tuple[Vehicle, ...]
    # the target source (swarm target --source ...): script, mavlink:URL or nmea:SOURCE
    target_source: str = "script"
    target_sysid: int | None = None
    target_baud: int = 57600


def load_fleet(path: str | Path) -> Fleet:
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError("", f"cannot read {p}: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("", f"{p}: not valid TOML: {exc}") from None
    top = Table(data, "")
    sc_path = (p.parent / top.string("scenario")).resolve()
    sc = load_scenario(sc_path)
    mesh = top.table("mesh", required=False)
    secure = mesh.boolean("secure", True)
    listen_all = mesh.boolean("listen_on_all_interfaces", False)
    mesh.done()
    op = top.table("operator", required=False)
    op_addr = op.string("address", "127.0.0.1")
    op_port = op.integer("port", 7447, minimum=1)
    op.done()
    tg = top.table("target", required=False)
    t_source = tg.string("source", "script")
    if not (t_source == "script" or t_source.startswith(("mavlink:", "nmea:"))):
        raise ConfigError(tg.key("source"), f"expected script, mavlink:URL or nmea:SOURCE, got "
                                            f"{t_source!r}")
    t_sysid = tg.integer("sysid", 0, minimum=0) or None
    if t_source.startswith("mavlink:") and t_sysid is None:
        raise ConfigError(tg.key("sysid"), "a mavlink target source needs the tracker's sysid")
    t_baud = tg.integer("baud", 57600, minimum=1)
    tg.done()
    raw = top.raw("vehicles")
    if not isinstance(raw, list) or not raw:
        raise ConfigError("vehicles", "expected one or more [[vehicles]] tables")
    vehicles = []
    for k, v_raw in enumerate(raw):
        t = Table(v_raw, f"vehicles[{k}]")
        conn = t.string("autopilot")
        flavour = t.string("flavour", "px4")
        if flavour not in FLAVOURS:
            raise ConfigError(t.key("flavour"), f"{flavour!r} is not one of {sorted(FLAVOURS)}")
        backend = t.string("backend", "pymavlink")
        if backend not in ("pymavlink", "mavsdk"):
            raise ConfigError(t.key("backend"), f"{backend!r} is not pymavlink or mavsdk")
        addr = t.string("address")
        try:
            ipaddress.ip_address(addr)
        except ValueError:
            raise ConfigError(t.key("address"), f"{addr!r} is not an IP address") from None
        peers = t.raw("peers", [])
        if not isinstance(peers, list) or not all(isinstance(x, str) for x in peers):
            raise ConfigError(t.key("peers"), "expected a list of vehicle ids")
        vehicles.append(Vehicle(pki.check_identity(t.string("id"), t.key("id")),
                                t.integer("agent", minimum=1),
                                t.integer("sysid", minimum=1), conn, t.integer("baud", 57600),
                                flavour, backend, addr, t.integer("port", 7447, minimum=1),
                                tuple(peers)))
        t.done()
    top.done()
    fleet = Fleet(p, sc_path, sc, secure, listen_all, op_addr, op_port, tuple(vehicles),
                  t_source, t_sysid, t_baud)
    validate(fleet)
    return fleet


def validate(f: Fleet) -> None:
    """Reject inconsistent fleets, naming the reason."""
    seen: dict[str, dict[Any, str]] = {"id": {}, "agent": {}, "sysid": {}, "endpoint": {}}
    for v in f.vehicles:
        for what, val in (("id", v.id), ("agent", v.agent), ("sysid", v.sysid),
                          ("endpoint", (v.address, v.port))):
            if val in seen[what]:
                raise ConfigError("vehicles", f"duplicate {what} {val!r}: vehicles "
                                              f"{seen[what][val]!r} and {v.id!r}")
            seen[what][val] = v.id
    n = f.scenario.n_agents
    by_agent = {v.agent: v for v in f.vehicles}
    for v in f.vehicles:
        if v.agent > n:
            raise ConfigError("vehicles", f"vehicle {v.id!r}: agent {v.agent} but the scenario "
                                          f"has {n} agents")
        for p in v.peers:
            if p not in seen["id"]:
                raise ConfigError("vehicles", f"vehicle {v.id!r}: peer {p!r} does not exist")
    missing = sorted(set(range(1, n + 1)) - set(by_agent))
    if missing:
        raise ConfigError("vehicles", f"no vehicle for agent(s) {missing}")
    links = {frozenset((v.id, p)) for v in f.vehicles for p in v.peers}
    model = build(f.scenario)
    for v in f.vehicles:
        for j in model.local_view(v.agent - 1).neighbours:
            other = by_agent[j + 1]
            # Zenoh peers do not relay for others: graph neighbours must be linked directly
            if frozenset((v.id, other.id)) not in links:
                raise ConfigError("vehicles", f"vehicle {v.id!r} (agent {v.agent}) and its graph "
                                              f"neighbour {other.id!r} (agent {j + 1}) are not "
                                              f"peers: list one in the other's peers")
    for k, v in enumerate(f.vehicles):
        for other in f.vehicles[k + 1:]:
            # every vehicle avoids every other (controller rule 10), and with gossip scouting off
            # (swarm.mesh.zenoh_mesh.peer_config) an unlisted pair never hears each other
            if frozenset((v.id, other.id)) not in links:
                raise ConfigError("vehicles", f"vehicles {v.id!r} (agent {v.agent}) and "
                                              f"{other.id!r} (agent {other.agent}) are not peers: "
                                              f"every pair must be (each vehicle avoids every "
                                              f"other, and the mesh has no gossip to find them); "
                                              f"list one in the other's peers")


def zenoh_config(f: Fleet, v: Vehicle, keydir: str) -> dict[str, Any]:
    host = "0.0.0.0" if f.listen_all else v.address
    proto = "tls" if f.secure else "tcp"
    by_id = {x.id: x for x in f.vehicles}
    order = {x.id: k for k, x in enumerate(f.vehicles)}
    peer_ids = set(v.peers) | {x.id for x in f.vehicles if v.id in x.peers}
    # one dialer per pair, the vehicle earlier in the file: with both sides dialing, a lease
    # that expires on one side only can leave a transport that carries data one way for good
    # (eclipse-zenoh/zenoh#2806; what a chaos run looked like: agent 5 heard no target
    # observation for the last 30 s after the target source was frozen for 3 s)
    dial = sorted(p for p in peer_ids if order[p] > order[v.id])
    connect = [f"{proto}/{by_id[p].address}:{by_id[p].port}" for p in dial]
    cfg = peer_config([f"{proto}/{host}:{v.port}"], connect)
    if f.secure:
        _merge(cfg, tls(f"{keydir}/ca.pem", f"{keydir}/{v.id}.pem", f"{keydir}/{v.id}.key"))
        _merge(cfg, acl(f.scenario.name, {x.id: x.agent for x in f.vehicles}))
    return cfg


def render(f: Fleet, out: Path, keys_dir: Path | None = None,
           install_prefix: str = "/etc/swarm") -> list[Path]:
    """Write one bundle per vehicle under out/<id>/; returns the bundle folders."""
    out.mkdir(parents=True, exist_ok=True)
    if f.secure:
        keys_dir = keys_dir or out / "fleet-keys"
        if not (keys_dir / pki.CA_KEY).exists():
            pki.init_ca(keys_dir, f.scenario.name)
    bundles = []
    for v in f.vehicles:
        b = out / v.id
        b.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(f.scenario_path, b / "scenario.toml")
        prefix = f"{install_prefix}/{v.id}"
        cfg = zenoh_config(f, v, prefix)
        (b / "zenoh.json5").write_text(json.dumps(cfg, indent=2) + "\n", encoding="utf-8")
        env = {"SWARM_CONFIG": f"{prefix}/scenario.toml", "SWARM_AGENT": str(v.agent),
               "SWARM_SYSID": str(v.sysid), "SWARM_VEHICLE": v.connection,
               "SWARM_BAUD": str(v.baud), "SWARM_BACKEND": v.backend,
               "SWARM_FLAVOUR": v.flavour, "SWARM_ZENOH": f"{prefix}/zenoh.json5"}
        if f.secure:
            issued = pki.issue(keys_dir, v.id, [v.address], agent=v.agent)
            shutil.copyfile(keys_dir / "ca.pem", b / "ca.pem")
            shutil.copyfile(issued["cert"], b / f"{v.id}.pem")
            for src, dst in ((issued["key"], b / f"{v.id}.key"),
                             (issued["mavlink_key"], b / "mavlink.key")):
                pki._write_private(dst, src.read_bytes())
            if v.backend == "pymavlink":
                env["SWARM_SIGNING_KEY"] = f"{prefix}/mavlink.key"
        note = ("# MAVSDK cannot sign MAVLink 2 (MAVSDK#1060): this vehicle's autopilot link is "
                "unsigned; use backend = \"pymavlink\" to sign it.\n"
                if f.secure and v.backend == "mavsdk" else "")
        (b / "agent.env").write_text(note + "".join(f"{k}={val}\n" for k, val in env.items()),
                                     encoding="utf-8")
        kind = param_file.kind_of(v.flavour, f.scenario.vehicle.type)
        (b / param_file.FILE_NAMES[kind.name]).write_text(param_file.render(
            kind, v.sysid, param_file.required_params(kind, f.scenario.vehicle),
            f"{v.id} ({kind.kind}) for scenario {f.scenario.name}"), encoding="utf-8")
        bundles.append(b)
    # the operator's laptop and the target tracker get their own identity and mesh config
    proto = "tls" if f.secure else "tcp"
    target_ep = f"{proto}/{f.operator_address}:{f.operator_port + 1}"
    for who, port in (("operator", f.operator_port), ("target", f.operator_port + 1)):
        b = out / who
        b.mkdir(parents=True, exist_ok=True)
        # both dial every vehicle; the operator's tools dial the target too (no gossip, and
        # peers do not relay: the monitor heard no target observation without it)
        cfg = peer_config([f"{proto}/{f.operator_address}:{port}"],
                          [f"{proto}/{x.address}:{x.port}" for x in f.vehicles]
                          + ([target_ep] if who == "operator" else []))
        if f.secure:
            issued = pki.issue(keys_dir, who, [f.operator_address], signing_key=False)
            shutil.copyfile(keys_dir / "ca.pem", b / "ca.pem")
            shutil.copyfile(issued["cert"], b / f"{who}.pem")
            pki._write_private(b / f"{who}.key", issued["key"].read_bytes())
            # paths relative to the bundle: these run from the operator's checkout
            _merge(cfg, tls(b / "ca.pem", b / f"{who}.pem", b / f"{who}.key"))
            _merge(cfg, acl(f.scenario.name, {x.id: x.agent for x in f.vehicles}))
        (b / "zenoh.json5").write_text(json.dumps(cfg, indent=2) + "\n", encoding="utf-8")
        if who == "target":  # what swarm target runs with (deploy/swarm-target.service)
            shutil.copyfile(f.scenario_path, b / "scenario.toml")
            env = {"SWARM_CONFIG": str(b / "scenario.toml"), "SWARM_ZENOH": str(b / "zenoh.json5"),
                   "SWARM_TARGET_SOURCE": f.target_source,
                   "SWARM_TARGET_SYSID": str(f.target_sysid or 0),
                   "SWARM_TARGET_BAUD": str(f.target_baud)}
            (b / "target.env").write_text("".join(f"{k}={val}\n" for k, val in env.items()),
                                          encoding="utf-8")
        bundles.append(b)
    return bundles
