"""Helpers for end-to-end tests: a pymavlink GCS on a UDP socket, and a fleet subprocess.

Everything binds 127.0.0.1 only. The GCS socket binds port 0 and reads its port back, and the
fleet's aircraft bind ephemeral ports, so no two tests can collide on a port. A fleet process
is always stopped (SIGTERM, then SIGKILL) even when a test fails.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.shell import course as course_mod  # (groundstation sets MAVLINK20 for mavutil)
from groundstation.mav.codec import pack_frame

REPO = Path(__file__).resolve().parents[2]
GCS_SYSID, GCS_COMPID = 255, 190


def free_udp_port() -> int:
    """A port free right now on 127.0.0.1, for a peer (MAVSDK) that must be told its port."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Gcs:
    """A ground station made of a UDP socket and pymavlink: replies go to where each sysid spoke from."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.url = f"udpout:127.0.0.1:{self.port}"
        self.mav = mavlink.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        self.parsers: dict = {}
        self.addr: dict[int, tuple] = {}
        self.log: list[tuple[float, object]] = []       # (receive time, message), everything heard

    def close(self):
        self.sock.close()

    def poll(self, timeout: float, first: bool = False) -> list:
        """Receive for up to ``timeout`` s (``first``: only until something arrives); returns
        (and logs) the messages."""
        got = []
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            if left <= 0 or (first and got):
                return got
            self.sock.settimeout(left)
            try:
                data, addr = self.sock.recvfrom(65535)
            except socket.timeout:
                return got
            parser = self.parsers.setdefault(addr, mavlink.MAVLink(None))
            t = time.monotonic()
            for msg in parser.parse_buffer(data) or []:
                self.addr[msg.get_srcSystem()] = addr
                self.log.append((t, msg))
                got.append(msg)

    def wait(self, predicate, timeout: float = 5.0):
        """The first message (from now on) that satisfies ``predicate``, or fail."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for msg in self.poll(max(end - time.monotonic(), 0.001), first=True):
                if predicate(msg):
                    return msg
        raise AssertionError("timed out waiting for a message")

    def wait_for_systems(self, sysids, timeout: float = 10.0) -> None:
        end = time.monotonic() + timeout
        while not set(sysids) <= set(self.addr):
            if time.monotonic() > end:
                raise AssertionError(f"heard only {sorted(self.addr)} of {sorted(sysids)}")
            self.poll(0.2)

    def send(self, sysid: int, msg) -> None:
        """Send ``msg`` on the socket that ``sysid`` was heard from."""
        self.sock.sendto(pack_frame(self.mav, msg), self.addr[sysid])

    def request(self, sysid: int, msg, kind: str, timeout: float = 3.0, retries: int = 2):
        """Send and wait for a reply of type ``kind`` from ``sysid``."""
        for _ in range(retries + 1):
            self.send(sysid, msg)
            try:
                return self.wait(lambda m: m.get_type() == kind and m.get_srcSystem() == sysid, timeout)
            except AssertionError:
                continue
        raise AssertionError(f"no {kind} from sysid {sysid}")


class FleetProcess:
    def __init__(self, args: list[str], workdir: Path):
        self.stdout_path = workdir / "fleet.out"
        self.stderr_path = workdir / "fleet.err"
        self._out = open(self.stdout_path, "w")
        self._err = open(self.stderr_path, "w")
        self.proc = subprocess.Popen([sys.executable, "-m", "simlink.fleet_cli", *args], cwd=REPO,
                                     stdout=self._out, stderr=self._err)
        self.returncode = None

    def stop(self, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.returncode = self.proc.returncode
        self._out.close()
        self._err.close()
        return self.returncode

    def wait(self, timeout: float) -> int:
        try:
            self.proc.wait(timeout)
        finally:
            return self.stop()

    def finish(self, after: float = 1.0) -> int:
        """Stop it ``after`` wall seconds from now (SIGTERM: it writes its truth and summary).
        For a fleet on a fast shared clock, whose own --duration is only a safety net: a
        service's --duration counts from its own start, a second or more of wall time after
        the clock's origin, so a fleet timed to outlive it by a few simulated seconds may not."""
        time.sleep(after)
        return self.stop()

    @property
    def stdout(self) -> str:
        return self.stdout_path.read_text()

    @property
    def stderr(self) -> str:
        return self.stderr_path.read_text()


def shared_clock(speed: float) -> tuple[tuple, tuple]:
    """(service args, fleet args) that put a service and its fleets on one simulated clock,
    ``speed`` times real time from now (--sim-clock and --clock-origin): every link delay,
    timeout, tick and duration keeps its simulated length while the test takes 1/speed as long."""
    origin = time.monotonic()
    return ("--sim-clock", f"{speed}@{origin}"), ("--clock-origin", origin, "--speed", speed)


def write_course(path: Path, planes: int, field: float = 500.0, seed: int = 1) -> Path:
    course_mod.save(course_mod.generate(planes, field, seed), path)
    return path


@pytest.fixture
def gcs():
    g = Gcs()
    try:
        yield g
    finally:
        g.close()


@pytest.fixture
def start_fleet(tmp_path):
    """start_fleet(course, gcs_url, *extra) -> FleetProcess; always stopped at teardown."""
    procs = []

    def start(course_path, gcs_url, *extra):
        d = tmp_path / f"fleet{len(procs)}"
        d.mkdir()
        fp = FleetProcess([str(course_path), "--gcs", gcs_url, "--bind", "127.0.0.1", *map(str, extra)], d)
        procs.append(fp)
        return fp
    try:
        yield start
    finally:
        for fp in procs:
            fp.stop()
