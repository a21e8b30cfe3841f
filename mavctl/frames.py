"""The one conversion between the paper's frame and MAVLink's.

The paper (eq. 1) works in x north, y west, z up with a forward-left-up body
and ZYX Euler angles.  MAVLink and PX4 use NED and a forward-right-down body.
The two differ by a half turn about x (SPEC.md section 2): y and z change sign;
roll stays, pitch and yaw change sign.  So one involution, `flip`, converts
positions, velocities, accelerations, Euler angles, Euler-angle rates, torques
and disturbances both ways.  Both edges of the link (the client's and the
simulator's) call this module and nothing else does any frame arithmetic.

Quaternions are MAVLink's (w, x, y, z), rotating NED to body FRD.  Body rates
(p, q, r) are FRD; Euler-angle rates are those of the NED ZYX angles.
"""

from __future__ import annotations

import math

import numpy as np

_FLIP = np.array([1.0, -1.0, -1.0])


def flip(v):
    """Paper frame <-> NED/FRD for any 3-vector listed above (its own inverse)."""
    return np.asarray(v, dtype=float) * _FLIP


def euler_to_quat(roll: float, pitch: float, yaw: float) -> tuple:
    """ZYX Euler angles (NED/FRD) -> quaternion (w, x, y, z)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def quat_to_euler(q) -> tuple:
    """Quaternion (w, x, y, z) -> ZYX Euler angles (roll, pitch, yaw), NED/FRD.
    The quaternion need not be normalised; a zero quaternion is refused."""
    w, x, y, z = (float(c) for c in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 1e-9 or not math.isfinite(n):
        raise ValueError(f"not a rotation quaternion: {tuple(q)}")
    w, x, y, z = w / n, x / n, y / n, z / n
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def rotation_zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """The attitude rotation of ZYX Euler angles, body -> world:
    R = Rz(yaw) Ry(pitch) Rx(roll), whose third column is eq. 3's thrust axis.
    The same matrix in the paper's frame and in NED/FRD (an attitude, not a
    frame convention: that is flip)."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    return np.array([[cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
                     [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
                     [-sp, sr * cp, cr * cp]])


def euler_rates_to_body(roll: float, pitch: float, rates) -> np.ndarray:
    """(roll', pitch', yaw') of ZYX angles -> body rates (p, q, r)."""
    dr, dp, dy = (float(v) for v in rates)
    sr, cr = math.sin(roll), math.cos(roll)
    sp, cp = math.sin(pitch), math.cos(pitch)
    return np.array([dr - dy * sp, dp * cr + dy * sr * cp, -dp * sr + dy * cr * cp])


def body_to_euler_rates(roll: float, pitch: float, body) -> np.ndarray:
    """Body rates (p, q, r) -> (roll', pitch', yaw'); singular at pitch = +-90 deg."""
    p, q, r = (float(v) for v in body)
    sr, cr = math.sin(roll), math.cos(roll)
    cp = math.cos(pitch)
    cp = math.copysign(max(abs(cp), 1e-6), cp)
    tp = math.sin(pitch) / cp
    return np.array([p + (q * sr + r * cr) * tp, q * cr - r * sr, (q * sr + r * cr) / cp])


EARTH_RADIUS_M = 6378137.0      # WGS-84 equatorial radius


def geodetic_to_ned(lat_deg: float, lon_deg: float, alt_m: float,
                    ref_lat_deg: float, ref_lon_deg: float, ref_alt_m: float) -> np.ndarray:
    """Latitude, longitude (deg) and altitude (m, AMSL) -> north, east, down
    (m) about a reference point, flat earth (an equirectangular projection
    at the reference latitude: north = R dlat, east = R cos(lat0) dlon,
    down = -(alt - alt0)).  Within a few km of the reference it differs
    from PX4's azimuthal-equidistant map projection by far less than a GPS
    fix's quantisation (1e-7 deg, about 1 cm); sim_bridge.streams projects
    the same way, so its fixes come back exactly."""
    north = math.radians(lat_deg - ref_lat_deg) * EARTH_RADIUS_M
    east = math.radians(lon_deg - ref_lon_deg) * EARTH_RADIUS_M * math.cos(math.radians(ref_lat_deg))
    return np.array([north, east, -(alt_m - ref_alt_m)])
