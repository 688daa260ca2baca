"""Inputs for the fuzzers (tests/test_fuzz_*.py, tests/fuzz_campaign.py): well-formed MAVLink
messages of every ardupilotmega type with extreme field values, and link bytes.

Two front ends share one set of value pools: Hypothesis strategies for the deterministic
suites (they shrink a failure to its smallest form), and plain ``random.Random`` generators
for the million-input campaign (Hypothesis draws are too slow for 10^6 per target).

A message is "well-formed" when it went through the wire: built from the field values, packed
as MAVLink 2 from a chosen (sysid, compid) and parsed back by a fresh pymavlink parser, so it
is exactly what a link would deliver (ints within their C types, floats any IEEE-754 value
including NaN and inf, strings truncated to their char[] length).
"""

from __future__ import annotations

import math
import random
import struct

from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.shell.links import new_parser

INT_RANGES = {
    "int8_t": (-2**7, 2**7 - 1), "uint8_t": (0, 2**8 - 1),
    "int16_t": (-2**15, 2**15 - 1), "uint16_t": (0, 2**16 - 1),
    "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1),
    "int64_t": (-2**63, 2**63 - 1), "uint64_t": (0, 2**64 - 1),
}
SPECIAL_FLOATS = [math.nan, math.inf, -math.inf, 0.0, -0.0, 1e38, -1e38, 3.4e38, 1e-45, 1.0, -1.0]
SPECIAL_DOUBLES = SPECIAL_FLOATS + [1.7e308, -1.7e308, 5e-324]
HUGE = [-1, -2**31 - 1, 2**64, -2**63 - 1, 10**30, -10**30]
# the values the machines' guards let through (the receiver's own ids or broadcast, the
# plain mission, the first items, the float-degree frames): without them a random draw
# almost never gets past a guard to the code behind it
FIELD_BIAS = {"target_system": [0, 255], "target_component": [0, 190], "mission_type": [0], "seq": [0, 1, 2],
              "frame": [0, 3, 6, 10, 5], "count": [1, 2, 3, 65535], "base_mode": [0x89, 0x81, 0]}
BIAS_SHARE = 0.6
RAW_SHARE = 0.2      # of messages built in Python (not through the wire): ints out of their C type

# every message class of the dialect, by name, in msgid order (deterministic)
CLASSES = sorted(mavlink.mavlink_map.values(), key=lambda c: c.id)
BY_NAME = {c.msgname: c for c in CLASSES}
# the ones the core and its machines act on: drawn more often than the other ~290
INTERESTING = ["HEARTBEAT", "GLOBAL_POSITION_INT", "COMMAND_ACK", "MISSION_ACK", "MISSION_CURRENT",
               "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_INT", "MISSION_REQUEST",
               "PARAM_VALUE", "PARAM_ERROR", "TIMESYNC", "ADSB_VEHICLE", "STATUSTEXT"]
INTERESTING = [n for n in INTERESTING if n in BY_NAME]


