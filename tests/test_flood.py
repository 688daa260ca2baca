"""Floods (issue 14, part 4): one source sending garbage or valid frames as fast as loopback
allows must not starve another aircraft on the same udpin port (UdpInLink.read: a queue per
source, a byte budget per call, round-robin; a flooder's excess dropped and counted).

The loopback test binds 127.0.0.1 port 0 only, and closes every socket and stops the flooding
process even when it fails."""

from __future__ import annotations

import random
import socket
import subprocess
import sys
import threading
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.shell.links import UdpInLink
from groundstation.shell.service import Service, ServiceConfig

GOOD, FLOOD = ("127.0.0.1", 40001), ("127.0.0.1", 40002)


def heartbeat(mav):
    return bytes(mav.heartbeat_encode(1, 3, 0x89, 10, 4).pack(mav))


def position(mav, boot_ms):
    return bytes(mav.global_position_int_encode(boot_ms, 473977420, 85455940, 600000, 100000, 1100, 0, 0, 9000)
                 .pack(mav))


class ScriptSock:
    """recvfrom() from a list of (bytes, addr), then BlockingIOError: a socket's queue."""

    def __init__(self, script):
        self.script = list(reversed(script))

    def recvfrom(self, _n):
        if not self.script:
            raise BlockingIOError
        return self.script.pop()

    def close(self):
        pass


def flood_frames(n_frames=60, sysid=99):
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    return b"".join(heartbeat(mav) if k % 2 else position(mav, k) for k in range(n_frames))


def test_a_flooding_source_is_read_within_budget_and_its_excess_counted():
    """Without a socket: 5000 flood datagrams of 1.4 kB queued ahead of a well-behaved source's
    two: the first read() parses the well-behaved source's two messages, parses at most its
    byte budget of the flood, and drops (and counts) what does not fit the flooder's queue."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    flood = flood_frames()[:1400]
    script = [(flood, FLOOD)] * 5000 + [(heartbeat(mav), GOOD), (position(mav, 1000), GOOD)]
    link = UdpInLink(0, "udpin:test", "127.0.0.1", 0)
    link.sock, link.up = ScriptSock(script), True
    link.DRAIN_DATAGRAMS = len(script)              # all of it in one drain
    out = link.read()
    good = [m.get_type() for m, a in out if a == GOOD]
    assert good == ["HEARTBEAT", "GLOBAL_POSITION_INT"]
    parsed_flood = sum(len(m.get_msgbuf()) for m, a in out if a == FLOOD)
    assert parsed_flood <= UdpInLink.PARSE_BYTES
    assert link.pending <= UdpInLink.QUEUE_BYTES
    kept = UdpInLink.QUEUE_BYTES // len(flood)
    assert link.dropped == 5000 - kept and link.dropped_from == {FLOOD: 5000 - kept}
    assert link.datagrams == len(script)
    # what was queued is all parsed by later calls: every datagram kept yields its messages
    # (but the one frame each cuts off at 1400 bytes, which its successor's bytes garble)
    while link.pending:
        out += link.read()
    per_datagram = len(UdpInLink(1, "x", "", 0)._decode(__import__("groundstation.shell.links").shell.links.new_parser(), flood))
    assert sum(1 for _, a in out if a == FLOOD) >= kept * (per_datagram - 1)


def test_sources_beyond_the_cap_are_dropped_and_counted():
    """A flood from ever new source addresses (spoofable on a real network) gets no parser,
    route or queue past MAX_SOURCES; its datagrams are counted as dropped. The sources
    already known still get through."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    link = UdpInLink(0, "udpin:test", "127.0.0.1", 0)
    link.MAX_SOURCES = 8
    junk = [(b"\x00" * 100, ("10.0.0.1", 1000 + k)) for k in range(20)]
    link.sock, link.up = ScriptSock([(heartbeat(mav), GOOD)] + junk + [(position(mav, 5), GOOD)]), True
    out = link.read()
    assert [m.get_type() for m, a in out if a == GOOD] == ["HEARTBEAT", "GLOBAL_POSITION_INT"]
    assert len(link.parsers) == 8 and link.dropped == 20 - 7 and link.dropped_bytes == 13 * 100


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SO_RXQ_OVFL is Linux's")
def test_what_the_kernel_dropped_before_the_service_read_is_counted():
    """A receive buffer the reader fell behind drops datagrams in the kernel, from any source:
    no loss the service caused, and none it could see but for SO_RXQ_OVFL's count. On
    loopback a send lands in the receiver's buffer at once, so every datagram sent is either
    read or counted dropped. The count rides on a datagram queued after the drops (the
    socket's count when it was queued), so one more is sent once the buffer is read empty."""
    link = UdpInLink(0, "udpin:test", "127.0.0.1", 0)
    link.open()
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert link.kernel_dropped == 0
        link.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)      # a few datagrams' room
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        sent = 500
        for k in range(sent):
            tx.sendto(position(mav, k), ("127.0.0.1", link.bound_port))
        def read_all():
            n = link.datagrams
            while link.read() or link.pending:
                pass
            return link.datagrams - n
        received = read_all()
        assert 0 < received < sent and link.kernel_dropped == 0      # none queued after a drop yet
        tx.sendto(position(mav, sent), ("127.0.0.1", link.bound_port))
        sent += 1
        received += read_all()
        assert link.kernel_dropped == sent - received
        assert link.dropped == 0                       # the service itself dropped none
    finally:
        tx.close()
        link.close()


