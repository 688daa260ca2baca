"""Own aircraft heard as ADS-B traffic are own aircraft.

A fleet aircraft with ADS-B out is reported by any ADS-B-in receiver on the link as
ADSB_VEHICLE (ArduPilot forwards what its receiver hears, AP_ADSB::handle_vehicle). Taken as
foreign traffic, its own report repels it: the service would steer an aircraft away from its
ghost. An ADS-B track is merged with a fleet aircraft when

* the operator says so (``Config.adsb_own``: ICAO address -> sysid, ``--adsb-own ICAO=SYSID``),
  or the aircraft's own ADSB_ICAO_ID parameter names it (read with its other parameters); or
* failing that, its position and velocity agree with one fleet aircraft's, and with no other's,
  for ``adsb_own_s`` seconds in a row: within ``adsb_own_m`` (plus what the two fixes' ages
  allow at the aircraft's speed) and ``adsb_own_mps``.

A merged track (or one agreeing now, its merge pending) is never avoided, never alerted on;
the log says which aircraft it is and why. Pure bookkeeping over the core's tracks: no I/O.
"""

from __future__ import annotations

import logging
import math

from groundstation.avoid import geo

log = logging.getLogger("groundstation")


class OwnShip:
    def __init__(self, cfg):
        self.cfg = cfg
        self.merged: dict[int, tuple[int, str]] = {}          # ICAO -> (sysid, why)
        self._agree: dict[int, tuple[int, float]] = {}        # ICAO -> (candidate sysid, since)

    def own(self, icao: int) -> int | None:
        m = self.merged.get(icao)
        return None if m is None else m[0]

    def ours(self, icao: int) -> bool:
        """Merged, or agreeing with one fleet aircraft now (a merge pending): not traffic. A
        real aircraft within adsb_own_m of one of ours, at its velocity, is flying formation on
        it, already inside the conflict zone: no manoeuvre of the field would part them."""
        return icao in self.merged or icao in self._agree

    def observe(self, icao: int, track, vehicles, now: float) -> None:
        """After each ADSB_VEHICLE of ``icao`` (its track updated): merge it if it is ours."""
        if icao in self.merged:
            return
        named = dict(self.cfg.adsb_own or {})
        for v in vehicles:
            own_id = v.params.perf.read.get("ADSB_ICAO_ID")
            if own_id is not None and int(own_id) > 0:
                named.setdefault(int(own_id), v.sysid)
        if icao in named:
            self._merge(icao, named[icao], "its ICAO address is this aircraft's (--adsb-own or ADSB_ICAO_ID)")
            return
        f = track.fix
        if f is None:
            return
        close = []
        for v in vehicles:
            g = v.track.fix
            if g is None:
                continue
            speed = max(math.hypot(g.vn, g.ve), math.hypot(f.vn, f.ve))
            d = float(geo.distance(f.lat, f.lon, g.lat, g.lon))
            dv = math.hypot(f.vn - g.vn, f.ve - g.ve)
            if d <= self.cfg.adsb_own_m + speed * abs(f.t - g.t) and dv <= self.cfg.adsb_own_mps:
                close.append(v.sysid)
        if len(close) != 1:
            self._agree.pop(icao, None)
            return
        sysid, since = self._agree.get(icao, (close[0], now))
        if sysid != close[0]:
            sysid, since = close[0], now
        self._agree[icao] = (sysid, since)
        if now - since >= self.cfg.adsb_own_s:
            self._merge(icao, sysid, f"its position and velocity agreed with it for {now - since:.1f} s")

    def _merge(self, icao: int, sysid: int, why: str) -> None:
        self.merged[icao] = (sysid, why)
        self._agree.pop(icao, None)
        log.info("ADS-B %06X is sysid %d: %s; not avoided as traffic", icao, sysid, why)