def fields(cls):
    """[(name, C type, array length or 0)] in constructor order."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    return [(n, t, lengths.get(n, 0)) for n, t in zip(cls.fieldnames, cls.fieldtypes)]


def _biased(name: str, ctype: str) -> list:
    lo, hi = INT_RANGES.get(ctype, (-math.inf, math.inf))
    return [v for v in FIELD_BIAS[name] if lo <= v <= hi]


def _float32(x: float) -> float:
    try:
        return struct.unpack("<f", struct.pack("<f", x))[0]
    except OverflowError:
        return math.copysign(math.inf, x)


# ------------------------------------------------------------------------------------------
# Hypothesis
# ------------------------------------------------------------------------------------------
def st_int(ctype: str, targets=(), raw=False):
    lo, hi = INT_RANGES[ctype]
    edges = [v for v in (lo, hi, 0, 1, lo + 1, hi - 1, *targets) if lo <= v <= hi]
    # small values too: sequence numbers, counts, enums and results the machines act on
    out = st.one_of(st.sampled_from(edges), st.integers(0, 5), st.integers(lo, hi))
    if raw:
        # a message built in Python never checked against its C type: huge, negative
        out = st.one_of(out, st.sampled_from(HUGE), st.integers())
    return out


def st_scalar(ctype: str, targets=(), raw=False):
    if ctype == "float":
        return st.one_of(st.sampled_from(SPECIAL_FLOATS), st.floats(width=32, allow_nan=True, allow_infinity=True))
    if ctype == "double":
        return st.one_of(st.sampled_from(SPECIAL_DOUBLES), st.floats(allow_nan=True, allow_infinity=True))
    return st_int(ctype, targets, raw)


def st_value(name: str, ctype: str, n: int, targets=(), raw=False):
    tg = targets if name.startswith("target_") else ()
    if name in FIELD_BIAS and not n and _biased(name, ctype):
        return st.one_of(st.sampled_from(_biased(name, ctype)), st_scalar(ctype, tg, raw))
    if ctype == "char":
        # empty, full-length, non-ASCII and NUL-ridden strings (pymavlink decodes char[] itself)
        return st.binary(max_size=max(n, 1))
    if n:
        return st.lists(st_scalar(ctype, tg, raw), min_size=n, max_size=n)
    return st_scalar(ctype, tg, raw)


@st.composite
def st_message(draw, names=None, src=st.integers(1, 255), comp=st.sampled_from([1, 0, 190, 255]),
               targets=(0, 1, 2, 190, 255), raw_share=RAW_SHARE):
    """One message off the wire: any type (or one of ``names``) from a drawn (sysid, compid)."""
    if names is None:
        cls = draw(st.one_of(st.sampled_from([BY_NAME[n] for n in INTERESTING]), st.sampled_from(CLASSES)))
    else:
        cls = BY_NAME[draw(st.sampled_from(list(names)))]
    raw = draw(st.integers(0, 99)) < 100 * raw_share
    values = [draw(st_value(n, t, k, targets, raw)) for n, t, k in fields(cls)]
    if raw:
        return built(cls, values, draw(src), draw(comp), draw(st.one_of(st.integers(0, 255), st.sampled_from(HUGE))))
    return wire(cls, values, draw(src), draw(comp), draw(st.integers(0, 255)))


# ------------------------------------------------------------------------------------------
# random.Random (the campaign)
# ------------------------------------------------------------------------------------------
def rnd_scalar(rng: random.Random, ctype: str, targets=(), raw=False):
    r = rng.random()
    if ctype in ("float", "double"):
        pool = SPECIAL_FLOATS if ctype == "float" else SPECIAL_DOUBLES
        if r < 0.3:
            return rng.choice(pool)
        if r < 0.6:
            return rng.uniform(-1e3, 1e3)
        return struct.unpack("<d", rng.getrandbits(64).to_bytes(8, "little"))[0] if ctype == "double" \
            else struct.unpack("<f", rng.getrandbits(32).to_bytes(4, "little"))[0]
    lo, hi = INT_RANGES[ctype]
    if raw and r < 0.1:
        return rng.choice(HUGE)
    if targets and r < 0.5:
        v = rng.choice(targets)
        if lo <= v <= hi:
            return v
    if r < 0.4:
        return rng.randint(0, 5)
    if r < 0.7:
        return rng.choice([v for v in (lo, hi, 0, 1, lo + 1, hi - 1) if lo <= v <= hi])
    return rng.randint(lo, hi)


def rnd_message(rng: random.Random, names=None, src=None, targets=(0, 1, 2, 190, 255), raw_share=RAW_SHARE):
    if names is not None:
        cls = BY_NAME[rng.choice(list(names))]
    else:
        cls = BY_NAME[rng.choice(INTERESTING)] if rng.random() < 0.5 else rng.choice(CLASSES)
    values = []
    raw = rng.random() < raw_share
    for n, t, k in fields(cls):
        tg = targets if n.startswith("target_") else ()
        if t == "char":
            values.append(bytes(rng.getrandbits(8) for _ in range(rng.randint(0, max(k, 1)))))
        elif k:
            values.append([rnd_scalar(rng, t, tg, raw) for _ in range(k)])
        elif n in FIELD_BIAS and _biased(n, t) and rng.random() < BIAS_SHARE:
            values.append(rng.choice(_biased(n, t)))
        else:
            values.append(rnd_scalar(rng, t, tg, raw))
    sysid = rng.choice(src) if src else rng.randint(1, 255)
    if raw:
        return built(cls, values, sysid, rng.choice([1, 1, 0, 190]), rng.choice([rng.randint(0, 255), *HUGE]))
    return wire(cls, values, sysid, rng.choice([1, 1, 0, 190]), rng.randint(0, 255))


# ------------------------------------------------------------------------------------------
def wire(cls, values, sysid: int, compid: int, seq: int):
    """Pack ``cls(*values)`` as MAVLink 2 from (sysid, compid) with sequence ``seq`` and parse it
    back: the message a link would hand over."""
    msg = cls(*values)
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    frame = msg.pack(mav)
    out = new_parser().parse_buffer(frame)
    assert out and len(out) == 1 and out[0].get_type() == cls.msgname, (cls.msgname, out)
    return out[0]


def built(cls, values, sysid: int, compid: int, seq: int):
    """``cls(*values)`` as Python code builds it, never packed: its ints may be out of their C
    type and its header's sequence number negative or huge; what a sans-IO caller can hand in."""
    msg = cls(*values)
    msg._header = mavlink.MAVLink_header(cls.id, seq=seq, srcSystem=sysid, srcComponent=compid)
    msg.fuzz_raw = True          # what it makes the receiver send need not be packable
    return msg


def frame_of(msg) -> bytes:
    return bytes(msg.get_msgbuf())


def valid_frames(rng: random.Random, n: int, sysid: int = 1) -> list[bytes]:
    """n valid frames (heartbeats and positions) from one sender, sequence numbers in order."""
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    out = []
    for k in range(n):
        if k % 2:
            m = mavlink.MAVLink_heartbeat_message(1, 3, 0x81, 10, 4, 3)
        else:
            m = mavlink.MAVLink_global_position_int_message(k * 250, 473977420 + k, 85455940, 600000, 100000,
                                                            1100, 0, 0, 9000)
        out.append(bytes(m.pack(mav)))
        mav.seq = (mav.seq + 1) % 256
    return out
