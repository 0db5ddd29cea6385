"""Geodesy: WGS-84 latitude/longitude <-> local east/north metres.

The mission area is small (a lake, a few km at most), so Oboat works in a
local tangent plane (ENU) around a fixed origin. The conversion is the exact
geodetic -> ECEF -> ENU rotation on the WGS-84 ellipsoid (altitude 0), and its
inverse uses Bowring's iteration, which converges to machine precision in a
few steps. No approximation depends on the area's size.

Pure numpy; shared by the simulator, the planner, the pilot and the habitat
model.
"""

from __future__ import annotations

import numpy as np

#: WGS-84 semi-major axis, metres.
A_M = 6378137.0
#: WGS-84 flattening.
F = 1.0 / 298.257223563
E2 = F * (2.0 - F)
B_M = A_M * (1.0 - F)
EP2 = (A_M**2 - B_M**2) / B_M**2


def _geodetic_to_ecef(lat_rad, lon_rad, alt_m=0.0):
    sin_lat = np.sin(lat_rad)
    n = A_M / np.sqrt(1.0 - E2 * sin_lat**2)
    x = (n + alt_m) * np.cos(lat_rad) * np.cos(lon_rad)
    y = (n + alt_m) * np.cos(lat_rad) * np.sin(lon_rad)
    z = (n * (1.0 - E2) + alt_m) * sin_lat
    return x, y, z


class LocalFrame:
    """A local east/north frame (metres) tangent to WGS-84 at an origin.

    Parameters
    ----------
    lat0_deg, lon0_deg : float
        Origin of the frame, degrees.
    """

    def __init__(self, lat0_deg: float, lon0_deg: float):
        if not (-90.0 < lat0_deg < 90.0) or not (-180.0 <= lon0_deg <= 180.0):
            raise ValueError(f"origin out of range: lat {lat0_deg}, lon {lon0_deg}")
        self.lat0_deg = float(lat0_deg)
        self.lon0_deg = float(lon0_deg)
        lat0 = np.radians(lat0_deg)
        lon0 = np.radians(lon0_deg)
        self._origin = np.array(_geodetic_to_ecef(lat0, lon0))
        sl, cl = np.sin(lat0), np.cos(lat0)
        so, co = np.sin(lon0), np.cos(lon0)
        # Rows: east, north, up unit vectors in ECEF.
        self._rot = np.array(
            [[-so, co, 0.0], [-sl * co, -sl * so, cl], [cl * co, cl * so, sl]]
        )

    def to_local(self, lat_deg, lon_deg):
        """Convert latitude/longitude (degrees) to east/north (metres).

        Accepts scalars or arrays; returns ``(east_m, north_m)`` of the same
        shape.
        """
        lat = np.radians(np.asarray(lat_deg, dtype=float))
        lon = np.radians(np.asarray(lon_deg, dtype=float))
        x, y, z = _geodetic_to_ecef(lat, lon)
        d = np.stack([x - self._origin[0], y - self._origin[1], z - self._origin[2]])
        enu = np.tensordot(self._rot, d, axes=1)
        return enu[0], enu[1]

    def to_geodetic(self, east_m, north_m):
        """Convert east/north (metres, on the ellipsoid surface) to lat/lon (degrees).

        The point is taken on the ellipsoid below the tangent-plane point,
        which inverts :meth:`to_local` exactly for points at altitude 0.
        """
        e = np.asarray(east_m, dtype=float)
        n = np.asarray(north_m, dtype=float)
        # Iterate: guess the up component so that the ECEF point lies on the
        # ellipsoid (altitude 0); converges in a few rounds at lake scale.
        u = -(e**2 + n**2) / (2.0 * A_M)
        for _ in range(4):
            enu = np.stack([e, n, u])
            x, y, z = np.tensordot(self._rot.T, enu, axes=1) + self._origin.reshape(
                (3,) + (1,) * e.ndim
            )
            lat, lon, alt = _ecef_to_geodetic(x, y, z)
            u = u - alt
        return np.degrees(lat), np.degrees(lon)


def _ecef_to_geodetic(x, y, z):
    """ECEF -> geodetic (radians, metres) by Bowring's method with two refinements."""
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    theta = np.arctan2(z * A_M, p * B_M)
    lat = np.arctan2(z + EP2 * B_M * np.sin(theta) ** 3, p - E2 * A_M * np.cos(theta) ** 3)
    for _ in range(2):
        n = A_M / np.sqrt(1.0 - E2 * np.sin(lat) ** 2)
        alt = p / np.cos(lat) - n
        lat = np.arctan2(z, p * (1.0 - E2 * n / (n + alt)))
    n = A_M / np.sqrt(1.0 - E2 * np.sin(lat) ** 2)
    alt = p / np.cos(lat) - n
    return lat, lon, alt
