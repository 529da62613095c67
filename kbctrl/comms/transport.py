"""Where the lines go: UDP sockets, serial ports (pyserial) and pseudo-terminals, behind one small interface.

A link is named by a URL:

* ``udp://HOST:PORT``: a UDP socket; one message a datagram;
* ``serial:///dev/ttyUSB0?baud=57600``: a serial port through pyserial (an optional
  dependency, imported only here and only when a serial link is opened);
* ``pty``: (the simulated robot only) a new pseudo-terminal pair; the robot holds the
  master end and prints the slave's ``serial://`` URL for the topside.

Every transport is non-blocking: :meth:`Transport.read_lines` returns the complete lines
that have arrived, :func:`wait_readable` waits (in wall-clock time) for any of several
transports. A transport never raises on a lost peer: a datagram that cannot be delivered
or a write that would block is counted in ``send_errors`` and dropped, as a radio would
drop it.
"""
from __future__ import annotations

import errno
import ipaddress
import os
import select
import socket
import struct
import sys
import time
from dataclasses import dataclass
from urllib.parse import parse_qs, urlsplit

from kbctrl.comms.protocol import MAX_LINE
from kbctrl.errors import UserError

DEFAULT_BAUD = 57_600
SCHEMES = ("udp", "serial", "pty")
_SO_TIMESTAMPNS = 35   # Linux's SO_TIMESTAMPNS (= SCM_TIMESTAMPNS); the socket module does not name it


@dataclass(frozen=True)
class Endpoint:
    """A parsed link URL: ``scheme`` udp (host, port), serial (device, baud) or pty."""

    scheme: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = DEFAULT_BAUD

    @property
    def url(self) -> str:
        if self.scheme == "udp":
            host = f"[{self.host}]" if ":" in self.host else self.host
            return f"udp://{host}:{self.port}"
        if self.scheme == "serial":
            return f"serial://{self.device}?baud={self.baud}"
        return "pty"

    @property
    def is_loopback(self) -> bool:
        if self.host == "localhost":
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False


def parse_endpoint(text: str, option: str, schemes: tuple[str, ...] = ("udp", "serial")) -> Endpoint:
    """The endpoint a URL names, or a one-line :class:`UserError` naming ``option``."""
    expected = " or ".join({"udp": "udp://HOST:PORT", "serial": "serial:///dev/DEVICE?baud=57600",
                            "pty": "pty"}[s] for s in schemes)
    if "pty" in schemes and text == "pty":
        return Endpoint("pty")
    parts = urlsplit(text)
    if parts.scheme not in schemes or "://" not in text:
        raise UserError(f"{option} {text!r}: unknown link, expected {expected}")
    if parts.scheme == "udp":
        try:
            port = parts.port
        except ValueError:
            raise UserError(f"{option} {text!r}: the port must be a number in 0..65535") from None
        if not parts.hostname or port is None or parts.path not in ("", "/") or parts.query:
            raise UserError(f"{option} {text!r}: expected udp://HOST:PORT")
        return Endpoint("udp", host=parts.hostname, port=port)
    if parts.netloc or not parts.path:
        raise UserError(f"{option} {text!r}: expected serial:///dev/DEVICE?baud=N (three slashes, an absolute path)")
    query = parse_qs(parts.query, keep_blank_values=True)
    unknown = set(query) - {"baud"}
    if unknown:
        raise UserError(f"{option} {text!r}: unknown setting {sorted(unknown)[0]!r} (expected baud=N)")
    baud = DEFAULT_BAUD
    if "baud" in query:
        value = query["baud"][-1]
        if not value.isdigit() or int(value) <= 0:
            raise UserError(f"{option} {text!r}: baud must be a positive whole number, got {value!r}")
        baud = int(value)
    return Endpoint("serial", device=parts.path, baud=baud)


