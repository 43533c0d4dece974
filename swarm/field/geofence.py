"""The scenario's geofence on an autopilot: installed as its backstop, and compared for preflight.

``install`` uploads the inclusion polygon with the mission protocol (MISSION_TYPE_FENCE) and sets
what makes the autopilot enforce it: ArduPilot FENCE_ENABLE = 1 with the polygon bit in
FENCE_TYPE (and the ceiling: FENCE_ALT_MAX, the max-altitude bit, copters); PX4 enforces an
uploaded polygon by itself while GF_ACTION is an action, and takes the ceiling as
GF_MAX_VER_DIST. The breach action itself (GF_ACTION, FENCE_ACTION) stays the operator's choice;
preflight refuses one that only warns. The agent's own fence hold acts first (docs/onboard.md):
the autopilot's action is what happens when the agent cannot.
"""

from __future__ import annotations

from swarm.config import Scenario
from swarm.errors import LinkError
from swarm.vehicle import fence_items

ARDUPILOT_POLYGON_BIT, ARDUPILOT_ALT_MAX_BIT = 4, 1
# breach actions that move the vehicle to safety (not 0 none / report only, not 1 PX4 warning)
PX4_ACTING = (2, 3, 4, 5)


def install(link, sc: Scenario) -> list[str]:
    """Put the scenario's fence on the vehicle; returns what was done (for the log). Raises
    LinkError when the vehicle refuses or the read-back differs."""
    f = sc.fence
    if not f.present:
        return []
    done = []
    link.upload_fence(list(f.polygon_deg))
    back = link.download_fence()
    if not fence_items.same_polygon(back, f.polygon_deg):
        raise LinkError(f"fence read back differs: {len(back)} vertices, sent "
                        f"{len(f.polygon_deg)}")
    done.append(f"fence of {len(back)} vertices uploaded and read back")
    fl = link.flavour
    ceiling = f.max_altitude_m if fl.is_copter and f.max_altitude_m > 0 else 0.0
    if fl.name == "ardupilot":
        kinds = int(link.read_params(["FENCE_TYPE"]).get("FENCE_TYPE", 0))
        want = kinds | ARDUPILOT_POLYGON_BIT | (ARDUPILOT_ALT_MAX_BIT if ceiling else 0)
        if want != kinds:
            link.set_param("FENCE_TYPE", float(want))
        if ceiling:
            link.set_param("FENCE_ALT_MAX", ceiling)
        link.set_param("FENCE_ENABLE", 1.0)
        done.append(f"FENCE_ENABLE 1, FENCE_TYPE {want}"
                    + (f", FENCE_ALT_MAX {ceiling:g}" if ceiling else ""))
    elif ceiling:
        link.set_param("GF_MAX_VER_DIST", ceiling)
        done.append(f"GF_MAX_VER_DIST {ceiling:g}")
    return done


def preflight_rows(link, sc: Scenario) -> list[tuple[str, str, str, bool]]:
    """(check, value, expected, ok) rows: the fence on the vehicle equals the scenario's, and
    the autopilot enforces it with an action."""
    f = sc.fence
    if not f.present:
        return [("geofence", "none configured", "a [fence] in the scenario (optional)", True)]
    rows = []
    try:
        back = link.download_fence()
        same = fence_items.same_polygon(back, f.polygon_deg)
        rows.append(("geofence on the vehicle", f"{len(back)} vertices" +
                     ("" if same else " (differs)"),
                     f"the scenario's {len(f.polygon_deg)} vertices", same))
    except (LinkError, ValueError) as exc:
        rows.append(("geofence on the vehicle", f"not readable: {exc}", "read back", False))
    fl = link.flavour
    if fl.is_copter and f.max_altitude_m > 0:
        # a return climbs to its altitude first: above the ceiling it would breach the fence
        name, scale = ("RTL_RETURN_ALT", 1.0) if fl.name == "px4" else ("RTL_ALT", 0.01)
        ret = link.read_params([name]).get(name)
        alt = None if ret is None else ret * scale
        rows.append((f"param {name}", "missing" if alt is None else f"{alt:g} m",
                     f"below the fence ceiling {f.max_altitude_m:g} m",
                     alt is not None and alt < f.max_altitude_m))
    if fl.name == "ardupilot":
        p = link.read_params(["FENCE_ENABLE", "FENCE_TYPE", "FENCE_ACTION"])
        en, kinds, act = (int(p.get(k, -1)) for k in ("FENCE_ENABLE", "FENCE_TYPE",
                                                       "FENCE_ACTION"))
        rows.append(("param FENCE_ENABLE", str(en), "1", en == 1))
        rows.append(("param FENCE_TYPE", str(kinds), "polygon bit (4) set",
                     kinds >= 0 and bool(kinds & ARDUPILOT_POLYGON_BIT)))
        rows.append(("param FENCE_ACTION", str(act), "an action (not 0, report only)", act > 0))
    else:
        act = int(link.read_params(["GF_ACTION"]).get("GF_ACTION", -1))
        rows.append(("param GF_ACTION", str(act), "2 hold, 3 return, 4 terminate or 5 land",
                     act in PX4_ACTING))
    return rows
