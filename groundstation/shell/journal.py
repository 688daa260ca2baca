"""The journal of what the service holds: written atomically, read back after a crash.

A ``kill -9`` or a power cut leaves aircraft in GUIDED, circling the last target they were
sent, and a restarted service would not know it had put them there. So the service keeps, in
one small JSON file, every aircraft it holds (link, sysid, the machine's state, the target it
flies, the mission item it should resume at), rewritten whenever that changes:

* atomically: write a temporary file beside it, flush and fsync it, rename it over the old one
  (POSIX rename is atomic), fsync the folder; a crash leaves the old record or the new one,
  never a torn one;
* read back strictly: a file that is empty, torn, not JSON, of another version, or with
  impossible values is a :class:`JournalError` naming the file and what is wrong, and the
  service then starts as if nothing was held (it says so), never from a half-read record.

The default file is per link set (the same ``--connect`` URLs give the same file), under
``$XDG_STATE_HOME/groundstation`` (``~/.local/state/groundstation``).

Two services may share one file (``--state``), an active one and its standby: only the active
one writes it, and its ``meta`` names the writer (host, pid, and the process's start time, which
a reused pid does not share). A service starting on a journal whose writer is still running
(:func:`writer_running`) has found a live colleague's record, not its own crashed run's: it
listens instead of taking those aircraft back.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import socket
from pathlib import Path

from groundstation.core.output import HELD_STATES, Held  # the record is the core's

VERSION = 1


class JournalError(ValueError):
    pass


def default_path(connect: list[str]) -> Path:
    base = Path(os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state")
    digest = hashlib.sha1("\n".join(sorted(connect)).encode()).hexdigest()[:12]
    return base / "groundstation" / f"held-{digest}.json"


def write(path: str | Path, held: list[Held], meta: dict | None = None) -> None:
    write_atomic(path, json.dumps({"version": VERSION, "meta": meta or {}, "held": [h.as_dict() for h in held]},
                                  indent=1, sort_keys=True))


def write_atomic(path: str | Path, body: str) -> None:
    """``body`` to ``path`` so that a crash leaves the old file or the new one, never a torn
    one: a temporary file beside it, flushed and fsynced, renamed over it, the folder fsynced.
    The journal, the status file and the summary are all written by this one function."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # one temporary name per writer: two services sharing a journal (both active for a moment)
    # must not rename each other's half-written file away
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w") as fh:
        fh.write(body)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    try:
        fd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)                      # the rename itself, on the folder
    finally:
        os.close(fd)


def writer_meta(**extra) -> dict:
    """The ``meta`` a writer puts in its journal: who it is, so that a reader can tell whether
    it is still running."""
    return {"host": socket.gethostname(), "pid": os.getpid(), "started": process_started(os.getpid()), **extra}


def process_started(pid: int) -> str | None:
    """The start time of process ``pid`` in clock ticks since boot (/proc/PID/stat, field 22),
    or None if there is no such process (or no /proc)."""
    try:
        stat = Path(f"/proc/{int(pid)}/stat").read_text()
    except (OSError, ValueError):
        return None
    fields = stat[stat.rfind(")") + 2:].split()     # after "pid (comm) ": field 3 onward
    return fields[19] if len(fields) > 19 else None


def writer_running(meta: dict) -> bool:
    """Whether the process that wrote a journal with ``meta`` is still running (and is not us):
    same host, and a live process with its pid and its start time."""
    if not isinstance(meta, dict) or meta.get("host") != socket.gethostname():
        return False
    pid = meta.get("pid")
    if not isinstance(pid, int) or isinstance(pid, bool) or pid == os.getpid() or pid <= 0:
        return False
    started = process_started(pid)
    return started is not None and started == meta.get("started")


def read_meta(path: str | Path) -> dict:
    """The journal's ``meta`` (who wrote it), or {} if there is none or it is unreadable."""
    try:
        data = json.loads(Path(path).read_bytes())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return {}
    meta = data.get("meta") if isinstance(data, dict) else None
    return meta if isinstance(meta, dict) else {}


def read(path: str | Path) -> list[Held]:
    """The aircraft the journal holds; [] when there is no journal. JournalError if it is bad."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        return []
    except OSError as exc:
        raise JournalError(f"{path}: cannot read: {exc.strerror}") from None
    if not raw.strip():
        raise JournalError(f"{path}: empty")
    try:
        data = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise JournalError(f"{path}: not a journal (torn or garbage: {exc})") from None
    except RecursionError:
        # json nests on the C stack: a file of "[[[[..." is garbage, not a crash (found by fuzzing)
        raise JournalError(f"{path}: not a journal (garbage: nested too deep)") from None
    if not isinstance(data, dict) or data.get("version") != VERSION or not isinstance(data.get("held"), list):
        raise JournalError(f"{path}: not a version {VERSION} journal")
    out, seen = [], set()
    for k, e in enumerate(data["held"]):
        try:
            h = _entry(e)
        except (TypeError, ValueError, KeyError) as exc:
            raise JournalError(f"{path}: entry {k}: {exc}") from None
        if (h.link, h.sysid) in seen:
            raise JournalError(f"{path}: entry {k}: link {h.link} sysid {h.sysid} twice")
        seen.add((h.link, h.sysid))
        out.append(h)
    return out


def _entry(e) -> Held:
    if not isinstance(e, dict):
        raise ValueError("not an object")
    link, sysid, seq = e["link"], e["sysid"], e["resume_seq"]
    for name, v, lo, hi in (("link", link, 0, 1023), ("sysid", sysid, 1, 255), ("resume_seq", seq, 0, 65535)):
        if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
            raise ValueError(f"{name} {v!r} out of range")
    if e["state"] not in HELD_STATES:
        raise ValueError(f"state {e['state']!r}")
    t = e["target"]
    if t is not None:
        if not (isinstance(t, list) and len(t) == 3 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                            and math.isfinite(x) for x in t)):
            raise ValueError(f"target {t!r}")
        if not (-90 <= t[0] <= 90 and -180 <= t[1] <= 180):
            raise ValueError(f"target {t!r} out of range")
        t = (float(t[0]), float(t[1]), float(t[2]))
    since = e.get("since", 0.0)
    if not isinstance(since, (int, float)) or isinstance(since, bool) or not math.isfinite(since):
        raise ValueError(f"since {since!r}")
    return Held(link, sysid, e["state"], t, seq, float(since))
