"""The one .tlog writer, on the caller's clock (issue 13)."""

import struct
import time

import pytest

from groundstation.shell import clock as clock_mod
from groundstation.shell.links import TlogWriter


def stamps(path):
    """The timestamps of a .tlog of 1-byte frames, in seconds."""
    data = path.read_bytes()
    return [struct.unpack_from(">Q", data, k)[0] / 1e6 for k in range(0, len(data), 9)]


def test_writer_stamps_with_the_callers_clock(tmp_path):
    t = [1_800_000_000.0]
    w = TlogWriter(str(tmp_path / "a.tlog"), clock=lambda: t[0])
    for dt in (0.0, 0.25, 10.0, 600.0):
        t[0] = 1_800_000_000.0 + dt
        w.write(b"\xfd")
    w.close()
    assert stamps(tmp_path / "a.tlog") == pytest.approx([1_800_000_000.0, 1_800_000_000.25, 1_800_000_010.0,
                                                         1_800_000_600.0], abs=1e-6)
    assert w.frames == 4


def test_append_or_truncate(tmp_path):
    p = tmp_path / "b.tlog"
    for append in (True, True, False):
        w = TlogWriter(str(p), clock=lambda: 1_800_000_000.0, append=append)
        w.write(b"\xfd")
        w.close()
    assert len(stamps(p)) == 1


def test_writer_needs_the_callers_clock(tmp_path):
    with pytest.raises(TypeError):
        TlogWriter(str(tmp_path / "c.tlog"))


def test_the_service_stamps_its_tlog_with_its_own_clock(tmp_path):
    from groundstation.shell.service import Service, ServiceConfig

    class Fixed(clock_mod.Clock):
        def unix(self):
            return 1_700_000_123.5

    svc = Service(ServiceConfig(connect=["udpin:127.0.0.1:0"], tlog=str(tmp_path / "s.tlog")), Fixed())
    svc.tlog.write(b"\xfd")
    svc.close()
    assert stamps(tmp_path / "s.tlog") == [1_700_000_123.5]


def test_sim_clock_reads_as_unix_time_at_its_origin_plus_simulated_seconds():
    origin = time.monotonic() - 2.0                   # started two real seconds ago, at 10x
    a, b = clock_mod.SimClock(10.0, origin), clock_mod.SimClock(10.0, origin)
    now = a.unix()
    assert now == pytest.approx(time.time() - 2.0 + 20.0, abs=0.5)
    assert b.unix() == pytest.approx(a.unix(), abs=0.05)   # two processes on one origin stamp alike
    real = clock_mod.Clock()
    assert real.unix() == pytest.approx(time.time(), abs=0.05)
    t0, u0 = a(), a.unix()
    time.sleep(0.05)
    assert a.unix() - u0 == pytest.approx(a() - t0, abs=1e-3)   # Unix seconds advance as the clock does


def test_no_other_tlog_writer():
    # TlogWriter is the only code that writes .tlog records (simlink's fleet opens one on its
    # clock); a second copy of the record format is how the stamps drifted apart
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    hits = [str(p.relative_to(root)) for d in ("groundstation", "simlink") for p in (root / d).rglob("*.py")
            if 'struct.pack(">Q"' in p.read_text()]
    assert hits == ["groundstation/shell/links.py"]
