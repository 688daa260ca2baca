"""GLOBAL_POSITION_INT decoded and validated once, for the live tracks and the replay alike.

Field definitions (MAVLink common.xml, message 33, GLOBAL_POSITION_INT):

* ``time_boot_ms`` uint32 ms: timestamp (time since system boot);
* ``lat``, ``lon`` int32 degE7: latitude, longitude;
* ``alt`` int32 mm: altitude (MSL); ``relative_alt`` int32 mm: altitude above home;
* ``vx``, ``vy``, ``vz`` int16 cm/s: ground speed positive north, east, down;
* ``hdg`` uint16 cdeg: vehicle heading (yaw angle), 0.0..359.99 degrees; "If unknown, set to:
  UINT16_MAX".

A position is refused (with the reason) when it cannot be where an aircraft is: INT32_MAX or
INT32_MIN in lat/lon (the message defines no "unknown" for them; these extremes, outside any
real degE7 coordinate, are the placeholder senders without a fix use), exactly 0/0 (a default,
all-zero location: what a sender with no position yet puts in the message, not an aircraft in
the Gulf of Guinea), latitude or longitude out of range, or any field that is not a finite
number (a message built in Python, not read off the wire). An unknown or out-of-range ``hdg``
is not a reason to refuse the position: the heading is then None.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

INT32_MAX = 2**31 - 1
INT32_MIN = -(2**31)
UINT16_MAX = 2**16 - 1

# below this ground speed (m/s) the velocity's direction is noise, and the reported heading
# (or the caller's fallback) is the better direction of flight
MIN_TRACK_SPEED = 0.5


@dataclass(frozen=True)
class Position:
    time_boot_s: float          # the sender's boot clock, s (time_boot_ms / 1000)
    lat: float                  # deg
    lon: float                  # deg
    alt_amsl: float             # m above mean sea level (alt, mm)
    alt_rel: float              # m above home (relative_alt, mm)
    vn: float                   # m/s north (vx, cm/s)
    ve: float                   # m/s east (vy, cm/s)
    vd: float                   # m/s down (vz, cm/s)
    heading: float | None       # compass deg (hdg, cdeg); None when hdg is UINT16_MAX ("unknown")

    @property
    def ground_speed(self) -> float:
        return math.hypot(self.vn, self.ve)

    def course(self, fallback: float = 0.0) -> float:
        """The direction of flight: the ground track when moving, else the reported heading,
        else ``fallback`` (the caller's last known one)."""
        if self.ground_speed > MIN_TRACK_SPEED:
            return math.degrees(math.atan2(self.ve, self.vn)) % 360.0
        if self.heading is not None:
            return self.heading
        return fallback


@dataclass(frozen=True)
class Invalid:
    reason: str

    def __bool__(self) -> bool:         # ``if not decode(msg)`` reads as "no position"
        return False


def decode_global_position_int(msg) -> Position | Invalid:
    """A GLOBAL_POSITION_INT (any object with its fields) as a Position in SI units, or why not."""
    names = ("time_boot_ms", "lat", "lon", "alt", "relative_alt", "vx", "vy", "vz", "hdg")
    try:
        raw = {k: getattr(msg, k) for k in names}
    except AttributeError as exc:
        return Invalid(f"not a GLOBAL_POSITION_INT: {exc}")
    for k, val in raw.items():
        if not isinstance(val, (int, float)) or not math.isfinite(val):
            return Invalid(f"{k} = {val!r} is not a finite number")
    lat, lon = raw["lat"], raw["lon"]
    if lat in (INT32_MAX, INT32_MIN) or lon in (INT32_MAX, INT32_MIN):
        return Invalid("lat/lon is the INT32 'unknown' placeholder")
    if lat == 0 and lon == 0:
        return Invalid("lat/lon 0/0: no position yet")
    lat_deg, lon_deg = lat * 1e-7, lon * 1e-7
    if not (-90.0 <= lat_deg <= 90.0):
        return Invalid(f"latitude {lat_deg:.7f} out of range")
    if not (-180.0 <= lon_deg <= 180.0):
        return Invalid(f"longitude {lon_deg:.7f} out of range")
    hdg = raw["hdg"]
    # 0..35999 cdeg per the definition; 36000 is 360.0 = north, sent by some encoders
    heading = (hdg / 100.0) % 360.0 if 0 <= hdg <= 36000 else None
    return Position(time_boot_s=raw["time_boot_ms"] / 1000.0, lat=lat_deg, lon=lon_deg,
                    alt_amsl=raw["alt"] / 1000.0, alt_rel=raw["relative_alt"] / 1000.0,
                    vn=raw["vx"] / 100.0, ve=raw["vy"] / 100.0, vd=raw["vz"] / 100.0, heading=heading)
