"""Every key expression of the mesh, built in one place (docs/mesh.md).

swarm/<name>/agent/<i>/state       AgentState, each agent, at control rate
swarm/<name>/agent/<i>/telemetry   Telemetry, each agent, at a lower rate
swarm/<name>/target/obs            TargetObs, the target tracker
swarm/<name>/cmd/<i>, .../cmd/all  Command, the operator
swarm/<name>/agent/<i>/ack         Ack, agent i's answer to each command
swarm/<name>/alive/<i>             liveliness token of agent i (target: alive/target)
swarm/<name>/time/<i>              queryable: agent i's clock, for offset estimation
swarm/<name>/preflight/<i>         queryable: agent i's own preflight report (JSON)
"""

from __future__ import annotations


def _check(name: str) -> str:
    if not name or any(c in name for c in "/*$#?") or name != name.strip():
        raise ValueError(f"swarm name {name!r} is not a valid key chunk")
    return name


def state(name: str, i: int | str) -> str:
    return f"swarm/{_check(name)}/agent/{i}/state"


def telemetry(name: str, i: int | str) -> str:
    return f"swarm/{_check(name)}/agent/{i}/telemetry"


def ack(name: str, i: int | str) -> str:
    return f"swarm/{_check(name)}/agent/{i}/ack"


def target_obs(name: str) -> str:
    return f"swarm/{_check(name)}/target/obs"


def command(name: str, i: int | str) -> str:
    return f"swarm/{_check(name)}/cmd/{i}"


def alive(name: str, i: int | str) -> str:
    return f"swarm/{_check(name)}/alive/{i}"


def time(name: str, i: int | str) -> str:
    """Queryable answering with the agent's clock (clock-offset estimation)."""
    return f"swarm/{_check(name)}/time/{i}"


def preflight(name: str, i: int | str) -> str:
    """Queryable: agent i's own preflight report (JSON)."""
    return f"swarm/{_check(name)}/preflight/{i}"


def everything(name: str) -> str:
    return f"swarm/{_check(name)}/**"


def alive_source(key: str) -> int | None:
    """The source of a liveliness key: agent number, 0 for the target, None if not one."""
    parts = key.split("/")
    if len(parts) != 4 or parts[0] != "swarm" or parts[2] != "alive":
        return None
    if parts[3] == "target":
        return 0
    return int(parts[3]) if parts[3].isdigit() else None


def agent_of(key: str) -> int | None:
    """Agent number in a state/telemetry/alive key, None otherwise."""
    parts = key.split("/")
    for k, p in enumerate(parts):
        if p in ("agent", "alive") and k + 1 < len(parts) and parts[k + 1].isdigit():
            return int(parts[k + 1])
    return None
