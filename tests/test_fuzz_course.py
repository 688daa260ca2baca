"""Fuzzing the course parser (issue 14, part 3): groundstation.shell.course.parse returns a Course or
raises CourseError naming the line, for any text; properties in tests/fuzz_targets.py."""

from hypothesis import given, strategies as st

import fuzz_targets as ft

token = st.one_of(st.sampled_from(ft.TOKENS), st.floats().map(repr), st.integers().map(str),
                  st.text(max_size=6))
line = st.one_of(st.lists(token, max_size=6).map(" ".join),
                 st.tuples(st.integers(0, 3), st.floats(-91, 91), st.floats(-181, 181), st.floats(0, 200))
                 .map(lambda t: " ".join(map(str, t))))
texts = st.one_of(st.text(max_size=200), st.builds(lambda ls, sep: sep.join(ls), st.lists(line, max_size=12),
                                                  st.sampled_from(["\n", "\r\n", "\r", "\x0c"])),
                  st.builds(ft.gen_course, st.randoms(use_true_random=False)))


@given(texts)
def test_parse_returns_a_course_or_a_course_error(text):
    ft.check_course(text)
