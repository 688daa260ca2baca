"""The fuzz targets: one ``check_*`` per ingest path, the properties it must keep, and a random
input generator ``gen_*`` for the campaign (tests/fuzz_campaign.py). The Hypothesis suites
(tests/test_fuzz_*.py) draw their inputs with strategies and call the same ``check_*``, so the
properties are written once.

Properties, for every target: no input raises (other than the documented rejection, e.g.
CourseError) or hangs; a rejection is counted (a link's ``bad``, a track's ``invalid``, the
core's ``invalid_positions``), never silent; and a message from one aircraft changes no other
aircraft's state (``snapshot`` before and after).
"""

from __future__ import annotations

import enum
import os
import random
import struct
import tempfile
from collections import deque

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

import fuzzgen
from groundstation.shell import course as course_mod
from groundstation.mav.profiles import ARDUPLANE, PX4
from groundstation.mav.channel import CommandChannel, Kind, PendingCommand
from groundstation.mav.commands import RetryPolicy, Target
from groundstation.mav.handover import Handover
from groundstation.shell.links import Link, TcpLink, UdpInLink, new_parser
from groundstation.mav.mission import MissionClient, waypoint_mission
from groundstation.mav.performance import ParamReader
from groundstation.mav.position import decode_global_position_int
from groundstation.tools.replay import read_tlog
from groundstation.mav.rtt import RttEstimator
from groundstation.core.station import GroundStation
from groundstation.shell.service import ServiceConfig
from groundstation.mav.telemetry import TelemetryRequest

OWN_SYS, OWN_COMP = 255, 190


# ------------------------------------------------------------------------------------------
# state snapshots: everything an object holds, as comparable plain values
# ------------------------------------------------------------------------------------------
def snapshot(obj, depth: int = 0):
    """A plain-value picture of ``obj``'s state (floats by repr, so NaN equals NaN)."""
    if depth > 12:
        return "..."
    if obj is None or isinstance(obj, (bool, int, str, bytes)):
        return obj
    if isinstance(obj, float):
        return repr(obj)
    if isinstance(obj, enum.Enum):
        return str(obj)
    if isinstance(obj, np.ndarray):
        return repr(obj.tolist())
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return repr(obj.item())
    if isinstance(obj, dict):
        return tuple(sorted(((repr(k), snapshot(v, depth + 1)) for k, v in obj.items())))
    if isinstance(obj, (list, tuple, deque)):
        return tuple(snapshot(v, depth + 1) for v in obj)
    if isinstance(obj, (set, frozenset)):
        return tuple(sorted(repr(v) for v in obj))
    if callable(obj) and not hasattr(obj, "__dict__"):
        return "<callable>"
    if hasattr(obj, "__dict__"):
        return (type(obj).__name__,
                tuple(sorted((k, snapshot(v, depth + 1)) for k, v in vars(obj).items() if not callable(v))))
    return repr(obj)


# ------------------------------------------------------------------------------------------
# link bytes: Link._decode, UdpInLink.read (a parser per source), TcpLink.read
# ------------------------------------------------------------------------------------------
def mutate(rng: random.Random, data: bytes) -> bytes:
    """Bit flips, cut-offs, splices, inserted junk: what a radio and an attacker do to frames."""
    b = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        op = rng.random()
        if op < 0.4 and b:
            k = rng.randrange(len(b))
            b[k] ^= 1 << rng.randrange(8)
        elif op < 0.55 and b:
            del b[rng.randrange(len(b)):]
        elif op < 0.7:
            k = rng.randrange(len(b) + 1)
            b[k:k] = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 16)))
        elif op < 0.85:
            # a magic byte and a huge length: a frame that claims the next 255 bytes
            k = rng.randrange(len(b) + 1)
            b[k:k] = bytes([rng.choice([0xFD, 0xFE]), 0xFF, rng.getrandbits(8)])
        elif b:
            k, j = sorted(rng.randrange(len(b)) for _ in range(2))
            b[k:j] = b""
    return bytes(b)


