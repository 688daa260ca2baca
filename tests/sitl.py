"""Real ArduPlane SITL instances on loopback, for tests and calibration recordings.

Nothing of ArduPilot lives in this repository: the binary is found through the environment
variable ``ARDUPLANE_SITL`` (a built ``build/sitl/bin/arduplane``), and the defaults file through
``ARDUPLANE_DEFAULTS`` or, by default, ``Tools/autotest/models/plane.parm`` of the checkout the
binary was built in (``<checkout>/build/sitl/bin/arduplane``). Tests call :func:`require` and skip
with its reason when either is missing.

    with Sitl([Home(-35.36, 149.16, 584, 0)], speedup=2) as fleet:
        fleet.airborne(missions=[[(lat, lon), ...]], alt=100, cruise=22)
        ac = fleet[0]                       # an Aircraft: .conn is a pymavlink connection
        ac.gpi()                            # the latest GLOBAL_POSITION_INT

What the binary does, and so what this module does (measured on ArduPlane V4.7.0-dev):

- ``-I N`` moves every port by 10 N: SERIAL0 on TCP 5760+10N, SERIAL1 TCP 5762+10N, SERIAL2 TCP
  5763+10N, and a UDP socket on 5501+10N (SITL's RC input: AP_RCProtocol_UDP binds
  ``sitl->rcin_port``, 5501 + 10 N from SITL_cmdline.cpp). Nothing else is bound: the
  FlightGear-view (5503) and IRLock (9005) ports only send, and ``--model plane`` is SITL's
  internal physics, so the simulator ports 9002/9003 are unused. All four are bound on 0.0.0.0 (``ss -ltnup`` while
  one runs), so :func:`pick_instances` probes all
  four on 0.0.0.0 before it starts anything, starts far from 0 (instances 40..) and holds a lock
  file per instance in the temp dir so that two launchers on one machine never take the same one.
- It does not boot until something connects to SERIAL0, and only then loads ``--defaults``. We
  connect to SERIAL0 (pymavlink, TCP) and keep that one connection for the whole run.
- It writes eeprom.bin, logs/ and terrain/ into its working directory: each instance runs in its
  own fresh temp dir (so no parameter survives from a previous run), removed on exit.
- ``--sysid`` sets MAV_SYSID; the aircraft's HEARTBEAT, GLOBAL_POSITION_INT and everything else
  come from component 1 (MAV_COMP_ID_AUTOPILOT1).
- GLOBAL_POSITION_INT comes at SR0_POSITION = 1 Hz by default
  (``AP_MAV_DEFAULT_STREAM_RATE_POSITION`` for ArduPlane, libraries/GCS_MAVLink/
  GCS_MAVLink_Parameters.cpp); :meth:`Aircraft.set_message_interval` asks for more.
- Every process is started in its own session (its own process group) and stopped by group:
  SIGTERM, then SIGKILL, whatever happens inside the ``with`` block.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import groundstation                                  # noqa: F401  (sets MAVLINK20 for mavutil, once)
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as M

ENV_BINARY = "ARDUPLANE_SITL"
ENV_DEFAULTS = "ARDUPLANE_DEFAULTS"
# the launcher is a second GCS beside the service (255/190): a sysid of its own, so that what
# ArduPilot routes back to one (GCS_MAVLINK::routing, MAVLink_routing.cpp) is never taken for
# the other's
GCS_SYSID, GCS_COMPID = 254, 190

# ArduPlane custom modes (ArduPlane/mode.h, enum Mode::Number)
MANUAL, RTL, AUTO, GUIDED = 0, 11, 10, 15


def binary() -> Path | None:
    p = os.environ.get(ENV_BINARY)
    return Path(p) if p and Path(p).is_file() and os.access(p, os.X_OK) else None


def defaults_file() -> Path | None:
    p = os.environ.get(ENV_DEFAULTS)
    if p:
        return Path(p) if Path(p).is_file() else None
    b = binary()
    if b is None:
        return None
    # <checkout>/build/sitl/bin/arduplane -> <checkout>/Tools/autotest/models/plane.parm
    parents = b.resolve().parents
    if len(parents) < 4:
        return None
    cand = parents[3] / "Tools" / "autotest" / "models" / "plane.parm"
    return cand if cand.is_file() else None


def missing() -> str | None:
    """Why SITL can't run here, or None."""
    if binary() is None:
        return f"{ENV_BINARY} is not set to an executable ArduPlane SITL binary"
    if defaults_file() is None:
        return f"no plane.parm beside the SITL checkout; set {ENV_DEFAULTS}"
    return None


