"""A fleet of fake autopilots on UDP: the I/O shell around ``autopilot.Autopilot``.

Every aircraft of a course is one endpoint: its own UDP socket (so its own source address, as
each real radio or SITL instance has), its own MAVLink parser and packer, and its own impaired
link in each direction. All of them run in one ``selectors`` loop in one thread; nothing here
decides anything about MAVLink, it only moves bytes between sockets, links and autopilots:

    socket -> uplink (impair) -> parser -> Autopilot.handle -> packer -> downlink (impair) -> socket
                                           Autopilot.tick (telemetry) ^

The clock is ``SimClock``: real time by default, or ``speed`` times faster. Every time the
autopilots and the links see is simulated seconds since the fleet started, so at ``--speed 10``
a 500 ms latency is 500 simulated ms and time_boot_ms runs ten times faster than the host's.

Ground truth is sampled once per simulated second, as the original evaluator stepped: true
positions of every aircraft, then pairs closer than d_conflict (24 m) are conflicts and pairs
closer than d_collision (12 m) collisions (``groundstation.avoid.separation.close_pairs``, geodesics on
WGS84). Beside them the 3-D counts: the same pairs when also within h_conflict /
h_collision vertically (MSL altitudes), equal to the 2-D ones for a fleet at one altitude.
Collisions are recorded, not enacted, unless ``delete_on_collision``: then both aircraft of a
3-D collision fall silent, as the original deleted them. Waypoints are the course's waypoints reached within
12 m by each aircraft, whoever was steering it (``Autopilot.truth_reached``).

Size: ``MavlinkFleet`` is a few lines over the 400-line class limit; what it holds is one loop's
state (sockets, links, the launch gate, the truth), each part short, and a split would pass that
state between classes for nothing.
"""

from __future__ import annotations

import errno
import json
import math
import os
import random
import selectors
import signal
import socket
import time
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.avoid import geo, separation
from groundstation.shell.clock import SimClock as SharedSimClock
from groundstation.shell.course import Course
from groundstation.shell.links import TlogWriter
from groundstation.avoid.params import PAPER, Params
from groundstation.mav.peers import Role, heartbeat_sign, is_peer_heartbeat

from simlink.fake import airframe
from simlink.fake.autopilot import PERSONALITIES, Autopilot, Mode, Packer
from simlink.world.impair import ImpairedLink, Impairment

RECV_SIZE = 65535


def _print(line: str) -> None:
    try:
        print(line, flush=True)
    except BrokenPipeError:                          # the reader went away; keep flying
        pass


class FleetError(Exception):
    """A cause the user can fix, in one line (bad GCS URL, port in use, bad course)."""


def parse_gcs_url(url: str) -> tuple[str, int]:
    """``udpout:HOST:PORT``, ``udpout://HOST:PORT`` or ``HOST:PORT``: where the GCS listens."""
    text = url.strip()
    for prefix in ("udpout://", "udpout:"):
        if text.startswith(prefix):
            text = text[len(prefix):]
            break
    else:
        if ":" in text and text.split(":", 1)[0] in ("udpin", "udp", "tcp", "tcpin", "udpbcast", "serial"):
            raise FleetError(f"--gcs {url!r}: the fleet sends UDP to a listening GCS; give udpout:HOST:PORT")
    host, sep, port_text = text.rpartition(":")
    if not sep or not host:
        raise FleetError(f"--gcs {url!r}: expected udpout:HOST:PORT")
    try:
        port = int(port_text)
    except ValueError:
        raise FleetError(f"--gcs {url!r}: port {port_text!r} is not a number") from None
    if not 1 <= port <= 65535:
        raise FleetError(f"--gcs {url!r}: port {port} is out of range 1..65535")
    return host.strip("[]"), port


def resolve_gcs(url: str) -> tuple[str, int]:
    host, port = parse_gcs_url(url)
    try:
        info = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
    except socket.gaierror as exc:
        raise FleetError(f"--gcs {url!r}: cannot resolve {host!r} ({exc.strerror})") from None
    addr = info[0][4]
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.connect(addr)                          # a UDP connect checks only that a route exists
    except OSError as exc:
        raise FleetError(f"--gcs {url!r}: cannot reach {addr[0]}:{addr[1]} ({exc.strerror or exc})") from None
    finally:
        probe.close()
    return addr


