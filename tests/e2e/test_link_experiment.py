"""The full loop on an impaired link (issue 5): ``simlink.experiments.link_experiment.run_one`` starts a
fleet with its links delayed and lossy under ``groundstation run`` on a shared simulated clock,
both on 127.0.0.1 with a free port, and stops both even on failure (its ``finally``).

What must hold whatever the encounters: the service measures the link it is given (the round
trip from TIMESYNC, the loss from MAVLink sequence numbers), sizes its command copies from that
loss, gets its commands through, and the compensation switch reaches the service.
"""

from __future__ import annotations

import pytest

from groundstation.mav.commands import copies_for_loss
from simlink.experiments.link_experiment import run_one, service_summary

from .conftest import REPO

DEMO = REPO / "missions" / "demo_8_500m.course"


@pytest.mark.alone
@pytest.mark.parametrize("compensation", [True, False])
def test_the_service_measures_a_slow_lossy_link_and_sizes_its_copies_from_it(tmp_path, compensation):
    latency_ms, loss = 250, 0.2
    # 2x, not 10x: what is measured must be the link, not the machine. Beside other test workers
    # a 15 ms scheduling delay is 150 ms of simulated round trip at 10x (0.654 s measured once
    # for this link's 0.5 s), and at 5x a fresh clone's CI run measured 0.695 and 0.811 s
    r = run_one(DEMO, 8, 500, latency_ms, loss, compensation, tmp_path, speed=2.0, duration=60.0)
    tag = f"demo_8_500m_lat{latency_ms}_loss20_{'comp' if compensation else 'nocomp'}"
    s = service_summary(tmp_path / "runs" / tag)
    assert s is not None, (tmp_path / "runs" / tag / "service.err").read_text()[-3000:]
    # a missed tick is the machine's load (another process beside it), not the link's doing:
    # a few are tolerated, as many as would shift the result are not
    assert s["compensation"] is compensation and s["missed_ticks"] <= 0.02 * s["ticks"]
    assert len(s["aircraft"]) == 8
    # the round trip is twice the one-way latency (jitter is +-20 %, uniform, so it averages out)
    assert r.rtt_s == pytest.approx(2 * latency_ms / 1000, abs=0.15)
    assert r.packet_loss_seen == pytest.approx(loss, abs=0.06)
    for a in s["aircraft"]:
        assert a["copies"] == copies_for_loss(a["packet_loss"]) == 3
        if a["commands_sent"]:
            assert a["transmissions"] > 2 * a["commands_sent"]
    sent = sum(a["commands_sent"] for a in s["aircraft"])
    acked = sum(a["commands_acknowledged"] for a in s["aircraft"])
    assert sent > 0 and acked >= 0.8 * sent, (sent, acked)
