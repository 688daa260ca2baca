"""Course files: the original format both ways, every bad-file case, the seeded generator."""

import numpy as np
import pytest

from groundstation.shell import course
from groundstation.avoid import geo
from groundstation.shell.course import CourseError

GOOD = """# a comment
0 32.606510 -85.486022 400.000000
1 32.602194 -85.489150 400.000000

#Plane ID: 0
0 32.605854 -85.485862 400.000000
0 32.604298 -85.488979 400.000000
1 32.604702 -85.490057 400.000000
"""


def test_parse_starts_and_waypoints():
    c = course.parse(GOOD, "good.course")
    assert c.plane_ids == [0, 1]
    assert c.routes[0].start == (32.606510, -85.486022, 400.0)
    assert c.routes[0].waypoints.tolist() == [[32.605854, -85.485862, 400.0], [32.604298, -85.488979, 400.0]]
    assert c.routes[1].n_waypoints == 1
    assert c.name == "good"


def test_round_trip(tmp_path):
    c = course.parse(GOOD, "good.course")
    path = tmp_path / "again.course"
    course.save(c, path, {"Number of planes": 2})
    back = course.load(path)
    assert back.plane_ids == c.plane_ids
    for pid in c.plane_ids:
        assert back.routes[pid].start == c.routes[pid].start
        np.testing.assert_array_equal(back.routes[pid].waypoints, c.routes[pid].waypoints)


@pytest.mark.parametrize("text, line, cause", [
    ("0 32.6 -85.4 400\n0 32.6 abc 400\n", 2, "longitude 'abc' is not a number"),
    ("0 32.6 -85.4 400\n0 91.0 -85.4 400\n", 2, "latitude 91.0 is out of range"),
    ("0 32.6 -85.4 400\n0 32.6 -185.4 400\n", 2, "longitude -185.4 is out of range"),
    ("0 32.6 -85.4 400\n0 32.6 -85.4\n", 2, "expected 4 fields"),
    ("0 32.6 -85.4 400\n0 32.6 -85.4 400 7\n", 2, "expected 4 fields"),
    ("x 32.6 -85.4 400\n", 1, "plane ID 'x' is not an integer"),
    ("-1 32.6 -85.4 400\n", 1, "plane ID -1 is negative"),
    ("0 32.6 -85.4 nan\n0 32.6 -85.4 400\n", 1, "altitude 'nan' is not finite"),
    ("0 32.6 -85.4 400\n0 32.6 -85.4 400\n1 32.6 -85.4 400\n", 3, "plane 1 has a start position but no waypoints"),
    ("# only comments\n\n", None, "no plane records"),
])
def test_bad_course_names_file_line_and_cause(tmp_path, text, line, cause):
    path = tmp_path / "bad.course"
    path.write_text(text)
    with pytest.raises(CourseError) as err:
        course.load(path)
    assert err.value.line == line
    assert cause in err.value.cause
    where = f"{path}:{line}" if line else str(path)
    assert str(err.value).startswith(where + ": ")


def test_missing_file_and_binary_file(tmp_path):
    with pytest.raises(CourseError, match="no such file"):
        course.load(tmp_path / "nope.course")
    (tmp_path / "bin.course").write_bytes(b"\xff\xfe\x00\x01")
    with pytest.raises(CourseError, match="not a text file"):
        course.load(tmp_path / "bin.course")


def test_generator_is_seeded_and_keeps_the_original_settings():
    a = course.generate(8, 500, seed=7)
    b = course.generate(8, 500, seed=7)
    c = course.generate(8, 500, seed=8)
    assert course.dumps(a) == course.dumps(b)
    assert course.dumps(a) != course.dumps(c)
    assert a.plane_ids == list(range(8))
    assert all(a.routes[p].n_waypoints == 50 for p in a.plane_ids)
    frame = geo.LocalFrame(*course.NW_CORNER)
    pts = np.vstack([a.starts()] + [a.routes[p].waypoints for p in a.plane_ids])
    e, n = frame.to_local(pts[:, 0], pts[:, 1])
    assert e.min() >= -0.5 and e.max() <= 500.5 and n.max() <= 0.5 and n.min() >= -500.5
    s = a.starts()
    d = geo.distance(s[:, None, 0], s[:, None, 1], s[None, :, 0], s[None, :, 1])
    assert np.min(d[~np.eye(8, dtype=bool)]) >= 36.0 - 0.5     # rounding to 1e-6 deg is 0.11 m
    assert np.all(pts[:, 2] == 400.0)


def test_generated_course_parses_back(tmp_path):
    a = course.generate(4, 1000, seed=1)
    course.save(a, tmp_path / "g.course")
    back = course.load(tmp_path / "g.course")
    assert back.plane_ids == a.plane_ids
