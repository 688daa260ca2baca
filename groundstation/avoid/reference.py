"""A plain per-pair implementation of the APF rules: the oracle for ``apf.step``.

Every receiver against every emitter, in Python scalars, written straight from CSSE11-03 4.3
with the decisions documented in :mod:`groundstation.avoid.apf` (``paper``), and from the tuned
policy's rules as ``apf.tuned_pair_forces`` and ``params.py`` describe them (``tuned``). It is O(n^2) and slow on purpose:
it shares no code with the vectorised step but the parameter object, so the two agreeing on
random fleets means the array code is the rules, not a rewrite of a bug. ``groundstation
bench`` times it as the reference.
"""

from __future__ import annotations

import math

from groundstation.avoid.fleet import APFState, Fleet
from groundstation.avoid.params import Params


def _wrap(a: float) -> float:
    a = (a + 180.0) % 360.0 - 180.0
    return 180.0 if a == -180.0 else a


def _compass(e: float, n: float) -> float:
    return math.degrees(math.atan2(e, n)) % 360.0


def _unit(brg: float) -> tuple[float, float]:
    return math.sin(math.radians(brg)), math.cos(math.radians(brg))


def tuned_pair(i: int, k: int, x, y, h, v, pad, pri, d_dest, p: Params, ctrl) -> tuple[float, float]:
    """The tuned policy's felt force of emitter k on receiver i: (magnitude, compass bearing).

    The rules of ``apf.tuned_pair_forces``, one pair at a time, from their description:
    both aircraft fly straight at their speeds; the pair is a threat when it is closing, its
    closest point of approach (CPA) misses by under ``cpa_d_safe`` (plus k's pad), and the
    warning time (to the loss of separation, or to the CPA) is under ``cpa_horizon``.
    ``ctrl[k]`` False: k is not ours to command and will not turn.
    """
    ex_, ey_ = _unit(h[i])
    kx_, ky_ = _unit(h[k])
    # relative position of i from k, and i's velocity relative to k
    rx, ry = x[i] - x[k], y[i] - y[k]
    vx, vy = v[i] * ex_ - v[k] * kx_, v[i] * ey_ - v[k] * ky_
    d = math.hypot(rx, ry)
    vv = vx * vx + vy * vy
    rv = rx * vx + ry * vy                 # d(range^2)/dt / 2: negative while closing
    moving = vv > 1e-9
    d_safe = p.cpa_d_safe + pad[k]

    # the time of the closest approach (never in the past); without the loss-of-separation
    # horizon it is capped at the horizon; without CPA the field acts on the present range
    t_cpa = 0.0
    if p.tuned_cpa and moving:
        t_cpa = max(-rv / vv, 0.0)
        if not p.tuned_tlos:
            t_cpa = min(t_cpa, p.cpa_horizon)
    mx, my = rx + vx * t_cpa, ry + vy * t_cpa       # the miss vector: i from k at the CPA
    d_cpa = math.hypot(mx, my)

    # warning time: when the range first falls to d_safe (|r + v t| = d_safe, the earlier
    # root), 0 if inside already, never if it does not get there; or the CPA time itself
    if p.tuned_cpa and p.tuned_tlos:
        if d <= d_safe:
            t_warn = 0.0
        else:
            disc = rv * rv - vv * (d * d - d_safe * d_safe)
            t_warn = max((-rv - math.sqrt(disc)) / vv, 0.0) if (moving and disc > 0) else math.inf
    else:
        t_warn = t_cpa

    threat = rv < 0 and d_cpa < d_safe and t_warn < p.cpa_horizon
    s = 0.0
    if threat:
        closeness = min(max((d_safe - d_cpa) / d_safe, 0.0), 1.0)      # 1 at a zero miss
        urgency = min(max(1.0 - t_warn / p.cpa_horizon, 0.0), 1.0)    # 1 when it is now
        s = p.q_cpa * closeness * urgency ** p.cpa_urgency_exp
    if p.tuned_closing:
        v_close = max(-rv / max(d, 1e-9), 0.0)
        s *= 0.5 + v_close / (2.0 * p.d_onesec)
    if d <= p.d_failsafe:
        s = max(s, 0.5 * p.f_failsafe)           # the paper's failsafe (halved), closing or not
    if not ctrl[k]:
        s *= p.tuned_unyielding                  # k will not turn: i must open the whole miss

    # which way: along the miss vector (both aircraft widen the same miss), or the range
    fe, fn = (mx, my) if p.tuned_reciprocal else (rx, ry)
    # a miss too small to have a side: to the right of i's relative velocity (for k the
    # relative velocity is reversed, so k too turns to its own right)
    right = (vy, -vx)
    use_right = d_cpa < p.cpa_d_bias
    if p.tuned_rhr and threat:
        # the crossing point of the two straight paths: x_i + b u_i = x_k + c u_k
        det = ex_ * ky_ - ey_ * kx_
        if abs(det) > 1e-6:
            b = (-rx * ky_ + ry * kx_) / det       # i's distance to it
            c = (-rx * ey_ + ry * ex_) / det       # k's
            if b >= 0 and c >= 0 and abs(b / v[i] - c / v[k]) < p.rhr_t_tie:
                # a tie at the crossing: the one with the other on its right gives way to
                # the right (behind it); the other stands on
                off_nose = _wrap(_compass(-rx, -ry) - h[i])
                if off_nose > 0:
                    right = (ey_, -ex_)             # i's own right: its heading + 90 deg
                    use_right = True
                elif d > p.d_failsafe:
                    s *= p.rhr_stand_on
    if use_right:
        fe, fn = right
    if p.tuned_priority and pri[i] and d > p.d_failsafe:
        higher = pri[k] and (d_dest[k] < d_dest[i] or (d_dest[k] == d_dest[i] and k < i))
        if not higher:
            s *= 0.5                               # a priority aircraft halves lower pushes
    return s, _compass(fe, fn)


