"""Fuzzing the journal reader (issue 18): any bytes at the --state path give the aircraft the
journal really holds, or a JournalError naming the file; never another exception, and never an
entry outside what a hand-back may act on (a real sysid, a real place, a known state)."""

import json
import math

from hypothesis import given, strategies as st

from groundstation.shell import journal
from groundstation.shell.journal import HELD_STATES, JournalError

scalar = st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70), st.floats(allow_nan=True),
                   st.text(max_size=8), st.sampled_from(sorted(HELD_STATES)))
value = st.recursive(scalar, lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=6), kids, max_size=4),
                     max_leaves=12)
entry = st.fixed_dictionaries({"link": st.one_of(st.integers(-3, 1030), value), "sysid": st.one_of(st.integers(-3, 260), value),
                               "state": st.one_of(st.sampled_from(sorted(HELD_STATES)), value),
                               "target": st.one_of(st.none(), st.lists(st.one_of(st.floats(-200, 200), st.just(math.nan)),
                                                                       min_size=2, max_size=4), value),
                               "resume_seq": st.one_of(st.integers(-3, 70000), value)},
                              optional={"since": st.one_of(st.floats(allow_nan=True, allow_infinity=True), value)})
documents = st.one_of(
    st.binary(max_size=300),
    st.builds(lambda held, v: json.dumps({"version": v, "held": held}).encode(), st.lists(entry, max_size=4),
              st.sampled_from([1, 1, 1, 2, "1", None])),
    st.builds(lambda doc, n: doc[:n], st.builds(lambda held: json.dumps({"version": 1, "held": held}).encode(),
                                                st.lists(entry, max_size=3)), st.integers(0, 400)),
    st.integers(1, 200_000).map(lambda n: b"[" * n),            # nesting deeper than the parser's stack
)


@given(documents)
def test_any_journal_file_is_read_whole_or_refused_with_its_name(tmp_path_factory, raw):
    p = tmp_path_factory.mktemp("j") / "held.json"
    p.write_bytes(raw)
    try:
        held = journal.read(p)
    except JournalError as exc:
        assert str(p) in str(exc)
        return
    for h in held:
        assert 0 <= h.link <= 1023 and 1 <= h.sysid <= 255 and 0 <= h.resume_seq <= 65535
        assert h.state in HELD_STATES
        assert h.target is None or (-90 <= h.target[0] <= 90 and -180 <= h.target[1] <= 180
                                    and all(math.isfinite(x) for x in h.target))
    assert len({(h.link, h.sysid) for h in held}) == len(held)
