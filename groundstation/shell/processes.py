"""Child processes of the demo and the experiments: read their ``--json`` summary, stop them.

Both ``groundstation run --json`` and ``simlink fleet --json`` end their output with one JSON
object on a line of its own; anything before it (progress, warnings) is ignored.
"""

from __future__ import annotations

import json
import subprocess


def last_json(text: str) -> dict | None:
    """The last line of ``text`` that is a JSON object, decoded; None if there is none."""
    lines = [line for line in text.splitlines() if line.startswith("{")]
    return json.loads(lines[-1]) if lines else None


def stop_all(procs, grace: float = 5.0) -> None:
    """SIGTERM every process still running (the service hands its aircraft back on it), wait
    ``grace`` seconds, then SIGKILL."""
    for p in procs:
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(grace)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
