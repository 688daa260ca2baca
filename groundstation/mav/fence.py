"""An aircraft's geofence as it reports it: the fence items (mission protocol, mission_type
MAV_MISSION_TYPE_FENCE) and the FENCE_* parameters, turned into the envelope the picture uses
(``groundstation.avoid.envelope``). Sans-IO: items and parameter values in, an Envelope out.

Items (mavlink-devguide services/geofence.md; ArduPilot's AC_PolyFence_loader reads the same):
consecutive MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION / _EXCLUSION items with one vertex count
in param1 are one polygon; MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION / _EXCLUSION are circles of
radius param1; MAV_CMD_NAV_FENCE_RETURN_POINT is where a breach returns (kept, not flown).
Parameters (ArduPilot libraries/AC_Fence/AC_Fence.cpp var_info): FENCE_TYPE's bits (ALT_MAX 1,
CIRCLE 2, POLYGON 4, ALT_MIN 8) say which parts are in force, FENCE_RADIUS the circle round
home, FENCE_ALT_MAX / FENCE_ALT_MIN the band, FENCE_MARGIN the distance kept. PX4 keeps its
geofence in the same mission type, with GF_* parameters (GF_MAX_VER_DIST for the ceiling).

Uploaded zones are kept to whether or not the fence is enabled yet: a fleet is often launched
with its fence off and enabled in the air (MAV_CMD_DO_FENCE_ENABLE), and a target outside it is
a breach the moment it is. The parts that are parameters only (the circle round home, the
altitude band) have defaults on every ArduPlane, so they count only once FENCE_ENABLE is 1.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.avoid.envelope import Envelope

FENCE = mavlink.MAV_MISSION_TYPE_FENCE
TYPE_ALT_MAX, TYPE_CIRCLE, TYPE_POLYGON, TYPE_ALT_MIN = 1, 2, 4, 8      # AC_Fence.h AC_FENCE_TYPE_*
# ArduPilot's names (AC_Fence.cpp) and PX4's (geofence_params.c) -> FenceParams fields
FENCE_PARAMS = {"FENCE_ENABLE": "enable", "FENCE_TYPE": "type", "FENCE_RADIUS": "radius",
                "FENCE_ALT_MAX": "alt_max", "FENCE_ALT_MIN": "alt_min", "FENCE_MARGIN": "margin",
                "FENCE_ACTION": "action"}
PX4_FENCE_PARAMS = {"GF_ACTION": "action", "GF_MAX_VER_DIST": "alt_max", "GF_MAX_HOR_DIST": "radius"}


@dataclass
class FenceParams:
    """What the FENCE_* (GF_*) parameters said (None: not read, or not there)."""

    enable: float | None = None
    type: float | None = None
    radius: float | None = None
    alt_max: float | None = None
    alt_min: float | None = None
    margin: float | None = None
    action: float | None = None
    read: dict = field(default_factory=dict)

    def has(self, bit: int) -> bool:
        # PX4 has no FENCE_TYPE: every part it was given is in force
        return self.type is None or bool(int(self.type) & bit)


def zones(items) -> dict:
    """The fence items (mission.MissionItem, in seq order) as lat/lon zones."""
    out = {"inclusion": [], "exclusion": [], "inclusion_circles": [], "exclusion_circles": [], "return": None}
    poly, kind, count = [], None, 0
    for it in items:
        if it.lat is None:
            continue
        cmd = it.command
        if cmd in (mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION):
            k = "inclusion" if cmd == mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION else "exclusion"
            if not poly:
                kind, count = k, max(int(it.params[0]), 3)
            poly.append((it.lat, it.lon))
            if len(poly) == count:
                out[kind].append(poly)
                poly = []
        elif cmd == mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION:
            out["inclusion_circles"].append((it.lat, it.lon, float(it.params[0])))
        elif cmd == mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION:
            out["exclusion_circles"].append((it.lat, it.lon, float(it.params[0])))
        elif cmd == mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT:
            out["return"] = (it.lat, it.lon)
    return out


def envelope(z: dict | None, params: FenceParams, frame, home: tuple[float, float] | None) -> Envelope | None:
    """The envelope in ``frame``'s local metres, or None when nothing bounds the aircraft."""
    def local(points):
        x, y = frame.to_local(np.array([p[0] for p in points]), np.array([p[1] for p in points]))
        return np.column_stack([x, y])

    env = Envelope(margin=float(params.margin or 0.0))
    if z is not None and params.has(TYPE_POLYGON):
        env.inclusion = [local(p) for p in z["inclusion"]]
        env.exclusion = [local(p) for p in z["exclusion"]]
        for name in ("inclusion_circles", "exclusion_circles"):
            for lat, lon, r in z[name]:
                x, y = local([(lat, lon)])[0]
                getattr(env, name).append((float(x), float(y), r))
    # the parts that live in parameters alone are in force once the fence is enabled (their
    # defaults, a 300 m circle and a 100 m ceiling, are on every ArduPlane: AC_FENCE_*_DEFAULT);
    # PX4 has no FENCE_ENABLE: its GF_ limits are in force while GF_ACTION is not "none"
    enabled = params.enable == 1 or (params.type is None and params.action not in (None, 0))
    if enabled and params.has(TYPE_CIRCLE) and params.radius and params.radius > 0 and home is not None:
        x, y = local([home])[0]
        env.inclusion_circles.append((float(x), float(y), float(params.radius)))
    if enabled and params.has(TYPE_ALT_MAX) and params.alt_max and params.alt_max > 0:
        env.alt_max = float(params.alt_max)
    if enabled and params.type is not None and params.has(TYPE_ALT_MIN) and params.alt_min is not None:
        env.alt_min = float(params.alt_min)
    if not env.horizontal and env.alt_max is None and env.alt_min is None:
        return None
    return env
