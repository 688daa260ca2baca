"""The artificial potential field of CSSE11-03 section 4.3, array-at-a-time over the fleet.

Pure: fleet arrays and the looping state in, commanded bearings and the new state out. No
sockets, no clocks. Every constant comes from :class:`groundstation.avoid.params.Params`.

Conventions (the paper's, made explicit):

* bearings are compass degrees (0 = north, clockwise);
* ``theta`` is the angle from the emitter U_k's bearing to the position of the receiver U_i,
  wrapped to (-180, 180]; negative means U_i is on U_k's left;
* ``phi_rep`` is the angle from U_i's bearing to the repulsive force U_k exerts on it (a force
  points from U_k to U_i); negative means the force pushes U_i to its left;
* ``phi_attr`` is the angle from U_i's bearing to its waypoint.

The neighbour search is a radius query on a k-d tree: a field never reaches farther than
``Params.field_reach_max`` (plus any uncertainty pad), so only those pairs are formed. The
arithmetic then runs once over the array of candidate pairs, and the forces are summed per
receiver with ``bincount``. Cost: O(n log n + pairs).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from groundstation.avoid.envelope import walls
from groundstation.avoid.fleet import APFState, Fleet
from groundstation.avoid.geo import compass, wrap180
from groundstation.avoid.params import Params

# the fields this module computes; policy.MODES adds coordinated, which builds on tuned
FIELDS = ("none", "paper", "tuned")


@dataclass
class Decision:
    bearing: np.ndarray           # commanded compass bearing per row
    turn: np.ndarray              # the clamped heading change, degrees (+ right)
    f_rep: np.ndarray             # (n, 2) repulsive force east/north after every rule
    threat: np.ndarray            # row of the strongest emitter acting on each row, -1 if none
    threat_dist: np.ndarray       # its distance, metres (nan if none)
    n_emitters: np.ndarray        # how many emitters act on each row
    priority: np.ndarray          # bool: within d_priority of its waypoint (4.3.4)
    deadlock: np.ndarray          # bool: the 15 deg right turn was applied (4.3.2)
    looping: np.ndarray           # bool: the waypoint is repulsive (4.3.5); the new state
    mirrored: np.ndarray          # how many pair forces the right-hand rule mirrored (4.3.3)
    # coordinated only (groundstation.avoid.coordinated): the manoeuvre chosen per row
    target: np.ndarray | None = None      # target bearing held, nan: fly to the waypoint
    hold: np.ndarray | None = None        # s from now the target is held, then the waypoint (inf: all the horizon)
    min_sep: np.ndarray | None = None     # predicted closest approach to any other row over the horizon, m
    cluster: np.ndarray | None = None     # conflict cluster of the row, -1 if none
    degraded: np.ndarray | None = None    # bool: the compute budget ran out; the row flies tuned's bearing
    timed_out: bool = False               # the wall-clock deadline (not the work budget) degraded rows

    def state(self) -> APFState:
        n = len(self.bearing)
        return APFState(looping=self.looping.copy(),
                        target=np.full(n, np.nan) if self.target is None else self.target.copy(),
                        hold=np.zeros(n) if self.hold is None else self.hold.copy(),
                        commanded=self.bearing.copy())

    @property
    def repelled(self) -> np.ndarray:
        """Rows on which a repulsive force acts this decision."""
        return self.n_emitters > 0


def candidate_pairs(x: np.ndarray, y: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Every ordered pair (receiver, emitter) closer than ``radius``: both directions."""
    n = len(x)
    if n < 2:
        e = np.zeros(0, dtype=np.intp)
        return e, e
    tree = cKDTree(np.column_stack([x, y]))
    pairs = tree.query_pairs(r=radius, output_type="ndarray")
    if len(pairs) == 0:
        e = np.zeros(0, dtype=np.intp)
        return e, e
    a, b = pairs[:, 0], pairs[:, 1]
    return np.concatenate([a, b]), np.concatenate([b, a])