class Transport:
    """Lines in and out; subclasses supply the byte stream or the datagrams."""

    url = ""

    def __init__(self) -> None:
        self.bytes_sent = 0
        self.bytes_received = 0
        self.send_errors = 0
        self.overlong = 0
        self._buf = b""

    def fileno(self) -> int:
        raise NotImplementedError

    def send(self, data: bytes) -> None:
        if self._write(data):
            self.bytes_sent += len(data)
        else:
            self.send_errors += 1

    def read_lines(self) -> list[bytes]:
        """The complete lines received so far (without their newlines); never blocks."""
        return [line for line, _ in self.read_stamped()]

    def read_stamped(self) -> list[tuple[bytes, float]]:
        """The complete lines received so far, each with its arrival time (``time.time()`` seconds).

        A UDP socket on Linux gives the kernel's receive time of each datagram, so that a
        reader busy elsewhere does not lengthen a measured round trip; otherwise the time is
        that of this call.
        """
        now = time.time()
        out = []
        for data, stamp in self._read_stamped():
            self.bytes_received += len(data)
            out += [(line, stamp if stamp is not None else now) for line in self._split(data)]
        return out

    def _read_stamped(self) -> list[tuple[bytes, float | None]]:
        return [(data, None) for data in self._read()]

    def _split(self, data: bytes) -> list[bytes]:
        self._buf += data
        *lines, self._buf = self._buf.split(b"\n")
        if len(self._buf) > MAX_LINE:      # noise with no newline: drop it, as a receiver must
            self._buf = b""
            self.overlong += 1
        return [ln for ln in lines if ln.strip()]

    def _write(self, data: bytes) -> bool:
        raise NotImplementedError

    def _read(self) -> list[bytes]:
        raise NotImplementedError

    def close(self) -> None:
        pass


def _udp_socket(host: str, port: int) -> tuple[socket.socket, tuple]:
    try:
        info = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
    except socket.gaierror as exc:
        raise UserError(f"udp://{host}:{port}: unknown host ({exc.strerror})") from None
    sock = socket.socket(info[0], socket.SOCK_DGRAM)
    sock.setblocking(False)
    return sock, info[4]


class UdpTransport(Transport):
    """A UDP socket: ``listen`` binds it (the robot); else it sends to ``peer`` (the topside).

    A listening socket answers whoever sent it the last datagram.
    """

    def __init__(self, endpoint: Endpoint, listen: bool, option: str = "--robot"):
        super().__init__()
        self.sock, addr = _udp_socket(endpoint.host, endpoint.port)
        if sys.platform == "linux":
            try:      # the kernel's receive time of each datagram
                self.sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
            except OSError:
                pass
        self.peer: tuple | None = None
        self.listening = listen
        if listen:
            try:
                self.sock.bind(addr)
            except OSError as exc:
                self.sock.close()
                why = "port in use" if exc.errno == errno.EADDRINUSE else (exc.strerror or str(exc))
                raise UserError(f"{option} {endpoint.url}: cannot listen ({why})") from None
            host, port = self.sock.getsockname()[:2]
            self.url = Endpoint("udp", host=host, port=port).url
        else:
            self.peer = addr
            self.url = endpoint.url

    def fileno(self) -> int:
        return self.sock.fileno()

    def _write(self, data: bytes) -> bool:
        if self.peer is None:
            return False
        try:
            self.sock.sendto(data, self.peer)
            return True
        except OSError:       # nobody listening yet (ICMP unreachable), a full buffer
            return False

    def _read_stamped(self) -> list[tuple[bytes, float | None]]:
        out: list[tuple[bytes, float | None]] = []
        while True:
            try:
                data, anc, _, addr = self.sock.recvmsg(4096, 64)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:   # an ICMP port-unreachable from an earlier send
                continue
            if self.listening:
                self.peer = addr
            elif addr != self.peer:
                continue      # not from the robot
            stamp = None
            for level, kind, raw in anc:
                if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(raw) >= 16:
                    sec, nsec = struct.unpack("qq", raw[:16])
                    stamp = sec + 1e-9 * nsec
            out.append((data if data.endswith(b"\n") else data + b"\n", stamp))
        return out

    def _read(self) -> list[bytes]:
        return [data for data, _ in self._read_stamped()]

    def close(self) -> None:
        self.sock.close()


