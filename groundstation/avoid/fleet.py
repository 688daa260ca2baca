"""The fleet as a struct of arrays: what the APF reads, in the local metric frame.

One row an aircraft. Rows are whatever the caller says they are (the simulator's plane index,
the service's track index); the APF never looks at identities, only at these arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Fleet:
    x: np.ndarray                 # metres east of the frame origin
    y: np.ndarray                 # metres north
    heading: np.ndarray           # compass degrees, the bearing each aircraft is flying
    wx: np.ndarray                # current waypoint, metres east (nan: none)
    wy: np.ndarray                # current waypoint, metres north (nan: none)
    controlled: np.ndarray        # bool: we may command it (False: ADS-B traffic, lost tracks)
    pad: np.ndarray               # metres added to each emitter's field (uncertainty, 0 if fresh)
    speed: np.ndarray | None = None   # m/s; None means every aircraft flies at d_onesec per second
    # The third dimension (issue 19). None: the paper's flat world, every aircraft at one
    # altitude, and no pair is ever vertically clear (the 1 Hz simulator's fleet).
    z: np.ndarray | None = None       # metres above home, predicted like x and y
    vz: np.ndarray | None = None      # m/s, up
    pad_z: np.ndarray | None = None   # metres of vertical uncertainty (0 if fresh)
    # where each aircraft will fly once handed back: its mission altitude while we hold it off
    # it, nan for one flying its own mission (then z). Separation we gave it does not count
    z_plan: np.ndarray | None = None
    # deg/s, the turn each aircraft is in now (live: from its track, predicted with the fix;
    # params.py nav_gain's law starts from it). None: wings level, as in the 1 Hz world
    turn_rate: np.ndarray | None = None
    # each row's envelope (avoid.envelope.Envelope: its fence in this frame), or None; None for
    # the whole fleet: no aircraft has one (the 1 Hz world). Objects, not arrays: a fence is a
    # few polygons, read per fenced row (envelope.walls, coordinated's feasibility)
    envelopes: list | None = None
    # m: the radius each aircraft circles its waypoint at (nan: it flies to it), positive
    # clockwise: an aircraft in RTL circles home (Plane::do_RTL, RTL_RADIUS else WP_LOITER_RAD,
    # clockwise unless negative). None: none does
    loiter: np.ndarray | None = None

    def __post_init__(self):
        n = len(self.x)
        for name in ("y", "heading", "wx", "wy", "controlled", "pad"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"Fleet.{name} has {len(getattr(self, name))} rows, x has {n}")
        for name in ("speed", "z", "vz", "pad_z", "z_plan", "turn_rate", "envelopes", "loiter"):
            if getattr(self, name) is not None and len(getattr(self, name)) != n:
                raise ValueError(f"Fleet.{name} has {len(getattr(self, name))} rows, x has {n}")
        if self.z is not None:
            z = np.zeros(n)
            for name in ("vz", "pad_z"):
                if getattr(self, name) is None:
                    setattr(self, name, z.copy())
            if self.z_plan is None:
                self.z_plan = np.full(n, np.nan)

    def __len__(self) -> int:
        return len(self.x)

    @classmethod
    def make(cls, x, y, heading, wx, wy, controlled=None, pad=None, speed=None, z=None, vz=None,
             pad_z=None, z_plan=None, turn_rate=None, envelopes=None, loiter=None) -> "Fleet":
        x = np.asarray(x, dtype=float)
        n = len(x)
        return cls(
            x=x,
            y=np.asarray(y, dtype=float),
            heading=np.asarray(heading, dtype=float),
            wx=np.asarray(wx, dtype=float),
            wy=np.asarray(wy, dtype=float),
            controlled=np.ones(n, bool) if controlled is None else np.asarray(controlled, bool),
            pad=np.zeros(n) if pad is None else np.asarray(pad, dtype=float),
            speed=None if speed is None else np.asarray(speed, dtype=float),
            z=None if z is None else np.asarray(z, dtype=float),
            vz=None if vz is None else np.asarray(vz, dtype=float),
            pad_z=None if pad_z is None else np.asarray(pad_z, dtype=float),
            z_plan=None if z_plan is None else np.asarray(z_plan, dtype=float),
            turn_rate=None if turn_rate is None else np.asarray(turn_rate, dtype=float),
            envelopes=None if envelopes is None or all(e is None for e in envelopes) else list(envelopes),
            loiter=None if loiter is None or not np.isfinite(np.asarray(loiter, float)).any()
            else np.asarray(loiter, dtype=float),
        )

    def subset(self, rows) -> "Fleet":
        rows = np.asarray(rows)
        pick = (lambda a: None if a is None else a[rows])
        return Fleet(
            self.x[rows], self.y[rows], self.heading[rows], self.wx[rows], self.wy[rows],
            self.controlled[rows], self.pad[rows], pick(self.speed), pick(self.z), pick(self.vz),
            pick(self.pad_z), pick(self.z_plan), pick(self.turn_rate),
            None if self.envelopes is None else [self.envelopes[k] for k in rows.tolist()],
            pick(self.loiter),
        )


@dataclass
class APFState:
    """What the policy carries from one decision to the next: 4.3.5's looping flag, and for the
    ``coordinated`` mode the manoeuvre chosen last (its stability term prefers it) and the
    bearing last commanded (what an aircraft keeps flying if the next command is lost)."""

    looping: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    target: np.ndarray | None = None      # coordinated: target bearing chosen, nan = its waypoint
    hold: np.ndarray | None = None        # coordinated: s it was to be held from that decision (inf: no return)
    commanded: np.ndarray | None = None   # the bearing last commanded, nan if none

    def __post_init__(self):
        n = len(self.looping)
        if self.target is None:
            self.target = np.full(n, np.nan)
        if self.hold is None:
            self.hold = np.zeros(n)
        if self.commanded is None:
            self.commanded = np.full(n, np.nan)

    @classmethod
    def empty(cls, n: int) -> "APFState":
        return cls(looping=np.zeros(n, bool))

    def resized(self, n: int) -> "APFState":
        if len(self.looping) == n:
            return self
        return APFState.empty(n)

    def take(self, rows) -> "APFState":
        rows = np.asarray(rows)
        return APFState(self.looping[rows].copy(), self.target[rows].copy(), self.hold[rows].copy(),
                        self.commanded[rows].copy())

    def put(self, rows, other: "APFState") -> None:
        rows = np.asarray(rows)
        self.looping[rows], self.target[rows] = other.looping, other.target
        self.hold[rows], self.commanded[rows] = other.hold, other.commanded

    def row(self, k: int) -> tuple:
        """One row, for a caller that keys its state by identity (the service's tracks)."""
        return (bool(self.looping[k]), float(self.target[k]), float(self.hold[k]), float(self.commanded[k]))

    @classmethod
    def from_rows(cls, rows: list) -> "APFState":
        """``rows``: a ``row()`` tuple or None (nothing known) per row."""
        full = [r if r is not None else (False, np.nan, 0.0, np.nan) for r in rows]
        return cls(np.array([r[0] for r in full], bool), np.array([r[1] for r in full], float),
                   np.array([r[2] for r in full], float), np.array([r[3] for r in full], float))
