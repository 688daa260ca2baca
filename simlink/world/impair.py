"""Link impairment, sans-IO: packets and times in, packets that are due out.

One ``Link`` is one direction of one aircraft's radio. ``send(packet, now)`` hands it a packet
(a UDP datagram: real radios lose and delay whole frames); ``due(now)`` returns, in delivery
order, every packet whose delivery time has come. Times are seconds on whatever clock the
caller runs (the fleet's simulated clock), so at ``--speed 10`` a 500 ms latency is 500 ms of
simulated time.

The model, in the order it is applied to each packet:

* loss: with probability ``loss`` the packet is dropped (and nothing else happens to it);
* delay: ``latency_ms`` plus a uniform jitter in ``[-jitter_ms, +jitter_ms]``, never below 0;
  packets stay in order (first in, first out) however the jitter falls, as on a serial radio,
  because reordering is its own option;
* reorder: with probability ``reorder`` the packet is held back and delivered just after the
  next packet sent on the link (so the two swap), or after ``reorder_hold_s`` if no packet
  follows, so a reordered packet is never a lost one;
* duplicate: with probability ``duplicate`` a second copy follows, with its own delay draw.

Every draw comes from one ``random.Random`` per link, seeded from the run's seed and the link's
name, so a run can be repeated exactly given the same sequence of sends.
"""

from __future__ import annotations

import heapq
import random
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Impairment:
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    # A held-back packet goes out after this long if no later packet overtakes it.
    reorder_hold_s: float = 0.2

    def __post_init__(self):
        for name in ("loss", "duplicate", "reorder"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {p}")
        for name in ("latency_ms", "jitter_ms", "reorder_hold_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must not be negative, got {getattr(self, name)}")

    @property
    def clean(self) -> bool:
        return not (self.latency_ms or self.jitter_ms or self.loss or self.duplicate or self.reorder)


@dataclass
class LinkStats:
    sent: int = 0            # packets handed to the link
    lost: int = 0
    duplicated: int = 0
    reordered: int = 0
    delivered: int = 0

    def as_dict(self) -> dict:
        return dict(sent=self.sent, lost=self.lost, duplicated=self.duplicated,
                    reordered=self.reordered, delivered=self.delivered)


@dataclass
class ImpairedLink:
    impairment: Impairment = field(default_factory=Impairment)
    seed: int | str = 0

    def __post_init__(self):
        self._rng = random.Random(f"simlink.world.impair:{self.seed}")
        self._queue: list[tuple[float, int, bytes]] = []   # (delivery time, order, packet)
        self._order = 0
        self._last_fifo = float("-inf")                     # delivery time of the last in-order packet
        self._held: tuple[float, bytes] | None = None       # (release deadline, packet) awaiting a successor
        self.stats = LinkStats()

    # -- in ------------------------------------------------------------------------------
    def send(self, packet: bytes, now: float) -> None:
        imp, rng = self.impairment, self._rng
        self.stats.sent += 1
        if imp.loss and rng.random() < imp.loss:
            self.stats.lost += 1
            return
        t = self._fifo_time(now)
        copies = [t]
        if imp.duplicate and rng.random() < imp.duplicate:
            self.stats.duplicated += 1
            copies.append(self._fifo_time(now))
        if imp.reorder and self._held is None and rng.random() < imp.reorder:
            # Hold the first copy back until the next packet has been scheduled.
            self.stats.reordered += 1
            self._held = (t + imp.reorder_hold_s, packet)
            copies = copies[1:]
        elif self._held is not None:
            # This packet overtakes the held one, which follows right behind it.
            _, held = self._held
            self._held = None
            self._push(t, packet)
            self._push(t, held)
            copies = copies[1:]
        for c in copies:
            self._push(c, packet)

    def _fifo_time(self, now: float) -> float:
        imp = self.impairment
        d = imp.latency_ms
        if imp.jitter_ms:
            d += self._rng.uniform(-imp.jitter_ms, imp.jitter_ms)
        t = max(now + max(d, 0.0) / 1000.0, self._last_fifo)
        self._last_fifo = t
        return t

    def _push(self, t: float, packet: bytes) -> None:
        heapq.heappush(self._queue, (t, self._order, packet))
        self._order += 1

    # -- out -----------------------------------------------------------------------------
    def due(self, now: float) -> list[bytes]:
        if self._held is not None and self._held[0] <= now:
            t, packet = self._held
            self._held = None
            self._push(t, packet)
        out = []
        q = self._queue
        while q and q[0][0] <= now:
            out.append(heapq.heappop(q)[2])
        self.stats.delivered += len(out)
        return out

    def next_due(self) -> float | None:
        """The earliest time at which ``due`` will return something, or None when idle."""
        times = []
        if self._queue:
            times.append(self._queue[0][0])
        if self._held is not None:
            times.append(self._held[0])
        return min(times) if times else None

    def __len__(self) -> int:
        return len(self._queue) + (self._held is not None)