def gen_bytes(rng: random.Random) -> list[bytes]:
    """Datagram-sized chunks: random bytes, valid frames, mutated valid frames."""
    out = []
    frames = fuzzgen.valid_frames(rng, 6, sysid=rng.randint(1, 255))
    for _ in range(rng.randint(1, 6)):
        r = rng.random()
        if r < 0.3:
            out.append(bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 300))))
        elif r < 0.5:
            out.append(b"".join(rng.sample(frames, rng.randint(1, len(frames)))))
        elif r < 0.7:
            out.append(fuzzgen.frame_of(fuzzgen.rnd_message(rng, raw_share=0)))
        else:
            out.append(mutate(rng, b"".join(rng.sample(frames, rng.randint(1, 3)))))
    return out


# enough valid bytes after any garbage for the parser to have resolved every byte before
# them: more than one maximal MAVLink 2 frame (280 bytes) of 21-byte heartbeats
FLUSH = b"".join(fuzzgen.valid_frames(random.Random(0), 2 * 16, sysid=7)[1::2])


def check_decode(chunks: list[bytes]) -> None:
    """Link._decode: never raises; every message handed on is counted, every byte of garbage is
    either a message or counted in ``bad``; the parser resynchronises behind garbage."""
    link = Link(0, "fuzz")
    parser = new_parser()
    got = []
    for c in chunks:
        got += link._decode(parser, c)
    assert link.messages == len(got)
    assert all(m.get_type() != "BAD_DATA" for m in got)
    bad_before, n_before = link.bad, len(got)
    tail = link._decode(parser, FLUSH)
    garbage = b"".join(chunks)
    # nothing vanishes: garbage that decoded to no message at all was counted as bad
    if garbage and n_before == 0 and not any(len(c) < 6 for c in chunks):
        assert link.bad > 0, "garbage not counted"
    # resynchronised: of the flush's 16 heartbeats at most those inside one maximal frame
    # (280 bytes / 21) can be eaten by a frame the garbage began; the rest all decode
    flush_hb = [m for m in tail if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 7]
    assert len(flush_hb) >= 16 - 14, (len(flush_hb), link.bad - bad_before)


class FakeUdpSock:
    """recvfrom() from a script of (bytes, addr); then BlockingIOError, as a drained socket."""

    def __init__(self, script):
        self.script = deque(script)

    def recvfrom(self, _n):
        if not self.script:
            raise BlockingIOError
        return self.script.popleft()

    def sendto(self, data, addr):
        return len(data)

    def close(self):
        pass


GOOD, EVIL = ("127.0.0.1", 40001), ("127.0.0.1", 40002)


def gen_udp(rng: random.Random):
    """A well-behaved source's frames interleaved with another source's garbage."""
    good = fuzzgen.valid_frames(rng, rng.randint(1, 12), sysid=1)
    evil = gen_bytes(rng)
    script, gi, ei = [], 0, 0
    while gi < len(good) or ei < len(evil):
        if ei < len(evil) and (gi >= len(good) or rng.random() < 0.5):
            script.append((evil[ei], EVIL))
            ei += 1
        else:
            script.append((good[gi], GOOD))
            gi += 1
    return script


def check_udp(script) -> None:
    """UdpInLink.read: one source's garbage never costs another source a message (a parser per
    source address), and every datagram is parsed, queued or counted as dropped."""
    link = UdpInLink(0, "udpin:fuzz", "127.0.0.1", 0)
    link.sock, link.up = FakeUdpSock(script), True
    got = []
    for _ in range(64):                     # the service calls read() while it returns or queues
        got += link.read()
        if not link.sock.script and not getattr(link, "pending", 0):
            break
    good = [m for m, a in got if a == GOOD]
    sent = [d for d, a in script if a == GOOD]
    assert [m.get_msgbuf() for m in good] == sent, "a source's frames were lost to another's garbage"
    assert link.messages == len(got)
    # every datagram taken off the socket is parsed, or dropped and counted; none is left
    assert link.datagrams == len(script) and link.dropped == 0 and link.pending == 0