class FdTransport(Transport):
    """A byte stream on a file descriptor (the master end of a pseudo-terminal), non-blocking."""

    def __init__(self, fd: int, url: str):
        super().__init__()
        os.set_blocking(fd, False)
        self.fd = fd
        self.url = url

    def fileno(self) -> int:
        return self.fd

    def _write(self, data: bytes) -> bool:
        try:
            return os.write(self.fd, data) == len(data)
        except (BlockingIOError, InterruptedError):
            return False
        except OSError:
            return False

    def _read(self) -> list[bytes]:
        out = []
        while True:
            try:
                data = os.read(self.fd, 4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:   # EIO: the other end is closed
                break
            if not data:
                break
            out.append(data)
        return out

    def close(self) -> None:
        try:
            os.close(self.fd)
        except OSError:
            pass


class PtyTransport(FdTransport):
    """A new pseudo-terminal pair: this end is the master, ``slave_url`` the serial port for the other side."""

    def __init__(self) -> None:
        import tty
        master, slave = os.openpty()
        tty.setraw(slave)                 # no echo, no line editing: bytes as sent
        self.slave_fd = slave             # held open, so the master never sees a hang-up before the topside opens
        self.slave_url = f"serial://{os.ttyname(slave)}?baud={DEFAULT_BAUD}"
        super().__init__(master, "pty")

    def close(self) -> None:
        super().close()
        try:
            os.close(self.slave_fd)
        except OSError:
            pass


class SerialTransport(Transport):
    """A serial port through pyserial (``serial.serial_for_url``), read and written without blocking."""

    def __init__(self, endpoint: Endpoint, option: str = "--robot"):
        super().__init__()
        try:
            import serial
        except ImportError:
            raise UserError(f"{option} {endpoint.url}: serial links need pyserial (pip install pyserial, "
                            "or kbctrl's 'serial' extra: pip install 'kbctrl[serial]')") from None
        try:
            self.port = serial.serial_for_url(endpoint.device, baudrate=endpoint.baud, timeout=0, write_timeout=0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise UserError(f"{option} {endpoint.url}: cannot open the serial port "
                            f"({' '.join(str(exc).split())})") from None
        try:
            self.port.reset_input_buffer()   # lines from before we opened the port are stale
        except (serial.SerialException, OSError):
            pass
        self._serial = serial
        self.url = endpoint.url

    def fileno(self) -> int:
        return self.port.fileno()

    def _write(self, data: bytes) -> bool:
        try:
            return self.port.write(data) == len(data)
        except (self._serial.SerialException, self._serial.SerialTimeoutException, OSError):
            return False

    def _read(self) -> list[bytes]:
        try:
            n = self.port.in_waiting
            return [self.port.read(n)] if n else []
        except (self._serial.SerialException, OSError):
            return []

    def close(self) -> None:
        self.port.close()


def open_transport(endpoint: Endpoint, listen: bool, option: str) -> Transport:
    """The transport for ``endpoint``: a listening UDP socket or a pty (robot), a sending one or a serial port."""
    if endpoint.scheme == "udp":
        return UdpTransport(endpoint, listen, option)
    if endpoint.scheme == "pty":
        return PtyTransport()
    return SerialTransport(endpoint, option)


def wait_readable(transports: list[Transport], timeout_s: float) -> list[Transport]:
    """The transports with data to read, waiting at most ``timeout_s`` wall-clock seconds."""
    timeout_s = max(0.0, timeout_s)
    if not transports:
        time.sleep(timeout_s)
        return []
    try:
        ready, _, _ = select.select(transports, [], [], timeout_s)
    except InterruptedError:
        return []
    return ready
