"""MAVLink links: open any mavutil URL, move bytes, route replies, write .tlog. The I/O shell.

Every link decodes with its own pymavlink parser (MAVLink 2, ardupilotmega dialect) in robust
mode, so garbled bytes become counted ``BAD_DATA`` and never an exception.

``udpin:`` is ours, not mavutil's: several aircraft can share one port, each sending from its
own address (as several SITL instances do on 14550). pymavlink's ``mavudp`` (2.4.50) writes
every message to every client it has heard from; here each source address has its own parser
(a byte stream is per sender), and a reply to a system goes only to the address that system was
last heard from, as mavlink-router routes. Messages to nobody in particular (our HEARTBEAT)
go to every address.
"""

from __future__ import annotations

import errno
import socket
import struct
import sys
from collections import deque
from typing import Callable

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

# socket(7)'s SO_RXQ_OVFL (asm-generic/socket.h: 40), which Python's socket module does not name;
# where the kernel does not know it, setsockopt fails and the count is None
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)
_OVFL_SPACE = socket.CMSG_SPACE(4)


class LinkError(OSError):
    pass


class PortInUse(LinkError):
    """A udpin port another process already listens on: one active service per airspace."""


def new_parser() -> mavlink.MAVLink:
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    return parser


class TlogWriter:
    """The standard .tlog: an 8-byte big-endian microsecond timestamp before each frame.

    The one writer of .tlog records (the service's and ``simlink fleet``'s). Stamps come from
    ``clock``, the caller's clock in Unix-epoch seconds (``Clock.unix`` of
    groundstation/shell/clock.py): under ``--sim-clock`` a record must carry the simulated moment,
    or a replay, which dates everything by the log, sees a 10x flight at a tenth of its speed.
    """

    def __init__(self, path: str, *, clock: Callable[[], float], append: bool = True):
        self.clock = clock
        self.fh = open(path, "ab" if append else "wb")
        self.frames = 0

    def flush(self) -> None:
        self.fh.flush()

    def write(self, frame: bytes) -> None:
        self.fh.write(struct.pack(">Q", int(round(self.clock() * 1e6))) + frame)
        self.frames += 1

    def close(self) -> None:
        self.fh.close()


