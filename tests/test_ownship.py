"""Own aircraft heard as ADS-B traffic are own aircraft (groundstation.core.ownship): each fleet
aircraft's own ADS-B report, mirrored back 0.3 s late as an ADS-B-in receiver on the link would
(AP_ADSB forwards what it hears), changes nothing of what the service does."""

from groundstation.shell.service import ServiceConfig

from ownship_measure import icao, mirror_tap
from test_station import World, head_on

ICAO = {1: icao(1), 2: icao(2)}


def mirrored(cfg=None, delay=0.3, seconds=60.0, mirror=True):
    a, b = head_on()
    w = World([a, b], cfg or ServiceConfig(connect=["sim"], download_missions=True))
    if mirror:
        w.lose = mirror_tap(delay)
    pairs = []
    w.run(seconds, each_tick=lambda w: pairs.extend(a_.pair for a_ in w.gs.alerting.alerts))
    return w, pairs


def test_an_aircrafts_own_adsb_report_is_merged_and_changes_nothing():
    base, _ = mirrored(mirror=False)
    w, pairs = mirrored()
    assert {w.gs.ownship.own(ICAO[1]), w.gs.ownship.own(ICAO[2])} == {1, 2}
    assert "agreed" in w.gs.ownship.merged[ICAO[1]][1]
    own = {tuple(sorted((s, i))) for s, i in ((1, ICAO[1]), (2, ICAO[2]))}
    assert not own & set(pairs)                     # no alert names an aircraft and its own report
    for s in (1, 2):
        assert abs(w.vehicle(s).guided.interventions - base.vehicle(s).guided.interventions) <= 1
        sent = w.sent_to(s, "MISSION_ITEM_INT")
        assert sent and len(sent) == len(base.sent_to(s, "MISSION_ITEM_INT"))


def test_named_by_the_operator_it_is_merged_at_once():
    cfg = ServiceConfig(connect=["sim"], download_missions=True, adsb_own={ICAO[1]: 1, ICAO[2]: 2})
    w, pairs = mirrored(cfg, seconds=10.0)
    assert "ICAO address" in w.gs.ownship.merged[ICAO[1]][1]


def test_not_merged_its_ghost_repels_the_aircraft():
    """The rule switched off (no report ever near enough its aircraft to agree): the same run's
    own reports are traffic, the service steers each aircraft away from its own ghost, and
    alerts name each aircraft with its own report."""
    base, _ = mirrored(mirror=False)
    cfg = ServiceConfig(connect=["sim"], download_missions=True, adsb_own_m=-1.0)
    w, pairs = mirrored(cfg)
    assert w.gs.ownship.own(ICAO[1]) is None and not w.gs.ownship.ours(ICAO[1])
    more = sum(len(w.sent_to(s, "MISSION_ITEM_INT")) for s in (1, 2))
    assert more > 2 * sum(len(base.sent_to(s, "MISSION_ITEM_INT")) for s in (1, 2))
    assert tuple(sorted((1, ICAO[1]))) in set(pairs)


def test_an_agreement_pending_is_not_traffic_either():
    """Merging waits adsb_own_s of agreement; meanwhile the agreeing report is not avoided
    (OwnShip.ours): the rule held off for ever changes nothing either."""
    base, _ = mirrored(mirror=False)
    w, pairs = mirrored(ServiceConfig(connect=["sim"], download_missions=True, adsb_own_s=1e9))
    assert w.gs.ownship.own(ICAO[1]) is None and w.gs.ownship.ours(ICAO[1])
    for s in (1, 2):
        assert len(w.sent_to(s, "MISSION_ITEM_INT")) == len(base.sent_to(s, "MISSION_ITEM_INT"))
    assert tuple(sorted((1, ICAO[1]))) not in set(pairs)
