"""The live service's I/O shell: links, bytes, signals, the status file. Nothing else.

Every decision is the sans-IO core's (:class:`groundstation.core.station.GroundStation`): this loop
reads every link, hands each decoded message to the core, calls its ``poll`` and, once a
tick, its ``tick``, and writes what they return to the link (and sysid) they name, packed with
that link's own advancing sequence numbers, into the tlog and to the forwarded GCS. It also
reopens dead links, routes a forwarded GCS's messages to the aircraft, and hands every
aircraft back on exit.
"""

from __future__ import annotations

import json
import logging
import math
import os
import selectors
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

from groundstation.shell import decision_log as decisions_mod, journal
from groundstation.shell.clock import Clock
from groundstation.shell.links import Link, LinkError, PortInUse, TlogWriter, mavlink, parse_url
from groundstation.mav.codec import pack_frame
from groundstation.mav.signing import sign_outgoing
from groundstation.core.config import Config
from groundstation.core.output import FORWARD, Output
from groundstation.core.station import GroundStation

log = logging.getLogger("groundstation")


@dataclass
class ServiceConfig(Config):
    """The core's Config and the shell's own settings: links, files, the page, the exit."""

    connect: list[str] = field(default_factory=list)
    forward: str | None = None
    tlog: str | None = None
    status: str | None = None
    summary: str | None = None      # the --json summary, rewritten atomically every tick
    duration: float | None = None
    reconnect_s: float = 2.0
    state: str | None = None        # the journal of what we hold; None: journal.default_path(connect)
    journal: bool = True            # False: keep no journal (tests that do not want one)
    decisions: str | None = None    # the decision log, JSON lines (groundstation.shell.decision_log)
    web: str | None = None          # HOST:PORT of the operator's page (groundstation.shell.web)
    tiles: str | None = None        # the page's map tiles, a {z}/{x}/{y} URL (None: no map)
    exit_grace_s: float = 30.0      # on stop, keep what we hold this long at most, until each is clear
    # wall seconds a decision may take before coordinated's unsolved clusters fly tuned: this
    # share of a tick's period (of wall time: a sped-up clock shortens it); None: no budget
    decision_budget_s: float | None = None
    decision_budget_share: float = 0.5

    def check(self) -> None:
        super().check()
        if not self.connect:
            raise ValueError("give at least one --connect URL")
        if self.web:
            from groundstation.shell.web import parse_address
            parse_address(self.web)
        if self.tiles and not self.web:
            raise ValueError("--tiles needs --web")