def step(fleet: Fleet, state: APFState | None, p: Params, mode: str = "paper"):
    """Returns (bearing, turn, f_rep, looping) as lists, one entry per row."""
    n = len(fleet)
    looping_prev = list(state.looping) if state is not None and len(state.looping) == n else [False] * n
    x, y, h = [float(v) for v in fleet.x], [float(v) for v in fleet.y], [float(v) for v in fleet.heading]
    wx, wy = [float(v) for v in fleet.wx], [float(v) for v in fleet.wy]
    ctrl, pad = [bool(v) for v in fleet.controlled], [float(v) for v in fleet.pad]
    speed = [p.d_onesec] * n if fleet.speed is None else [float(v) for v in fleet.speed]
    # the tuned policy looks no farther than a pair closing at twice d_onesec can come over
    # the horizon (Params.tuned_reach, widened by the largest pad), as apf.step's neighbours
    reach = p.tuned_reach + (max(pad) if n else 0.0)

    has = [math.isfinite(wx[i]) and math.isfinite(wy[i]) for i in range(n)]
    d_dest = [math.hypot(wx[i] - x[i], wy[i] - y[i]) if has[i] else math.inf for i in range(n)]
    attr = [_compass(wx[i] - x[i], wy[i] - y[i]) if has[i] else h[i] for i in range(n)]
    pri = [has[i] and ctrl[i] and d_dest[i] <= p.d_priority for i in range(n)]

    bearing, turn, f_rep, looping = [], [], [], []
    for i in range(n):
        phi_attr = _wrap(attr[i] - h[i])
        if not ctrl[i]:
            bearing.append(h[i] % 360.0), turn.append(0.0), f_rep.append((0.0, 0.0)), looping.append(False)
            continue
        if mode == "none":
            t = max(-p.dtheta_max, min(p.dtheta_max, phi_attr if has[i] else 0.0))
            bearing.append((h[i] + t) % 360.0), turn.append(t), f_rep.append((0.0, 0.0)), looping.append(False)
            continue
        fx = fy = 0.0
        for k in range(n):
            if k == i:
                continue
            if mode == "tuned":
                if math.hypot(x[i] - x[k], y[i] - y[k]) > reach:
                    continue
                s, fb = tuned_pair(i, k, x, y, h, speed, pad, pri, d_dest, p, ctrl)
                fx += s * math.sin(math.radians(fb))
                fy += s * math.cos(math.radians(fb))
                continue
            dx, dy = x[i] - x[k], y[i] - y[k]
            d = math.hypot(dx, dy)
            brg = _compass(dx, dy)
            theta = _wrap(brg - h[k])
            phi = _wrap(brg - h[i])
            # priorities (4.3.4)
            higher = pri[k] and (d_dest[k] < d_dest[i] or (d_dest[k] == d_dest[i] and k < i))
            if pri[i] and not higher:
                continue
            half = (p.lambda_scalef - p.lambda_scaleb) / 2
            dfmax = p.alpha * p.d_onesec * ((p.lambda_scalef - half) + half * math.cos(math.radians(theta)))
            if pri[k]:
                dfmax *= p.p_mult
            dfmax += pad[k]
            if d > dfmax:
                continue
            if d <= p.d_failsafe:
                r = p.f_failsafe
            else:
                kh = (p.k_emitf - p.k_emitb) / 2
                r = p.q_uav * ((p.k_emitf - kh) + kh * math.cos(math.radians(theta))) * (dfmax - d) / (p.gamma * p.alpha)
            bh = (p.beta_feelf - p.beta_feelb) / 2
            s = r * ((p.beta_feelf - bh) - bh * math.cos(math.radians(phi)))
            if s <= 0:
                continue
            # right-hand rule (4.3.3)
            fb = h[i] + phi
            if p.rhr_theta_lo <= theta <= 0.0 and p.rhr_phi_lo <= phi <= p.rhr_phi_hi:
                mirror = True
                if phi_attr <= 0.0 and theta < p.rhr_theta_parallel:
                    mirror = False                                      # exception (a)
                elif theta >= p.rhr_theta_near:                         # exception (b)
                    ui = (math.sin(math.radians(h[i])), math.cos(math.radians(h[i])))
                    uk = (math.sin(math.radians(h[k])), math.cos(math.radians(h[k])))
                    rx, ry = x[k] - x[i], y[k] - y[i]
                    det = ui[0] * uk[1] - ui[1] * uk[0]
                    if abs(det) <= 1e-9:
                        mirror = False
                    else:
                        b = (rx * uk[1] - ry * uk[0]) / det
                        c = (rx * ui[1] - ry * ui[0]) / det
                        if b < 0 or c < 0 or c - b >= p.d_front_margin:
                            mirror = False
                if mirror:
                    fb = h[i] - phi
            fx += s * math.sin(math.radians(fb))
            fy += s * math.cos(math.radians(fb))
        # attraction, deadlock (4.3.2)
        ua = (math.sin(math.radians(attr[i])), math.cos(math.radians(attr[i]))) if has[i] else (0.0, 0.0)
        mag = math.hypot(fx, fy)
        dead = False
        if has[i] and mag > 0:
            dead = math.hypot(ua[0] + fx / mag, ua[1] + fy / mag) < p.deadlock_eps
        tx, ty = p.f_attr * ua[0] + fx, p.f_attr * ua[1] + fy
        tot = _compass(tx, ty) if (tx or ty) else h[i]
        if dead:
            tot = attr[i] + p.deadlock_turn
        # looping (4.3.5)
        ask = _wrap(tot - h[i])
        near = has[i] and d_dest[i] <= p.d_loopmax
        loop = False
        unreachable = False
        if near:
            side = 1.0 if ask >= 0 else -1.0
            cb = math.radians(h[i] + side * p.loop_centre_angle)
            cx, cy = x[i] + p.r_hexadecagon * math.sin(cb), y[i] + p.r_hexadecagon * math.cos(cb)
            unreachable = (not dead) and abs(ask) > p.dtheta_max and math.hypot(wx[i] - cx, wy[i] - cy) <= p.r_unreachable
            loop = looping_prev[i] or unreachable
        if mode == "tuned" and p.tuned_loop_straight:
            # tuned: no loop; a waypoint inside the turn circle, with nothing repelling,
            # is flown past straight until a turn can reach it
            loop = False
            if unreachable and mag == 0:
                tot = h[i]
        elif loop:
            tx, ty = -p.f_attr * ua[0] + fx, -p.f_attr * ua[1] + fy
            tot = _compass(tx, ty) if (tx or ty) else h[i]
        t = max(-p.dtheta_max, min(p.dtheta_max, _wrap(tot - h[i])))
        bearing.append((h[i] + t) % 360.0), turn.append(t), f_rep.append((fx, fy)), looping.append(loop)
    return bearing, turn, f_rep, looping
