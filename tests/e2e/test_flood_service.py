"""A flood at the live service's udpin port does not starve the aircraft (issue 14, part 4): the
short version of tests/flood_demo.py, asserting on the telemetry the service measures per
aircraft (never on CPU).

Three aircraft fly a generated course for 12 s under ``groundstation run`` while one socket
sends 50,000 frames a second (half random bytes, half valid frames of a rogue sysid 99) to
the same port. Every process binds 127.0.0.1 and is stopped at the end, even on failure.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from .conftest import write_course

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))          # tests/, for flood_demo
import flood_demo                                                      # noqa: E402


@pytest.mark.alone
@pytest.mark.e2e
def test_every_aircraft_keeps_its_telemetry_rate_through_a_50k_frames_per_second_flood(tmp_path):
    course = write_course(tmp_path / "three.course", 3, 500, seed=11)
    r = flood_demo.run_once(course, 12.0, 50_000.0, 0.5, tmp_path / "run", warmup_s=7.0, say=lambda s: None)
    lk = r["link"]
    # the share of all datagrams reaching the port that the kernel dropped, its receive buffer
    # full behind the flood (UdpInLink.kernel_dropped, SO_RXQ_OVFL): indiscriminate, so an
    # aircraft's datagrams are lost in about that share whatever the service does
    kernel_share = lk["kernel_dropped"] / (lk["kernel_dropped"] + lk["datagrams"]) if lk["kernel_dropped"] else 0.0
    print(f"\nflood {r['flood_rate_achieved']:,} frames/s achieved ({r['flood']['sent']:,} sent); link dropped "
          f"{lk['dropped']:,}, bad {lk['bad']:,}; kernel dropped {lk['kernel_dropped']} ({kernel_share:.3f}); "
          f"per aircraft (end Hz, min Hz, worst age s, worst delay s, loss): "
          + ", ".join(f"{a['sysid']}: {a['telemetry_hz_end']}, {a['telemetry_hz_min']}, {a['worst_fix_age_s']}, "
                      f"{a['worst_fix_delay_s']}, {a['packet_loss']}" for a in r["aircraft"]))
    assert r["flood_rate_achieved"] > 20_000, "the flood was too thin to show anything"
    assert r["rogue_tracked"] and r["link"]["bad"] > 0           # the flood reached the core, and was counted
    assert [a["sysid"] for a in r["aircraft"]] == [1, 2, 3]
    for a in r["aircraft"]:
        # 4 Hz asked; TelemetryPolicy.accept takes 0.7 of it as granted
        assert a["telemetry_hz_end"] is not None and a["telemetry_hz_end"] >= 3.5, a
        assert a["telemetry_hz_min"] is not None and a["telemetry_hz_min"] >= 2.8, a
        # every position read within 1 s of its time (Track.worst_delay): the flood held none
        # up. (The worst fix age, printed, also counts a sender paused on a busy machine.)
        assert a["worst_fix_delay_s"] < 1.0, a
        # the service's own queues dropped from the flood's one address only (UdpInLink.read);
        # beyond the kernel's share, an aircraft lost next to nothing
        assert a["packet_loss"] < kernel_share + 0.05, (a, kernel_share)
    assert lk["dropped_sources"] <= 1, lk
    assert lk["kernel_dropped"] is not None or not sys.platform.startswith("linux")
