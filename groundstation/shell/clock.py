"""Clocks: real time, or a simulated clock shared with a simulated fleet.

A simulated clock runs ``speed`` times faster than real time from an ``origin`` on
CLOCK_MONOTONIC, which every process on the machine shares: a fleet and the service started
with the same origin and speed read the same simulated time, so an experiment can fly 600 s
in a fraction of that while every delay, timeout and tick keeps its simulated length.
"""

from __future__ import annotations

import time


class Clock:
    speed = 1.0
    origin = 0.0            # the CLOCK_MONOTONIC reading at which this clock reads 0

    def __init__(self):
        self._unix_at_zero = time.time() - (time.monotonic() - self.origin)

    def __call__(self) -> float:
        return time.monotonic()

    def unix(self) -> float:
        """Unix-epoch seconds on this clock, for records others read by date (.tlog stamps).

        Wall time at this clock's zero plus this clock's reading: real time reads as wall time;
        a simulated clock reads as wall time at its origin plus simulated seconds, so a log of
        a 10x flight spans its simulated length, and every process sharing the origin (the
        service and ``simlink fleet``) stamps the same moment alike. The wall clock is read
        once, at construction, so that an NTP step cannot put a jump into a log.
        """
        return self._unix_at_zero + self()

    def real(self, sim_seconds: float) -> float:
        """Real seconds for a span of this clock's seconds (for select and sleep)."""
        return sim_seconds / self.speed


class SimClock(Clock):
    def __init__(self, speed: float, origin: float | None = None):
        if speed <= 0:
            raise ValueError("clock speed must be positive")
        self.speed = float(speed)
        self.origin = time.monotonic() if origin is None else float(origin)
        super().__init__()

    def __call__(self) -> float:
        return (time.monotonic() - self.origin) * self.speed


def parse(text: str | None) -> Clock:
    """``SPEED`` or ``SPEED@ORIGIN`` (ORIGIN a CLOCK_MONOTONIC reading), or None for real time."""
    if not text:
        return Clock()
    speed, _, origin = text.partition("@")
    try:
        return SimClock(float(speed), float(origin) if origin else None)
    except ValueError:
        raise ValueError(f"--sim-clock {text!r}: expected SPEED or SPEED@ORIGIN, e.g. 10@{time.monotonic():.3f}") from None
