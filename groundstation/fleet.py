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

    def __post_init__(self):
        n = len(self.x)
        for name in ("y", "heading", "wx", "wy", "controlled", "pad"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"Fleet.{name} has {len(getattr(self, name))} rows, x has {n}")
        for name in ("speed", "z", "vz", "pad_z", "z_plan"):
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
             pad_z=None, z_plan=None) -> "Fleet":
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
        )

    def subset(self, rows) -> "Fleet":
        rows = np.asarray(rows)
        pick = (lambda a: None if a is None else a[rows])
        return Fleet(
            self.x[rows], self.y[rows], self.heading[rows], self.wx[rows], self.wy[rows],
            self.controlled[rows], self.pad[rows], pick(self.speed), pick(self.z), pick(self.vz),
            pick(self.pad_z), pick(self.z_plan),
        )


@dataclass
class APFState:
    """What the APF carries from one decision to the next (4.3.5: looping persists)."""

    looping: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))

    @classmethod
    def empty(cls, n: int) -> "APFState":
        return cls(looping=np.zeros(n, bool))

    def resized(self, n: int) -> "APFState":
        if len(self.looping) == n:
            return self
        return APFState.empty(n)