def vertical_threat(fleet: Fleet, recv, emit, p: Params) -> np.ndarray:
    """Which pairs are close enough vertically to be threats at all (issue 19).

    The vertical separation is predicted over the warning horizon (``cpa_horizon``) at the
    pair's vertical closure rate: the least ``|dz + dvz t|`` for t in [0, horizon] must be under
    ``d_vertical`` widened by both aircraft's vertical pads. So the threshold grows with the
    closure rate (two aircraft 60 m apart closing at 10 m/s are a threat, the same pair holding
    altitude is not). A held aircraft's planned altitude (``z_plan``: its mission altitude, where
    the hand-back will return it) is tested too: the separation a vertical resolution gave a
    pair does not end the encounter while the pair still threatens horizontally. Without
    altitudes (the paper's flat world) every pair is a vertical threat."""
    if fleet.z is None:
        return np.ones(len(recv), bool)
    z, vz = fleet.z, fleet.vz
    dz = z[recv] - z[emit]
    dvz = vz[recv] - vz[emit]
    end = dz + dvz * p.cpa_horizon
    crosses = np.sign(dz) != np.sign(end)
    least = np.where(crosses, 0.0, np.minimum(np.abs(dz), np.abs(end)))
    limit = p.d_vertical + fleet.pad_z[recv] + fleet.pad_z[emit]
    zp = np.where(np.isfinite(fleet.z_plan), fleet.z_plan, z)
    planned = np.abs(zp[recv] - zp[emit])
    return (least < limit) | (planned < p.d_vertical)


def field_extent(theta_deg, p: Params):
    """d_fmax(theta), 4.3.1: longer ahead of the emitter (theta = 0) than behind."""
    half = (p.lambda_scalef - p.lambda_scaleb) / 2.0
    return p.alpha * p.d_onesec * ((p.lambda_scalef - half) + half * np.cos(np.radians(theta_deg)))


def emitted_force(d, d_fmax, theta_deg, p: Params):
    """r(theta), 4.3.1: zero outside the field, F_failsafe inside d_failsafe, else linear in d."""
    half = (p.k_emitf - p.k_emitb) / 2.0
    linear = p.q_uav * ((p.k_emitf - half) + half * np.cos(np.radians(theta_deg))) * (d_fmax - d) / (p.gamma * p.alpha)
    return np.where(d > d_fmax, 0.0, np.where(d <= p.d_failsafe, p.f_failsafe, linear))


def felt_factor(phi_rep_deg, p: Params):
    """The factor of s(theta, phi_rep), 4.3.1: 1 for a push from ahead, beta_feelb from behind."""
    half = (p.beta_feelf - p.beta_feelb) / 2.0
    return (p.beta_feelf - half) - half * np.cos(np.radians(phi_rep_deg))


def passes_in_front_safely(xi, yi, hi, xk, yk, hk, p: Params):
    """Exception (b) of the right-hand rule, 4.3.3, decided from the crossing geometry.

    The paper (and the original code) compare ``c - b``, a difference of two great-circle
    distances in metres, with ``-phi_rep - 90``, an angle in degrees: dimensionally
    meaningless. What the test is aiming at is whether U_i, nearly dead ahead of U_k, can
    cross U_k's path in front of it. We decide that directly: with both flying straight at the
    same speed, ``b`` and ``c`` are U_i's and U_k's distances to the crossing point of their
    paths; U_i passes in front safely when it gets there first with a lead ``c - b`` of at
    least ``d_front_margin`` (2.5 s of flight, the failsafe distance), so that it is clear of
    the point before U_k's collision zone reaches it. When the paths do not cross ahead of
    both, U_i is not cutting across U_k's nose, and no right turn is forced.
    """
    ui_x, ui_y = np.sin(np.radians(hi)), np.cos(np.radians(hi))
    uk_x, uk_y = np.sin(np.radians(hk)), np.cos(np.radians(hk))
    rx, ry = xk - xi, yk - yi
    det = ui_x * uk_y - ui_y * uk_x
    ok = np.abs(det) > 1e-9
    safe_det = np.where(ok, det, 1.0)
    b = (rx * uk_y - ry * uk_x) / safe_det      # U_i's distance to the crossing point
    c = (rx * ui_y - ry * ui_x) / safe_det      # U_k's
    crosses_ahead = ok & (b >= 0) & (c >= 0)
    return ~crosses_ahead | (c - b >= p.d_front_margin)