class FakeTcpSock:
    def __init__(self, chunks):
        self.chunks = deque(chunks)

    def recv(self, _n):
        if not self.chunks:
            raise BlockingIOError
        return self.chunks.popleft()

    def close(self):
        pass


def gen_tcp(rng: random.Random):
    stream = b"".join(gen_bytes(rng))
    cuts = sorted(rng.randrange(len(stream) + 1) for _ in range(rng.randint(0, 8)))
    return stream, cuts


def check_tcp(arg) -> None:
    """TcpLink.read: a byte stream decodes to the same messages however it is split."""
    stream, cuts = arg
    whole = _tcp_messages([stream] if stream else [])
    pieces = [stream[a:b] for a, b in zip([0, *cuts], [*cuts, len(stream)])]
    assert _tcp_messages([p for p in pieces if p]) == whole


def _tcp_messages(chunks):
    link = TcpLink(0, "tcp:fuzz", "127.0.0.1", 0)
    link.sock, link.up = FakeTcpSock(chunks + [FLUSH]), True
    got = []
    while link.sock.chunks:
        got += link.read()
    assert link.messages == len(got)
    return [bytes(m.get_msgbuf()) for m, _ in got]


# ------------------------------------------------------------------------------------------
# the tlog reader
# ------------------------------------------------------------------------------------------
def _tlog_bytes(frames, t0=1.8e9):
    return b"".join(struct.pack(">Q", int((t0 + 0.25 * k) * 1e6)) + f for k, f in enumerate(frames))


def gen_tlog(rng: random.Random) -> bytes:
    frames = fuzzgen.valid_frames(rng, rng.randint(0, 8))
    frames += [fuzzgen.frame_of(fuzzgen.rnd_message(rng, raw_share=0)) for _ in range(rng.randint(0, 3))]
    rng.shuffle(frames)
    data = _tlog_bytes(frames)
    r = rng.random()
    if r < 0.1:
        return bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 200)))
    if r < 0.8:
        return mutate(rng, data)
    return data


_TLOG = os.path.join(tempfile.gettempdir(), f"fuzz-{os.getpid()}.tlog")


def check_tlog(data: bytes) -> None:
    """read_tlog: never raises; reads to the end or says where and why it stopped; every frame
    it counted is a record or counted unreadable (never dropped unsaid)."""
    with open(_TLOG, "wb") as fh:
        fh.write(data)
    r = read_tlog(_TLOG)
    assert r.size == len(data)
    assert 0 <= r.bytes_read <= r.size
    if r.stopped is None:
        assert r.bytes_read == r.size
    else:
        assert "byte" in r.stopped and r.bytes_read < r.size
    assert len(r.records) <= r.frames
    assert r.frames == len(r.records) + r.unreadable, "a frame read neither as a record nor counted"
    times = [t for t, _ in r.records]
    assert all(946684800.0 <= t <= 4102444800.0 for t in times)


# ------------------------------------------------------------------------------------------
# the course parser
# ------------------------------------------------------------------------------------------
TOKENS = ["0", "1", "2", "-1", "7", "1e309", "nan", "inf", "-inf", "NaN", "90", "-90", "90.0000001", "180",
          "-180.5", "1e-320", "0x10", "1_0", "\u0661", "\u00bd", "", "#", "# x", "9" * 5000, "-0", "+3",
          "47.3977", "8.5455", "100", "1e5", "\x00", "\t", "\u2028"]


