"""ArduPlane's automatic takeoff as the fake flies it: NAV_TAKEOFF in AUTO, from the ground.

What ArduPlane does (ArduPlane 4.7):

* ``Plane::do_takeoff`` (commands_logic.cpp): the item's position is not flown (next_WP_loc is
  set to home plus 10e-7 deg); its altitude above home is the takeoff altitude, its param1 the
  minimum pitch.
* ``Plane::auto_takeoff_check`` (takeoff.cpp): armed in AUTO, throttle after TKOFF_THR_DELAY
  deciseconds ("Armed AUTO, xaccel = %.1f m/s/s, waiting %.1f sec", then "Triggered AUTO. GPS
  speed = %.1f"); with TKOFF_THR_MINACC and TKOFF_THR_MINSPD 0 (SITL's plane.parm) nothing else
  is waited for.
* ``Plane::verify_takeoff``: wings level until the ground course is good, then the course it has
  is held (``update_heading_hold``; "Holding course %d at %.1fm/s"): with no wind, the runway
  heading. The takeoff is complete once the altitude above home exceeds the takeoff altitude
  ("Takeoff complete at %.2fm"); then ``next_WP_loc = prev_WP_loc = current_loc`` and the next
  leg is flown without crosstrack, and the item is reported reached
  (``Plane::verify_command_callback``: MISSION_ITEM_REACHED).

How it moves is fitted, not derived (the pitch, throttle and TECS loops of a takeoff are not
modelled): to real ArduPlane SITL's takeoff with the stock plane.parm, recorded in
``tests/data/sitl/takeoff_22`` (AIRSPEED_CRUISE 22, NAV_TAKEOFF param1 15 deg, 100 m), by least
squares over its first 20 s (``tests/data/sitl/fit_takeoff.py`` prints them). The ground speed
approaches ``speed`` at first order (``tau``) from the throttle on; at ``rotate_speed`` it
rotates, its climb angle approaching ``climb_deg`` (``rotate_tau``); after completion its speed
holds for ``settle_hold_s`` then relaxes to cruise (``settle_tau``), and the climb it had dies
out (``overshoot_tau``) as SITL overshoots by ~11 m before its TECS brings it back (the fake's
TECS then does the same).
``tests/test_calibration.py`` holds the fake to the recording: within 15 m for 20 s.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass


@dataclass(frozen=True)
class TakeoffFit:
    """The takeoff's constants: TKOFF_THR_DELAY is ArduPlane's (deciseconds, default 2); the
    others fitted to ``tests/data/sitl/takeoff_22`` (see the module's docstring)."""

    TKOFF_THR_DELAY: float = 2.0
    speed: float = 29.8               # m/s: the full-throttle ground speed approached
    tau: float = 3.67                 # s
    rotate_speed: float = 13.9        # m/s: airborne from here
    climb_deg: float = 20.8           # the climb angle approached once rotated
    rotate_tau: float = 0.70          # s
    settle_hold_s: float = 1.68       # s after completion before the speed falls back to cruise
    settle_tau: float = 1.19          # s
    overshoot_tau: float = 0.67       # s: the climb at completion dies out so

    @property
    def delay_s(self) -> float:
        return 0.1 * self.TKOFF_THR_DELAY


ARDUPLANE_SITL_TAKEOFF = TakeoffFit()


class Stage(enum.Enum):
    WAITING = "waiting"               # armed, throttle not yet on (TKOFF_THR_DELAY)
    ROLL = "roll"                     # on the runway, accelerating
    CLIMB = "climb"                   # rotated, climbing on the held course
    SETTLE = "settle"                 # complete: the mission flies it; speed and climb settling
    DONE = "done"


# each stage, the one it leads to (a stage is left when its condition in TakeoffRun.step holds)
NEXT = {Stage.WAITING: Stage.ROLL, Stage.ROLL: Stage.CLIMB, Stage.CLIMB: Stage.SETTLE, Stage.SETTLE: Stage.DONE}


class TakeoffRun:
    """One takeoff, from arming: ``step`` gives the ground speed and climb rate of each sub-step."""

    def __init__(self, fit: TakeoffFit, target_alt: float, cruise: float, alt: float = 0.0, speed: float = 0.0):
        self.fit, self.target_alt, self.cruise = fit, float(target_alt), float(cruise)
        self.t = 0.0
        self.speed = float(speed)
        self.climb = 0.0                  # rad, the climb angle
        self.vz = 0.0
        # airborne already (a takeoff item made current in the air): it climbs at once, or is
        # complete at once above the takeoff altitude (verify_takeoff's altitude test)
        self.stage = Stage.WAITING if alt < 1.0 else Stage.CLIMB
        self.completed_at: tuple[float, float, float] | None = None     # (t, speed, vz)

    @property
    def flying_itself(self) -> bool:
        """Before completion the takeoff flies the aircraft (course held, no navigation)."""
        return self.stage in (Stage.WAITING, Stage.ROLL, Stage.CLIMB)

    def _to(self, stage: Stage) -> None:
        assert NEXT[self.stage] is stage, (self.stage, stage)
        self.stage = stage

    def step(self, dt: float, alt: float) -> tuple[float, float]:
        """(ground speed, climb rate) over the next ``dt`` s, at altitude ``alt`` above home."""
        f = self.fit
        self.t += dt
        if self.stage is Stage.WAITING and self.t >= f.delay_s:
            self._to(Stage.ROLL)
        if self.stage in (Stage.ROLL, Stage.CLIMB):
            self.speed += (f.speed - self.speed) * (1.0 - math.exp(-dt / f.tau))
            if self.stage is Stage.ROLL and self.speed >= f.rotate_speed:
                self._to(Stage.CLIMB)
            if self.stage is Stage.CLIMB:
                self.climb += (math.radians(f.climb_deg) - self.climb) * (1.0 - math.exp(-dt / f.rotate_tau))
            self.vz = self.speed * math.tan(self.climb)
            if self.stage is Stage.CLIMB and alt + self.vz * dt > self.target_alt:
                self.completed_at = (self.t, self.speed, self.vz)
                self._to(Stage.SETTLE)
            return self.speed, self.vz
        if self.stage is Stage.SETTLE:
            tc, vc, vzc = self.completed_at
            since = self.t - tc
            self.speed = self.cruise + (vc - self.cruise) * math.exp(-max(0.0, since - f.settle_hold_s) / f.settle_tau)
            self.vz = vzc * math.exp(-since / f.overshoot_tau)
            if since > f.settle_hold_s + 5.0 * max(f.settle_tau, f.overshoot_tau):
                self._to(Stage.DONE)
            return self.speed, self.vz
        return self.cruise, 0.0