def paper_pair_forces(fleet: Fleet, recv, emit, d, priority, d_dest, phi_attr, p: Params):
    """The paper's felt force of every emitter on every receiver (4.3.1, 4.3.3, 4.3.4).

    Returns (s, force bearing, mirrored) per pair.
    """
    x, y, h = fleet.x, fleet.y, fleet.heading
    dx, dy = x[recv] - x[emit], y[recv] - y[emit]
    brg_ki = compass(dx, dy)                        # the direction the force points, U_k -> U_i
    theta = wrap180(brg_ki - h[emit])
    phi_rep = wrap180(brg_ki - h[recv])

    # 4.3.4: a priority aircraft's field is expanded by p_mult; a priority aircraft feels only
    # aircraft of higher priority (closer to their own waypoints; ties broken by row).
    d_fmax = field_extent(theta, p) * np.where(priority[emit], p.p_mult, 1.0) + fleet.pad[emit]
    higher = priority[emit] & ((d_dest[emit] < d_dest[recv]) | ((d_dest[emit] == d_dest[recv]) & (emit < recv)))
    ignored = priority[recv] & ~higher

    r = emitted_force(d, d_fmax, theta, p)
    r = np.where(ignored, 0.0, r)
    s = r * felt_factor(phi_rep, p)

    # 4.3.3, the right-hand rule: U_i left of U_k, the repulsion turning U_i left across U_k's
    # nose -> mirror the force across U_i's bearing so that it turns right, behind U_k.
    left_of_k = (theta >= p.rhr_theta_lo) & (theta <= 0.0)
    turns_left = (phi_rep >= p.rhr_phi_lo) & (phi_rep <= p.rhr_phi_hi)
    candidate = (s > 0) & left_of_k & turns_left
    exc_parallel = (phi_attr[recv] <= 0.0) & (theta < p.rhr_theta_parallel)     # exception (a)
    near = theta >= p.rhr_theta_near
    front_ok = np.zeros(len(recv), bool)
    sel = candidate & near
    if sel.any():
        front_ok[sel] = passes_in_front_safely(x[recv][sel], y[recv][sel], h[recv][sel],
                                               x[emit][sel], y[emit][sel], h[emit][sel], p)
    mirror = candidate & ~exc_parallel & ~(near & front_ok)
    force_brg = h[recv] + np.where(mirror, -phi_rep, phi_rep)

    return s, force_brg, mirror


