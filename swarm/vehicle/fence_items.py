"""A geofence polygon as MAVLink mission items (MISSION_TYPE_FENCE), both ways (pure).

One inclusion polygon of V vertices is V MISSION_ITEM_INT items, each
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION (5001) with param1 = V, x = latitude degE7,
y = longitude degE7, frame MAV_FRAME_GLOBAL (common.xml; what QGroundControl and MAVSDK's
geofence plugin send, and what PX4's MavlinkMissionManager and ArduPilot's
AC_PolyFence_loader accept).
"""

from __future__ import annotations

from dataclasses import dataclass

from swarm.vehicle import frames

MAV_MISSION_TYPE_FENCE = 1
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION = 5001
MAV_FRAME_GLOBAL = 0
MAV_MISSION_ACCEPTED = 0
MAV_MISSION_ERROR = 1
MAV_MISSION_UNSUPPORTED = 3
MAV_MISSION_INVALID_SEQUENCE = 13
MAX_VERTICES = 70  # ArduPilot's polygon fence storage holds about this many on 4 kB boards


@dataclass(frozen=True)
class FenceItem:
    seq: int
    frame: int
    command: int
    param1: float
    x: int  # degE7
    y: int  # degE7


def to_items(vertices_deg: list[tuple[float, float]] | tuple) -> list[FenceItem]:
    """(lat, lon) vertices (deg) -> the mission items of one inclusion polygon."""
    n = len(vertices_deg)
    return [FenceItem(i, MAV_FRAME_GLOBAL, MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, float(n),
                      frames.deg_to_e7(lat), frames.deg_to_e7(lon))
            for i, (lat, lon) in enumerate(vertices_deg)]


def from_items(items: list[FenceItem]) -> list[tuple[float, float]]:
    """Mission items -> the (lat, lon) vertices of one inclusion polygon; ValueError if they
    are not one whole inclusion polygon."""
    if not items:
        return []
    if any(it.command != MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION for it in items):
        raise ValueError("not an inclusion polygon (other fence items present)")
    if any(int(it.param1) != len(items) for it in items):
        raise ValueError(f"vertex count {items[0].param1:g} does not match {len(items)} items")
    return [(frames.e7_to_deg(it.x), frames.e7_to_deg(it.y))
            for it in sorted(items, key=lambda it: it.seq)]


def same_polygon(a: list[tuple[float, float]], b: list[tuple[float, float]] | tuple,
                 tol_deg: float = 1.5e-7) -> bool:
    """Equal vertex lists to the degE7 quantisation."""
    return len(a) == len(b) and all(abs(x[0] - y[0]) <= tol_deg and abs(x[1] - y[1]) <= tol_deg
                                    for x, y in zip(a, b))
