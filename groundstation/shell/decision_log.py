"""The decision log: one JSON object a line, for every decision the service takes about an
aircraft, and why.

A decision is one of :data:`KINDS`: an intervention (an aircraft taken into GUIDED), a change
of target while it is held, a hand-back to AUTO, a lost track (no position for
``lost_timeout``), or a command refused (the aircraft is in a mode we never command from) or
failed (answered with an error, or unanswered after every retry). The core
(:class:`groundstation.core.station.GroundStation`) builds the records; ``--decisions FILE.jsonl``
appends them (this module's :class:`Writer`, the one writer), the web page shows the same
records, and ``groundstation replay FILE.tlog --decisions FILE.jsonl`` reads them back
(:func:`read`).

Every record carries the same fields (``None`` where a kind has no value for one):

``t`` (Unix time, s; on the service's clock, so under --sim-clock the simulated moment, as
the tlog's stamps), ``t_s`` (since the service started), ``kind``, ``aircraft`` (sysid),
``link``, ``intruders`` (sysids), ``range_m``, ``bearing_deg`` (to the intruder), ``miss_m``
and ``t_cpa_s`` (the predicted miss and the time to it), ``avoidance`` (mode and policy),
``form`` (the command form), ``target`` ({lat, lon, alt} sent, or the mission item handed back
at), ``ack`` (the acknowledgement: what answered and after how long, ``failed: ...``,
``superseded`` or ``no answer``), and ``detail``.
"""

from __future__ import annotations

import json
from pathlib import Path

# the records are the core's (groundstation.core.decisions); this module writes and reads them
from groundstation.core.decisions import (  # noqa: F401
    FAILED, FIELDS, HAND_BACK, INTERVENTION, KINDS, LOST_TRACK, REFUSED, TARGET_CHANGE, record)


class Writer:
    """Appends records, one line each, flushed at once (a crash loses no decision)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.fh = open(self.path, "a", encoding="utf-8")
        self.lines = 0

    def write(self, records: list[dict]) -> None:
        for r in records:
            self.fh.write(json.dumps(r, separators=(",", ":")) + "\n")
            self.lines += 1
        if records:
            self.fh.flush()

    def close(self) -> None:
        self.fh.close()


class DecisionLogError(ValueError):
    pass


def read(path: str | Path) -> list[dict]:
    """Every record of a decision log, in order. A last line cut short by a crash is skipped;
    any other line that is not a record is an error naming the line."""
    out = []
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            r = json.loads(line)
        except ValueError:
            if n == len(lines):
                break           # the line being written when the service died
            raise DecisionLogError(f"{path}:{n}: not a JSON decision record") from None
        if not isinstance(r, dict) or r.get("kind") not in KINDS or not isinstance(r.get("t"), (int, float)):
            raise DecisionLogError(f"{path}:{n}: not a decision record (needs a kind of {', '.join(KINDS)} and a time t)")
        out.append(r)
    return out