def tuned_pair_forces(fleet: Fleet, recv, emit, d, priority, d_dest, p: Params):
    """The tuned policy's pair forces: the field acts on where the intruder will be.

    Every idea is switched by a ``Params`` field so its effect can be measured alone (see the
    tuned section of ``params.py``):

    * ``tuned_cpa``: closest point of approach, both flying straight at their speeds. A pair is
      a threat when its predicted miss ``d_cpa`` is under ``cpa_d_safe`` and the encounter is
      within ``cpa_horizon`` seconds. Off: the field acts on the present range (t = 0).
    * ``tuned_tlos``: the horizon is measured to the loss of separation (the range first
      falling under ``cpa_d_safe``), not to the CPA. A slowly converging pair (a shallow
      crossing closes at a few m/s) has its CPA far off but loses separation soon; timing it
      by the CPA notices it too late for a 22.5 deg/s turn to open the miss.
    * ``tuned_reciprocal``: the push is along the miss vector (the receiver's position relative
      to the emitter at the CPA), so the two aircraft of a pair are pushed in opposite
      directions along the same line and widen the same miss. Off: along the present range.
    * ``cpa_d_bias``: a miss under this (head-on: no side to choose by) is resolved to each
      aircraft's right (0 switches it off).
    * ``tuned_rhr``: the right-hand rule decided by time to the crossing point: when the paths
      cross ahead of both and neither reaches the point ``rhr_t_tie`` s before the other (the
      miss vector's side is then a coin toss), the aircraft with the other on its right gives
      way, turning right to pass behind, and the other stands on (its push scaled by
      ``rhr_stand_on``). When one clearly arrives first, the miss vector already sends the
      later one behind. Measured on missions/matrix it adds collisions (see the issue's note),
      so it is off by default: the two aircraft no longer act on the same miss vector, and a
      tie that flips between seconds sends them back and forth.
    * ``tuned_closing``: the force scaled by closing speed (a fast head-on pushes harder than
      a slow overtake).
    * ``tuned_priority``: an aircraft near its waypoint (4.3.4) halves, never ignores, pushes
      from lower-priority ones; the order is strict (ties by row), so it cannot deadlock.
    * ``tuned_unyielding``: the push from an aircraft we do not command (it will not turn) is
      multiplied, since the receiver alone must open the miss.

    Diverging pairs (range opening) feel nothing outside d_failsafe: there is nothing left to
    resolve. Inside d_failsafe the paper's failsafe force applies regardless.
    """
    x, y, h = fleet.x, fleet.y, fleet.heading
    v = np.full(len(fleet), p.d_onesec) if fleet.speed is None else fleet.speed
    hr, he = np.radians(h[recv]), np.radians(h[emit])
    vrx = v[recv] * np.sin(hr) - v[emit] * np.sin(he)
    vry = v[recv] * np.cos(hr) - v[emit] * np.cos(he)
    rx, ry = x[recv] - x[emit], y[recv] - y[emit]
    vv = vrx * vrx + vry * vry
    rv = rx * vrx + ry * vry                       # < 0 while the range is closing
    moving = vv > 1e-9
    d_safe = p.cpa_d_safe + fleet.pad[emit]
    if p.tuned_cpa:
        # with the loss-of-separation horizon the CPA itself may lie beyond it (slow closers)
        t_cpa = np.where(moving, np.maximum(-rv / np.where(moving, vv, 1.0), 0.0), 0.0)
        if not p.tuned_tlos:
            t_cpa = np.minimum(t_cpa, p.cpa_horizon)
    else:
        t_cpa = np.zeros(len(recv))
    mx, my = rx + vrx * t_cpa, ry + vry * t_cpa
    dcpa = np.hypot(mx, my)
    if p.tuned_cpa and p.tuned_tlos:
        # time at which |r + v t| first falls to d_safe (0 if already inside)
        disc = rv * rv - vv * (d * d - d_safe * d_safe)
        t_in = np.where(moving & (disc > 0),
                        (-rv - np.sqrt(np.maximum(disc, 0.0))) / np.where(moving, vv, 1.0), np.inf)
        t_warn = np.where(d <= d_safe, 0.0, np.maximum(t_in, 0.0))
    else:
        t_warn = t_cpa
    closing = rv < 0
    threat = (dcpa < d_safe) & (t_warn < p.cpa_horizon) & closing
    closeness = np.clip((d_safe - dcpa) / d_safe, 0.0, 1.0)
    urgency = np.clip(1.0 - t_warn / p.cpa_horizon, 0.0, 1.0)
    s = np.where(threat, p.q_cpa * closeness * urgency ** p.cpa_urgency_exp, 0.0)
    if p.tuned_closing:
        v_close = np.clip(-rv / np.maximum(d, 1e-9), 0.0, None)
        s = s * (0.5 + v_close / (2.0 * p.d_onesec))
    s = np.where(d <= p.d_failsafe, np.maximum(s, p.f_failsafe * 0.5), s)
    # an emitter that will not turn leaves the receiver the whole miss to open
    s = np.where(fleet.controlled[emit], s, p.tuned_unyielding * s)

    # the side: along the miss vector (reciprocal) or the present range
    if p.tuned_reciprocal:
        ex, ey = mx, my
    else:
        ex, ey = rx, ry
    # to the receiver's right of the relative velocity when there is no side to choose by;
    # for the emitter the relative velocity is reversed, so it too turns to its own right
    right_x, right_y = vry, -vrx
    use_right = dcpa < p.cpa_d_bias
    if p.tuned_rhr:
        ui_x, ui_y = np.sin(hr), np.cos(hr)
        uk_x, uk_y = np.sin(he), np.cos(he)
        det = ui_x * uk_y - ui_y * uk_x
        ok = np.abs(det) > 1e-6
        sd = np.where(ok, det, 1.0)
        b = (-rx * uk_y + ry * uk_x) / sd          # receiver's distance to the crossing point
        c = (-rx * ui_y + ry * ui_x) / sd          # emitter's
        tie = threat & ok & (b >= 0) & (c >= 0) & (np.abs(b / v[recv] - c / v[emit]) < p.rhr_t_tie)
        # rules of the air: the one with the other on its right gives way, turning right to
        # pass behind; the other stands on (keeps its course, outside the failsafe). Both
        # turning right would only rotate a symmetric crossing, not open it.
        rel = wrap180(compass(-rx, -ry) - h[recv])  # bearing of the emitter off the nose
        give_way = tie & (rel > 0)
        stand_on = tie & ~give_way
        right_x = np.where(give_way, np.cos(hr), right_x)
        right_y = np.where(give_way, -np.sin(hr), right_y)
        use_right |= give_way
        s = np.where(stand_on & (d > p.d_failsafe), p.rhr_stand_on * s, s)
    ex = np.where(use_right, right_x, ex)
    ey = np.where(use_right, right_y, ey)
    if p.tuned_priority:
        # a priority aircraft halves (never ignores) what lower-priority ones push: it keeps
        # to its waypoint, and the strict order (ties by row) means no two priority aircraft
        # can hold each other off
        higher = priority[emit] & ((d_dest[emit] < d_dest[recv]) | ((d_dest[emit] == d_dest[recv]) & (emit < recv)))
        s = np.where(priority[recv] & ~higher & (d > p.d_failsafe), 0.5 * s, s)
    force_brg = compass(ex, ey)
    return s, force_brg, np.zeros(len(recv), bool)


