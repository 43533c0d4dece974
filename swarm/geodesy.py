"""WGS-84 <-> ENU about a site datum (pymap3d): the one implementation, used where latitude and
longitude meet the plane: scenario files and the MAVLink boundary (``swarm.vehicle.frames``).

pymap3d: pure Python (nothing to build on a companion computer), the exact WGS-84 local tangent
plane, the same call in both directions; pyproj would bring PROJ for no gain here.
"""

from __future__ import annotations

import math

Datum = tuple[float, float, float]  # a site's geodetic origin: latitude, longitude (deg), AMSL m


def enu_to_geodetic(x_east_m: float, y_north_m: float, z_up_m: float,
                    datum: Datum) -> tuple[float, float, float]:
    """ENU metres about the datum -> WGS-84 (lat deg, lon deg in [-180, 180), altitude m
    AMSL)."""
    import pymap3d

    lat, lon, alt = pymap3d.enu2geodetic(x_east_m, y_north_m, z_up_m, *datum)
    return float(lat), _wrap_lon(float(lon)), float(alt)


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


class EnuToGeodetic:
    """``enu_to_geodetic`` for a point that moves a little between calls (a simulated vehicle's
    fixes): exact at an anchor, and within ``radius_m`` of it the first-order expansion there
    (its Jacobian from 1 m differences of the exact conversion), re-anchored beyond. Over 10 m
    it stays within 1e-4 m of the exact conversion up to 80 deg of latitude (measured: 1e-5 m
    at the equator, 2e-5 at 66 deg, 5e-5 at 80; test), a hundredth of GLOBAL_POSITION_INT's
    1e-7 deg; pymap3d's ecef2geodetic costs ~0.15 ms warm and ~0.7 ms with the cold caches of
    a loop that sleeps, and a mock vehicle converts 20-50 fixes a second."""

    def __init__(self, datum: Datum, radius_m: float = 10.0) -> None:
        self.datum = datum
        self.radius_m = radius_m
        self._anchor: tuple[float, float, float] | None = None
        self._geo = (0.0, 0.0, 0.0)
        self._jac = ((0.0, 0.0, 0.0),) * 3  # d(lat, lon, alt) / d(east, north, up), per m

    def __call__(self, x_east_m: float, y_north_m: float,
                 z_up_m: float) -> tuple[float, float, float]:
        """ENU metres about the datum -> WGS-84 (lat deg, lon deg, altitude m AMSL)."""
        p = (x_east_m, y_north_m, z_up_m)
        a = self._anchor
        if a is None or not math.dist(a, p) <= self.radius_m:  # NaN: exact (and re-anchored)
            self._anchor_at(p)
            return self._geo
        d = (p[0] - a[0], p[1] - a[1], p[2] - a[2])
        lat, lon, alt = (g + r[0] * d[0] + r[1] * d[1] + r[2] * d[2]
                         for g, r in zip(self._geo, self._jac))
        return lat, _wrap_lon(lon), alt

    def _anchor_at(self, p: tuple[float, float, float]) -> None:
        g = enu_to_geodetic(*p, self.datum)
        steps = [enu_to_geodetic(*(p[i] + (k == i) for i in range(3)), self.datum)
                 for k in range(3)]
        # a step across the antimeridian: the longitude difference taken the short way
        cols = [((s[0] - g[0]), _wrap_lon(s[1] - g[1]), s[2] - g[2])
                for s in steps]
        self._jac = tuple(tuple(c[i] for c in cols) for i in range(3))
        self._anchor, self._geo = p, g


def _wrap_lon(lon_deg: float) -> float:
    """A longitude (deg) into [-180, 180): a float's % rounds a value just below -180 up to
    +180 (-1e-14 % 360 == 360.0), which is taken back once more."""
    w = (lon_deg + 180.0) % 360.0 - 180.0
    return w - 360.0 if w >= 180.0 else w
