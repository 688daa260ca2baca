"""Fuzzing the sans-IO core (issue 14, part 3): GroundStation.on_message with four aircraft
(sysid 1 on two links is two aircraft), fed well-formed messages of every ardupilotmega type
with extreme fields from them and from strangers; properties in tests/fuzz_targets.py
(check_station): nothing raises, a message from one aircraft changes no other aircraft's
track, hand-over, mission place or machines, an impossible position is counted, and the tick
after still decides."""

import pytest
from hypothesis import given, strategies as st

import fuzzgen
import fuzz_targets as ft

msg = st.one_of(fuzzgen.st_message(names=ft.STATION_SPOKEN, src=st.sampled_from((1, 2, 3, 4, 200))),
                fuzzgen.st_message(src=st.sampled_from((1, 2, 3, 4, 200))))
seqs = st.lists(st.tuples(st.integers(0, 1), msg, st.floats(0, 0.5)), min_size=1, max_size=8)


@given(seqs)
def test_core_never_raises_and_keeps_aircraft_apart(seq):
    ft.check_station(seq)


@pytest.mark.parametrize("seed,raw", [(0, 0.0), (1, 0.0), (2, 1.0)])
def test_every_message_type_of_the_dialect(seed, raw):
    """Every one of the dialect's message types, once, with random extreme fields (off the
    wire, or built in code with out-of-range ints), from aircraft (0, 1): the properties hold."""
    for m in ft.every_type(seed, raw):
        ft.check_station([(0, m, 0.1)])
