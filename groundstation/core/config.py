"""What the sans-IO core decides by: the avoidance, the policy, the timings of its machines.

The shell's own settings (links, files, the page, the exit) are
:class:`groundstation.shell.service.ServiceConfig`, a subclass: the core reads none of them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from groundstation.avoid import policy
from groundstation.avoid.params import PAPER, Params
from groundstation.mav.commands import CommandForm

POLICIES = ("intervene", "steer")
# horizontal: turn (the APF's bearing, the target at the altitude flown); vertical: keep to the
# mission's course and climb or descend; both: turn and climb or descend
RESOLVE = ("horizontal", "vertical", "both")
COMMAND_FORMS = tuple(f.value for f in CommandForm)


@dataclass
class Config:
    tick_hz: float = 1.0
    # at most one new target per aircraft this often, whatever tick_hz (the paper's 1 Hz command
    # rate): faster decisions refine what the next command carries, they do not flood the link
    # or supersede a command still on its way (the start of a hold goes at once)
    command_interval_s: float = 1.0
    avoidance: str = "tuned"
    policy: str = "intervene"
    command: str | None = None      # None: each autopilot's own default form (mav/profiles.py)
    sysid: int = 255
    compid: int = 190
    # a groundstation.shell.course.Course, or None: its routes are the aircraft's missions 1..n
    course: object | None = None
    compensate: bool = True
    hold_s: float = 3.0             # intervene: stay in GUIDED this long after the last repulsion
    lookahead_s: float = 15.0      # s of flight to the target: far beyond the loiter capture (2 r_turn)
    # near a fence the target is brought in on its bearing, to no nearer than this many loiter
    # radii plus a command interval of flight, before its bearing is turned (Acting.target_min)
    lookahead_min_radii: float = 2.0
    fence_clearance_m: float = 25.0  # m a guided target keeps from the fence beyond FENCE_MARGIN
    # m a held aircraft's mission, flown from here, must keep from the fence beyond FENCE_MARGIN
    # to be handed back (Acting.mission_exits): the turn model has no roll-rate limit, and on SITL
    # an aircraft handed back 89 m from an edge, rolling out of a left turn into a right one, flew
    # a second on before turning and breached 5 s later where the hand-back's prediction had none
    handback_fence_clearance_m: float = 25.0
    # m/s: a fix this fast newer than a disarmed HEARTBEAT says airborne (Track.flying); below
    # any fixed wing's stall, above a walk or a taxi
    flying_speed: float = 6.0
    lost_timeout: float = 3.0       # MAVSDK declares a vehicle lost ~3 s after its last HEARTBEAT
    forget_after: float = 20.0      # a lost track is still avoided this long at its prediction
    params: Params = field(default_factory=lambda: PAPER)
    download_missions: bool = True  # and each aircraft's fence (groundstation.mav.fence)
    fence_refresh_s: float = 30.0   # the fence downloaded again this often (a change is announced to nobody)
    redundancy: int | None = None   # copies of each command; None: from each link's loss (copies_for_loss)
    telemetry_hz: float = 4.0       # GLOBAL_POSITION_INT rate asked of every aircraft (0: ask nothing)
    size_to_aircraft: bool = True   # size the APF's horizon and turn to each aircraft's performance
    standby: bool = False           # start as the standby: track and log, command nothing
    peer_listen_s: float = 2.0      # listen this long (from the first aircraft heard) for an active peer before commanding
    peer_timeout_s: float = 3.0     # an active peer silent this long is gone: the standby takes over
    beacon_hz: float = 2.0          # TIMESYNC requests a second: the round trip, and behind MAVProxy our sign of life (peers.py)
    nonce: int | None = None        # tie-break between two services started together (random if None)
    route_quiet_s: float = 2.0      # a sysid's route moves to a continuing stream only after this silence
    route_doubt_s: float = 5.0      # an aircraft two sources claim is not commanded until this long after
    signing_key: bytes | None = None  # MAVLink 2 signing (groundstation.mav.signing): we sign, and check
    decision_answer_s: float = 10.0  # a decision's command unanswered this long is logged as such
    require_signing: bool = False   # with a key: ignore every frame from an aircraft not signed with it
    resolve: str = "horizontal"     # how a threat is resolved: turn, climb/descend, or both (RESOLVE)
    alt_floor: float | None = None  # m above home: no guided target below (vertical resolution)
    alt_ceiling: float | None = None  # m above home: none above
    # own aircraft heard as ADS-B traffic (groundstation.core.ownship): ICAO address -> sysid,
    # and the agreement that merges one without: within adsb_own_m and adsb_own_mps for adsb_own_s
    adsb_own: dict | None = None
    adsb_own_m: float = 30.0
    adsb_own_mps: float = 3.0
    adsb_own_s: float = 3.0

    def check(self) -> None:
        if self.avoidance not in policy.MODES:
            raise ValueError(f"--avoidance {self.avoidance!r}: choose one of {', '.join(policy.MODES)}")
        if self.policy not in POLICIES:
            raise ValueError(f"--policy {self.policy!r}: choose one of {', '.join(POLICIES)}")
        if self.command is not None and self.command not in COMMAND_FORMS:
            raise ValueError(f"--command {self.command!r}: choose one of {', '.join(COMMAND_FORMS)}")
        if self.require_signing and not self.signing_key:
            raise ValueError("--require-signing needs --signing-key")
        if self.resolve not in RESOLVE:
            raise ValueError(f"--resolve {self.resolve!r}: choose one of {', '.join(RESOLVE)}")
        for name, v in (("--alt-floor", self.alt_floor), ("--alt-ceiling", self.alt_ceiling)):
            if v is not None and not math.isfinite(v):
                raise ValueError(f"{name} {v!r}: give metres above home")
        if self.alt_floor is not None and self.alt_ceiling is not None and self.alt_floor >= self.alt_ceiling:
            raise ValueError(f"--alt-floor {self.alt_floor:g} must be below --alt-ceiling {self.alt_ceiling:g}")