def run_and_report(run, table, as_json: bool) -> int:
    """A SITL script's ending: exit 2 with the reason when SITL can't run, else ``run(progress)``
    (progress lines to stderr), its ``table`` printed, and the result as one JSON line last."""
    import json
    import sys
    why = missing()
    if why:
        print(f"cannot run: {why}", file=sys.stderr)
        return 2
    r = run(lambda s: print(s, file=sys.stderr, flush=True))
    print(table(r), flush=True)
    if as_json:
        print(json.dumps(r, default=str), flush=True)
    return 0


def require() -> None:
    """Skip the calling test with the reason when SITL isn't available."""
    import pytest
    why = missing()
    if why:
        pytest.skip(why)


# ---------------------------------------------------------------------------------------- ports

def instance_ports(n: int) -> dict[str, list[int]]:
    return {"tcp": [5760 + 10 * n, 5762 + 10 * n, 5763 + 10 * n], "udp": [5501 + 10 * n]}


def _port_free(port: int, kind: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        if kind == socket.SOCK_STREAM:
            # SITL sets SO_REUSEADDR too (SocketAPM::reuseaddress, libraries/AP_HAL/utility/
            # Socket.cpp), so a TIME_WAIT connection doesn't block it and shouldn't block us
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def instance_free(n: int) -> bool:
    p = instance_ports(n)
    return all(_port_free(x, socket.SOCK_STREAM) for x in p["tcp"]) and \
        all(_port_free(x, socket.SOCK_DGRAM) for x in p["udp"])


class _Lock:
    """An flock on <tmp>/arduplane-sitl-I<N>.lock, held while our instance N runs."""

    def __init__(self, n: int):
        import fcntl
        self.n = n
        self.f = open(Path(tempfile.gettempdir()) / f"arduplane-sitl-I{n}.lock", "w")
        try:
            fcntl.flock(self.f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self.f.close()
            raise

    def release(self):
        self.f.close()


def pick_instances(count: int, first: int = 40, last: int = 190) -> list[tuple[int, _Lock]]:
    """``count`` instance numbers in [first, last] whose four ports are free right now and that no
    other launcher here holds, each with its lock."""
    got = []
    for n in range(first, last + 1):
        if len(got) == count:
            break
        try:
            lock = _Lock(n)
        except OSError:
            continue
        if instance_free(n):
            got.append((n, lock))
        else:
            lock.release()
    if len(got) < count:
        for _, lock in got:
            lock.release()
        raise RuntimeError(f"only {len(got)} free SITL instances in {first}..{last}")
    return got


# ------------------------------------------------------------------------------------- geometry

EARTH_R = 6378137.0


def offset(lat: float, lon: float, bearing_deg: float, dist_m: float) -> tuple[float, float]:
    """The point ``dist_m`` from (lat, lon) at ``bearing_deg`` (spherical, good to cm at km)."""
    b = math.radians(bearing_deg)
    la, lo = math.radians(lat), math.radians(lon)
    d = dist_m / EARTH_R
    la2 = math.asin(math.sin(la) * math.cos(d) + math.cos(la) * math.sin(d) * math.cos(b))
    lo2 = lo + math.atan2(math.sin(b) * math.sin(d) * math.cos(la), math.cos(d) - math.sin(la) * math.sin(la2))
    return math.degrees(la2), math.degrees(lo2)


def bearing(lat1, lon1, lat2, lon2) -> float:
    la1, la2 = math.radians(lat1), math.radians(lat2)
    dl = math.radians(lon2 - lon1)
    y = math.sin(dl) * math.cos(la2)
    x = math.cos(la1) * math.sin(la2) - math.sin(la1) * math.cos(la2) * math.cos(dl)
    return math.degrees(math.atan2(y, x)) % 360


def distance(lat1, lon1, lat2, lon2) -> float:
    la1, la2 = math.radians(lat1), math.radians(lat2)
    a = math.sin((la2 - la1) / 2) ** 2 + math.cos(la1) * math.cos(la2) * math.sin(math.radians(lon2 - lon1) / 2) ** 2
    return 2 * EARTH_R * math.asin(math.sqrt(a))


# ------------------------------------------------------------------------------------- aircraft

@dataclass
class Home:
    lat: float
    lon: float
    alt_amsl: float = 584.0
    heading: float = 0.0          # the runway heading: SITL's plane starts on the ground facing it

    def arg(self) -> str:
        return f"{self.lat:.7f},{self.lon:.7f},{self.alt_amsl:g},{self.heading:g}"


@dataclass
class Aircraft:
    sysid: int
    instance: int
    home: Home
    workdir: Path
    proc: subprocess.Popen
    lock: _Lock
    conn: object = None
    last: dict = field(default_factory=dict)        # message type -> latest message
    log: list = field(default_factory=list)         # (monotonic receive time, message) if logging
    logging: bool = False
    _hb_sent: float = 0.0

    @property
    def ports(self) -> dict[str, list[int]]:
        return instance_ports(self.instance)

    # ---- receiving

    def pump(self) -> list:
        """Read everything waiting (non-blocking); remember the latest of each type; 1 Hz GCS
        heartbeat out."""
        got = []
        if self.proc.poll() is not None:
            raise RuntimeError(f"SITL sysid {self.sysid} exited with {self.proc.returncode}; "
                               f"see {self.workdir / 'sitl.out'}:\n{self.tail()}")
        while True:
            msg = self.conn.recv_match(blocking=False)
            if msg is None:
                break
            if msg.get_type() == "BAD_DATA":
                continue
            self.last[msg.get_type()] = msg
            if self.logging:
                self.log.append((time.monotonic(), msg))
            got.append(msg)
        now = time.monotonic()
        if now - self._hb_sent > 1.0:
            self._hb_sent = now
            self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        return got

    def tail(self, n: int = 20) -> str:
        try:
            return "\n".join((self.workdir / "sitl.out").read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""

    def wait(self, pred, timeout: float, what: str = "a message"):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for msg in self.pump():
                if pred(msg):
                    return msg
            time.sleep(0.005)
        raise TimeoutError(f"sysid {self.sysid}: timed out waiting for {what}")

    def gpi(self):
        return self.last.get("GLOBAL_POSITION_INT")

    def mode(self) -> int | None:
        hb = self.last.get("HEARTBEAT")
        return hb.custom_mode if hb is not None else None

    # ---- parameters

    def param_get(self, name: str, timeout: float = 3.0, retries: int = 3):
        """The PARAM_VALUE that answers PARAM_REQUEST_READ(name) (param_index -1), or None if
        the aircraft never answers (ArduPilot is silent for an unknown name)."""
        for _ in range(retries):
            self.conn.mav.param_request_read_send(self.sysid, 1, name.encode(), -1)
            try:
                return self.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name,
                                 timeout, f"PARAM_VALUE {name}")
            except TimeoutError:
                continue
        return None

    def param_set(self, name: str, value: float, timeout: float = 3.0, retries: int = 3) -> float:
        """PARAM_SET, confirmed by the PARAM_VALUE echo; returns the value read back."""
        for _ in range(retries):
            self.conn.mav.param_set_send(self.sysid, 1, name.encode(), float(value), M.MAV_PARAM_TYPE_REAL32)
            try:
                pv = self.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, timeout,
                               f"PARAM_VALUE {name}")
            except TimeoutError:
                continue
            if math.isclose(pv.param_value, value, rel_tol=1e-5, abs_tol=1e-5):
                return pv.param_value
        raise RuntimeError(f"sysid {self.sysid}: could not set {name}={value}")

    # ---- commands

    def command_long(self, command: int, *params: float, timeout: float = 3.0, retries: int = 3):
        """COMMAND_LONG, returns its COMMAND_ACK (or raises)."""
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(retries):
            self.conn.mav.command_long_send(self.sysid, 1, command, attempt, *p)
            try:
                return self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command,
                                 timeout, f"COMMAND_ACK {command}")
            except TimeoutError:
                continue
        raise TimeoutError(f"sysid {self.sysid}: no COMMAND_ACK for {command}")

    def set_mode(self, custom_mode: int, timeout: float = 10.0) -> None:
        """MAV_CMD_DO_SET_MODE (base mode MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), confirmed by HEARTBEAT."""
        ack = self.command_long(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)
        if ack.result != M.MAV_RESULT_ACCEPTED:
            raise RuntimeError(f"sysid {self.sysid}: mode {custom_mode} refused ({ack.result})")
        self.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
                  and m.custom_mode == custom_mode, timeout, f"mode {custom_mode}")

    def set_message_interval(self, msg_id: int, hz: float):
        """MAV_CMD_SET_MESSAGE_INTERVAL (param2 in microseconds); returns the COMMAND_ACK."""
        return self.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)

    def arm(self, timeout: float = 60.0) -> None:
        """MAV_CMD_COMPONENT_ARM_DISARM until accepted. With ARMING_CHECK 0 AP_Arming_Plane::arm_checks
        returns true at once, so nothing stops an arm before the EKF has a position: callers wait
        for that first (:meth:`Sitl.airborne` does)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            ack = self.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            if ack.result == M.MAV_RESULT_ACCEPTED:
                return
            self._sleep(1.0)
        raise TimeoutError(f"sysid {self.sysid}: would not arm; last ack {ack.result}")

    def _sleep(self, s: float) -> None:
        end = time.monotonic() + s
        while time.monotonic() < end:
            self.pump()
            time.sleep(0.01)

    # ---- missions

    def upload_mission(self, items: list, timeout: float = 20.0) -> None:
        """The mission protocol, upload side: MISSION_COUNT, answer each MISSION_REQUEST(_INT)
        with MISSION_ITEM_INT, until MISSION_ACK. ``items``: MISSION_ITEM_INT argument tuples
        (seq, frame, command, current, autocontinue, p1..p4, x, y, z), from :func:`mission_items`."""
        self.conn.mav.mission_count_send(self.sysid, 1, len(items), M.MAV_MISSION_TYPE_MISSION)
        end = time.monotonic() + timeout
        last_req = time.monotonic()
        while time.monotonic() < end:
            for msg in self.pump():
                t = msg.get_type()
                if t in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
                    last_req = time.monotonic()
                    self.conn.mav.mission_item_int_send(self.sysid, 1, *items[msg.seq],
                                                        M.MAV_MISSION_TYPE_MISSION)
                elif t == "MISSION_ACK":
                    if msg.type != M.MAV_MISSION_ACCEPTED:
                        raise RuntimeError(f"sysid {self.sysid}: mission refused ({msg.type})")
                    return
            if time.monotonic() - last_req > 3.0:      # lost MISSION_COUNT: send it again
                last_req = time.monotonic()
                self.conn.mav.mission_count_send(self.sysid, 1, len(items), M.MAV_MISSION_TYPE_MISSION)
            time.sleep(0.005)
        raise TimeoutError(f"sysid {self.sysid}: mission upload timed out")


def waypoint(seq: int, lat: float, lon: float, alt: float, command: int = M.MAV_CMD_NAV_WAYPOINT,
             p1: float = 0, p2: float = 0, p3: float = 0, p4: float = 0, current: int = 0) -> tuple:
    return (seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command, current, 1, p1, p2, p3, p4,
            int(round(lat * 1e7)), int(round(lon * 1e7)), float(alt))


def mission_items(home: Home, waypoints: list[tuple[float, float]], alt: float,
                  takeoff_pitch: float = 15.0, loop: bool = True) -> list[tuple]:
    """Home (seq 0, which ArduPilot overwrites with its own home anyway), MAV_CMD_NAV_TAKEOFF to
    ``alt`` (param1 = minimum pitch, ArduPlane do_takeoff), the waypoints at ``alt``, and with
    ``loop`` a MAV_CMD_DO_JUMP back to the first waypoint forever (repeat -1): without it ArduPlane
    goes to RTL when the mission ends (Plane::exit_mission_callback)."""
    items = [(0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
              int(round(home.lat * 1e7)), int(round(home.lon * 1e7)), float(home.alt_amsl))]
    items.append(waypoint(1, home.lat, home.lon, alt, M.MAV_CMD_NAV_TAKEOFF, p1=takeoff_pitch))
    for lat, lon in waypoints:
        items.append(waypoint(len(items), lat, lon, alt))
    if loop and waypoints:
        items.append((len(items), M.MAV_FRAME_MISSION, M.MAV_CMD_DO_JUMP, 0, 1, 2, -1, 0, 0, 0, 0, 0.0))
    return items


# Parameters set before arming, and why (names checked by PARAM_REQUEST_READ on V4.7.0-dev).
BASE_PARAMS = {
    # AP_Arming "CHECK" (checks_to_perform): 0 skips every arming check (AP_Arming_Plane::
    # arm_checks returns true at once), so no calibration or RC check holds the aircraft on the
    # ground; Sitl.airborne waits for the EKF's GPS position itself before arming.
    "ARMING_CHECK": 0,
}


class Sitl:
    """N SITL ArduPlanes, sysids 1..N, one per home; a context manager that always stops them."""

    def __init__(self, homes: list[Home], speedup: float = 1.0, params: dict | None = None,
                 first_instance: int = 40, keep_dirs: bool = False, wipe: bool = True):
        why = missing()
        if why:
            raise RuntimeError(why)
        self.homes = homes
        self.speedup = speedup
        self.params = {**BASE_PARAMS, **(params or {})}
        self.first_instance = first_instance
        self.keep_dirs = keep_dirs
        self.wipe = wipe
        self.aircraft: list[Aircraft] = []
        self._root: Path | None = None

    def __getitem__(self, i: int) -> Aircraft:
        return self.aircraft[i]

    def __iter__(self):
        return iter(self.aircraft)

    def __len__(self):
        return len(self.aircraft)

    # ---- life

    def __enter__(self) -> "Sitl":
        try:
            self.start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def start(self, boot_timeout: float = 60.0) -> None:
        self._root = Path(tempfile.mkdtemp(prefix="arduplane-sitl-"))
        picks = pick_instances(len(self.homes), self.first_instance)
        for sysid, (home, (n, lock)) in enumerate(zip(self.homes, picks), start=1):
            d = self._root / f"sysid{sysid}"
            d.mkdir()
            out = open(d / "sitl.out", "w")
            args = [str(binary()), "--model", "plane", "--speedup", f"{self.speedup:g}", "-I", str(n),
                    "--sysid", str(sysid), "--defaults", str(defaults_file()), "--home", home.arg()]
            if self.wipe:
                args.append("--wipe")
            proc = subprocess.Popen(args, cwd=d, stdin=subprocess.DEVNULL, stdout=out,
                                    stderr=subprocess.STDOUT, start_new_session=True)
            out.close()
            self.aircraft.append(Aircraft(sysid, n, home, d, proc, lock))
        for ac in self.aircraft:
            self._connect(ac, boot_timeout)

    def _connect(self, ac: Aircraft, timeout: float) -> None:
        port = ac.ports["tcp"][0]
        end = time.monotonic() + timeout
        while True:                                # until SERIAL0 listens
            if ac.proc.poll() is not None:
                raise RuntimeError(f"SITL sysid {ac.sysid} exited with {ac.proc.returncode}:\n{ac.tail()}")
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            if time.monotonic() > end:
                raise TimeoutError(f"SITL sysid {ac.sysid}: SERIAL0 {port} never listened")
            time.sleep(0.1)
        # (that probe connection already let it boot; SITL takes the next connection as well)
        ac.conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=GCS_SYSID,
                                             source_component=GCS_COMPID, autoreconnect=False)
        ac.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == ac.sysid
                and m.get_srcComponent() == 1, max(end - time.monotonic(), 5.0), "HEARTBEAT")

    def stop(self) -> None:
        for ac in self.aircraft:
            if ac.conn is not None:
                with contextlib.suppress(Exception):
                    ac.conn.close()
            _stop_group(ac.proc)
            ac.lock.release()
        self.aircraft = []
        if self._root is not None and not self.keep_dirs:
            shutil.rmtree(self._root, ignore_errors=True)

    # ---- all together

    def pump(self) -> None:
        for ac in self.aircraft:
            ac.pump()

    def sleep(self, s: float) -> None:
        end = time.monotonic() + s
        while time.monotonic() < end:
            self.pump()
            time.sleep(0.01)

    def wait_all(self, pred, timeout: float, what: str) -> None:
        """Until pred(aircraft) holds for every aircraft (pumping all of them)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.pump()
            if all(pred(ac) for ac in self.aircraft):
                return
            time.sleep(0.02)
        bad = [ac.sysid for ac in self.aircraft if not pred(ac)]
        raise TimeoutError(f"sysids {bad}: timed out waiting for {what}")

    def airborne(self, missions: list[list[tuple[float, float]]], alt: float = 100.0,
                 cruise: float | None = None, loop: bool = True, timeout: float = 240.0,
                 extra_params: dict | None = None) -> None:
        """Get every aircraft to ``alt`` m above home in AUTO on its own mission.

        Per aircraft: wait for the EKF to use GPS (EKF_STATUS_REPORT has EKF_POS_HORIZ_ABS and
        GPS_RAW_INT a 3D fix); set the parameters (ARMING_CHECK 0, AIRSPEED_CRUISE = ``cruise``,
        the target airspeed of AUTO with an airspeed sensor, which plane.parm has: ARSPD_USE 1);
        upload home + NAV_TAKEOFF + waypoints (+ DO_JUMP); AUTO; arm. SITL's plane then takes off
        by itself: NAV_TAKEOFF in AUTO gives full throttle at once because TKOFF_THR_MINACC and
        TKOFF_THR_MINSPD are 0 (ArduPlane/takeoff.cpp auto_takeoff_check). With nothing sending to
        its RC port SITL still feeds RC at 50 Hz (AP_RCProtocol_UDP::set_default_pwm_input_values:
        throttle 1000, channel 8 1800) unless SIM_RC_FAIL is set, so no RC failsafe interferes;
        channel 8 at 1800 puts it in FLTMODE6 (MANUAL in plane.parm) at boot, and ArduPilot acts
        only on changes of that switch, so the modes we set stay. Done when every aircraft
        is past the takeoff item and within 10 % of ``alt``. Wall-clock timeouts are divided by
        the speedup."""
        k = max(self.speedup, 1.0)
        self.wait_all(lambda ac: _ekf_ready(ac), 90.0 / min(k, 2.0) + 30, "EKF using GPS")
        params = dict(self.params)
        if cruise is not None:
            params["AIRSPEED_CRUISE"] = cruise
        params.update(extra_params or {})
        for ac, wps in zip(self.aircraft, missions):
            for name, value in params.items():
                ac.param_set(name, value)
            ac.upload_mission(mission_items(ac.home, wps, alt, loop=loop))
            ac.set_mode(AUTO)
            ac.arm()
        self.wait_all(lambda ac: _at_altitude(ac, alt), timeout / k + 30, f"{alt} m in AUTO")


def _ekf_ready(ac: Aircraft) -> bool:
    ekf = ac.last.get("EKF_STATUS_REPORT")
    gps = ac.last.get("GPS_RAW_INT")
    return (ekf is not None and gps is not None and gps.fix_type >= 3
            and ekf.flags & M.EKF_POS_HORIZ_ABS and not ekf.flags & M.EKF_CONST_POS_MODE)


def _at_altitude(ac: Aircraft, alt: float) -> bool:
    gpi, mc = ac.gpi(), ac.last.get("MISSION_CURRENT")
    return (gpi is not None and mc is not None and mc.seq >= 2 and ac.mode() == AUTO
            and gpi.relative_alt / 1000 >= 0.9 * alt)


def _stop_group(proc: subprocess.Popen, grace: float = 5.0) -> None:
    """SIGTERM to the process group, SIGKILL after ``grace`` s; start_new_session made the group."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(grace)
        except subprocess.TimeoutExpired:
            pass
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)          # anything left in its group
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(5)
