"""Every constant of the APF and of the original scoring rules, in one frozen object.

Names follow CSSE11-03 (section 4.3) so that a reader can hold the code against the paper:
``lambda_scalef`` is the paper's lambda_scalef, ``k_emitf`` its k_emitf, and so on. Derived
quantities (``d_failsafe``, ``r_turn``, ``d_loopmax`` ...) are properties, never stored, so
varying a base constant from the command line (``--param alpha=6``) moves everything that
depends on it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields


@dataclass(frozen=True)
class Params:
    # --- the aircraft (section 2; the Easystar at 25 mph) -------------------------------
    d_onesec: float = 11.176          # metres flown in one second at constant speed
    dtheta_max: float = 22.5          # deg: largest heading change in one second (4.3.1)
    decision_hz: float = 1.0          # the paper's and the original simulator's rate

    # --- zones (section 2, 4.4) and the waypoint rule of the original coordinator ---------
    d_collision: float = 12.0         # "potential collision": both aircraft are deleted
    d_conflict: float = 24.0          # conflict zone
    d_thres: float = 12.0             # a waypoint is reached within this distance (4.3.5)

    # --- field extent (4.3.1, d_fmax) ----------------------------------------------------
    alpha: float = 5.0                # field size in collision-zone radii
    lambda_scalef: float = 2.0        # stretches the field ahead of the emitter
    lambda_scaleb: float = 1.25       # shrinks it behind

    # --- emitted force r(theta) (4.3.1) ---------------------------------------------------
    q_uav: float = 80.0
    k_emitf: float = 1.5
    k_emitb: float = 1.0
    gamma: float = 4.0
    f_failsafe: float = 9999.0
    t_failsafe: float = 2.5           # s: d_failsafe is the distance flown in 2.5 s

    # --- felt force s(theta, phi_rep) (4.3.1) ---------------------------------------------
    beta_feelf: float = 1.0           # a push from ahead is felt fully
    beta_feelb: float = 0.5           # one from behind at half

    # --- attraction (4.3.1) ---------------------------------------------------------------
    f_attr: float = 100.0             # |F_attr|, constant

    # --- deadlock (4.3.2) -----------------------------------------------------------------
    deadlock_eps: float = 1e-4        # |unit(F_attr) + unit(F_rep)| below this (original code: 1e-4)
    deadlock_turn: float = 15.0       # deg to the right

    # --- right-hand rule (4.3.3); theta < 0 is the emitter's left ---------------------------
    rhr_theta_lo: float = -135.0      # U_i is to the left of U_k: theta in [lo, 0]
    rhr_theta_near: float = -25.0     # theta in [near, 0]: decide by the crossing geometry
    rhr_theta_parallel: float = -90.0 # exception (a): waypoint to the left and theta < this
    rhr_phi_lo: float = -180.0        # the repulsion turns U_i left: phi_rep in [lo, hi]
    rhr_phi_hi: float = -90.0
    # Exception (b): passing in front of U_k is safe when U_i reaches the crossing point of
    # the two paths first, by at least this many seconds of flight (2.5 s = d_failsafe).
    t_front_margin: float = 2.5

    # --- priorities (4.3.4) ---------------------------------------------------------------
    k_priority: float = 4.5           # d_priority = k_priority * d_onesec
    p_mult: float = 1.2               # a priority aircraft's field is expanded by this

    # --- looping (4.3.5) ------------------------------------------------------------------
    # At a 1 Hz update the loop is a hexadecagon, not a circle; its centre lies 101.25 deg
    # off the bearing (90 deg plus half the 22.5 deg exterior angle).
    loop_centre_angle: float = 101.25

    # --- tuned policy (not in the paper). Each idea is switched by its own field so that its
    # effect can be measured alone; see apf.tuned_pair_forces for what each does.
    cpa_horizon: float = 3.0          # s: warning time before the loss of separation
    cpa_d_safe: float = 44.0          # m: a predicted miss under this is a threat
    cpa_d_bias: float = 4.0           # m: a miss this small has no side: turn right (0: off)
    q_cpa: float = 2000.0             # force at zero miss and zero time to go
    cpa_urgency_exp: float = 1.0      # how steeply the force grows as the encounter nears
    tuned_cpa: bool = True            # act on the closest point of approach, not the present range
    tuned_tlos: bool = True           # time the horizon to the loss of separation, not to the CPA
    tuned_reciprocal: bool = True     # push along the miss vector (both widen the same miss)
    tuned_rhr: bool = False           # right-hand rule when neither reaches the crossing first
    rhr_t_tie: float = 2.0            # s: arrival times at the crossing closer than this tie
    rhr_stand_on: float = 0.0         # the stand-on aircraft's share of its force in a tie (0: holds course)
    tuned_closing: bool = False       # scale the field by closing speed
    tuned_priority: bool = True       # priority halves lower-priority pushes instead of ignoring
    tuned_loop_straight: bool = True  # loop fix: fly straight instead of a repulsive waypoint
    # the push from an aircraft that will not manoeuvre (not ours to command: ADS-B traffic, a
    # lost track, one taking off or landing) is multiplied by this: the reciprocal miss is
    # shared by two aircraft that both turn, and against one that holds its path the
    # receiver alone must open all of it (1: as from any other)
    tuned_unyielding: float = 2.0

    # --- the third dimension (issue 19; not in the paper, whose world is flat at 400 ft) ------
    # A pair is a threat only when its vertical separation, predicted over the warning horizon
    # at the vertical closure rate, also falls under d_vertical (apf.vertical_threat). 40 m: over
    # the 3-D conflict cylinder's half-height (h_conflict, 24 m) by the altitude-hold error of
    # two aircraft (ArduPlane SITL holds +-5 m in turns, tests/data/sitl), and well under the
    # 70 m between the layers of issue 19's fleet. The analogues: ArduPilot AP_Avoidance's
    # AVD_F_DIST_Z, PX4's NAV_TRAFF_A_VER.
    d_vertical: float = 40.0
    # m/s: a track's vertical uncertainty grows at this rate with the age of its fix (the
    # vertical pad): ArduPlane's default TECS_CLMB_MAX = TECS_SINK_MAX = 5 m/s, the fastest its
    # height demand may move (AP_TECS::_update_height_demand)
    vz_max: float = 5.0
    # The 3-D zones for scoring (separation.close_pairs): the paper's radii as cylinders, a
    # conflict or collision only when the vertical separation is also under these. Why not
    # ASTM F3442's ratios (well clear 2000 ft / 250 ft, NMAC 500 ft / 100 ft: 1/8 and 1/5):
    # scaled to 24 m and 12 m they give 3 m and 2.4 m, under a small UAV's own altimetry error
    # (GPS/baro, several metres), so two aircraft at one nominal altitude would be scored apart
    # by noise. The cylinder of the paper's radii contains the paper's sphere: it never scores a
    # flat-world conflict or collision as none, and an aircraft 70 m above another is neither.
    h_conflict: float = 24.0
    h_collision: float = 12.0
    # vertical resolution (avoid.plan.plan, --resolve vertical|both): each aircraft of a pair is
    # sent resolve_dz above (the higher) or below (the lower) its mission altitude, the target
    # led at most resolve_lead_s of its climb or sink rate ahead of where it is (2.8 s at 5 m/s:
    # 14 m, under ArduPlane's ALT_SLOPE_MIN of 15 m, so a descent is flown at once, not sloped).
    # A climb is slower to open a miss than a turn (TECS lags by its TECS_TIME_CONST, 5 s), so
    # the threats it answers are looked for resolve_horizon_s further ahead than the turn's.
    resolve_dz: float = 25.0
    # m above home: the floor of a target for an aircraft whose mission names no en-route
    # altitude (else its lowest en-route waypoint's), and the height below which one that took
    # off on its mission is still climbing, not en route (groundstation.mav.phase)
    alt_safe: float = 50.0
    resolve_lead_s: float = 2.8
    resolve_horizon_s: float = 8.0
    # --- coordinated policy (not in the paper; issue 17, groundstation/avoid/coordinated.py). The
    # service sees and commands every aircraft, so it picks one manoeuvre per aircraft jointly
    # for each cluster of predicted conflicts, checked against everyone's predicted flight.
    coord_horizon: float = 12.0       # s of flight each candidate is predicted over
    coord_dt: float = 1.0             # s per prediction step (the 1 Hz world's decision period)
    coord_d_safe: float = 34.0        # m: a predicted separation under this costs (conflict zone 24 + margin)
    coord_offset_step: float = 22.5   # deg between candidate headings (one 1 Hz maximum turn)
    coord_offset_n: int = 4           # candidate headings on each side of the present one
    coord_t_return: float = 5.0       # s a returning candidate holds its heading, then flies to its waypoint (0: none)
    coord_w_collision: float = 1000.0 # cost of a predicted step inside the collision zone (12 m)
    coord_w_conflict: float = 50.0    # cost of a predicted step inside the conflict zone (24 m)
    coord_w_sep: float = 5.0          # cost of a step at zero separation on the margin's quadratic ramp to coord_d_safe
    coord_w_progress: float = 2.0     # cost of the horizon's whole flight lost to the waypoint
    coord_w_stability: float = 0.5    # cost of reversing last decision's target bearing (180 deg)
    coord_w_lost: float = 0.5         # weight of the same costs if the next command is lost (0: off)
    coord_t_lost: float = 1.0         # s a lost command leaves the aircraft on its last commanded bearing
    # live: coord_d_safe grows by this share of the distance the fastest aircraft flies in the
    # link's reaction time (core.picture.picture: a round trip, more with loss): what it may do
    # unseen before a correction lands (0 in the 1 Hz world, which has no link)
    coord_react_margin: float = 0.75
    coord_exhaustive: int = 3         # clusters of up to this many aircraft are searched exhaustively
    coord_sweeps: int = 4             # iterated best-response sweeps over a larger cluster
    coord_budget: float = 3e7         # pair x candidate x candidate x step evaluations per tick; then tuned
    coord_continuous: bool = True     # closest approach between prediction steps too, not only at them

    # --- the fence (issue of the envelope; core.acting.Acting.breaches): an aircraft predicted to
    # leave its envelope on its own mission within this many seconds raises an alert, in steps
    # of fence_predict_dt (ArduPlane's own breach check, Plane::fence_check, looks at now only)
    fence_predict_s: float = 20.0
    fence_predict_dt: float = 2.0
    # the prediction ends where the aircraft comes within this many seconds of flight of its
    # waypoint: there its autopilot turns for the next leg (core.acting.Acting._predicted_exit)
    fence_predict_arrive_s: float = 2.0
    # A guided target near a fence lies at most this far off the aircraft's heading. Beyond it the
    # way the aircraft turns is a near thing: ArduPlane's L1 turns the shorter way to the target
    # (the sign of Nu, AP_L1_Control::update_loiter), and past 0.9 pi keeps its last turn
    # (_prevent_indecision), so a target nearly behind it is flown either way; the prediction
    # took one, and an aircraft 110 m from the edge (fake launch) turned the other into it. 135:
    # 162 deg less a second of the top turn rate (26 deg/s on SITL), for the heading to move on.
    fence_ask_max: float = 135.0
    # m beyond FENCE_MARGIN a coordinated candidate's predicted flight must keep from the fence
    # to be planned, or half the room the aircraft has now if less (one flying along the edge may
    # still come a little nearer it to avoid traffic): the turn model's error against
    # ArduPlane's flight. On SITL a candidate predicted to keep 4.3 m from the edge at 29 m/s (an
    # aircraft at its climb-out speed) took its aircraft 3 m out. The target check every mode
    # sends by (envelope.inside_bearings) keeps FENCE_MARGIN alone: with the clearance there too,
    # tuned's collisions 5 s or more after the fence enable rose from 57 to 81 over twelve fake
    # launches, its bearings near an edge refused more often.
    fence_flight_clearance: float = 15.0
    # Fence edges and exclusion zones repel as static obstacles do in the APF literature
    # (Khatib's obstacle potential; apf.wall_forces): an aircraft the traffic is steering feels,
    # within wall_reach_s of flight of its envelope's nearest boundary, a push against the part
    # of the traffic's push that points into it: that part times wall_gain x (reach - room) /
    # reach, at most all of it (2: cancelled from half the reach in; the push then slides along
    # the edge and the aircraft stands on, while the other of the pair gives way), whatever the
    # mode's force scale. An aircraft nothing repels feels no wall: its mission is its
    # autopilot's, and no wall takes it.
    wall_reach_s: float = 6.0
    wall_gain: float = 2.0
    # --- the hand-back (not in the paper: it has no AUTO; avoid.plan.plan, coordinated.
    # mission_separation). A held aircraft with nothing acting on it for hold_s goes back to its
    # mission only if that mission, flown from where it is predicted to be, stays this far from
    # every other aircraft's predicted flight over this horizon. Released into a conflict it is
    # re-taken a mode change later, a round trip and more on a lossy link, while its AUTO leg
    # turns it; at 500 ms / 30 % half of all hand-backs were re-taken within 10 s (issue 17).
    # Both exceed what takes an aircraft (coordinated: a conflict inside coord_d_safe within
    # coord_horizon), so a released aircraft is not taken again by the next decision or the one
    # after; live, handback_d_safe grows with the link as coord_d_safe does (core.picture.picture).
    handback_horizon: float = 20.0    # s of mission flight checked (0: no check)
    # the 1 Hz world's count of needless interventions (simlink.world.sim): an aircraft taken
    # (repelled, having not been) whose pair, both flown on from that second with no avoidance
    # for this long, would not have come within d_conflict. A minute: far longer than any mode
    # looks ahead (coord_horizon, handback_horizon), short of a chance meeting later in the missions
    needless_horizon: float = 60.0
    handback_d_safe: float = 40.0     # m: the separation it must keep (coord_d_safe 34 + 6 of hysteresis)

    # --- the live airframe's turn (not in the paper; groundstation/avoid/predict.py) ---------------
    # 0 in the 1 Hz world, whose heading snaps up to dtheta_max at once; set by
    # performance.sized from the parameters the aircraft report. ArduPlane's L1 controller asks
    # a lateral acceleration K_L1 v^2 / L1 sin(nu) with K_L1 = 4 damping^2 and L1 = damping
    # period v / pi (AP_L1_Control::update_loiter's capture, update_waypoint), so its heading
    # rate is (4 pi damping / period) sin(nu), nu the heading error clipped to +-90 deg; the
    # bank follows its demand as a first-order lag of RLL2SRV_TCONST
    # (AP_RollController::_get_rate_out). The picture's prediction and the coordinated mode's
    # candidates fly by that law, its rate capped at dtheta_max (the bank-limited rate).
    nav_gain: float = 0.0             # 1/s: heading rate per unit sine of the heading error (0: at once)
    # The heading rate an airframe achieves for the bank it flies, as a share of a coordinated
    # level turn's g tan(bank) / v: performance.sized scales the L1 law's gain by it. SITL's
    # plane turns at about 0.74 of it (the fake ArduPlane's SIM_TURN_EFF, fitted to
    # tests/data/sitl: simlink/fake/airframe.py). At 1 the model swung 80 m in a reversal at
    # 22 m/s where SITL swung 117 m; at 0.74, 107 m (python -m tests.turn_model). A real
    # airframe may turn better; a lower share predicts the wider swing, the safe side at a fence.
    nav_turn_eff: float = 0.74
    roll_tc: float = 0.0              # s: the turn rate's first-order lag behind its demand (0: none)
    # deg/s: the bank's own rate limit (ArduPlane's RLL2SRV_RMAX, AP_RollController::_get_rate_out;
    # 0: none), through which the turn rate changes no faster (predict.rate_change_limit);
    # set by performance.sized. SITL's plane.parm has 90.
    roll_rate_max: float = 0.0
    turn_sub_dt: float = 0.25         # s per integration sub-step of the lagged turn (0.1 closes on the oracle no nearer)

    # --- latency compensation in the live service (not in the paper) -----------------------
    latency_horizon_gain: float = 1.0 # look this many reaction times further ahead (tuned)

    # --- the operator's alerts (not in the paper; groundstation/avoid/alerts.py) ------------------
    # Graded as ASTM F3442 / DO-365 grade a detect-and-avoid alert: preventive (advisory),
    # corrective (warning), and resolution (here: the service is commanding). A level is raised
    # by the predicted miss at the closest point of approach (both flying straight on) falling
    # under a distance, within a time to that point. The distances are seconds of flight at
    # the faster aircraft's speed, never less than the paper's zones, so that a 22 m/s ArduPlane
    # is warned as early, in seconds, as the 11 m/s Easystar.
    alert_advisory_tau: float = 20.0  # s to the CPA within which a near miss is advised
    alert_warning_tau: float = 10.0   # s to the CPA within which a loss of separation is warned
    alert_advisory_miss_s: float = 4.0  # advisory: miss under this many seconds of flight...
    alert_advisory_miss_m: float = 48.0 # ...and never under this (twice the conflict zone)
    alert_warning_miss_s: float = 2.0   # warning: miss under this many seconds of flight...
    alert_warning_miss_m: float = 24.0  # ...and never under the conflict zone (d_conflict)
    alert_hysteresis: float = 1.25    # a level clears only outside its thresholds times this
    alert_min_dwell_s: float = 3.0    # a level is held this long before it may step down
    alert_cleared_report_s: float = 5.0  # COLLISION with threat level NONE this long after a clear

    # ------------------------------------------------------------------------------------
    @property
    def tuned_reach(self) -> float:
        """Farthest pair the tuned policy looks at: closing at twice the speed over the horizon."""
        return 2.0 * self.d_onesec * self.cpa_horizon + self.cpa_d_safe

    @property
    def d_failsafe(self) -> float:
        return self.t_failsafe * self.d_onesec

    @property
    def d_priority(self) -> float:
        return self.k_priority * self.d_onesec

    @property
    def r_turn(self) -> float:
        """s = r * theta with s = d_onesec and theta = dtheta_max (4.3.5): about 28.46 m."""
        return self.d_onesec / math.radians(self.dtheta_max)

    @property
    def r_hexadecagon(self) -> float:
        """Circumradius of the polygon flown at one maximum turn a second (28.64 m)."""
        n = 360.0 / self.dtheta_max
        return self.d_onesec / (2.0 * math.sin(math.pi / n))

    @property
    def d_loopmax(self) -> float:
        return 2.0 * self.r_turn - self.d_thres

    @property
    def r_unreachable(self) -> float:
        return self.r_turn - self.d_thres

    @property
    def d_front_margin(self) -> float:
        return self.t_front_margin * self.d_onesec

    @property
    def field_reach_max(self) -> float:
        """The farthest any emitter's field reaches (ahead, expanded by priority)."""
        return self.alpha * self.d_onesec * max(self.lambda_scalef, self.lambda_scaleb) * max(1.0, self.p_mult)

    # ------------------------------------------------------------------------------------
    def replace(self, **changes) -> "Params":
        return dataclasses.replace(self, **changes)

    def with_overrides(self, assignments: list[str] | None) -> "Params":
        """Apply ``name=value`` strings from a command line; unknown names are an error."""
        if not assignments:
            return self
        known = {f.name: f for f in fields(self)}
        changes = {}
        for text in assignments:
            name, sep, value = text.partition("=")
            name = name.strip()
            if not sep or name not in known:
                raise ValueError(
                    f"--param {text!r}: expected NAME=VALUE with NAME one of: {', '.join(sorted(known))}"
                )
            kind = type(getattr(self, name))
            try:
                changes[name] = kind(value) if kind is not bool else value.lower() in ("1", "true", "yes", "on")
            except ValueError:
                raise ValueError(f"--param {text!r}: {value!r} is not a {kind.__name__}") from None
        return self.replace(**changes)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


PAPER = Params()