class Link:
    """A MAVLink link: ``read()`` returns decoded messages, ``send(frame, sysid)`` routes."""

    def __init__(self, index: int, url: str):
        self.index, self.url = index, url
        self.messages = 0
        self.bad = 0
        self.sent = 0
        self.up = False
        self.error: str | None = None

    def fileno(self) -> int:
        raise NotImplementedError

    def open(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        self.up = False

    def _decode(self, parser, data: bytes) -> list:
        try:
            msgs = parser.parse_buffer(data) or []
        except mavlink.MAVError:
            self.bad += 1
            return []
        out = []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.bad += 1
            elif isinstance(m, mavlink.MAVLink_unknown):
                # a msgid the dialect lacks: without its CRC_EXTRA the checksum cannot be
                # checked (MAVLink serialization, "CRC_EXTRA"), so any garbage that starts
                # with a magic byte passes as one, with a made-up sysid and sequence number
                # that would count as another aircraft's losses (fuzzing found it): bad
                self.bad += 1
            else:
                out.append(m)
        self.messages += len(out)
        return out

    def describe(self) -> str:
        return f"link {self.index} ({self.url})"


class _SourceQueue:
    """One source's received bytes, not parsed yet: datagrams in order, the first partly taken."""

    def __init__(self):
        self.chunks: deque[bytes] = deque()
        self.size = 0

    def append(self, data: bytes) -> None:
        self.chunks.append(data)
        self.size += len(data)

    def take(self, n: int) -> bytes:
        """Up to n bytes from the front (whole datagrams, then a cut of the next)."""
        parts, got = [], 0
        while self.chunks and got < n:
            head = self.chunks.popleft()
            if got + len(head) > n:
                head, rest = head[:n - got], head[n - got:]
                self.chunks.appendleft(rest)
            parts.append(head)
            got += len(head)
        self.size -= got
        return b"".join(parts)


class UdpInLink(Link):
    """``udpin:HOST:PORT``: listen; route each reply to where its system was last heard from."""

    # read()'s bounds (see there). A MAVLink 2 frame is at most 280 bytes and an aircraft at
    # 4 Hz sends a few hundred bytes a second: 64 KiB queued is many seconds of any honest
    # source, and 16 KiB parsed a call is ~5 ms of pymavlink (0.33 us a byte, measured).
    DRAIN_DATAGRAMS = 4096
    QUEUE_BYTES = 64 * 1024
    QUANTUM = 1024
    PARSE_BYTES = 16 * 1024
    MAX_SOURCES = 1024

    def __init__(self, index: int, url: str, host: str, port: int):
        super().__init__(index, url)
        self.host, self.port = host, port
        self.sock: socket.socket | None = None
        self.parsers: dict = {}
        self.route: dict[int, tuple] = {}      # sysid -> the address replies go to (set by the service)
        self.queues: dict[tuple, _SourceQueue] = {}   # source address -> bytes not parsed yet
        self.datagrams = 0
        self.dropped = 0                       # datagrams of a source over its queue, unparsed
        self.dropped_bytes = 0
        self.dropped_from: dict[tuple, int] = {}
        # datagrams the kernel dropped before the service could read them (the socket's
        # receive buffer full: the host's CPU fell behind what arrives). Linux only, from
        # SO_RXQ_OVFL; None where it cannot be counted
        self.kernel_dropped: int | None = None

    def open(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # no SO_REUSEADDR: with it a second service binds the same UDP port without a word and
        # both command the fleet; an exclusive bind makes the second one fail (UDP has no
        # TIME_WAIT, so a restart after a crash rebinds at once anyway)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
        try:
            s.bind((self.host, self.port))
        except OSError as exc:
            s.close()
            if exc.errno == errno.EADDRINUSE:
                raise PortInUse(f"{self.describe()}: UDP port {self.port} is already in use (another groundstation "
                                f"or GCS listens there): one active service per airspace") from None
            raise LinkError(f"{self.describe()}: cannot listen on {self.host}:{self.port}: {exc.strerror}") from None
        try:
            # Linux's SO_RXQ_OVFL (socket(7)): each datagram carries the socket's running count
            # of the datagrams its full receive buffer dropped. Not in Python's socket module
            s.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
            self.kernel_dropped = 0
        except OSError:
            self.kernel_dropped = None
        s.setblocking(False)
        self.sock, self.up, self.error = s, True, None

    @property
    def bound_port(self) -> int:
        return self.sock.getsockname()[1] if self.sock else self.port

    def fileno(self) -> int:
        return self.sock.fileno()

    def read(self) -> list:
        """Fair and bounded (issue 14, part 4): one source flooding the port, with garbage or
        valid frames, must not starve the other aircraft on it, nor keep the loop from its
        tick. So a call first drains the socket (at most ``DRAIN_DATAGRAMS``) into a queue per
        source address, each holding at most ``QUEUE_BYTES``: a datagram beyond that is
        dropped unparsed and counted (``dropped``, ``dropped_bytes``, ``dropped_from``).
        Then it parses round-robin, ``QUANTUM`` bytes of one source per turn (a source's
        parser is a byte stream, so a datagram may be cut anywhere), at most ``PARSE_BYTES``
        a call; what is left waits for the next call (``pending``; the service reads again at
        once while anything is pending)."""
        for i in range(self.DRAIN_DATAGRAMS):
            try:
                if i == 0 and self.kernel_dropped is not None:
                    # the kernel's drop count rides on the first datagram of each call: one
                    # recvmsg a call, the cheaper recvfrom for the rest
                    data, anc, _flags, addr = self.sock.recvmsg(65535, _OVFL_SPACE)
                    self._note_kernel_drops(anc)
                else:
                    data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                continue
            self.datagrams += 1
            if addr not in self.parsers and len(self.parsers) >= self.MAX_SOURCES:
                # a parser, a route and a queue per address: a flood from ever new (spoofed)
                # addresses must not grow them without end. Counted, as any other drop
                self.dropped += 1
                self.dropped_bytes += len(data)
                continue
            if addr not in self.parsers:
                self.parsers[addr] = new_parser()
            q = self.queues.get(addr)
            if q is None:
                q = self.queues[addr] = _SourceQueue()
            if q.size + len(data) > self.QUEUE_BYTES:
                self.dropped += 1
                self.dropped_bytes += len(data)
                self.dropped_from[addr] = self.dropped_from.get(addr, 0) + 1
                continue
            q.append(data)
        out = []
        budget = self.PARSE_BYTES
        while budget > 0 and self.queues:
            # the source at the head of the (insertion-ordered) dict gets one turn, and goes to
            # the back if it has more: round-robin across calls as well as within one
            addr = next(iter(self.queues))
            q = self.queues.pop(addr)
            chunk = q.take(min(self.QUANTUM, budget))
            budget -= len(chunk)
            if q.size:
                self.queues[addr] = q
            for m in self._decode(self.parsers[addr], chunk):
                # the reply route of a sysid is set by the service (Service.on_message, from
                # the core's GroundStation.source_of), never by whoever last sent in its name
                out.append((m, addr))
        return out

    def _note_kernel_drops(self, ancillary) -> None:
        for level, kind, data in ancillary:
            if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL and len(data) >= 4:
                # a 32-bit counter that wraps (sk_drops); the kernel attaches it only once non-zero
                self.kernel_dropped = int.from_bytes(data[:4], sys.byteorder)

    @property
    def pending(self) -> int:
        """Bytes received and queued but not parsed yet."""
        return sum(q.size for q in self.queues.values())

    def send(self, frame: bytes, sysid: int | None = None) -> None:
        if not self.up:
            return
        if sysid is not None and sysid in self.route:
            targets = [self.route[sysid]]
        elif sysid is None:
            targets = list(self.parsers)
        else:
            return                            # never heard from it: nowhere to send
        for addr in targets:
            try:
                self.sock.sendto(frame, addr)
                self.sent += 1
            except OSError:
                pass

    def close(self) -> None:
        if self.sock:
            self.sock.close()
        self.sock = None
        self.queues.clear()                  # bytes of a closed socket: nobody will read them
        super().close()


class TcpLink(Link):
    """``tcp:HOST:PORT``: a client stream (SITL's 5760, mavlink-router's TCP server).

    Ours rather than mavutil's, whose ``recv`` answers both "nothing yet" and "the peer
    closed" with an empty string: here a closed stream is a dead link, reported and reopened.
    """

    def __init__(self, index: int, url: str, host: str, port: int):
        super().__init__(index, url)
        self.host, self.port = host, port
        self.sock: socket.socket | None = None
        self.parser = new_parser()

    def open(self) -> None:
        try:
            s = socket.create_connection((self.host, self.port), timeout=2.0)
        except OSError as exc:
            raise LinkError(f"{self.describe()}: cannot connect to {self.host}:{self.port}: "
                            f"{exc.strerror or exc}") from None
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        s.setblocking(False)
        self.sock, self.parser, self.up, self.error = s, new_parser(), True, None

    def fileno(self) -> int:
        return self.sock.fileno()

    # bytes parsed per read(): ~20 ms of pymavlink, so a peer streaming as fast as it can
    # cannot keep the loop from its tick; the rest waits in the kernel (TCP loses nothing)
    READ_BYTES = 64 * 1024

    def read(self) -> list:
        out = []
        for _ in range(self.READ_BYTES // 16384):
            try:
                data = self.sock.recv(16384)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                self.up, self.error = False, exc.strerror or str(exc)
                raise LinkError(f"{self.describe()}: {self.error}") from None
            if not data:
                self.up, self.error = False, "closed by the peer"
                raise LinkError(f"{self.describe()}: closed by the peer")
            out += [(m, None) for m in self._decode(self.parser, data)]
        return out

    def send(self, frame: bytes, sysid: int | None = None) -> None:
        if not self.up:
            return
        try:
            self.sock.send(frame)
            self.sent += 1
        except (BlockingIOError, InterruptedError):
            pass                                  # a full send buffer drops the frame, as a radio
        except OSError as exc:
            self.up, self.error = False, exc.strerror or str(exc)

    def close(self) -> None:
        if self.sock:
            self.sock.close()
        self.sock = None
        super().close()


class MavutilLink(Link):
    """Every other mavutil URL (udpout:, tcpin:, udpbcast:, serial DEVICE[,BAUD]): one peer stream."""

    def __init__(self, index: int, url: str, source_system: int, source_component: int):
        super().__init__(index, url)
        self.conn = None
        self.parser = new_parser()
        self.source_system, self.source_component = source_system, source_component

    def open(self) -> None:
        target, baud = self.url, 57600
        if "," in self.url and not self.url.startswith(("udp", "tcp")):
            target, b = self.url.rsplit(",", 1)
            baud = int(b)
        try:
            self.conn = mavutil.mavlink_connection(target, baud=baud, source_system=self.source_system,
                                                   source_component=self.source_component,
                                                   dialect="ardupilotmega", autoreconnect=False)
        except Exception as exc:               # mavutil raises many kinds; all mean "cannot open"
            raise LinkError(f"{self.describe()}: cannot open: {exc}") from None
        self.parser = new_parser()
        self.up, self.error = True, None

    def fileno(self) -> int:
        return self.conn.fd if getattr(self.conn, "fd", None) is not None else self.conn.port.fileno()

    def read(self) -> list:
        out = []
        for _ in range(256):
            try:
                data = self.conn.recv(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                self.up, self.error = False, str(exc)
                raise LinkError(f"{self.describe()}: {exc}") from None
            if not data:
                break
            for m in self._decode(self.parser, bytes(data)):
                out.append((m, None))
        return out

    def send(self, frame: bytes, sysid: int | None = None) -> None:
        if not self.up:
            return
        try:
            self.conn.write(frame)
            self.sent += 1
        except OSError as exc:
            self.up, self.error = False, str(exc)

    def close(self) -> None:
        if self.conn is not None:
            try:
                self.conn.close()
            except Exception:
                pass
        self.conn = None
        super().close()


def _host_port(url: str, scheme: str, default_host: str) -> tuple[str, int]:
    host, sep, port = url.split(":", 1)[1].rpartition(":")
    if not sep or not port.isdigit():
        raise ValueError(f"--connect {url!r}: expected {scheme}:HOST:PORT")
    return host or default_host, int(port)


def parse_url(index: int, url: str, source_system: int = 255, source_component: int = 190) -> Link:
    """A link for a mavutil URL; raises ValueError for one that cannot be a link."""
    if url.startswith(("udpin:", "udp:")):             # mavutil's udp: listens too
        return UdpInLink(index, url, *_host_port(url, "udpin", "0.0.0.0"))
    if url.startswith("tcp:"):
        return TcpLink(index, url, *_host_port(url, "tcp", "127.0.0.1"))
    if url.startswith(("udpout:", "tcpin:", "udpbcast:")) or url.startswith("/dev/") or url.upper().startswith("COM"):
        return MavutilLink(index, url, source_system, source_component)
    raise ValueError(f"--connect {url!r}: not a MAVLink URL (udpin:, udpout:, tcp:, tcpin:, or a serial device[,baud])")