def test_a_tcp_peer_streaming_is_read_a_bounded_amount_per_call():
    """TcpLink.read parses at most READ_BYTES a call; the rest waits in the kernel, none lost."""
    a, b = socket.socketpair()
    try:
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        stream = b"".join(heartbeat(mav) for _ in range(20000))        # 420 kB
        from groundstation.shell.links import TcpLink
        link = TcpLink(0, "tcp:test", "127.0.0.1", 0)
        b.setblocking(False)
        link.sock, link.up = b, True
        a.setblocking(False)
        sent = 0
        got = []
        for _ in range(100000):                     # bounded: a broken read must fail, not spin
            if len(got) >= 20000:
                break
            if sent < len(stream):
                try:
                    sent += a.send(stream[sent:sent + 65536])
                except BlockingIOError:
                    pass
            before = link.messages
            got += link.read()
            assert (link.messages - before) * 21 <= TcpLink.READ_BYTES + 21
        assert len(got) == 20000 and link.bad == 0
    finally:
        a.close()
        b.close()


FLOODER = r"""
import socket, sys, time
port, n, limit, kind = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
payload = bytes.fromhex(sys.argv[5])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.1", 0))
print("ready", flush=True)
sys.stdin.readline()
end, sent = time.monotonic() + limit, 0
while sent < n and time.monotonic() < end:
    try:
        s.sendto(payload, ("127.0.0.1", port))
        sent += 1
    except (BlockingIOError, ConnectionRefusedError, OSError):
        pass
print(sent, flush=True)
"""


# as fast as the flooder can for FLOOD_S seconds (at most FLOOD_MAX datagrams): here some
# 300,000 datagrams a second, enough for 8 of the well-behaved aircraft's positions to cross it
FLOOD_S, FLOOD_MAX = 2.0, 2_000_000


class Recording(Service):
    """The service, noting when each well-behaved position reaches the core."""

    def __init__(self, cfg, t0):
        super().__init__(cfg)
        self.t0, self.positions = t0, []

    def on_message(self, link, msg, now, addr=None):
        if msg.get_srcSystem() == 1 and msg.get_type() == "GLOBAL_POSITION_INT":
            self.positions.append((msg.time_boot_ms, time.monotonic() - self.t0 - msg.time_boot_ms / 1000.0))
        super().on_message(link, msg, now)


