"""One round-trip estimate per vehicle, fed by every exchange that can time one.

TIMESYNC answers, command acknowledgements and mission-protocol replies all measure the same
path: the vehicle's link, both ways. Before, each kept its own smoothed figure and fed it to
the others; now they all sample one :class:`RttEstimator`, and everything that needs a round
trip (retry timeouts, the late-ack rule, the one-way delay that dates fixes and times the
latency compensation) reads it.

Smoothing is RFC 6298's (SRTT <- 7/8 SRTT + 1/8 R). ``rtt_min`` keeps the smallest *clean*
sample only: a reply to a re-sent request, or an ack that might answer a superseded command,
is ambiguous (Karn's rule), and is allowed to seed the smoothed figure only when there is none
yet, since over-estimating merely lengthens timeouts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class RttEstimator:
    alpha: float = 0.125            # RFC 6298 section 2
    srtt: float | None = None
    rtt_min: float | None = None    # from clean samples only
    last: float | None = None
    samples: int = 0

    def sample(self, rtt: float, clean: bool = True) -> None:
        """One measured round trip, in seconds. An ambiguous one only seeds an empty estimate."""
        if not (rtt >= 0.0 and math.isfinite(rtt)):
            return
        if not clean and self.srtt is not None:
            return
        self.last = rtt
        self.samples += 1
        self.srtt = rtt if self.srtt is None else (1.0 - self.alpha) * self.srtt + self.alpha * rtt
        if clean:
            self.rtt_min = rtt if self.rtt_min is None else min(self.rtt_min, rtt)

    @property
    def one_way(self) -> float:
        """Half the smoothed round trip (0 before any sample): links here are symmetric."""
        return 0.0 if self.srtt is None else self.srtt / 2.0

    def floor(self, base: float, factor: float) -> float:
        """A timeout of ``base`` seconds, never under ``factor`` round trips."""
        return base if self.srtt is None else max(base, factor * self.srtt)