def wall_forces(fleet: Fleet, f_rep: np.ndarray, p: Params) -> np.ndarray:
    """(n, 2): each steered aircraft's push back from its envelope's nearest boundary (params.py
    wall_reach_s, wall_gain), a static obstacle's repulsion: it opposes the part of the
    traffic's push that points into the boundary, growing linearly from nothing at
    wall_reach_s of flight by wall_gain (2: all of that part is cancelled from half the reach
    in), never more than all of it: the push slides along the edge, it never turns away.
    So an aircraft pinned against a fence edge or a no-fly zone stands on and the other of the
    pair gives way, in any field and at its force scale. It is a part of the traffic's push, so
    an aircraft nothing repels feels none: a wall alone takes no aircraft off its mission."""
    room, ux, uy = walls(fleet.envelopes, fleet.x, fleet.y)
    v = np.full(len(fleet), p.d_onesec) if fleet.speed is None else np.asarray(fleet.speed, float)
    reach = np.maximum(p.wall_reach_s * v, 1e-6)
    into = np.maximum(-(f_rep[:, 0] * ux + f_rep[:, 1] * uy), 0.0)
    feel = fleet.controlled & (room < reach)
    s = np.where(feel, into * np.clip(p.wall_gain * (reach - room) / reach, 0.0, 1.0), 0.0)
    return np.column_stack([s * ux, s * uy])


def _bearing_of(f, fallback):
    """Compass bearing of (n, 2) forces; the fallback where a force is exactly zero."""
    mag = np.hypot(f[:, 0], f[:, 1])
    return np.where(mag > 0, compass(f[:, 0], f[:, 1]), fallback)


