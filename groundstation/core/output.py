"""What one call of the core asks of the shell: the one output type.

Every entry point of :class:`groundstation.core.station.GroundStation` (``on_message``,
``poll``, ``tick``, ``take_over``, ``release_all``) returns an :class:`Output`. It carries the
messages to send, the routes the core now trusts, the new decision-log records, the journal's
new contents when they changed, whether a decision is wanted before the next scheduled tick,
and whether the shell must read the shared journal and call ``take_over``. Nothing else passes
from the core to the shell: no flag is left on the core for the shell to poll.
"""

from __future__ import annotations

from dataclasses import dataclass, field

FORWARD = -1       # Send.link for what only a forwarded GCS is told (alerts): no aircraft link


@dataclass(frozen=True)
class Send:
    link: int               # a link index, or FORWARD
    sysid: int | None       # the system it is for (routing); None: every peer on the link
    msg: object
    source: int | None = None   # pack as this system (COLLISION about an aircraft); None: ours


HELD_STATES = ("holding", "setting-current", "returning")


@dataclass(frozen=True)
class Held:
    """One aircraft as the journal records it."""

    link: int
    sysid: int
    state: str                                  # a HELD_STATES name
    target: tuple[float, float, float] | None   # lat, lon, alt above home, or None
    resume_seq: int
    since: float                                # the writer's clock, s

    def as_dict(self) -> dict:
        return {"link": self.link, "sysid": self.sysid, "state": self.state,
                "target": list(self.target) if self.target else None,
                "resume_seq": self.resume_seq, "since": self.since}


@dataclass
class Output:
    sends: list[Send] = field(default_factory=list)
    # (link, sysid) -> the address the core now trusts for it (only the ones that changed)
    routes: dict = field(default_factory=dict)
    decisions: list[dict] = field(default_factory=list)     # new decision-log records
    journal: list | None = None     # what is held now (Held), when it changed; None: unchanged
    tick_soon: bool = False         # a decision is wanted now, before the next scheduled tick
    # "take-over" (another service's aircraft, by their modes and its journal) or "journal" (only
    # what a gone writer's journal says): read the shared journal and call take_over with it
    read_journal: str | None = None

    def __iter__(self):
        return iter(self.sends)

    def __len__(self) -> int:
        return len(self.sends)
