"""The fake autopilot's geofence, as ArduPlane keeps one (libraries/AC_Fence, ArduPlane/fence.cpp).

* The fence items travel by the mission protocol with mission_type MAV_MISSION_TYPE_FENCE
  (``MissionItemProtocol_Fence``; here a second :class:`~simlink.fake.mission_server.MissionServer`).
* FENCE_ENABLE, FENCE_TYPE, FENCE_ACTION, FENCE_MARGIN are parameters; MAV_CMD_DO_FENCE_ENABLE
  (``GCS_MAVLINK::handle_command_do_fence_enable``, param1 1 or 0) enables or disables it
  without changing FENCE_ENABLE's stored value, as ``AC_Fence::enable`` does at run time.
* Breach (``AC_PolyFence_loader::breached``): outside any inclusion polygon or circle, or inside
  any exclusion polygon or circle. Only the polygon part (FENCE_TYPE bit 4) is modelled: the
  circle round home and the altitude band are not.
* ``Plane::fence_check`` (ArduPlane/fence.cpp): armed, enabled, not already in recovery, a new
  breach prints "Polygon fence breached" (``AC_Fence::print_fence_message``) and flies
  FENCE_ACTION: 1 (RTL) enters RTL, 0 (report only) nothing; the recovery lasts until the
  fence is disabled (re-enabling re-arms it).
* ``GCS_MAVLINK_Plane::handle_command_int_do_reposition`` refuses a point outside an enabled
  fence with MAV_RESULT_DENIED (``AC_Fence::check_destination_within_fence``); a guided
  MISSION_ITEM_INT (current=2) is not checked, and the aircraft then breaches.

Its own geometry (an even-odd test on a local tangent plane), not the ground station's: a
model that shared the service's code could not catch the service's mistake.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from simlink.fake.mission_server import MissionServer

TYPE_POLYGON = 4
ACTION_REPORT, ACTION_RTL = 0, 1
EARTH_R = 6378137.0


def _xy(lat0: float, lon0: float, lat: float, lon: float) -> tuple[float, float]:
    """A tangent-plane offset in metres (AP's Location::get_distance_NE at these ranges)."""
    return (math.radians(lon - lon0) * EARTH_R * math.cos(math.radians(lat0)), math.radians(lat - lat0) * EARTH_R)


def _inside(px: float, py: float, poly: list[tuple[float, float]]) -> bool:
    inside = False
    n = len(poly)
    for i in range(n):
        (x1, y1), (x2, y2) = poly[i], poly[(i + 1) % n]
        if (y1 > py) != (y2 > py) and px < (x2 - x1) * (py - y1) / (y2 - y1) + x1:
            inside = not inside
    return inside


class FakeFence:
    def __init__(self, legacy_requests: bool = True):
        self.server = MissionServer(legacy_requests=legacy_requests, mission_type=mavlink.MAV_MISSION_TYPE_FENCE)
        self.params = {"FENCE_ENABLE": 0.0, "FENCE_TYPE": 7.0, "FENCE_ACTION": 1.0, "FENCE_MARGIN": 2.0}
        self.enabled_now: bool | None = None      # DO_FENCE_ENABLE's run-time state (None: the parameter's)
        self.in_recovery = False
        self.breaches = 0
        self._zones_for, self._zones_cache = None, None     # the items the zones were built from

    @property
    def enabled(self) -> bool:
        return bool(self.params["FENCE_ENABLE"]) if self.enabled_now is None else self.enabled_now

    def do_fence_enable(self, param1: float) -> int:
        if param1 not in (0.0, 1.0):
            return mavlink.MAV_RESULT_FAILED
        self.enabled_now = param1 == 1.0
        if not self.enabled_now:
            self.in_recovery = False
        return mavlink.MAV_RESULT_ACCEPTED

    def _zones(self):
        """The zones of the fence items, built again only when the items were replaced (an
        upload, or a test setting them): a breach is checked at every step."""
        if self._zones_for is not self.server.items:
            self._zones_for, self._zones_cache = self.server.items, self._build_zones()
        return self._zones_cache

    def _build_zones(self):
        polys, kind, count, out = [], None, 0, {"inclusion": [], "exclusion": [], "inc_circles": [], "exc_circles": []}
        for it in self.server.items:
            if it.command in (mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                              mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION):
                if not polys:
                    kind = "inclusion" if it.command == mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION else "exclusion"
                    count = int(it.param1)
                polys.append((it.lat, it.lon))
                if len(polys) == count:
                    out[kind].append(polys)
                    polys = []
            elif it.command == mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION:
                out["inc_circles"].append((it.lat, it.lon, it.param1))
            elif it.command == mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION:
                out["exc_circles"].append((it.lat, it.lon, it.param1))
        return out

    def breached(self, lat: float, lon: float) -> bool:
        """Outside the polygon fence at (lat, lon) (not counting FENCE_MARGIN: the breach is the
        boundary itself; the margin is what an autopilot keeps from it)."""
        if not int(self.params["FENCE_TYPE"]) & TYPE_POLYGON:
            return False
        z = self._zones()
        for poly in z["inclusion"]:
            pts = [_xy(lat, lon, a, b) for a, b in poly]
            if not _inside(0.0, 0.0, pts):
                return True
        for poly in z["exclusion"]:
            if _inside(0.0, 0.0, [_xy(lat, lon, a, b) for a, b in poly]):
                return True
        for a, b, r in z["inc_circles"]:
            if math.hypot(*_xy(lat, lon, a, b)) > r:
                return True
        for a, b, r in z["exc_circles"]:
            if math.hypot(*_xy(lat, lon, a, b)) < r:
                return True
        return False

    def destination_ok(self, lat: float, lon: float) -> bool:
        """AC_Fence::check_destination_within_fence: only an enabled fence refuses."""
        return not (self.enabled and self.breached(lat, lon))

    def check(self, lat: float, lon: float, armed: bool) -> tuple[int | None, list[str]]:
        """Plane::fence_check, once a step: (the action to fly or None, the STATUSTEXTs)."""
        if not armed or not self.enabled or self.in_recovery or not self.breached(lat, lon):
            return None, []
        self.in_recovery = True
        self.breaches += 1
        action = int(self.params["FENCE_ACTION"])
        return (ACTION_RTL if action == ACTION_RTL else None), ["Polygon fence breached"]
