"""A track per aircraft: fixes, age, prediction to the decision time, uncertainty, link health.

Pure bookkeeping: messages and the receive time in, states out; no sockets and no clock.

* Position comes from GLOBAL_POSITION_INT (lat/lon 1e-7 deg, alt and relative_alt mm, vx north /
  vy east / vz down cm/s, hdg cdeg). Non-cooperative traffic comes from ADSB_VEHICLE.
* Altitude: separation is judged on ``alt_amsl`` (GLOBAL_POSITION_INT ``alt``, MSL), which two
  aircraft with different homes share; ``alt`` (``relative_alt``, above home) is what targets
  are given in (the RELATIVE_ALT frames). Vertical speed is ``vz`` (up, from the message's
  down-positive ``vz``); the vertical prediction is straight at it, its uncertainty growing at
  ``vz_max`` with the fix's age.
* The time a fix was taken is estimated from the sender's ``time_boot_ms``: the receive time
  minus boot time, minimum-filtered, is the clock offset plus the smallest delay seen; a
  TIMESYNC round trip (when the aircraft answers) supplies the one-way delay on top.
* Prediction is dead reckoning to the decision time with the reported velocity, along an arc
  when successive fixes show a turn rate. The uncertainty grows with the age of the fix: an
  aircraft that may turn at ``dtheta_max`` can be this far off a straight prediction.
* Packet loss is estimated from MAVLink sequence numbers per (link, sysid, compid).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.avoid.params import Params
from groundstation.mav.position import decode_global_position_int
from groundstation.mav.rtt import RttEstimator

ADSB_FLAGS_VALID_COORDS = 1      # MAVLink ADSB_FLAGS bit 0


@dataclass
class Fix:
    t: float            # estimated local time the fix was taken, s
    rx: float           # local receive time, s
    lat: float
    lon: float
    alt: float          # relative altitude, m
    vn: float           # m/s north
    ve: float           # m/s east
    heading: float      # compass deg of the ground track (or hdg if not moving)
    alt_amsl: float = float("nan")   # m above mean sea level (nan: not known)
    vz: float = 0.0     # m/s up


class SeqLoss:
    """Loss from MAVLink sequence numbers (one counter per sending component)."""

    def __init__(self):
        self.last: dict[int, int] = {}
        self.received = 0
        self.lost = 0

    def on_seq(self, compid: int, seq: int) -> None:
        self.received += 1
        prev = self.last.get(compid)
        self.last[compid] = seq
        if prev is None:
            return
        gap = (seq - prev - 1) % 256
        if gap < 128:                  # a long backwards jump is a reorder or a reboot, not loss
            self.lost += gap

    @property
    def fraction(self) -> float:
        total = self.received + self.lost
        return self.lost / total if total else 0.0


class ClockOffset:
    """Sender boot time to local time, by minimum filter over a sliding window of samples.

    The one-way delay it dates fixes with is half the vehicle's one round-trip estimate
    (:class:`~groundstation.mav.rtt.RttEstimator`, shared with its command channel and mission
    client), not a figure of its own."""

    def __init__(self, window: int = 64, rtt: RttEstimator | None = None):
        self.samples: deque[float] = deque(maxlen=window)
        self.offset: float | None = None
        self.estimator = rtt if rtt is not None else RttEstimator()

    @property
    def rtt(self) -> float | None:
        return self.estimator.srtt

    @property
    def one_way_delay(self) -> float:
        return self.estimator.one_way

    def on_boot_time(self, boot_s: float, rx: float) -> None:
        sample = rx - boot_s
        if self.samples and abs(sample - min(self.samples)) > 30.0:
            # the sender rebooted (its boot clock went back, so rx - boot jumped up) or its
            # clock was reset: the old samples describe another clock
            self.samples.clear()
        self.samples.append(sample)
        self.offset = min(self.samples)

    def on_rtt(self, rtt: float) -> None:
        """A TIMESYNC round trip."""
        self.estimator.sample(rtt, clean=True)

    def local_time(self, boot_s: float, rx: float) -> float:
        if self.offset is None:
            return rx
        # the minimum-delay sample is taken as one_way_delay late
        return min(rx, boot_s + self.offset - self.one_way_delay)


@dataclass
class Track:
    link: int
    sysid: int
    cooperative: bool = True        # False: ADS-B traffic, never commanded
    label: str = ""
    fix: Fix | None = None
    prev: Fix | None = None
    turn_rate: float = 0.0          # deg/s, + right, from successive fixes
    last_heartbeat: float | None = None
    custom_mode: int | None = None
    base_mode: int = 0
    vehicle_type: int | None = None
    autopilot: int | None = None
    clock: ClockOffset = field(default_factory=ClockOffset)
    loss: SeqLoss = field(default_factory=SeqLoss)
    invalid: int = 0                # impossible positions ignored
    fixes: int = 0
    # the most a fix was late when read (its receive time less the time it was taken): how long
    # positions waited on the way and in our own queues. Unlike a fix's age, a sender that falls
    # silent adds nothing to it
    worst_delay: float = 0.0

    @property
    def key(self) -> tuple[int, int]:
        return (self.link, self.sysid)

    @property
    def armed(self) -> bool:
        """HEARTBEAT base_mode's MAV_MODE_FLAG_SAFETY_ARMED: an aircraft on the ground is never
        commanded (ArduPlane would take GUIDED on the ground, and fly it at its arming)."""
        return bool(self.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def flying(self, flying_speed: float) -> bool:
        """Armed by its HEARTBEAT, or seen flying since its last one: a fix received after the
        last HEARTBEAT (which said disarmed) at ``flying_speed`` m/s or more. A disarmed
        ArduPlane holds its throttle at zero (Plane::set_servos: no throttle unless
        arming.is_armed_and_safety_off()), so an aircraft at flying speed has been armed, and its
        next HEARTBEAT, up to a second and a lost packet away, will say so (issue 17: an
        aircraft launched beside another must be commandable from its first moving fix)."""
        if self.armed:
            return True
        f = self.fix
        return (f is not None and self.last_heartbeat is not None and f.rx > self.last_heartbeat
                and math.hypot(f.vn, f.ve) >= flying_speed)

    @property
    def name(self) -> str:
        return self.label or (f"sysid {self.sysid}" + (f" on link {self.link}" if self.link else ""))

    # -- messages ---------------------------------------------------------------------------
    def on_heartbeat(self, msg, now: float) -> None:
        self.last_heartbeat = now
        self.custom_mode = int(msg.custom_mode)
        self.base_mode = int(msg.base_mode)
        self.vehicle_type = int(msg.type)
        self.autopilot = int(msg.autopilot)

    def on_global_position_int(self, msg, now: float) -> bool:
        """False (and counted) for placeholders and impossible values: nothing is changed.

        Decoded and validated by :func:`groundstation.mav.position.decode_global_position_int`,
        the one decoder the replay uses too."""
        pos = decode_global_position_int(msg)
        if not pos:
            self.invalid += 1
            return False
        self.clock.on_boot_time(pos.time_boot_s, now)
        t = self.clock.local_time(pos.time_boot_s, now)
        # not moving and hdg unknown (UINT16_MAX): keep the last known direction of flight
        heading = pos.course(self.fix.heading if self.fix else 0.0)
        fix = Fix(t, now, pos.lat, pos.lon, pos.alt_rel, pos.vn, pos.ve, heading, pos.alt_amsl, -pos.vd)
        if self.fix is not None and fix.t <= self.fix.t:
            return True                 # late duplicate or reordered: keep the newer fix
        self._set_fix(fix)
        return True

    def on_adsb_vehicle(self, msg, now: float) -> bool:
        # ADSB_VEHICLE.flags (MAVLink ADSB_FLAGS): without ADSB_FLAGS_VALID_COORDS the lat/lon
        # fields carry no position
        if not msg.flags & ADSB_FLAGS_VALID_COORDS:
            self.invalid += 1
            return False
        lat, lon = msg.lat * 1e-7, msg.lon * 1e-7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0) or (msg.lat == 0 and msg.lon == 0):
            self.invalid += 1
            return False
        speed = msg.hor_velocity / 100.0
        heading = (msg.heading / 100.0) % 360.0
        t = now - min(float(msg.tslc), 10.0)        # time since last communication, s
        vn, ve = speed * math.cos(math.radians(heading)), speed * math.sin(math.radians(heading))
        # ADSB_VEHICLE.altitude mm (pressure QNH or geometric, both above MSL), ver_velocity
        # cm/s positive up
        self._set_fix(Fix(t, now, lat, lon, msg.altitude / 1000.0, vn, ve, heading, msg.altitude / 1000.0,
                          msg.ver_velocity / 100.0))
        self.label = self.label or f"ADS-B {msg.ICAO_address:06X} {msg.callsign}".strip()
        return True

    def _set_fix(self, fix: Fix) -> None:
        if self.fix is not None:
            dt = fix.t - self.fix.t
            if dt > 0.05:
                d = (fix.heading - self.fix.heading + 180.0) % 360.0 - 180.0
                rate = d / dt
                self.turn_rate = max(-45.0, min(45.0, rate))
            self.prev = self.fix
        self.fix = fix
        self.fixes += 1
        self.worst_delay = max(self.worst_delay, fix.rx - fix.t)

    # -- state -------------------------------------------------------------------------------
    def age(self, now: float) -> float:
        return float("inf") if self.fix is None else max(0.0, now - self.fix.t)

    def is_lost(self, now: float, timeout: float) -> bool:
        return self.age(now) > timeout

    def predicted(self, now: float, p: Params, compensate: bool = True):
        """The fix and how far it has moved by ``now``.

        Returns (lat, lon, east_m, north_m, heading, speed, pad_m): the last fix, the dead-
        reckoned displacement since (metres, for the caller's local frame), the predicted
        heading, the speed, and the uncertainty pad. Without compensation: the fix as it is.
        """
        f = self.fix
        speed = math.hypot(f.vn, f.ve)
        if not compensate:
            return f.lat, f.lon, 0.0, 0.0, f.heading, speed, 0.0
        dt = self.age(now)
        rate = self.turn_rate if abs(self.turn_rate) > 1.0 else 0.0
        if rate:
            # along an arc at the observed turn rate: its chord, on the mean heading
            dpsi = rate * dt
            radius = speed / math.radians(abs(rate))
            chord = 2.0 * radius * math.sin(math.radians(abs(dpsi)) / 2.0)
            brg = f.heading + dpsi / 2.0
            heading = (f.heading + dpsi) % 360.0
        else:
            chord, brg, heading = speed * dt, f.heading, f.heading
        de = chord * math.sin(math.radians(brg))
        dn = chord * math.cos(math.radians(brg))
        # how far an aircraft turning at up to dtheta_max can be from the straight prediction
        turn = math.radians(p.dtheta_max)
        pad = min(speed * dt, 0.5 * speed * turn * dt * dt)
        return f.lat, f.lon, de, dn, heading, speed, pad

    def predicted_alt(self, now: float, p: Params, compensate: bool = True):
        """(altitude MSL, vertical speed up, vertical pad) at ``now``: straight at the reported
        vertical speed, uncertain by ``vz_max`` per second of the fix's age (an aircraft may
        begin a climb or descent at its TECS limit at any moment). nan altitude: not known."""
        f = self.fix
        if not compensate:
            return f.alt_amsl, f.vz, 0.0
        dt = self.age(now)
        return f.alt_amsl + f.vz * dt, f.vz, p.vz_max * dt

    def status(self, now: float, lost_timeout: float) -> dict:
        f = self.fix
        return {
            "link": self.link, "sysid": self.sysid, "name": self.name, "cooperative": self.cooperative,
            "lat": f.lat if f else None, "lon": f.lon if f else None,
            "alt_rel_m": round(f.alt, 1) if f else None, "vz_mps": round(f.vz, 2) if f else None,
            "heading": round(f.heading, 1) if f else None,
            "age_s": round(self.age(now), 3) if f else None,
            "worst_delay_s": round(self.worst_delay, 3),
            "lost": self.is_lost(now, lost_timeout) if f else True,
            "custom_mode": self.custom_mode,
            "packet_loss": round(self.loss.fraction, 4), "invalid_positions": self.invalid,
            "clock_offset_s": None if self.clock.offset is None else round(self.clock.offset, 4),
            "rtt_s": None if self.clock.rtt is None else round(self.clock.rtt, 4),
        }