class SimClock(SharedSimClock):
    """Simulated seconds since ``origin``: the service's clock (groundstation.shell.clock), with the
    fleet's reads of wall time (the achieved speed, select timeouts); its ``unix()`` stamps the .tlog."""

    def __init__(self, speed: float = 1.0, origin: float | None = None):
        super().__init__(speed, origin)             # the default speed: real time

    def now(self) -> float:
        return self()

    def wall_elapsed(self) -> float:
        return time.monotonic() - self.origin

    def to_wall(self, sim_dt: float) -> float:
        return self.real(max(sim_dt, 0.0))


@dataclass
class FleetConfig:
    gcs: str = "udpout:127.0.0.1:14550"
    bind: str | None = None                 # default: 127.0.0.1 for a loopback GCS, else 0.0.0.0
    base_port: int = 0                      # 0: each aircraft on an ephemeral port; N: N + index
    rate_hz: float | None = None            # GLOBAL_POSITION_INT/ATTITUDE unasked; None: the personality's
    impairment: Impairment = field(default_factory=Impairment)
    seed: int = 0
    speed: float = 1.0
    clock_origin: float | None = None       # CLOCK_MONOTONIC origin shared with the service
    personality: str = "arduplane"
    # ArduPlane's navigation flying an Easystar-sized aircraft (12 m/s, 28.5 m loiter): the paper's
    # courses are laid out for the Easystar; "easystar" is the paper's kinematic aircraft
    airframe: str = "arduplane"             # simlink.fake.airframe.AIRFRAMES
    preset: str | None = "easystar"         # the arduplane airframe's preset (None: sitl)
    airframe_params: dict = field(default_factory=dict)   # ArduPlane names over the preset, every aircraft
    start_mode: str = "AUTO"
    delete_on_collision: bool = False
    duration: float | None = None           # simulated seconds, None: until stopped
    truth_path: str | None = None
    tlog_path: str | None = None
    signing_key: bytes | None = None        # every aircraft signs, and acts only on signed frames
    armed: bool = True                      # False: on the ground until armed (SETUP_SIGNING is taken)
    # "now": every aircraft flies from the fleet's start. "when-active": every aircraft waits on the
    # ground (disarmed) until each has heard an active collision-avoidance service, then all are
    # armed at one instant (see MavlinkFleet._launch_gate); `duration` and the score run from then
    launch: str = "now"
    launch_timeout: float = 60.0            # simulated seconds a gated fleet waits before launching anyway
    params: Params = PAPER


LAUNCHES = ("now", "when-active")


class Endpoint:
    """One aircraft on the wire."""

    def __init__(self, plane_id: int, ap: Autopilot, sock: socket.socket, up: ImpairedLink, down: ImpairedLink):
        self.plane_id, self.ap, self.sock = plane_id, ap, sock
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True           # garbage becomes BAD_DATA, never an exception
        self.packer = Packer(ap.sysid, ap.compid)
        self.up, self.down = up, down
        self.local = sock.getsockname()
        self.datagrams_in = self.datagrams_out = 0
        self.msgs_in = self.msgs_out = 0
        self.bad_data = 0
        self.send_errors = 0
        self.death_time: float | None = None
        self.heard_active = False                   # an active service's HEARTBEAT arrived (the launch gate)


