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
from typing import Callable

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink



def pack_frame(mav: mavlink.MAVLink, msg) -> bytes:
    """One message as MAVLink 2 bytes from ``mav``'s system, with the next sequence number.
    pack() stamps the sequence number but, unlike MAVLink.send(), does not advance it; a
    receiver counts its losses from these (MAVLink serialization, "packet sequence")."""
    frame = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return frame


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
    groundstation/clock.py): under ``--sim-clock`` a record must carry the simulated moment,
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
            else:
                out.append(m)
        self.messages += len(out)
        return out

    def describe(self) -> str:
        return f"link {self.index} ({self.url})"


class UdpInLink(Link):
    """``udpin:HOST:PORT``: listen; route each reply to where its system was last heard from."""

    def __init__(self, index: int, url: str, host: str, port: int):
        super().__init__(index, url)
        self.host, self.port = host, port
        self.sock: socket.socket | None = None
        self.parsers: dict = {}
        self.route: dict[int, tuple] = {}      # sysid -> last source address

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
        s.setblocking(False)
        self.sock, self.up, self.error = s, True, None

    @property
    def bound_port(self) -> int:
        return self.sock.getsockname()[1] if self.sock else self.port

    def fileno(self) -> int:
        return self.sock.fileno()

    def read(self) -> list:
        out = []
        for _ in range(4096):                  # bounded: the loop must get back to its tick
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                continue
            parser = self.parsers.get(addr)
            if parser is None:
                parser = self.parsers[addr] = new_parser()
            for m in self._decode(parser, data):
                if m.get_srcSystem():
                    self.route[m.get_srcSystem()] = addr
                out.append((m, addr))
        return out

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

    def read(self) -> list:
        out = []
        for _ in range(256):
            try:
                data = self.sock.recv(65536)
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
