"""Link impairment, sans-IO: packets and times in, due packets out."""

from __future__ import annotations

from collections import Counter

import pytest

from simlink.world.impair import ImpairedLink, Impairment


def packets(n):
    return [k.to_bytes(4, "big") for k in range(n)]


def drain(link, t_end, dt=0.001, t0=0.0):
    """Everything the link delivers from t0 to t_end, with delivery times."""
    out = []
    t = t0
    while t <= t_end + 1e-12:
        out += [(t, p) for p in link.due(t)]
        t = round(t + dt, 9)
    return out


def send_all(link, pkts, spacing=0.01):
    for k, p in enumerate(pkts):
        link.send(p, k * spacing)


def test_clean_link_delivers_at_once_in_order():
    link = ImpairedLink(Impairment(), seed=1)
    assert Impairment().clean
    for p in packets(5):
        link.send(p, 1.0)
    assert link.due(1.0) == packets(5)
    assert link.next_due() is None and len(link) == 0


def test_latency_is_exact_and_nothing_arrives_early():
    link = ImpairedLink(Impairment(latency_ms=250), seed=1)
    link.send(b"a", 10.0)
    assert link.due(10.249) == []
    assert link.next_due() == pytest.approx(10.25)
    assert link.due(10.25) == [b"a"]


def test_jitter_stays_in_its_band_and_keeps_order():
    link = ImpairedLink(Impairment(latency_ms=100, jitter_ms=50), seed=7)
    pkts = packets(500)
    send_all(link, pkts, spacing=0.005)
    got = drain(link, 4.0)
    assert [p for _, p in got] == pkts                    # FIFO despite jitter
    delays = [t - int.from_bytes(p, "big") * 0.005 for t, p in got]
    assert min(delays) >= 0.050 - 1e-9
    assert max(delays) <= 0.150 + 0.005 + 0.002          # band, plus FIFO hold-up behind a slow one
    assert max(delays) - min(delays) > 0.05              # it does jitter


def test_loss_rate_and_the_seed_repeats_a_run():
    def lost_set(seed):
        link = ImpairedLink(Impairment(loss=0.2), seed=seed)
        pkts = packets(10000)
        for p in pkts:
            link.send(p, 0.0)
        kept = set(link.due(0.0))
        return {p for p in pkts if p not in kept}, link.stats
    a, stats = lost_set(3)
    b, _ = lost_set(3)
    c, _ = lost_set(4)
    assert a == b and a != c
    assert 1800 < len(a) < 2200                          # 20 % of 10000, within ~5 sigma
    assert stats.lost == len(a) and stats.delivered == 10000 - len(a)


def test_duplicates_are_identical_copies():
    link = ImpairedLink(Impairment(duplicate=0.3, latency_ms=20, jitter_ms=10), seed=5)
    pkts = packets(2000)
    send_all(link, pkts, spacing=0.002)
    got = [p for _, p in drain(link, 5.0)]
    extra = len(got) - len(pkts)
    assert 500 < extra < 700 and link.stats.duplicated == extra
    assert set(got) == set(pkts)
    # every packet arrives once or, if duplicated, exactly twice (packets() are all distinct,
    # so a byte-identical copy is the only way to see one twice)
    times = Counter(got)
    assert set(times.values()) == {1, 2}
    assert sum(1 for k in times.values() if k == 2) == extra


def test_reorder_swaps_but_never_loses():
    link = ImpairedLink(Impairment(reorder=0.2, latency_ms=30), seed=11)
    pkts = packets(1000)
    send_all(link, pkts, spacing=0.01)
    got = [p for _, p in drain(link, 12.0)]
    assert sorted(got) == pkts                           # all there, once each
    inversions = sum(1 for a, b in zip(got, got[1:]) if a > b)
    assert 120 < inversions < 260 and link.stats.reordered == inversions


def test_a_held_packet_is_released_when_nothing_follows():
    link = ImpairedLink(Impairment(reorder=1.0, reorder_hold_s=0.2), seed=0)
    link.send(b"only", 1.0)
    assert link.due(1.1) == []
    assert link.next_due() == pytest.approx(1.2)
    assert link.due(1.2) == [b"only"]


def test_probabilities_are_checked():
    with pytest.raises(ValueError):
        Impairment(loss=1.5)
    with pytest.raises(ValueError):
        Impairment(latency_ms=-1)