def gen_course(rng: random.Random) -> str:
    lines = []
    for _ in range(rng.randint(0, 12)):
        if rng.random() < 0.7:
            lines.append(" ".join(rng.choice(TOKENS) if rng.random() < 0.4 else tok
                                  for tok in (str(rng.randint(0, 3)), f"{rng.uniform(-91, 91):.6f}",
                                              f"{rng.uniform(-181, 181):.6f}", f"{rng.uniform(0, 200):.1f}")))
        else:
            lines.append(" ".join(rng.choice(TOKENS) for _ in range(rng.randint(0, 6))))
    return rng.choice(["\n", "\r\n", "\r"]).join(lines)


def check_course(text: str) -> None:
    """course.parse: a Course, or a CourseError naming the line; nothing else."""
    try:
        c = course_mod.parse(text)
    except course_mod.CourseError as exc:
        assert str(exc)
        return
    assert len(c) >= 1
    for pid, r in c.routes.items():
        assert pid >= 0 and len(r.waypoints) >= 1
        pts = np.vstack([np.array(r.start)[None, :], r.waypoints])
        assert np.isfinite(pts).all()
        assert (np.abs(pts[:, 0]) <= 90).all() and (np.abs(pts[:, 1]) <= 180).all()
    # what was read is written back and read again the same
    again = course_mod.parse(course_mod.dumps(c))
    assert sorted(again.routes) == sorted(c.routes)


# ------------------------------------------------------------------------------------------
# the protocol machines, one vehicle each (sysid 1, component 1)
# ------------------------------------------------------------------------------------------
SRC = (1, 1, 1, 2, 3, 255)          # mostly the machine's own vehicle, some others


def _machines(setup: int, now: float = 100.0):
    """Each machine in one of a few states worth fuzzing (idle, mid-transfer, holding...)."""
    rtt = RttEstimator()
    m = MissionClient(1, 1, own_system=OWN_SYS, own_component=OWN_COMP, rtt=rtt)
    h = Handover(1, 1, profile=PX4 if setup % 2 else ARDUPLANE, rtt=rtt, own_system=OWN_SYS,
                 own_component=OWN_COMP, pipeline=True)
    ch = CommandChannel(1, 1, retry=RetryPolicy(), rtt=rtt, own_system=OWN_SYS, own_component=OWN_COMP)
    tel = TelemetryRequest(CommandChannel(1, 1, retry=RetryPolicy(), rtt=rtt, own_system=OWN_SYS,
                                          own_component=OWN_COMP))
    pr = ParamReader(1, 1, ARDUPLANE.performance_params, rtt=rtt, own_system=OWN_SYS, own_component=OWN_COMP)
    pr.start(now)
    tel.start(now)
    ch.issue(PendingCommand(Kind.MODE, "mode", lambda a: mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_DO_SET_MODE, a - 1, 1, 15, 0, 0, 0, 0, 0), ack_command=mavlink.MAV_CMD_DO_SET_MODE,
        mode=15), now)
    ch.issue(PendingCommand(Kind.TARGET, "target", lambda a: mavlink.MAVLink_heartbeat_message(0, 0, 0, 0, 0, 3),
                            ack_command=None, target=Target(1.0, 2.0, 100.0)), now)
    if setup % 4 == 1:
        m.start_download(now)
    elif setup % 4 == 2:
        m.start_upload(waypoint_mission([(47.0, 8.0, 100.0), (47.001, 8.0, 100.0)], home=(47.0, 8.0, 0.0)), now)
    elif setup % 4 == 3:
        m.start_set_current(2, now)
    hb = fuzzgen.wire(mavlink.MAVLink_heartbeat_message, [1, h.profile.autopilot, 0x89, h.profile.auto, 4, 3], 1, 1, 0)
    h.on_message(hb, now)
    if setup % 3:
        h.steer(Target(47.0, 8.0, 100.0), now)
    return {"mission": m, "handover": h, "channel": ch, "telemetry": tel, "params": pr}


