"""Fuzzing the .tlog reader (issue 14, part 3): groundstation.tools.replay.read_tlog on damaged,
truncated and random logs; properties in tests/fuzz_targets.py (check_tlog)."""

import struct

from hypothesis import given, strategies as st

import fuzzgen
import fuzz_targets as ft
from groundstation.tools.replay import read_tlog

logs = st.one_of(st.binary(max_size=400), st.builds(ft.gen_tlog, st.randoms(use_true_random=False)),
                 st.lists(fuzzgen.st_message(raw_share=0).map(fuzzgen.frame_of), max_size=6).map(ft._tlog_bytes))


@given(logs)
def test_read_tlog_never_raises_and_says_where_it_stopped(data):
    ft.check_tlog(data)


def test_a_timestamp_at_the_very_end_is_a_truncation(tmp_path):
    """Found by the fuzzer: a log ending right after a record's 8-byte timestamp raised
    IndexError in _frame_length instead of reporting the truncation."""
    hb = fuzzgen.valid_frames(ft.random.Random(1), 2)[1]
    p = tmp_path / "t.tlog"
    p.write_bytes(ft._tlog_bytes([hb]) + struct.pack(">Q", int(1.8e15)))
    r = read_tlog(str(p))
    assert len(r.records) == 1 and r.stopped and r.stopped.startswith("truncated at byte 29")


def test_a_frame_pymavlink_refuses_is_counted(tmp_path):
    """A whole frame pymavlink refuses for other than its checksum (here an incompat_flags bit
    it does not know) is skipped, but counted as unreadable, not dropped unsaid."""
    hb = bytearray(fuzzgen.valid_frames(ft.random.Random(1), 2)[1])
    hb[2] = 0x02
    p = tmp_path / "u.tlog"
    p.write_bytes(ft._tlog_bytes([bytes(hb)]))
    r = read_tlog(str(p))
    assert r.frames == 1 and r.records == [] and r.unreadable == 1 and r.stopped is None