class MavlinkFleet:
    def __init__(self, course: Course, config: FleetConfig, out=None):
        if config.personality not in PERSONALITIES:
            raise FleetError(f"unknown personality {config.personality!r}; choose {', '.join(PERSONALITIES)}")
        try:
            airframe.make(config.airframe, config.params, config.airframe_params, config.preset)
        except KeyError as exc:
            raise FleetError(exc.args[0]) from None
        bad = [pid for pid in course.plane_ids if pid + 1 > 255]
        if bad:
            raise FleetError(f"plane ID {bad[0]} has no MAVLink sysid (sysid = plane ID + 1 must be at most 255)")
        self.course, self.cfg = course, config
        self.out = out or _print
        self.endpoints: list[Endpoint] = []
        self.gcs_addr: tuple[str, int] | None = None
        self.clock: SimClock | None = None
        self.frame = course.frame()
        self.samples: list[dict] = []
        self.encounters: list[dict] = []
        self.conflicts = 0
        self.collisions = 0
        self.conflicts_3d = 0            # also within h_conflict / h_collision vertically
        self.collisions_3d = 0
        self.sim_time = 0.0
        self.started_at = 0.0
        self.stop_reason = ""
        if config.launch not in LAUNCHES:
            raise FleetError(f"unknown launch {config.launch!r}; choose {', '.join(LAUNCHES)}")
        self.gated = config.launch == "when-active"
        self.launched_at: float | None = None if self.gated else 0.0
        self.launch_reason = "" if self.gated else "at the fleet's start"
        self._stop = False
        self._tlog = None
        self._sel: selectors.BaseSelector | None = None
        self._wake_r = self._wake_w = None

    # ======================================================================================
    # opening
    # ======================================================================================
    def open(self) -> None:
        cfg = self.cfg
        self.gcs_addr = resolve_gcs(cfg.gcs)
        bind = cfg.bind
        if bind is None:
            bind = "127.0.0.1" if self.gcs_addr[0].startswith("127.") else "0.0.0.0"
        personality = PERSONALITIES[cfg.personality]
        mode = Mode(cfg.start_mode)
        rng = random.Random(f"simlink.world.fleet:{cfg.seed}")
        self.clock = SimClock(cfg.speed, cfg.clock_origin)
        if cfg.tlog_path:
            try:
                # the service's writer, stamping the simulated clock as Unix time (Clock.unix)
                self._tlog = TlogWriter(cfg.tlog_path, clock=self.clock.unix, append=False)
            except OSError as exc:
                raise FleetError(f"--tlog {cfg.tlog_path}: {exc.strerror}") from None
        now = self.clock.now()
        self.started_at = now
        if not self.gated:
            # "now" is the fleet's own start: on a clock shared with a service (--clock-origin)
            # that is not 0 but however long the fleet took to be started, so `duration` and the
            # score run from here, not from the origin
            self.launched_at = now
        self._sel = selectors.DefaultSelector()
        try:
            for index, pid in enumerate(self.course.plane_ids):
                route = self.course.routes[pid]
                sysid = pid + 1
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                port = cfg.base_port + index if cfg.base_port else 0
                try:
                    sock.bind((bind, port))
                except OSError as exc:
                    sock.close()
                    if exc.errno == errno.EADDRINUSE:
                        raise FleetError(f"port {port} (plane {pid}, sysid {sysid}) is already in use") from None
                    raise FleetError(f"cannot bind {bind}:{port} for plane {pid}: {exc.strerror}") from None
                sock.setblocking(False)
                # Each aircraft comes up having booted at its own moment: its clock is its own.
                ap = Autopilot(sysid, route.start, route.waypoints, now, personality=personality,
                               rate_hz=cfg.rate_hz, params=cfg.params, geod=geo.WGS84, mode=mode,
                               boot_ms=rng.randint(20_000, 120_000), airframe=cfg.airframe, preset=cfg.preset,
                               airframe_params=cfg.airframe_params, signing_key=cfg.signing_key,
                               unix_offset=self.clock.unix() - self.clock.now(), armed=cfg.armed and not self.gated)
                up = ImpairedLink(cfg.impairment, seed=f"{cfg.seed}:{sysid}:up")
                down = ImpairedLink(cfg.impairment, seed=f"{cfg.seed}:{sysid}:down")
                ep = Endpoint(pid, ap, sock, up, down)
                self.endpoints.append(ep)
                self._sel.register(sock, selectors.EVENT_READ, ep)
        except BaseException:
            self.close()
            raise
        for ep in self.endpoints:                   # every socket is bound: now they are up
            self.out(f"sysid {ep.ap.sysid} (plane {ep.plane_id}) up on {ep.local[0]}:{ep.local[1]} -> "
                     f"{self.gcs_addr[0]}:{self.gcs_addr[1]}, {ep.ap.mode.value}, "
                     f"{len(ep.ap.course_waypoints)} waypoints, {personality.name}, {ep.ap.flight.name}")
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._sel.register(self._wake_r, selectors.EVENT_READ, None)

    def close(self) -> None:
        for ep in self.endpoints:
            try:
                ep.sock.close()
            except OSError:
                pass
        for s in (self._wake_r, self._wake_w):
            if s is not None:
                s.close()
        self._wake_r = self._wake_w = None
        if self._sel is not None:
            self._sel.close()
            self._sel = None
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None

    # ======================================================================================
    # the loop
    # ======================================================================================
    def stop(self, reason: str = "stopped") -> None:
        """Ask the loop to finish (safe from a signal handler)."""
        self._stop = True
        self.stop_reason = self.stop_reason or reason
        if self._wake_w is not None:
            try:
                self._wake_w.send(b"\0")
            except OSError:
                pass

    def run(self) -> dict:
        if self.clock is None:
            self.open()
        previous = self._install_signals()
        try:
            self._loop()
        finally:
            self._restore_signals(previous)
        return self.summary()

    def _install_signals(self):
        try:
            previous = {s: signal.signal(s, lambda signum, frame: self.stop(signal.Signals(signum).name))
                        for s in (signal.SIGINT, signal.SIGTERM)}
        except ValueError:                          # not the main thread: the caller stops us
            return None
        return previous

    @staticmethod
    def _restore_signals(previous) -> None:
        if previous:
            for s, h in previous.items():
                signal.signal(s, h)

    def _loop(self) -> None:
        clock, cfg = self.clock, self.cfg
        # the whole simulated seconds from the fleet's start (0 on its own clock)
        next_sample = float(math.ceil(self.started_at - 1e-3))
        while not self._stop:
            now = clock.now()
            end = self._end()
            if end is not None and now >= end:
                now = end
                self.stop_reason = self.stop_reason or "duration reached"
                self._stop = True
            # ground truth at every whole simulated second that has passed
            while next_sample <= now:
                for ep in self.endpoints:
                    self._emit(ep, ep.ap.tick(next_sample), next_sample)
                self._sample(next_sample)
                next_sample += 1.0
            for ep in self.endpoints:
                for data in ep.up.due(now):
                    self._deliver(ep, data, now)
                self._emit(ep, ep.ap.tick(now), now)
                self._flush(ep, now)
            self._launch_gate(now)
            self.sim_time = now
            if self._stop:
                break
            deadline = next_sample
            end = self._end()
            if end is not None:
                deadline = min(deadline, end)
            if self.launched_at is None:
                deadline = min(deadline, cfg.launch_timeout)
            for ep in self.endpoints:
                if ep.ap.alive:
                    deadline = min(deadline, ep.ap.next_deadline())
                for link in (ep.up, ep.down):
                    t = link.next_due()
                    if t is not None:
                        deadline = min(deadline, t)
            timeout = clock.to_wall(deadline - clock.now())
            for key, _ in self._sel.select(timeout):
                if key.data is None:
                    try:
                        while self._wake_r.recv(64):
                            pass
                    except BlockingIOError:
                        pass
                    continue
                self._receive(key.data)

    def _end(self) -> float | None:
        """When the fleet stops: `duration` after the launch (a gated fleet not yet launched
        stops at the latest `duration` after its launch timeout)."""
        d = self.cfg.duration
        if d is None:
            return None
        return d + (self.launched_at if self.launched_at is not None else self.cfg.launch_timeout)

    def _launch_gate(self, now: float) -> None:
        """Launch a gated fleet, all at once, when every aircraft has heard an active service and
        that service has read the waypoint the aircraft flies to first.

        Not autopilot behaviour: the operator's. A ground service is up and watching before its
        aircraft take off, and shows where each is going (a ground station downloads the mission
        on connecting); the course's aircraft appear airborne, some of them converging 44 m
        apart, and a fleet flying from the moment it starts would ask the service to act on
        aircraft it cannot yet have heard (a 500 ms link, its listening for peers:
        peers.Presence), nor know which way they turn. Gated, the service has tracked every
        aircraft (standing disarmed where the course starts it) and read its mission up to its
        first waypoint (MissionServer.read_through: the item after it asked for; the rest of a
        51-item mission follows item by item, a minute or more at 500 ms and 30 % loss) when they
        launch, as the 1 Hz world's service knows every aircraft and its waypoint at its first
        tick."""
        if self.launched_at is not None:
            return
        if all(ep.heard_active and ep.ap.mission.read_through > (ep.ap.current_seq or 0) for ep in self.endpoints):
            why = "every aircraft heard an active service that has read its first waypoint"
        elif now >= self.cfg.launch_timeout:
            why = (f"no active service heard by every aircraft, with its first waypoint read, within "
                   f"{self.cfg.launch_timeout:g} s")
        else:
            return
        self.launched_at, self.launch_reason = now, why
        for ep in self.endpoints:
            ep.ap.armed = True                      # as MAV_CMD_COMPONENT_ARM_DISARM would (Autopilot.handle)
        self.out(f"launched at t={now:.1f} s: {why}")

    def _receive(self, ep: Endpoint) -> None:
        while True:
            try:
                data, _ = ep.sock.recvfrom(RECV_SIZE)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                # e.g. ICMP port unreachable from an earlier send: the GCS is not up yet
                return
            ep.datagrams_in += 1
            ep.up.send(data, self.clock.now())

    def _deliver(self, ep: Endpoint, data: bytes, now: float) -> None:
        if not ep.ap.alive:
            return
        msgs = ep.parser.parse_buffer(data) or []
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                ep.bad_data += 1
                continue
            ep.msgs_in += 1
            self._log(msg.get_msgbuf())
            if self.gated and not ep.heard_active and is_peer_heartbeat(msg):
                ep.heard_active = (heartbeat_sign(msg) or (None, None))[1] is Role.ACTIVE
            self._emit(ep, ep.ap.handle(msg, now), now)

    def _emit(self, ep: Endpoint, msgs: list, now: float) -> None:
        for msg in msgs:
            data = ep.packer.pack(msg, ep.ap.key, self.clock.unix(), ep.ap.key_timestamp)
            ep.msgs_out += 1
            self._log(data)
            ep.down.send(data, now)

    def _flush(self, ep: Endpoint, now: float) -> None:
        for data in ep.down.due(now):
            try:
                ep.sock.sendto(data, self.gcs_addr)
                ep.datagrams_out += 1
            except (BlockingIOError, InterruptedError):
                ep.send_errors += 1                 # socket buffer full: the radio drops the frame
            except OSError:
                ep.send_errors += 1

    def _log(self, frame: bytes) -> None:
        if self._tlog is not None:
            self._tlog.write(frame)

    # ======================================================================================
    # ground truth
    # ======================================================================================
    def _sample(self, t: float) -> None:
        eps = self.endpoints
        lat = np.array([ep.ap.lat for ep in eps])
        lon = np.array([ep.ap.lon for ep in eps])
        alive = np.array([ep.ap.alive for ep in eps])
        self.samples.append(dict(
            t=round(t, 3),
            lat=[round(float(v), 7) if a else None for v, a in zip(lat, alive)],
            lon=[round(float(v), 7) if a else None for v, a in zip(lon, alive)],
            heading=[round(ep.ap.heading, 2) if ep.ap.alive else None for ep in eps],
            mode=[ep.ap.mode.value if ep.ap.alive else None for ep in eps],
            alt=[round(ep.ap.alt_rel, 2) if ep.ap.alive else None for ep in eps],
        ))
        if self.launched_at is None or t <= self.launched_at:
            return                                   # the start is not scored (no step flown yet)
        rows = np.flatnonzero(alive)
        if len(rows) < 2:
            return
        p = self.cfg.params
        x, y = self.frame.to_local(lat[rows], lon[rows])
        # altitudes MSL (each aircraft's home altitude plus its height above it)
        alt = np.array([eps[k].ap.home[2] + eps[k].ap.alt_rel for k in rows])
        enc = separation.close_pairs(lat[rows], lon[rows], x, y, p.d_conflict, p.d_collision, geo.WGS84,
                                     alt=alt, h_conflict=p.h_conflict, h_collision=p.h_collision)
        self.conflicts += enc.n_conflicts
        self.collisions += enc.n_collisions
        self.conflicts_3d += enc.n_conflicts_3d
        self.collisions_3d += enc.n_collisions_3d
        for i, j, d, hit, dz, hit3 in zip(enc.i, enc.j, enc.dist, enc.collision, enc.dz, enc.collision3):
            a, b = eps[rows[i]], eps[rows[j]]
            self.encounters.append(dict(t=round(t, 3), a=a.plane_id, b=b.plane_id, dist=round(float(d), 2),
                                        collision=bool(hit), vertical=round(float(dz), 2), collision_3d=bool(hit3)))
        # an aircraft is deleted for a collision in three dimensions (the same as in two when flat)
        if enc.n_collisions_3d and self.cfg.delete_on_collision:
            for k in np.unique(np.concatenate([enc.i[enc.collision3], enc.j[enc.collision3]])):
                ep = eps[rows[k]]
                ep.ap.alive = False
                ep.death_time = t
                self.out(f"sysid {ep.ap.sysid} (plane {ep.plane_id}) collided at t={t:.0f} s: deleted")

    def truth(self) -> dict:
        eps = self.endpoints
        return dict(
            course=self.course.name, planes=len(eps), plane_ids=[ep.plane_id for ep in eps],
            sysids=[ep.ap.sysid for ep in eps], personality=self.cfg.personality, seed=self.cfg.seed,
            airframe=self.cfg.airframe, airframe_params=eps[0].ap.flight.params if eps else {},
            speed=self.cfg.speed, delete_on_collision=self.cfg.delete_on_collision,
            duration_s=round(self.sim_time, 3), launch=self.cfg.launch, launch_reason=self.launch_reason,
            launched_at=None if self.launched_at is None else round(self.launched_at, 3),
            waypoints=int(sum(ep.ap.truth_reached for ep in eps)),
            conflicts=int(self.conflicts), collisions=int(self.collisions),
            conflicts_3d=int(self.conflicts_3d), collisions_3d=int(self.collisions_3d),
            per_plane=[dict(plane_id=ep.plane_id, sysid=ep.ap.sysid, waypoints=ep.ap.truth_reached,
                            reached_at=[round(t, 2) for t in ep.ap.truth_reached_at],
                            distance_m=round(ep.ap.odometer, 2), alive=ep.ap.alive, death_time=ep.death_time)
                       for ep in eps],
            encounters=self.encounters,
            positions=self.samples,
        )

    def write_truth(self, path: str) -> None:
        tmp = f"{path}.tmp"
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(self.truth(), fh)
        os.replace(tmp, path)

    # ======================================================================================
    # the summary
    # ======================================================================================
    def summary(self) -> dict:
        wall = self.clock.wall_elapsed() if self.clock else 0.0
        planes = []
        for ep in self.endpoints:
            s = ep.ap.summary()
            planes.append(dict(plane_id=ep.plane_id, sysid=ep.ap.sysid, port=ep.local[1], mode=s["mode"],
                               alive=s["alive"], waypoints=s["truth_waypoints"], mission_seq=s["mission_seq"],
                               msgs_in=ep.msgs_in, msgs_out=ep.msgs_out, ignored=s["ignored"],
                               unsupported=s["unsupported"], commands=s["commands"],
                               guided_targets=s["guided_targets"], uploads=s["uploads"], bad_data=ep.bad_data,
                               send_errors=ep.send_errors, skipped_telemetry=s["skipped_telemetry"],
                               # signing (GCS_Signing): frames not acted on for want of a good signature
                               unsigned_rejected=s.get("unsigned_rejected", 0), badsig_rejected=s.get("badsig_rejected", 0),
                               signed=ep.ap.key is not None,
                               # PX4's offboard-loss failsafe taken (COM_OF_LOSS_T without a setpoint)
                               offboard_losses=s.get("offboard_losses", 0),
                               uplink=ep.up.stats.as_dict(), downlink=ep.down.stats.as_dict()))
        return dict(
            planes=len(planes), sim_time_s=round(self.sim_time, 3), wall_time_s=round(wall, 3),
            speed=self.cfg.speed, achieved_speed=round(self.sim_time / wall, 3) if wall > 0 else None,
            stop_reason=self.stop_reason, waypoints=int(sum(p["waypoints"] for p in planes)),
            launch=self.cfg.launch, launch_reason=self.launch_reason,
            launched_at=None if self.launched_at is None else round(self.launched_at, 3),
            conflicts=int(self.conflicts), collisions=int(self.collisions),
            conflicts_3d=int(self.conflicts_3d), collisions_3d=int(self.collisions_3d),
            ignored=int(sum(p["ignored"] for p in planes)), per_plane=planes,
        )

    def summary_lines(self, summary: dict | None = None) -> list[str]:
        s = summary or self.summary()
        lines = []
        for p in s["per_plane"]:
            up, down = p["uplink"], p["downlink"]
            lines.append(
                f"sysid {p['sysid']:3d} (plane {p['plane_id']}): {p['mode']:<8} waypoints {p['waypoints']:3d}  "
                f"in {p['msgs_in']} out {p['msgs_out']}  commands {p['commands']} (unsupported {p['unsupported']})  "
                f"ignored (other target) {p['ignored']}  uplink lost {up['lost']} dup {up['duplicated']} "
                f"reord {up['reordered']}  downlink lost {down['lost']} dup {down['duplicated']} reord {down['reordered']}"
                + ("" if p["alive"] else "  DELETED"))
        lines.append(
            f"fleet: {s['planes']} aircraft, {s['sim_time_s']:.1f} s simulated in {s['wall_time_s']:.1f} s "
            f"(speed {s['speed']:g}, achieved {s['achieved_speed']}), waypoints {s['waypoints']}, "
            f"conflicts {s['conflicts']}, collisions {s['collisions']} (3-D: {s['conflicts_3d']}, {s['collisions_3d']}), "
            f"ignored {s['ignored']} ({s['stop_reason']})")
        return lines
