"""Fuzzing the protocol machines (issue 14, part 3): MissionClient, Handover, CommandChannel,
TelemetryRequest and ParamReader, each in a few states, fed well-formed messages of every
ardupilotmega type with extreme fields (NaN, inf, huge and negative ints, empty strings,
wrong target ids); properties in tests/fuzz_targets.py (check_machine)."""

import math

import pytest
from hypothesis import given, strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

import fuzzgen
import fuzz_targets as ft


def inputs(name):
    msg = st.one_of(fuzzgen.st_message(names=ft.SPOKEN[name], src=st.sampled_from(ft.SRC)),
                    fuzzgen.st_message(src=st.sampled_from(ft.SRC)))
    return st.tuples(st.integers(0, 11), st.lists(st.tuples(msg, st.floats(0, 5)), min_size=1, max_size=8))


@pytest.mark.parametrize("name", sorted(ft.SPOKEN))
def test_machine_never_raises_and_ignores_other_systems(name):
    given(inputs(name))(lambda arg: ft.check_machine(name, arg))()


def _download_at_first_item():
    m = ft._machines(1)["mission"]
    m.on_message(fuzzgen.wire(mavlink.MAVLink_mission_count_message, [255, 190, 2, 0], 1, 1, 0), 100.1)
    return m


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_mission_item_without_a_finite_position_fails_the_download_said(bad):
    """Found by the fuzzer: MISSION_ITEM x = NaN raised ValueError (int(round(nan)))."""
    m = _download_at_first_item()
    item = fuzzgen.wire(mavlink.MAVLink_mission_item_message,
                        [255, 190, 0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, 16, 0, 1, 0, 0, 0, 0, bad, 8.0, 100.0, 0],
                        1, 1, 1)
    out = m.on_message(item, 100.2)
    assert m.failed and "not finite" in m.error and not m.busy
    assert [o.get_type() for o in out] == ["MISSION_ACK"]       # the vehicle is told we stopped


def test_a_negative_request_seq_is_refused_not_read_from_the_end():
    """Found by the fuzzer: MISSION_REQUEST_INT seq -1 (built in code) indexed the upload from
    its end; now it fails the upload like a seq past the end."""
    m = ft._machines(2)["mission"]
    req = fuzzgen.built(mavlink.MAVLink_mission_request_int_message, [255, 190, -1, 0], 1, 1, 0)
    m.on_message(req, 100.1)
    assert m.failed and "requested item -1" in m.error


@pytest.mark.parametrize("name", sorted(ft.SPOKEN))
@pytest.mark.parametrize("raw", [0.0, 1.0])
def test_every_message_type_into_every_machine(name, raw):
    """Every message type of the dialect, once each, into the machine in each of its states."""
    msgs = ft.every_type(3, raw)
    for setup in range(4):
        ft.check_machine(name, (setup, [(m, 0.05) for m in msgs]))
