"""Replay of .tlog files: tracks by log time, the original rules, damage reported (issue 6)."""

import json

import pytest

from groundstation.avoid import geo
from groundstation.tools import replay
from groundstation.tools.cli import main as gs_main
from groundstation.shell.links import TlogWriter, mavlink
from groundstation.avoid.params import PAPER as P

T0 = 1_800_000_000.0
LAT0, LON0 = 32.6, -85.49


class FakeClock:
    """Unix seconds the test sets: the clock a TlogWriter stamps with."""

    def __init__(self, t: float):
        self.t = t

    def __call__(self) -> float:
        return self.t


def write_log(path, seconds=30, rate=4, gap_m=(0.5, 30.5)):
    """Two aircraft flying north side by side, closing linearly from gap_m[1] to gap_m[0] metres."""
    mavs = {s: mavlink.MAVLink(None, srcSystem=s, srcComponent=1) for s in (1, 2)}
    clock = FakeClock(T0)
    fh = TlogWriter(str(path), clock=clock, append=False)      # the service's writer, on the log's clock
    try:
        for k in range(seconds * rate + 1):
            t = k / rate
            clock.t = T0 + t
            for s in (1, 2):
                mav = mavs[s]
                if k % rate == 0:
                    hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                           0, 10, mavlink.MAV_STATE_ACTIVE, 3)
                    fh.write(hb.pack(mav))
                # aircraft 2 starts 30 m east and closes to 0 m at the end, linearly
                east = 0.0 if s == 1 else gap_m[1] + (gap_m[0] - gap_m[1]) * t / seconds
                lat, lon = geo.destination(LAT0, LON0, 0.0, 11.176 * t)
                lat, lon = geo.destination(lat, lon, 90.0, east)
                m = mavlink.MAVLink_global_position_int_message(int(t * 1000), int(round(float(lat) * 1e7)),
                                                                int(round(float(lon) * 1e7)), 500000, 100000, 1118, 0, 0, 0)
                fh.write(m.pack(mav))
    finally:
        fh.close()
    return path


def test_counts_by_the_original_rules(tmp_path):
    path = write_log(tmp_path / "two.tlog")
    rep, _ = replay.analyse(str(path))
    # gap(t) = 30.5 - t: under 24 m for t = 7..30 (24 seconds), under 12 m for t = 19..30 (12)
    assert rep.conflicts == 24
    assert rep.collisions == 12
    assert [a["sysid"] for a in rep.aircraft] == [1, 2]
    assert rep.duration_s == pytest.approx(30.0)
    assert len(rep.encounters) == 1
    e = rep.encounters[0]
    assert e["sysids"] == [1, 2] and e["collision"]
    assert e["closest_m"] == pytest.approx(0.5, abs=0.05) and e["closest_at_s"] == 30.0
    assert rep.log["complete"] and rep.log["stopped"] is None
    # the paper's field reaches alpha * d_collision = 60 m, so a pair 30.5 m apart or closer
    # repels every second from t = 0 to 30: 31 advisories each, the intruder is the other
    # aircraft at the gap 30.5 - t, and each turns away: 1 (to the west) left, 2 right, by at
    # most dtheta_max
    assert P.alpha * P.d_collision >= 30.5
    for s, other, side in ((1, 2, -1), (2, 1, +1)):
        adv = [a for a in rep.advisories if a["sysid"] == s]
        assert [a["t_s"] for a in adv] == [float(t) for t in range(31)], adv
        for a in adv:
            assert a["intruder"] == other
            assert a["distance_m"] == pytest.approx(30.5 - a["t_s"], abs=0.06)
            assert side * a["turn"] > 0 and abs(a["turn"]) <= P.dtheta_max, a
    assert len(rep.advisories) == 62


def test_truncated_log_replays_up_to_the_damage(tmp_path):
    path = write_log(tmp_path / "t.tlog")
    data = path.read_bytes()
    (tmp_path / "cut.tlog").write_bytes(data[:-7])
    rep, _ = replay.analyse(str(tmp_path / "cut.tlog"))
    assert not rep.log["complete"]
    assert rep.log["stopped"].startswith("truncated at byte")
    assert rep.log["bytes_read"] < len(data) - 7
    assert rep.conflicts >= 23          # everything up to the cut is there


def test_corrupt_log_stops_and_says_where(tmp_path):
    path = write_log(tmp_path / "t.tlog")
    data = bytearray(path.read_bytes())
    rec = replay.read_tlog(str(path))
    middle = len(data) // 2
    # find a record boundary near the middle and break the frame's magic byte; a record is an
    # 8-byte timestamp and a MAVLink 2 frame (0xFD, payload length at +1, 10 header bytes and a
    # 2-byte CRC, unsigned), counted here without the reader's help
    pos, n = 0, 0
    while pos < middle:
        assert data[pos + 8] == 0xFD and data[pos + 10] & 0x01 == 0     # MAVLink 2, not signed
        pos += 8 + 10 + data[pos + 9] + 2
        n += 1
    data[pos + 8] = 0x55
    (tmp_path / "bad.tlog").write_bytes(bytes(data))
    rep, _ = replay.analyse(str(tmp_path / "bad.tlog"))
    assert rep.log["stopped"] == f"corrupt at byte {pos} (record {n + 1}): byte 0x55 where a MAVLink frame should start"
    assert rep.log["bytes_read"] == pos
    assert 0 < rep.log["frames"] < rec.frames


def test_bad_checksum_is_damage(tmp_path):
    path = write_log(tmp_path / "t.tlog", seconds=5)
    data = bytearray(path.read_bytes())
    data[8 + 12] ^= 0xFF                         # a payload byte of the first frame
    (tmp_path / "crc.tlog").write_bytes(bytes(data))
    rep, _ = replay.analyse(str(tmp_path / "crc.tlog"))
    assert "bad checksum" in rep.log["stopped"] and rep.log["bytes_read"] == 0


def test_cli_json_and_plot(tmp_path, capsys):
    path = write_log(tmp_path / "two.tlog")
    assert gs_main(["replay", str(path), "--json", "--plot", str(tmp_path / "p.png")]) == 0
    out = json.loads(capsys.readouterr().out)
    # the same hand-worked counts as test_counts_by_the_original_rules, through the JSON
    assert [a["sysid"] for a in out["aircraft"]] == [1, 2]
    assert out["duration_s"] == pytest.approx(30.0)
    assert (out["conflicts"], out["collisions"]) == (24, 12)
    assert len(out["encounters"]) == 1 and out["encounters"][0]["closest_m"] == pytest.approx(0.5, abs=0.05)
    assert (tmp_path / "p.png").stat().st_size > 1000


def test_missing_file_is_one_line_error(tmp_path, capsys):
    assert gs_main(["replay", str(tmp_path / "nope.tlog")]) == 1
    assert "no such file" in capsys.readouterr().err
