"""Fuzzing the link ingest paths (issue 14, part 3): bytes into Link._decode, UdpInLink.read
with a parser per source address, and TcpLink.read. The properties live in
tests/fuzz_targets.py (shared with the long campaign, tests/fuzz_campaign.py)."""

import random

from hypothesis import given, strategies as st

import fuzzgen
import fuzz_targets as ft

# a frame of any message of the dialect, as a sender's bytes
frames = fuzzgen.st_message(raw_share=0).map(fuzzgen.frame_of)
# valid frames cut, bit-flipped, spliced with junk, or claiming 255 bytes they do not have
mutated = st.builds(lambda r, fs: ft.mutate(r, b"".join(fs)), st.randoms(use_true_random=False),
                    st.lists(frames, min_size=1, max_size=3))
chunks = st.lists(st.one_of(st.binary(max_size=300), frames, mutated), max_size=6)


@given(chunks)
def test_decode_never_raises_counts_garbage_and_resynchronises(cs):
    ft.check_decode(cs)


@given(st.builds(ft.gen_udp, st.randoms(use_true_random=False)))
def test_udpin_one_sources_garbage_never_costs_another_source_a_message(script):
    ft.check_udp(script)


@given(st.builds(ft.gen_tcp, st.randoms(use_true_random=False)))
def test_tcp_decodes_the_same_however_the_stream_is_split(arg):
    ft.check_tcp(arg)


def test_garbage_alone_is_counted_bad():
    """The counting property can fail: 300 bytes that are no frame decode to nothing and count."""
    link = ft.Link(0, "t")
    assert link._decode(ft.new_parser(), bytes(random.Random(3).getrandbits(8) | 1 for _ in range(300))) == []
    assert link.bad > 0 and link.messages == 0


def test_garbage_with_a_magic_byte_and_an_unknown_msgid_is_bad_not_a_message():
    """Found by the campaign: 0xFE, a length, and msgid 145 (in no dialect here) decoded as an
    UNKNOWN_145 'message' from sysid 29, its checksum unchecked (pymavlink has no CRC_EXTRA
    for it), counted as a message and handed to the core. It is counted bad now."""
    junk = bytes([0xFE, 0x87, 0x10, 0x1D, 0xC9, 0x91]) + bytes(range(95))
    link = ft.Link(0, "t")
    parser = ft.new_parser()
    got = link._decode(parser, junk) + link._decode(parser, ft.FLUSH)
    assert not any(m.get_type().startswith("UNKNOWN") for m in got)
    assert link.bad >= 1 and link.messages == len(got)
