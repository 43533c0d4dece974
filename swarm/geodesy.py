"""WGS-84 <-> ENU about a site datum (pymap3d): the one implementation, used where latitude and
longitude meet the plane: scenario files and the MAVLink boundary (``swarm.vehicle.frames``).

pymap3d: pure Python (nothing to build on a companion computer), the exact WGS-84 local tangent
plane, the same call in both directions; pyproj would bring PROJ for no gain here.
"""

from __future__ import annotations

Datum = tuple[float, float, float]  # a site's geodetic origin: latitude, longitude (deg), AMSL m


def enu_to_geodetic(x_east_m: float, y_north_m: float, z_up_m: float,
                    datum: Datum) -> tuple[float, float, float]:
    """ENU metres about the datum -> WGS-84 (lat deg, lon deg, altitude m AMSL)."""
    import pymap3d

    lat, lon, alt = pymap3d.enu2geodetic(x_east_m, y_north_m, z_up_m, *datum)
    return float(lat), float(lon), float(alt)


def geodetic_to_enu(lat_deg: float, lon_deg: float, alt_m: float,
                    datum: Datum) -> tuple[float, float, float]:
    """WGS-84 (lat deg, lon deg, altitude m AMSL) -> ENU metres (east, north, up) about the
    datum."""
    import pymap3d

    e, n, u = pymap3d.geodetic2enu(lat_deg, lon_deg, alt_m, *datum)
    return float(e), float(n), float(u)


def geodetic_to_ned(lat_deg: float, lon_deg: float, alt_m: float,
                    origin: Datum) -> tuple[float, float, float]:
    """WGS-84 -> NED metres about an origin (an autopilot's EKF origin: LOCAL_POSITION_NED)."""
    import pymap3d

    n, e, d = pymap3d.geodetic2ned(lat_deg, lon_deg, alt_m, *origin)
    return float(n), float(e), float(d)