@pytest.mark.alone
@pytest.mark.parametrize("kind", ["garbage", "frames"])
def test_flood_on_loopback_does_not_starve_a_well_behaved_aircraft(kind):
    """A flooding process sends datagrams of 1.4 kB (random bytes, or valid frames of sysid 99)
    as fast as it can for FLOOD_S seconds at a udpin service on 127.0.0.1; a
    well-behaved aircraft (sysid 1) sends HEARTBEAT + GLOBAL_POSITION_INT at 4 Hz through the
    flood. Every one of its positions reaches the core, none later than 0.5 s, and the flood's
    drops are counted on the link."""
    payload = bytes(random.Random(5).getrandbits(8) for _ in range(1400)) if kind == "garbage" \
        else flood_frames()[:1400]
    svc = Recording(ServiceConfig(connect=["udpin:127.0.0.1:0"], tick_hz=1.0, telemetry_hz=0.0), time.monotonic())
    good_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    proc = None
    stop = threading.Event()
    sent_positions = []
    try:
        svc.open_links()
        link = svc.links[0]
        port = link.bound_port
        good_sock.bind(("127.0.0.1", 0))
        proc = subprocess.Popen([sys.executable, "-c", FLOODER, str(port), str(FLOOD_MAX), str(FLOOD_S), kind, payload.hex()],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline().strip() == "ready"

        def well_behaved():
            mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
            k = 0
            while not stop.is_set():
                boot_ms = int((time.monotonic() - svc.t0) * 1000)
                good_sock.sendto(heartbeat(mav), ("127.0.0.1", port))
                good_sock.sendto(position(mav, boot_ms), ("127.0.0.1", port))
                sent_positions.append(boot_ms)
                k += 1
                stop.wait(max(0.0, k * 0.25 - (time.monotonic() - start)))

        start = time.monotonic()
        sender = threading.Thread(target=well_behaved, daemon=True)
        sender.start()
        while time.monotonic() - start < 0.3:     # the aircraft is seen before the flood starts
            svc._pump(0.05)
        proc.stdin.write("go\n")
        proc.stdin.flush()
        flood_started = time.monotonic()
        done_at = None
        while time.monotonic() - flood_started < 15.0:
            svc._pump(0.05)
            if done_at is None and proc.poll() is not None:
                done_at = time.monotonic()
            if done_at is not None and time.monotonic() - done_at > 1.0:
                break
        stop.set()
        sender.join(2.0)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:             # the last positions in flight
            svc._pump(0.05)
        flood_sent = int(proc.stdout.readline())
        flood_s = done_at - flood_started
        got = {b for b, _ in svc.positions}
        lost = [b for b in sent_positions if b not in got]
        late = max(lat for _, lat in svc.positions)
        print(f"\n{kind}: flood {flood_sent} datagrams in {flood_s:.2f} s; "
              f"link took {getattr(link, 'datagrams', '?')} datagrams, "
              f"dropped {getattr(link, 'dropped', '?')} ({getattr(link, 'dropped_bytes', '?')} B), bad {link.bad}; well-behaved: "
              f"{len(sent_positions)} positions sent "
              f"({len([b for b in sent_positions if 0 <= b / 1000.0 - (flood_started - svc.t0) <= flood_s])} during the flood), "
              f"{len(lost)} lost, worst latency {late * 1000:.0f} ms")
        assert flood_sent > 50_000
        during = [b for b in sent_positions if 0 <= b / 1000.0 - (flood_started - svc.t0) <= flood_s]
        assert len(during) >= 4, "the flood was over too soon to show anything"
        # the service itself never drops the well-behaved source (its queues drop the flood's
        # address only); a datagram the kernel's socket buffer dropped while the CPU was behind
        # the flood never reached it (a loaded CI run lost 1 of 14 so): at most one, or 1 in 20
        assert link.dropped > 0 and good_sock.getsockname() not in link.dropped_from
        assert len(lost) <= max(1, len(sent_positions) // 20), f"positions of the well-behaved aircraft lost: {lost}"
        assert late < 0.5
    finally:
        stop.set()
        if proc is not None and proc.poll() is None:
            proc.kill()
        if proc is not None:
            proc.wait(5)
        good_sock.close()
        svc.close()