def on_machine(name: str, obj, msg, now: float) -> list:
    """Hand one message to the machine as the core does."""
    kind = msg.get_type()
    if name in ("mission", "handover", "params"):
        return obj.on_message(msg, now)
    if name == "channel":
        a = obj.on_command_ack(msg, now) if kind == "COMMAND_ACK" else \
            obj.on_mission_ack(msg, now) if kind == "MISSION_ACK" else None
        return [] if a is None else [a.cmd.build(1)]
    if name == "telemetry":
        if kind == "GLOBAL_POSITION_INT":
            obj.on_position(msg.time_boot_ms / 1000.0)
        return obj.on_command_ack(msg, now) if kind == "COMMAND_ACK" else []
    raise KeyError(name)


def poll_machine(name: str, obj, now: float) -> list:
    out = obj.poll(now)
    return out[0] if name == "channel" else out


# the messages each machine acts on: most inputs are these, the rest any type
SPOKEN = {
    "mission": ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_INT", "MISSION_REQUEST",
                "MISSION_ACK", "MISSION_CURRENT"),
    "handover": ("HEARTBEAT", "COMMAND_ACK", "MISSION_ACK", "MISSION_CURRENT"),
    "channel": ("COMMAND_ACK", "MISSION_ACK"),
    "telemetry": ("COMMAND_ACK", "GLOBAL_POSITION_INT"),
    "params": ("PARAM_VALUE", "PARAM_ERROR"),
}


def gen_machine_for(name: str):
    def gen(rng: random.Random):
        return rng.randrange(12), [(fuzzgen.rnd_message(rng, names=SPOKEN[name] if rng.random() < 0.8 else None,
                                                        src=SRC), rng.uniform(0, 5))
                                   for _ in range(rng.randint(1, 8))]
    return gen


# the channel and the telemetry request judge an ack by its target ids only: they sit behind
# the core's per-(link, sysid) demultiplexer, which hands them only their vehicle's messages
SOURCE_CHECKED = ("mission", "handover", "params")


def check_machine(name: str, arg) -> None:
    """A machine never raises on any message; one from another system (or, where the machine
    checks it, component) changes nothing in it; whatever it sends back is a packable message."""
    setup, msgs = arg
    obj = _machines(setup)[name]
    now = 100.0
    mav = mavlink.MAVLink(None, srcSystem=OWN_SYS, srcComponent=OWN_COMP)
    for msg, dt in msgs:
        now += dt
        out = poll_machine(name, obj, now)          # time passes first: retries, timeouts
        foreign = msg.get_srcSystem() != 1 or (msg.get_srcComponent() != 1 and name != "params")
        before = snapshot(obj) if foreign and name in SOURCE_CHECKED else None
        out += on_machine(name, obj, msg, now)
        if before is not None:
            assert snapshot(obj) == before, \
                f"{name}: a {msg.get_type()} from {msg.get_srcSystem()}/{msg.get_srcComponent()} changed it"
        if not getattr(msg, "fuzz_raw", False):
            for m in out:
                m.pack(mav)


# ------------------------------------------------------------------------------------------
# the sans-IO core
# ------------------------------------------------------------------------------------------
FLEET = [(0, 1), (0, 2), (0, 3), (1, 1)]       # (link, sysid): sysid 1 on two links is two aircraft


def _station() -> GroundStation:
    gs = GroundStation(ServiceConfig(connect=["a", "b"]), links=2)
    for k, (link, sysid) in enumerate(FLEET):
        ap = mavlink.MAV_AUTOPILOT_PX4 if sysid == 3 else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        gs.on_message(link, fuzzgen.wire(mavlink.MAVLink_heartbeat_message, [1, ap, 0x89, 10, 4, 3], sysid, 1, 0), 0.0)
        gs.on_message(link, fuzzgen.wire(mavlink.MAVLink_global_position_int_message,
                                         [1000, 473977420 + 3000 * k, 85455940, 600000, 100000, 1100, 0, 0, 9000],
                                         sysid, 1, 1), 0.0)
    gs.poll(0.5)
    # the local frame the first tick would make around these fixes, made once (pyproj's
    # transformer costs more than the rest of an input)
    global _FRAME
    if _FRAME is None:
        from groundstation.avoid import geo
        _FRAME = geo.LocalFrame.around(np.array([v.track.fix.lat for v in gs.vehicles.values()]),
                                       np.array([v.track.fix.lon for v in gs.vehicles.values()]))
    gs.frame = _FRAME
    return gs


