"""The one dispatcher over the avoidance modes: fleet arrays and the last decision in, a decision out.

``apf.step`` holds the fields (``none``, ``paper``, ``tuned``); ``coordinated.step`` builds on
tuned's decision (its fallback). Every caller that may be given any mode calls :func:`step`
here, so neither of those two modules imports the other's caller: the cycle apf -> coordinated
-> apf ends in this module.
"""

from __future__ import annotations

from typing import Callable

from groundstation.avoid import apf, coordinated
from groundstation.avoid.fleet import APFState, Fleet
from groundstation.avoid.params import Params

MODES = apf.FIELDS + ("coordinated",)


def step(fleet: Fleet, state: APFState | None, p: Params, mode: str = "paper",
         expired: Callable[[], bool] | None = None) -> apf.Decision:
    """One decision for every row of the fleet under ``mode``. ``expired`` (coordinated only):
    asked before each cluster is solved; once it answers True, the clusters not yet solved fly
    tuned (the live service's wall-clock budget, handed in by the shell, so nothing here reads
    a clock; None, the default, keeps the decision a function of its inputs alone)."""
    if mode not in MODES:
        raise ValueError(f"unknown avoidance mode {mode!r}; choose one of {', '.join(MODES)}")
    if mode == "coordinated":
        return coordinated.step(fleet, state, p, expired)
    return apf.step(fleet, state, p, mode)
