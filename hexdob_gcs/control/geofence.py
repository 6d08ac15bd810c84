"""A cylindrical geofence around the take-off point: pure geometry, no I/O.

The fence is a vertical cylinder centred on the take-off point (NED, m): a horizontal
``radius_m`` and a band of heights above the take-off point, ``min_alt_m`` to
``max_alt_m``. Two things are checked every control period:

- **the setpoint**: a setpoint outside the fence (shrunk by ``margin_m``) is moved to the
  nearest point inside (:func:`contain`), so the position loop never pushes outwards.
  Moving outwards (or up) at speed v, the fence is shrunk further by the braking distance
  v²/(2·``brake_m_s2``), so the vehicle stops at the fence instead of coasting through it;
- **the vehicle**: a position outside the fence itself (wind drift, a bad setpoint from
  elsewhere) is a breach (:func:`breach`).

Either one makes the app hold at the contained point and land after ``land_after_s``
(the application's policy; see :mod:`hexdob_gcs.api`). ``min_alt_m`` only applies once
the vehicle has climbed above it (a vehicle on the ground is below any floor), and not
while landing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Vec3 = tuple[float, float, float]
_TOL_M = 1e-6  # a point already moved to the boundary is inside (rounding)


@dataclass(frozen=True)
class Geofence:
    """A cylinder: ``radius_m`` (m) around the centre, heights ``min_alt_m``..``max_alt_m``
    (m above the centre), setpoints kept ``margin_m`` (m) inside, land after ``land_after_s`` (s)."""

    radius_m: float
    max_alt_m: float
    min_alt_m: float = 0.0
    land_after_s: float = 5.0
    margin_m: float = 0.5
    brake_m_s2: float = 1.5

    def __post_init__(self) -> None:
        for name in ("radius_m", "max_alt_m", "min_alt_m", "land_after_s", "margin_m", "brake_m_s2"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f"geofence {name} must be a finite number >= 0, got {v!r}")
        if self.radius_m <= 2.0 * self.margin_m:
            raise ValueError(f"geofence radius_m = {self.radius_m} m must exceed twice margin_m = {self.margin_m} m")
        if self.brake_m_s2 <= 0.0:
            raise ValueError(f"geofence brake_m_s2 must be > 0, got {self.brake_m_s2}")
        if self.max_alt_m <= self.min_alt_m + 2.0 * self.margin_m:
            raise ValueError(f"geofence max_alt_m = {self.max_alt_m} m must exceed min_alt_m = {self.min_alt_m} m "
                             f"by more than twice margin_m = {self.margin_m} m")


def _offsets(center_ned_m: Vec3, point_ned_m: Vec3) -> tuple[float, float, float]:
    """(north, east) offset and height above the centre (m)."""
    return (point_ned_m[0] - center_ned_m[0], point_ned_m[1] - center_ned_m[1],
            center_ned_m[2] - point_ned_m[2])


def _brake_m(speed_out_m_s: float, brake_m_s2: float) -> float:
    return speed_out_m_s * speed_out_m_s / (2.0 * brake_m_s2) if speed_out_m_s > 0.0 else 0.0


def contain(fence: Geofence, center_ned_m: Vec3, point_ned_m: Vec3, *, floor: bool = True,
            position_ned_m: Vec3 | None = None, velocity_ned_m_s: Vec3 | None = None) -> tuple[Vec3, bool]:
    """The nearest point to ``point_ned_m`` inside the fence shrunk by its margin (and, given
    the vehicle's position and velocity, by its braking distance outwards and upwards).

    Returns ``(point, moved)``. ``floor`` applies ``min_alt_m`` (False during take-off and
    landing).
    """
    dn, de, h = _offsets(center_ned_m, point_ned_m)
    brake_r = brake_up = 0.0
    if position_ned_m is not None and velocity_ned_m_s is not None:
        pn, pe, _ = _offsets(center_ned_m, position_ned_m)
        rp = math.hypot(pn, pe)
        v_out = (velocity_ned_m_s[0] * pn + velocity_ned_m_s[1] * pe) / rp if rp > 1e-6 else 0.0
        brake_r = _brake_m(v_out, fence.brake_m_s2)
        brake_up = _brake_m(-velocity_ned_m_s[2], fence.brake_m_s2)
    r_max = max(0.0, fence.radius_m - fence.margin_m - brake_r)
    r = math.hypot(dn, de)
    moved = False
    if r > r_max + _TOL_M:
        dn, de = dn * r_max / r, de * r_max / r
        moved = True
    h_max = max(0.0, fence.max_alt_m - fence.margin_m - brake_up)
    h_min = fence.min_alt_m + fence.margin_m if floor and fence.min_alt_m > 0.0 else -math.inf
    if h > h_max + _TOL_M:
        h, moved = h_max, True
    elif h < h_min - _TOL_M:
        h, moved = h_min, True
    return (center_ned_m[0] + dn, center_ned_m[1] + de, center_ned_m[2] - h), moved


def breach(fence: Geofence, center_ned_m: Vec3, position_ned_m: Vec3, *, floor: bool = True) -> str:
    """Why ``position_ned_m`` is outside the fence ("" when it is inside)."""
    dn, de, h = _offsets(center_ned_m, position_ned_m)
    r = math.hypot(dn, de)
    if r > fence.radius_m:
        return f"{r - fence.radius_m:.2f} m outside the {fence.radius_m:g} m radius"
    if h > fence.max_alt_m:
        return f"{h - fence.max_alt_m:.2f} m above the {fence.max_alt_m:g} m ceiling"
    if floor and fence.min_alt_m > 0.0 and h < fence.min_alt_m:
        return f"{fence.min_alt_m - h:.2f} m below the {fence.min_alt_m:g} m floor"
    return ""