class Service:
    def __init__(self, cfg: ServiceConfig, clock: Clock | None = None):
        cfg.check()
        self.cfg = cfg
        self.clock = clock or Clock()
        self.links: list[Link] = [parse_url(i, url, cfg.sysid, cfg.compid) for i, url in enumerate(cfg.connect)]
        self.journal_path = None
        inherited = []
        if cfg.journal:
            self.journal_path = Path(cfg.state) if cfg.state else journal.default_path(cfg.connect)
            try:
                inherited = journal.read(self.journal_path)
            except journal.JournalError as exc:
                # a bad journal is said, and set aside (never half-read): start holding nothing
                log.error("%s; starting as if nothing were held (the file is kept as %s.bad)", exc, self.journal_path)
                os.replace(self.journal_path, str(self.journal_path) + ".bad")
            log.info("journal of held aircraft: %s%s", self.journal_path,
                     f" (the previous run held {len(inherited)}: "
                     + ", ".join(f"sysid {h.sysid} on link {h.link}" for h in inherited) + ")" if inherited else "")
            meta = journal.read_meta(self.journal_path)
            if inherited and journal.writer_running(meta):
                # a journal shared (--state) with a service that is running: its aircraft are its
                # own, not a crashed run's of ours; listen for it (and re-read the file if we take over)
                log.warning("the journal is kept by a running service (pid %s): its %d aircraft are its own; "
                            "listening for it", meta.get("pid"), len(inherited))
                inherited = []
        budget = cfg.decision_budget_s
        if budget is None and cfg.avoidance == "coordinated":
            # a decision may use decision_budget_share of a tick's wall time (a simulated clock
            # running faster leaves it less)
            budget = cfg.decision_budget_share / (cfg.tick_hz * self.clock.speed)
        self.tick_soon = False          # the core asked for a decision before the next tick
        self.core = GroundStation(cfg, len(self.links), inherited=inherited,
                                  unix_offset=self.clock.unix() - self.clock(), timer=time.perf_counter,
                                  decision_budget_s=budget)
        self.senders = {lk.index: mavlink.MAVLink(None, srcSystem=cfg.sysid, srcComponent=cfg.compid) for lk in self.links}
        if cfg.signing_key:
            # everything we send is signed, one signing stream per link (link id = link index)
            for index, mav in self.senders.items():
                sign_outgoing(mav, cfg.signing_key, index, self.clock.unix())
        self.tlog = TlogWriter(cfg.tlog, clock=self.clock.unix) if cfg.tlog else None
        self.forward: Link | None = parse_url(len(self.links), cfg.forward, cfg.sysid, cfg.compid) if cfg.forward else None
        self.sel = selectors.DefaultSelector()
        self.next_open: dict[int, float] = {}
        self.stop_requested = False
        self.stop_signals = 0           # a second Ctrl-C: hand back at once, without the grace
        self.next_tick = 0.0
        self.exit_report: dict = {}
        self.missed_ticks = 0
        self.started = None
        self.link_events: list[str] = []
        # COLLISION about an aircraft goes out in that aircraft's name (codec.collision_message):
        # a packer of its own per system, so its sequence numbers are a stream of their own
        self.proxies: dict[int, mavlink.MAVLink] = {}
        self.decision_log = decisions_mod.Writer(cfg.decisions) if cfg.decisions else None
        self.web = None
        if cfg.web:
            from groundstation.shell.web import WebServer
            self.web = WebServer(cfg.web, tiles=cfg.tiles)
        # the page's snapshots a second (real time): the issue asks at least 4, and the loop wakes
        # every 50 ms, so 5 on a fixed grid keeps every second above 4; 1 while no page is connected
        # (/api/state is then at most a second old, and nothing is built that nobody reads)
        self.publish_hz, self.publish_idle_hz = 5.0, 1.0
        self._next_publish = 0.0

    @property
    def vehicles(self) -> dict:
        return self.core.vehicles

    # -- links ----------------------------------------------------------------------------------
    def _open(self, link: Link, now: float) -> None:
        try:
            link.open()
        except PortInUse:
            raise                   # not a link to retry: another service is there (run() stops)
        except (LinkError, OSError, ValueError) as exc:
            if link.error != str(exc):
                log.warning("%s; retrying every %.0f s", exc, self.cfg.reconnect_s)
                self.link_events.append(str(exc))
            link.error = str(exc)
            self.next_open[link.index] = now + self.cfg.reconnect_s
            return
        log.info("%s open", link.describe())
        self.sel.register(link.fileno(), selectors.EVENT_READ, link)

    def _drop(self, link: Link, why: str, now: float) -> None:
        log.warning("%s died: %s; reconnecting", link.describe(), why)
        self.link_events.append(f"{link.describe()} died: {why}")
        try:
            self.sel.unregister(link.fileno())
        except (KeyError, ValueError, OSError, AttributeError):
            pass
        link.close()
        link.error = why
        self.next_open[link.index] = now + self.cfg.reconnect_s

    def send(self, link: Link, msgs, sysid: int | None) -> None:
        mav = self.senders[link.index]
        for m in msgs:
            frame = pack_frame(mav, m)
            link.send(frame, sysid)
            if not link.up:
                # a send to a peer that hung up fails before a read sees it go: the same death
                self._drop(link, link.error or "send failed", self.clock())
                return
            if self.tlog:
                self.tlog.write(frame)
            if self.forward is not None and self.forward.up:
                self.forward.send(frame)

    def deliver(self, out: Output) -> None:
        """What the core returned: each message to the link it names (a link that is down drops
        it), what is for the forwarded GCS alone (alerts) to the tlog and --forward only; the
        routes it now trusts to the links; new decisions to the log and the page; the journal
        when what is held changed; and its asks (a decision soon, the shared journal read)."""
        for s in out.sends:
            if s.link == FORWARD:
                self._to_gcs(s)
                continue
            link = self.links[s.link]
            if link.up:
                self.send(link, [s.msg], s.sysid)
        for (index, sysid), source in out.routes.items():
            route = getattr(self.links[index], "route", None)
            if route is not None:
                route[sysid] = source
        if out.decisions:
            if self.decision_log is not None:
                self.decision_log.write(out.decisions)
            if self.web is not None:
                self.web.add_decisions(out.decisions)
        if out.journal is not None:
            self._write_journal(out.journal)
        self.tick_soon = self.tick_soon or out.tick_soon
        if out.read_journal is not None:
            self._read_shared_journal(out.read_journal, self.clock())

    def _to_gcs(self, s) -> None:
        if self.forward is None and self.tlog is None:
            return
        if s.source is None:
            mav = self.senders[0] if self.senders else mavlink.MAVLink(None, srcSystem=self.cfg.sysid,
                                                                        srcComponent=self.cfg.compid)
        else:
            mav = self.proxies.get(s.source)
            if mav is None:
                mav = self.proxies[s.source] = mavlink.MAVLink(None, srcSystem=s.source, srcComponent=self.cfg.compid)
                if self.cfg.signing_key:
                    sign_outgoing(mav, self.cfg.signing_key, len(self.links), self.clock.unix())
        frame = pack_frame(mav, s.msg)
        if self.tlog:
            self.tlog.write(frame)
        if self.forward is not None and self.forward.up:
            self.forward.send(frame)

    def publish(self, now: float) -> None:
        """The page's snapshot, ``publish_hz`` times a real second."""
        if self.web is None:
            return
        real = time.monotonic()
        if real < self._next_publish:
            return
        period = 1.0 / (self.publish_hz if self.web.clients else self.publish_idle_hz)
        # on a grid, so that the loop's wake-up jitter does not lengthen every period
        self._next_publish = self._next_publish + period if real - self._next_publish < period else real + period
        snap = self.core.snapshot(now)
        snap["links"] = [self._link_status(lk) for lk in self.links]
        snap["forward"] = None if self.forward is None else self._link_status(self.forward)
        self.web.publish(snap)

    def on_message(self, link: Link, msg, now: float, addr=None) -> None:
        if self.tlog:
            self.tlog.write(msg.get_msgbuf())
        if self.forward is not None and self.forward.up and link is not self.forward:
            self.forward.send(msg.get_msgbuf())
        if link is self.forward:
            self._from_gcs(msg)
            return
        self.deliver(self.core.on_message(link.index, msg, now, source=addr if hasattr(link, "route") else None))

    def _from_gcs(self, msg) -> None:
        """A GCS behind --forward talks to the aircraft: route by target_system."""
        target = getattr(msg, "target_system", 0)
        frame = msg.get_msgbuf()
        for v in self.core.vehicles.values():
            if target in (0, v.sysid):
                self.links[v.link].send(frame, v.sysid)

    def tick(self, now: float) -> None:
        self.tick_soon = False
        self.deliver(self.core.tick(now))
        if self.tlog:
            self.tlog.flush()               # a kill -9 loses at most one tick of the log
        if self.cfg.summary:
            self.write_summary(now, final=False)

    def _read_shared_journal(self, request: str, now: float) -> None:
        """The core asks for the journal (Output.read_journal): it took over from another
        service, and adds what that one's journal (shared through --state) says it held to what
        the aircraft's modes showed; or it became active after listening, and takes back what a
        journal whose writer is no longer running says is held, and nothing else."""
        held = []
        if self.journal_path is not None:
            try:
                held = journal.read(self.journal_path)      # the service we replace kept it
            except journal.JournalError as exc:
                log.error("%s; taking over from the aircraft's modes alone", exc)
            meta = journal.read_meta(self.journal_path)
            if request == "journal" and held and journal.writer_running(meta):
                log.warning("the journal's writer (pid %s) is running but not heard: its %d aircraft are left to it",
                            meta.get("pid"), len(held))
                held = []
        self.deliver(self.core.take_over(held, now, by_modes=request == "take-over"))

    def poll_machines(self, now: float) -> None:
        self.deliver(self.core.poll(now))
        self.publish(now)

    def _write_journal(self, held: list) -> None:
        """Whenever what we hold changes (a hold, a new target, a release; the core says when),
        atomically. Only the active service's core hands it out: a standby sharing the file must
        not wipe the active one's record."""
        if self.journal_path is None:
            return
        journal.write(self.journal_path, held, journal.writer_meta(connect=self.cfg.connect, nonce=self.core.nonce))

    def open_links(self) -> None:
        """Listen (and dial) now, before the first loop turn: a caller that starts aircraft
        right after wants none of their first messages lost. The page's server too."""
        if self.web is not None and self.web._loop is None:
            self.web.start()
            log.info("operator's page on %s", self.web.url)
        for link in self.links + ([self.forward] if self.forward else []):
            if not link.up:
                self._open(link, self.clock())

    def hand_back_all(self, timeout: float = 10.0) -> None:
        """Ctrl-C, SIGTERM, --duration: every aircraft we hold goes back to AUTO before exit.

        First each is kept, still steered, until its encounter is over and the hold hysteresis
        lets it go (the core's STOPPING role), for ``exit_grace_s`` at most, or until a second
        Ctrl-C; whatever is still held then is handed back at once."""
        held_at_stop, t0 = len(self.core.holding()), self.clock()
        self.exit_report = {"held_at_stop": held_at_stop, "released_when_clear": 0, "released_at_once": 0, "wait_s": 0.0}
        if not held_at_stop:
            return
        if self.cfg.exit_grace_s > 0 and self.stop_signals < 2:
            self.core.stop(self.clock())
            log.info("stopping: %d aircraft held; each handed back when clear (at most %g s; Ctrl-C again: now)",
                     len(self.core.holding()), self.cfg.exit_grace_s)
            self._loop(self.clock() + self.cfg.exit_grace_s,
                       lambda: not self.core.holding(self.clock()) or self.stop_signals >= 2)
        held = self.core.holding()
        self.exit_report.update(released_when_clear=held_at_stop - len(held), released_at_once=len(held),
                                wait_s=round(self.clock() - t0, 2))
        if not held:
            return
        self.deliver(self.core.release_all(self.clock()))
        log.info("handing %d aircraft back to AUTO", len(held))
        end = self.clock() + timeout
        while self.clock() < end and self.core.holding():
            self._pump(0.05)
            self.poll_machines(self.clock())

    def _pump(self, timeout: float) -> None:
        now = self.clock()
        for link in self.links + ([self.forward] if self.forward else []):
            if not link.up and now >= self.next_open.get(link.index, 0.0):
                self._open(link, now)
        # a udpin link reads fairly within a budget and may keep bytes queued (links.py,
        # UdpInLink.read): read those again now, without waiting for the socket to be readable
        queued = [lk for lk in self.links + ([self.forward] if self.forward else [])
                  if lk.up and getattr(lk, "pending", 0)]
        ready = [key.data for key, _ in self.sel.select(0.0 if queued else self.clock.real(timeout))]
        for link in ready + [lk for lk in queued if lk not in ready]:
            try:
                msgs = link.read()
            except LinkError as exc:
                self._drop(link, str(exc), self.clock())
                continue
            now = self.clock()
            for m, addr in msgs:
                self.on_message(link, m, now, addr)

    def run(self) -> dict:
        cfg = self.cfg
        self.started = self.clock()
        self.core.start(self.started)
        self.next_tick = self.started + 1.0 / cfg.tick_hz
        stop_at = self.started + cfg.duration if cfg.duration else math.inf
        self.open_links()
        if cfg.status:
            self.write_status(self.started)
        self._loop(stop_at, lambda: self.stop_requested)
        self.hand_back_all()
        self.deliver(self.core.flush(self.clock()))     # what changed since the last poll
        summary = self.summary(self.clock())
        if cfg.status:
            self.write_status(self.clock())
        if cfg.summary:
            journal.write_atomic(cfg.summary, json.dumps({**summary, "final": True}, default=str))
        self.close()
        return summary

    def _loop(self, until: float, done) -> None:
        """Read, poll and tick on schedule until ``until`` or ``done()``."""
        period = 1.0 / self.cfg.tick_hz
        while not done():
            now = self.clock()
            if now >= until:
                break
            self._pump(max(0.0, min(self.next_tick - now, 0.05)))
            now = self.clock()
            self.poll_machines(now)
            if self.tick_soon and now < self.next_tick:
                self.tick(now)              # an extra decision, off the schedule (the core asked)
            if now >= self.next_tick:
                late = now - self.next_tick
                if late > period:
                    self.missed_ticks += int(late // period)
                    self.next_tick += period * int(late // period)
                self.tick(now)
                self.next_tick += period
                if self.cfg.status:
                    self.write_status(now)

    def request_stop(self, *_args) -> None:
        self.stop_requested = True
        self.stop_signals += 1

    def install_signals(self) -> None:
        signal.signal(signal.SIGINT, self.request_stop)
        signal.signal(signal.SIGTERM, self.request_stop)

    def close(self) -> None:
        for link in self.links + ([self.forward] if self.forward else []):
            link.close()
        if self.tlog:
            self.tlog.close()
        if self.decision_log is not None:
            self.decision_log.close()
        if self.web is not None:
            self.web.stop()

    # -- reports --------------------------------------------------------------------------------
    def write_status(self, now: float) -> None:
        data = {"time": time.time(), **self.core.status(now), "links": [self._link_status(lk) for lk in self.links]}
        journal.write_atomic(self.cfg.status, json.dumps(data, indent=1, default=str))

    def write_summary(self, now: float, final: bool) -> None:
        """The --json summary as it stands, atomically (journal.write_atomic): a kill -9 or a
        power cut leaves the last whole one, its "final" false."""
        journal.write_atomic(self.cfg.summary, json.dumps({**self.summary(now), "final": final}, default=str))

    def _link_status(self, lk: Link) -> dict:
        return {"index": lk.index, "url": lk.url, "up": lk.up, "messages": lk.messages, "bad": lk.bad,
                "sent": lk.sent, "error": lk.error, "datagrams": getattr(lk, "datagrams", None),
                "dropped": getattr(lk, "dropped", 0),
                "dropped_bytes": getattr(lk, "dropped_bytes", 0),
                # how many source addresses those were: a flood is one, an aircraft starved is more
                "dropped_sources": len(getattr(lk, "dropped_from", {})),
                # what the kernel dropped before the service read it (its receive buffer full:
                # this host's CPU fell behind), no source's fault; None where not counted
                "kernel_dropped": getattr(lk, "kernel_dropped", None)}

    def summary(self, now: float) -> dict:
        core = self.core

        def pct(values, q):
            return round(values.percentile(q), 3) if len(values) else None
        return {
            "duration_s": round(now - self.started, 2), "ticks": core.ticks, "missed_ticks": self.missed_ticks,
            "timed_out_ticks": core.timed_out_ticks,
            "avoidance": self.cfg.avoidance, "policy": self.cfg.policy, "command": self.cfg.command,
            "compensation": self.cfg.compensate,
            "sized": {"cpa_horizon": round(core.sized_params.cpa_horizon, 2),
                      "dtheta_max": round(core.sized_params.dtheta_max, 2)},
            "role": core.role.value, "nonce": core.nonce, "role_changes": core.role_changes,
            "aircraft": core.aircraft_summary(), "traffic": len(core.traffic),
            "interventions": core.interventions,
            "garbled_bytes_events": sum(lk.bad for lk in self.links), "invalid_positions": core.invalid_positions,
            "signing_rejected": dict(core.rejected),
            "links": [self._link_status(lk) for lk in self.links], "link_events": self.link_events,
            "exit": self.exit_report,
            "decision_ms_p50": pct(core.decision_ms, 50), "decision_ms_p99": pct(core.decision_ms, 99),
            "decision_latency_ms_p50": pct(core.decision_latency_ms, 50),
            "decision_latency_ms_p99": pct(core.decision_latency_ms, 99),
        }
