"""The phase of flight of one aircraft, from what it reports: its mode, its current mission item,
its height above home. Only an aircraft en route is ever commanded; in every other phase it is
an obstacle with right of way (the others avoid it, in every avoidance mode).

The rules follow ArduPlane's own avoidance, which takes no action (``Plane::avoid_adsb_handle``,
ArduPlane/avoidance_adsb.cpp) in MANUAL, in AUTO before ``auto_state.takeoff_complete``
(cleared by ``Plane::do_takeoff`` when a NAV_TAKEOFF starts, set by ``Plane::verify_takeoff``
at the takeoff altitude), in flight stage LAND (``Plane::update_flight_stage``: AUTO with
NAV_LAND current), in AUTOTUNE or in QLAND. The landing sequence is AP_Mission's flag
(``AP_Mission::start_command``): set when a DO_LAND_START or a landing item starts, cleared
when a takeoff item starts; here it is followed over the items up to the current one. PX4's
takeoff and landing are navigation states of their own (AUTO_TAKEOFF, AUTO_LAND, AUTO_PRECLAND)
or a mission's takeoff and land items (navigator's ``MissionBlock``), read the same way.

Which modes mean what is per-autopilot data (:class:`PhaseModes`, one table each in
``groundstation.mav.profiles``).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink


class Phase(enum.Enum):
    GROUND = "ground"          # disarmed, or not yet at flying speed
    TAKEOFF = "takeoff"        # its takeoff item (or mode), and the climb to its floor after
    EN_ROUTE = "en-route"      # its mission's legs, or held by us: the only phase commanded
    LANDING = "landing"        # a landing sequence, a landing item or mode
    FOREIGN = "foreign"        # any mode the service does not fly from (RTL, LOITER, MANUAL, ...)


@dataclass(frozen=True)
class PhaseModes:
    mission: tuple[int, ...]       # modes flying the mission (ArduPlane AUTO, PX4 AUTO_MISSION)
    held: tuple[int, ...]          # modes a guided target is flown in (the service's hold modes)
    takeoff: tuple[int, ...] = ()  # modes that are a takeoff of their own
    landing: tuple[int, ...] = ()  # modes that are a landing of their own
    returning: tuple[int, ...] = ()  # modes that fly home (ArduPlane RTL, PX4 AUTO_RTL): predicted there
    circling: tuple[int, ...] = ()   # modes that circle where they were entered (ArduPlane LOITER)


TAKEOFF_CMDS = (mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_VTOL_TAKEOFF)
# AP_Mission::is_landing_type_cmd: NAV_LAND, NAV_VTOL_LAND, DO_PARACHUTE... (the landing items)
LANDING_CMDS = (mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_VTOL_LAND)


def landing_sequence(commands: dict[int, int], current: int | None) -> bool:
    """AP_Mission's in_landing_sequence flag once the items up to ``current`` have started:
    set by a DO_LAND_START or a landing item, cleared by a takeoff item."""
    if current is None:
        return False
    flag = False
    for seq in sorted(s for s in commands if s <= current):
        cmd = commands[seq]
        if cmd == mavlink.MAV_CMD_DO_LAND_START or cmd in LANDING_CMDS:
            flag = True
        elif cmd in TAKEOFF_CMDS:
            flag = False
    return flag


def takeoff_flown(commands: dict[int, int], current: int | None) -> bool:
    """A takeoff item lies before the current one: the aircraft took off on this mission."""
    return current is not None and any(cmd in TAKEOFF_CMDS for s, cmd in commands.items() if s < current)


def phase_of(modes: PhaseModes, mode: int | None, airborne: bool, commands: dict[int, int],
             current: int | None, alt_above_home: float | None, climb_floor: float) -> Phase:
    """The phase, from the aircraft's mode, whether it is airborne (armed at flying speed),
    its mission's commands by seq and its current item, and its height above home.
    ``climb_floor``: an aircraft that took off on this mission is still taking off below it
    (the climb after the takeoff item, on its way to its first leg's height)."""
    if not airborne:
        return Phase.GROUND
    if mode is None:
        return Phase.FOREIGN
    if mode in modes.takeoff:
        return Phase.TAKEOFF
    if mode in modes.landing:
        return Phase.LANDING
    if mode in modes.held:
        return Phase.EN_ROUTE
    if mode not in modes.mission:
        return Phase.FOREIGN
    cmd = commands.get(current) if current is not None else None
    if cmd in TAKEOFF_CMDS:
        return Phase.TAKEOFF
    if cmd in LANDING_CMDS or landing_sequence(commands, current):
        return Phase.LANDING
    if alt_above_home is not None and alt_above_home < climb_floor and takeoff_flown(commands, current):
        return Phase.TAKEOFF
    return Phase.EN_ROUTE