_FRAME = None


STATION_SPOKEN = tuple(sorted({n for v in SPOKEN.values() for n in v} | {"TIMESYNC", "ADSB_VEHICLE"}))


def gen_station(rng: random.Random):
    return [(rng.randrange(2), fuzzgen.rnd_message(rng, names=STATION_SPOKEN if rng.random() < 0.7 else None,
                                                   src=(1, 2, 3, 4, 200)), rng.uniform(0, 0.5))
            for _ in range(rng.randint(1, 8))]


def check_station(seq) -> None:
    """GroundStation.on_message: never raises; a message from one aircraft (link, sysid) leaves
    every other aircraft's track, hand-over and mission place as they were; an impossible
    position is counted by the core and the track; a tick after any of it still decides."""
    gs = _station()
    now = 1.0
    mav = mavlink.MAVLink(None, srcSystem=OWN_SYS, srcComponent=OWN_COMP)
    states = {k: _vehicle_state(v) for k, v in gs.vehicles.items()}
    for link, msg, dt in seq:
        now += dt
        key = (link, msg.get_srcSystem())
        inv = gs.invalid_positions
        v = gs.vehicles.get(key)
        tinv = v.track.invalid if v is not None else 0
        out = gs.on_message(link, msg, now)
        after = {k: _vehicle_state(v) for k, v in gs.vehicles.items()}
        for k, s in states.items():
            assert k == key or after[k] == s, f"a message from {key} changed aircraft {k}"
        states = after
        if msg.get_type() == "GLOBAL_POSITION_INT" and v is not None and not decode_global_position_int(msg):
            assert gs.invalid_positions == inv + 1 and v.track.invalid == tinv + 1
        if msg.get_type() == "ADSB_VEHICLE" and not _adsb_valid(msg):
            assert gs.invalid_positions == inv + 1, "an ADS-B report without a position not counted"
        if not getattr(msg, "fuzz_raw", False):
            for s in out:
                s.msg.pack(mav)
    for s in list(gs.poll(now)) + list(gs.tick(now)):
        s.msg.pack(mav)


def _adsb_valid(msg) -> bool:
    """ADSB_VEHICLE carries a position: ADSB_FLAGS_VALID_COORDS set, lat/lon in range, not 0/0."""
    return bool(msg.flags & 1) and abs(msg.lat) <= 900_000_000 and abs(msg.lon) <= 1_800_000_000 \
        and (msg.lat, msg.lon) != (0, 0)


def every_type(seed: int = 0, raw_share: float = 0.0) -> list:
    """One message of every type of the dialect with random extreme fields, from sysid 1."""
    rng = random.Random(seed)
    return [fuzzgen.rnd_message(rng, names=[c.msgname], src=(1,), raw_share=raw_share) for c in fuzzgen.CLASSES]


def _vehicle_state(v):
    return snapshot((v.track, v.guided, v.place, v.mission, v.telemetry, v.params, v.seen, v.last_repelled))


TARGETS = {
    "decode": (gen_bytes, check_decode),
    "udpin": (gen_udp, check_udp),
    "tcp": (gen_tcp, check_tcp),
    "tlog": (gen_tlog, check_tlog),
    "course": (gen_course, check_course),
    **{f"machine.{n}": (gen_machine_for(n), (lambda n: lambda a: check_machine(n, a))(n))
       for n in ("mission", "handover", "channel", "telemetry", "params")},
    "station": (gen_station, check_station),
}