def step(fleet: Fleet, state: APFState | None, p: Params, mode: str = "paper") -> Decision:
    """One decision of a field (``FIELDS``) for every row of the fleet; ``policy.step``
    dispatches every mode, coordinated included."""
    if mode not in FIELDS:
        raise ValueError(f"unknown field {mode!r}; choose one of {', '.join(FIELDS)} (policy.step takes every mode)")
    n = len(fleet)
    x, y, h = fleet.x, fleet.y, fleet.heading
    state = (state or APFState.empty(n)).resized(n)

    has_wp = np.isfinite(fleet.wx) & np.isfinite(fleet.wy)
    dxw = np.where(has_wp, fleet.wx - x, 0.0)
    dyw = np.where(has_wp, fleet.wy - y, 0.0)
    d_dest = np.where(has_wp, np.hypot(dxw, dyw), np.inf)
    attr_brg = np.where(has_wp, compass(dxw, dyw), h)
    phi_attr = wrap180(attr_brg - h)

    f_rep = np.zeros((n, 2))
    threat = np.full(n, -1, dtype=np.intp)
    threat_dist = np.full(n, np.nan)
    n_emit = np.zeros(n, dtype=np.intp)
    mirrored = np.zeros(n, dtype=np.intp)
    deadlock = np.zeros(n, bool)
    looping = np.zeros(n, bool)
    priority = has_wp & fleet.controlled & (d_dest <= p.d_priority)

    if mode == "none":
        turn = np.clip(np.where(has_wp, phi_attr, 0.0), -p.dtheta_max, p.dtheta_max)
        turn = np.where(fleet.controlled, turn, 0.0)
        return Decision(np.mod(h + turn, 360.0), turn, f_rep, threat, threat_dist, n_emit,
                        priority, deadlock, looping, mirrored)

    # --- pairs within reach of some field ---------------------------------------------------
    reach = (p.tuned_reach if mode == "tuned" else p.field_reach_max) + (float(np.max(fleet.pad)) if n else 0.0)
    recv, emit = candidate_pairs(x, y, reach)
    # only aircraft we command need their forces; traffic still emits
    keep = fleet.controlled[recv]
    recv, emit = recv[keep], emit[keep]
    # and only pairs that are also close vertically (3-D; every pair in the flat world)
    keep = vertical_threat(fleet, recv, emit, p)
    recv, emit = recv[keep], emit[keep]

    dx, dy = x[recv] - x[emit], y[recv] - y[emit]
    d = np.hypot(dx, dy)
    if mode == "tuned":
        s, force_brg, mirror = tuned_pair_forces(fleet, recv, emit, d, priority, d_dest, p)
    else:
        s, force_brg, mirror = paper_pair_forces(fleet, recv, emit, d, priority, d_dest, phi_attr, p)

    fx = s * np.sin(np.radians(force_brg))
    fy = s * np.cos(np.radians(force_brg))
    f_rep[:, 0] = np.bincount(recv, weights=fx, minlength=n)
    f_rep[:, 1] = np.bincount(recv, weights=fy, minlength=n)
    acting = s > 0
    n_emit = np.bincount(recv[acting], minlength=n).astype(np.intp)
    mirrored = np.bincount(recv[mirror], minlength=n).astype(np.intp)
    if fleet.envelopes is not None:
        f_rep = f_rep + wall_forces(fleet, f_rep, p)
    if acting.any():
        # the strongest emitter on each receiver, for the operators' log lines
        ra, ea, sa, da = recv[acting], emit[acting], s[acting], d[acting]
        order = np.lexsort((-sa, ra))
        first = np.ones(len(order), bool)
        first[1:] = ra[order][1:] != ra[order][:-1]
        pick = order[first]
        threat[ra[pick]] = ea[pick]
        threat_dist[ra[pick]] = da[pick]

    # --- attraction and deadlock (4.3.1, 4.3.2) --------------------------------------------
    ua = np.column_stack([np.sin(np.radians(attr_brg)), np.cos(np.radians(attr_brg))])
    ua = np.where(has_wp[:, None], ua, 0.0)
    rep_mag = np.hypot(f_rep[:, 0], f_rep[:, 1])
    ur = f_rep / np.where(rep_mag > 0, rep_mag, 1.0)[:, None]
    # Head-on with the waypoints behind each other: the unit vectors cancel. The total force
    # is then the attraction turned 15 deg right (the original code's intent), which the turn
    # limit below then clamps like any other.
    deadlock = has_wp & (rep_mag > 0) & (np.hypot(*(ua + ur).T) < p.deadlock_eps)
    f_tot = p.f_attr * ua + f_rep
    tot_brg = _bearing_of(f_tot, h)
    tot_brg = np.where(deadlock, attr_brg + p.deadlock_turn, tot_brg)

    # --- 4.3.5, looping: the waypoint inside the circle the aircraft can turn ---------------
    # Monitored within d_loopmax of the waypoint while the total force asks for more than a
    # maximum-rate turn. The loop's centre lies r_hexadecagon off, 101.25 deg from the bearing
    # toward the turn; a waypoint within r_unreachable of it cannot be reached, and stays
    # repulsive (the attraction reversed) until the aircraft is beyond d_loopmax of it.
    ask = wrap180(tot_brg - h)
    near_wp = has_wp & (d_dest <= p.d_loopmax)
    side = np.where(ask >= 0, 1.0, -1.0)             # a right turn has its centre on the right
    c_brg = np.radians(h + side * p.loop_centre_angle)
    cx = x + p.r_hexadecagon * np.sin(c_brg)
    cy = y + p.r_hexadecagon * np.cos(c_brg)
    d_ctodest = np.hypot(np.where(has_wp, fleet.wx, 0.0) - cx, np.where(has_wp, fleet.wy, 0.0) - cy)
    starts_looping = near_wp & ~deadlock & (np.abs(ask) > p.dtheta_max) & (d_ctodest <= p.r_unreachable)
    looping = ((state.looping & near_wp) | starts_looping) & fleet.controlled
    if mode == "tuned" and p.tuned_loop_straight:
        # the waypoint inside the turn circle: fly straight until turning would reach it,
        # rather than flying away from it to d_loopmax and back (no waypoint thrown away)
        unreachable = near_wp & ~deadlock & (np.abs(ask) > p.dtheta_max) & (d_ctodest <= p.r_unreachable) & (rep_mag == 0)
        looping = np.zeros(n, bool)
        tot_brg = np.where(unreachable, h, tot_brg)
    else:
        f_tot = np.where(looping[:, None], -p.f_attr * ua + f_rep, f_tot)
        tot_brg = np.where(looping, _bearing_of(f_tot, h), tot_brg)

    # --- 4.3.1, the turn limit ---------------------------------------------------------------
    turn = np.clip(wrap180(tot_brg - h), -p.dtheta_max, p.dtheta_max)
    turn = np.where(fleet.controlled, turn, 0.0)
    bearing = np.mod(h + turn, 360.0)
    return Decision(bearing, turn, f_rep, threat, threat_dist, n_emit, priority, deadlock,
                    looping, mirrored)
