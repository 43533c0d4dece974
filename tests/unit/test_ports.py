"""``sitl.free_ports``: distinct ports no socket bound to port 0 can be handed meanwhile."""

from __future__ import annotations

import socket

from swarm.field.sitl import PORT_FLOOR, _ephemeral_low, free_ports


def test_free_ports_are_distinct_bindable_and_below_the_kernels_ephemeral_range():
    low = _ephemeral_low()
    for kind in (socket.SOCK_DGRAM, socket.SOCK_STREAM):
        ports = free_ports(kind, 40)
        assert len(set(ports)) == 40
        if low - PORT_FLOOR >= 64 * 40:
            assert all(PORT_FLOOR <= p < low for p in ports)
        socks = [socket.socket(socket.AF_INET, kind) for _ in ports]
        try:
            for s, p in zip(socks, ports):
                s.bind(("127.0.0.1", p))  # free once returned
        finally:
            for s in socks:
                s.close()


def test_a_cold_start_reaches_only_its_vehicles_mock(tmp_path):
    """``--cold-start 2 30``: vehicle 2's mock boots with ``--gnss-ttff 30``, no other."""
    from swarm.config import load_scenario
    from swarm.field.sitl import SitlOptions, _local_specs
    from tests.conftest import ROOT

    cfg = ROOT / "configs" / "paper-field.toml"
    opt = SitlOptions(cfg, 10.0, tmp_path, cold_starts=[(2, 30.0)])
    specs = _local_specs(opt, 5, tmp_path, load_scenario(cfg))
    ttff = [m[m.index("--gnss-ttff") + 1] if "--gnss-ttff" in m else None for m in specs.mock_args]
    assert ttff == [None, "30", None, None, None]
