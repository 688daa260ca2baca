"""An aircraft's own performance, read from its parameters and its flight. Sans-IO.

The APF's constants are the paper's Easystar (11.176 m/s, 22.5 deg of heading a second, at
once). A real aircraft is something else: ArduPlane SITL's stock plane cruises at 22 m/s and
banks to 65 deg. :class:`ParamReader` reads, by the parameter protocol
(mavlink-devguide services/parameter.md: PARAM_REQUEST_READ by name, param_index -1), the few
parameters that say how an aircraft flies, under its autopilot's own names
(:data:`~groundstation.mav.profiles.AutopilotProfile.performance_params`); ArduPilot 4.7 answers
PARAM_VALUE, or PARAM_ERROR for a name it does not have (GCS_MAVLINK::param_io_timer and
send_param_error); an older one or PX4 may answer nothing, so a name is retried and then
given up. :class:`Performance` holds what was read and the speed the aircraft is seen flying.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.avoid.predict import GRAVITY
from groundstation.mav.mission import addressed_to
from groundstation.mav.rtt import RttEstimator


@dataclass
class Performance:
    """What is known of how one aircraft flies (None: not known)."""

    cruise_mps: float | None = None        # AIRSPEED_CRUISE / FW_AIRSPD_TRIM
    bank_limit_deg: float | None = None    # ROLL_LIMIT_DEG / FW_R_LIM
    loiter_radius_m: float | None = None   # WP_LOITER_RAD / NAV_LOITER_RAD
    rtl_radius_m: float | None = None      # RTL_RADIUS (ArduPlane; 0: WP_LOITER_RAD; PX4's Return uses NAV_LOITER_RAD)
    nav_period_s: float | None = None      # NAVL1_PERIOD / NPFG_PERIOD
    nav_damping: float | None = None       # NAVL1_DAMPING / NPFG_DAMPING
    roll_tc_s: float | None = None         # RLL2SRV_TCONST / FW_R_TC
    roll_rate_max_dps: float | None = None  # RLL2SRV_RMAX (ArduPlane; 0: no limit)
    climb_mps: float | None = None         # TECS_CLMB_MAX / FW_T_CLMB_MAX
    sink_mps: float | None = None          # TECS_SINK_MAX / FW_T_SINK_MAX
    adsb_icao_id: float | None = None      # ADSB_ICAO_ID (ArduPilot): its own ADS-B address
    observed_mps: float | None = None      # ground speed, smoothed over its fixes
    read: dict = field(default_factory=dict)   # parameter name -> value, as the aircraft sent it

    @property
    def speed_mps(self) -> float | None:
        return self.observed_mps if self.observed_mps is not None else self.cruise_mps

    @property
    def turn_rate_dps(self) -> float | None:
        """A coordinated turn at the bank limit: omega = g tan(phi) / v."""
        v, phi = self.speed_mps, self.bank_limit_deg
        if v is None or phi is None or v <= 1.0:
            return None
        return math.degrees(GRAVITY * math.tan(math.radians(min(abs(phi), 80.0))) / v)

    @property
    def response_s(self) -> float | None:
        """How long after a new target the aircraft is really turning, beyond what an aircraft
        that turns at once would take: the L1 controller's time constant, its L1 distance over
        its speed (AP_L1_Control: L1 = damping * period * v / pi, so damping * period / pi),
        plus the roll loop's (RLL2SRV_TCONST, AP_RollController). None for an aircraft that
        reports no guidance period (the kinematic Easystar turns at once)."""
        if self.nav_period_s is None or self.nav_period_s <= 0:
            return None
        damping = self.nav_damping if self.nav_damping is not None else 0.75    # AP_L1_Control default
        tc = self.roll_tc_s if self.roll_tc_s is not None else 0.5              # RLL2SRV_TCONST default
        return damping * self.nav_period_s / math.pi + max(tc, 0.0)

    @property
    def nav_gain(self) -> float | None:
        """The L1 controller's heading rate per unit sine of the heading error, 1/s: its demand
        K_L1 v^2 / L1 sin(nu) (K_L1 = 4 damping^2, L1 = damping period v / pi; AP_L1_Control::
        update_loiter's capture and update_waypoint) over v is 4 pi damping / period sin(nu),
        whatever the speed. None for an aircraft that reports no guidance period."""
        if self.nav_period_s is None or self.nav_period_s <= 0:
            return None
        damping = self.nav_damping if self.nav_damping is not None else 0.75    # AP_L1_Control default
        return 4.0 * math.pi * damping / self.nav_period_s

    @property
    def roll_lag_s(self) -> float | None:
        """The bank's first-order lag behind its demand, s (AP_RollController: RLL2SRV_TCONST),
        for an aircraft with a guidance period (so one that rolls)."""
        if self.nav_gain is None:
            return None
        return max(self.roll_tc_s if self.roll_tc_s is not None else 0.5, 0.0)   # RLL2SRV_TCONST default

    # ArduPlane's AP_TECS defaults (CLMB_MAX 5, SINK_MAX 5 m/s); PX4's FW_T_CLMB_MAX and
    # FW_T_SINK_MAX default to 5 m/s too (fw_pos_control params): what an aircraft that does
    # not say is assumed to manage
    DEFAULT_CLIMB_MPS = 5.0
    DEFAULT_SINK_MPS = 5.0

    @property
    def climb_limit(self) -> float:
        """The climb rate a target may ask of it, m/s."""
        v = self.climb_mps
        return self.DEFAULT_CLIMB_MPS if v is None or not v > 0 else float(v)

    @property
    def sink_limit(self) -> float:
        v = self.sink_mps
        return self.DEFAULT_SINK_MPS if v is None or not v > 0 else float(v)

    def observe_speed(self, mps: float) -> None:
        if mps >= 0.0 and math.isfinite(mps):
            self.observed_mps = mps if self.observed_mps is None else 0.9 * self.observed_mps + 0.1 * mps

    def as_dict(self) -> dict:
        r = (lambda x: None if x is None else round(x, 2))
        return {"cruise_mps": r(self.cruise_mps), "bank_limit_deg": r(self.bank_limit_deg),
                "loiter_radius_m": r(self.loiter_radius_m), "nav_period_s": r(self.nav_period_s),
                "observed_mps": r(self.observed_mps), "turn_rate_dps": r(self.turn_rate_dps),
                "response_s": r(self.response_s), "climb_mps": r(self.climb_mps), "sink_mps": r(self.sink_mps),
                "params": dict(self.read)}


class ParamReader:
    """Reads named parameters of one vehicle into a :class:`Performance`."""

    def __init__(self, target_system: int, target_component: int, names: dict[str, str], *,
                 rtt: RttEstimator, own_system: int = 255, own_component: int = 190,
                 timeout: float = 1.0, attempts: int = 3, into=None):
        self.target_system, self.target_component = int(target_system), int(target_component)
        self.own_system, self.own_component = int(own_system), int(own_component)
        self.names = dict(names)                  # parameter name -> field of ``perf``
        self.rtt = rtt
        self.timeout, self.attempts = float(timeout), int(attempts)
        # what the values are read into: a Performance, or another record with a ``read`` dict
        # and the named fields (groundstation.mav.fence.FenceParams)
        self.perf = into if into is not None else Performance()
        self.missing: list[str] = []
        self._pending: dict[str, tuple[int, float]] = {}   # name -> (attempts, deadline)

    @property
    def done(self) -> bool:
        return not self._pending

    def start(self, now: float) -> list:
        out = []
        for name in self.names:
            if name not in self.perf.read and name not in self.missing:
                out += self._ask(name, 1, now)
        return out

    def _ask(self, name: str, attempt: int, now: float) -> list:
        self._pending[name] = (attempt, now + self.rtt.floor(self.timeout, 2.0))
        return [mavlink.MAVLink_param_request_read_message(
            self.target_system, self.target_component, name.encode(), -1)]

    def on_message(self, msg, now: float) -> list:
        kind = msg.get_type()
        if kind not in ("PARAM_VALUE", "PARAM_ERROR") or msg.get_srcSystem() != self.target_system:
            return []
        if kind == "PARAM_ERROR" and not addressed_to(msg, self.own_system, self.own_component):
            return []
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
        name = name.rstrip("\x00")
        if name not in self.names:
            return []
        self._pending.pop(name, None)
        if kind == "PARAM_ERROR" or not math.isfinite(msg.param_value):
            if name not in self.missing:
                self.missing.append(name)
            return []
        # PARAM_VALUE is also sent unasked when the parameter changes (handle_param_set
        # notifies every channel): a new value is taken whenever it comes
        self.perf.read[name] = float(msg.param_value)
        setattr(self.perf, self.names[name], float(msg.param_value))
        return []

    def poll(self, now: float) -> list:
        out = []
        for name, (attempt, deadline) in list(self._pending.items()):
            if now < deadline:
                continue
            if attempt >= self.attempts:
                del self._pending[name]
                self.missing.append(name)
                continue
            out += self._ask(name, attempt + 1, now)
        return out


def sized(p, perfs: list[Performance], turn_cap_dps: float = 45.0):
    """The APF's parameters sized to the aircraft it is flying, fleet-wide (pure).

    * ``cpa_horizon`` (s of warning before a loss of separation) grows by the slowest
      aircraft's response time: the paper's instant-turning Easystar needed 3 s; an ArduPlane
      that needs seconds to roll in and converge on a new track must be warned that much sooner.
    * ``dtheta_max`` (the heading change one decision commands and the prediction assumes) is
      the least bank-limited turn rate g tan(bank)/v among them, never below the paper's and at
      most ``turn_cap_dps``: a target turned further than the aircraft can turn in a second
      makes its L1 controller bank to its limit at once, which is the response wanted.

    * ``nav_gain``, ``roll_tc`` and ``roll_rate_max`` (how the predictions and the coordinated
      mode's candidates turn: params.py) are the slowest aircraft's: the least L1 gain
      (``Performance.nav_gain``), times the share of it an airframe turns at (``nav_turn_eff``),
      the longest roll lag, and the least bank rate limit (RLL2SRV_RMAX; one of 0 has none), so
      that no aircraft is planned to turn faster than it can.

    Aircraft whose performance is not (yet) known change nothing; nor does a fleet of
    kinematic Easystars (no response time, 22.5 deg/s), so the paper's world is unchanged."""
    responses = [r for r in (f.response_s for f in perfs) if r is not None]
    turns = [t for t in (f.turn_rate_dps for f in perfs) if t is not None]
    gains = [g for g in (f.nav_gain for f in perfs) if g is not None]
    lags = [t for t in (f.roll_lag_s for f in perfs) if t is not None]
    roll_rates = [r for r in (f.roll_rate_max_dps for f in perfs if f.nav_gain is not None) if r and r > 0]
    changes = {}
    if gains:
        changes["nav_gain"] = float(min(gains)) * p.nav_turn_eff
        changes["roll_tc"] = float(max(lags))
        if roll_rates:
            changes["roll_rate_max"] = float(min(roll_rates))
    if responses:
        changes["cpa_horizon"] = p.cpa_horizon + max(responses)
    if turns:
        changes["dtheta_max"] = float(min(max(min(turns), p.dtheta_max), max(turn_cap_dps, p.dtheta_max)))
    return p.replace(**changes) if changes else p
