"""Byte transports named by URL, and a line/record reader with deadlines on top.

========================================  =========================================
URL                                       transport
========================================  =========================================
``tcp://127.0.0.1:7000``                  TCP client socket (:class:`TcpTransport`)
``/dev/ttyUSB0?baudrate=115200``          serial device, options as a query string
``/dev/pts/7``                            a pseudo-terminal: just a serial device path
``loop://``                               pyserial's in-process loopback (bytes written
                                          are read back), handy for driver tests
``socket://h:p``, ``rfc2217://h:p``, ...  any other pyserial URL, passed through
========================================  =========================================

Query options: ``timeout`` (default read timeout, s) and ``connect_timeout`` (s) for TCP;
for a serial device path pyserial's standard settings (:data:`SERIAL_OPTIONS`): ``baudrate``,
``bytesize`` (5-8), ``parity`` (N, E, O, M, S), ``stopbits`` (1, 1.5, 2), ``timeout``,
``write_timeout``, ``inter_byte_timeout`` (s), ``xonxoff``, ``rtscts``, ``dsrdtr``,
``exclusive`` (1/0, true/false, yes/no, on/off), e.g. ``/dev/ttyUSB0?baudrate=9600&rtscts=1``.
An unknown option or a bad value raises ``ValueError`` naming the URL and the option,
rather than being ignored.

Constructing a transport never touches the device; :meth:`Transport.open` (or ``with``) does.
Every read takes a timeout and raises :class:`~toolkit.rig.errors.RigTimeout` when it expires;
a closed peer or vanished device raises :class:`~toolkit.rig.errors.ConnectionLost`.
"""

from __future__ import annotations

import select
import socket
import time
from abc import ABC, abstractmethod
from typing import Self
from urllib.parse import parse_qsl, urlsplit

import serial

from .errors import ConnectionLost, RigTimeout
from .framing import DEFAULT_MAX_LINE, LineFramer

DEFAULT_TIMEOUT_S = 1.0
def _seconds(text: str) -> float:
    v = float(text)
    if not v > 0 or v == float("inf"):
        raise ValueError("expected a positive number of seconds")
    return v


def _flag(text: str) -> bool:
    t = text.lower()
    if t in ("1", "true", "yes", "on"):
        return True
    if t in ("0", "false", "no", "off"):
        return False
    raise ValueError("expected 1/0, true/false, yes/no or on/off")


def _choice(values: dict[str, object]):
    def parse(text: str) -> object:
        if text.upper() not in values:
            raise ValueError(f"expected one of {', '.join(values)}")
        return values[text.upper()]
    return parse


def _baudrate(text: str) -> int:
    v = int(text)
    if v <= 0:
        raise ValueError("expected a positive integer")
    return v


SERIAL_OPTIONS = {
    "baudrate": _baudrate,
    "bytesize": _choice({str(n): n for n in (5, 6, 7, 8)}),
    "parity": _choice({p: p for p in (serial.PARITY_NONE, serial.PARITY_EVEN, serial.PARITY_ODD,
                                      serial.PARITY_MARK, serial.PARITY_SPACE)}),
    "stopbits": _choice({"1": serial.STOPBITS_ONE, "1.5": serial.STOPBITS_ONE_POINT_FIVE,
                         "2": serial.STOPBITS_TWO}),
    "timeout": _seconds,
    "write_timeout": _seconds,
    "inter_byte_timeout": _seconds,
    "xonxoff": _flag,
    "rtscts": _flag,
    "dsrdtr": _flag,
    "exclusive": _flag,
}
"""Query options of a serial device path -> their parser (text -> typed value, ValueError
saying what is expected); ``timeout`` and ``write_timeout`` are the transport's own, the
rest go to pyserial as they are named there."""

TCP_OPTIONS = {"timeout": _seconds, "connect_timeout": _seconds}
"""Query options of a ``tcp://`` URL -> their parser."""


class Transport(ABC):
    """A byte pipe to one device. Not connected until :meth:`open`.

    Parameters
    ----------
    url : str
        The device's name (kept for messages).
    timeout : float
        Default read timeout in seconds, used when a read gives none.
    """

    def __init__(self, url: str, timeout: float = DEFAULT_TIMEOUT_S) -> None:
        if not timeout > 0:
            raise ValueError(f"timeout must be > 0 s, got {timeout}")
        self.url = url
        self.timeout = float(timeout)

    @property
    @abstractmethod
    def is_open(self) -> bool: ...

    @abstractmethod
    def open(self) -> None:
        """Connect; raises :class:`ConnectionLost` when the device cannot be reached."""

    @abstractmethod
    def close(self) -> None:
        """Disconnect (idempotent)."""

    @abstractmethod
    def write(self, data: bytes) -> None:
        """Send all of ``data``; raises :class:`ConnectionLost` on a broken link."""

    @abstractmethod
    def read_some(self, timeout: float) -> bytes:
        """Whatever bytes arrive within ``timeout`` s (at least one), else ``b""``."""

    @abstractmethod
    def discard_input(self) -> None:
        """Drop bytes already received but not read."""

    def _require_open(self) -> None:
        if not self.is_open:
            raise ConnectionLost(f"{self.url}: transport is not open (call open() first)")

    def __enter__(self) -> "Transport":
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "open" if self.is_open else "closed"
        return f"<{type(self).__name__} {self.url} {state}>"



class Device:
    """A device driven over :attr:`transport`: the subclass's ``open`` connects and
    handshakes; closing closes the transport, and ``with`` does both."""

    transport: Transport

    @property
    def is_open(self) -> bool:
        return self.transport.is_open

    def open(self) -> Self:
        raise NotImplementedError

    def close(self) -> None:
        self.transport.close()

    def __enter__(self) -> Self:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

class TcpTransport(Transport):
    """TCP client (``tcp://host:port``), with ``TCP_NODELAY`` for small command lines."""

    def __init__(self, url: str, host: str, port: int, timeout: float = DEFAULT_TIMEOUT_S,
                 connect_timeout: float = 2.0) -> None:
        super().__init__(url, timeout)
        self.host, self.port = host, int(port)
        self.connect_timeout = float(connect_timeout)
        self._sock: socket.socket | None = None

    @property
    def is_open(self) -> bool:
        return self._sock is not None

    def open(self) -> None:
        if self._sock is not None:
            return
        try:
            sock = socket.create_connection((self.host, self.port), timeout=self.connect_timeout)
        except OSError as exc:
            raise ConnectionLost(f"{self.url}: cannot connect: {exc}") from exc
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock = sock

    def close(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            finally:
                self._sock = None

    def _socket(self) -> socket.socket:
        """The open socket, taken once: another thread (the driver's reader, or its close)
        may close the transport at any moment, so ``self._sock`` is not read twice."""
        sock = self._sock
        if sock is None:
            raise ConnectionLost(f"{self.url}: transport is not open (call open() first)")
        return sock

    def write(self, data: bytes) -> None:
        sock = self._socket()
        try:
            sock.settimeout(self.timeout)
            sock.sendall(data)
        except OSError as exc:  # includes socket.timeout: a peer that stopped reading
            self.close()
            raise ConnectionLost(f"{self.url}: send failed: {exc}") from exc

    def read_some(self, timeout: float) -> bytes:
        sock = self._socket()
        try:
            sock.settimeout(max(timeout, 1e-6))
            data = sock.recv(4096)
        except socket.timeout:
            return b""
        except OSError as exc:
            self.close()
            raise ConnectionLost(f"{self.url}: receive failed: {exc}") from exc
        if not data:
            self.close()
            raise ConnectionLost(f"{self.url}: connection closed by the peer")
        return data

    def discard_input(self) -> None:
        sock = self._socket()
        while True:
            r, _, _ = select.select([sock], [], [], 0)
            if not r or not self.read_some(1e-6):
                return


class SerialTransport(Transport):
    """A pyserial port: a device path (serial adapter, pseudo-terminal) or a pyserial URL.

    Real file-descriptor ports are read with ``select`` and non-blocking reads, so a per-read
    timeout costs no termios reconfiguration; ``loop://`` and other in-process handlers get
    their timeout set per read.
    """

    def __init__(self, url: str, port: str, timeout: float = DEFAULT_TIMEOUT_S,
                 write_timeout: float = 1.0, **settings: object) -> None:
        super().__init__(url, timeout)
        self.port = port
        self.write_timeout = float(write_timeout)
        self.settings = settings
        self._ser: serial.SerialBase | None = None
        self._fd: int | None = None

    @property
    def is_open(self) -> bool:
        return self._ser is not None

    def open(self) -> None:
        if self._ser is not None:
            return
        try:
            ser = serial.serial_for_url(self.port, do_not_open=True, **self.settings)
            ser.timeout = 0
            ser.write_timeout = self.write_timeout
            ser.open()
        except (serial.SerialException, OSError, ValueError) as exc:
            raise ConnectionLost(f"{self.url}: cannot open: {exc}") from exc
        try:
            self._fd = ser.fileno()
        except (AttributeError, NotImplementedError, serial.SerialException, OSError):
            self._fd = None
        self._ser = ser

    def close(self) -> None:
        if self._ser is not None:
            try:
                self._ser.close()
            except (serial.SerialException, OSError):
                pass
            finally:
                self._ser, self._fd = None, None

    def write(self, data: bytes) -> None:
        self._require_open()
        try:
            self._ser.write(data)
        except serial.SerialTimeoutException as exc:
            raise RigTimeout(f"{self.url}: write timed out after {self.write_timeout} s") from exc
        except (serial.SerialException, OSError) as exc:
            self.close()
            raise ConnectionLost(f"{self.url}: write failed: {exc}") from exc

    def read_some(self, timeout: float) -> bytes:
        self._require_open()
        try:
            if self._fd is not None:
                ready, _, _ = select.select([self._fd], [], [], max(timeout, 0.0))
                if not ready:
                    return b""
                data = self._ser.read(max(1, self._ser.in_waiting))
                if not data:
                    raise ConnectionLost(f"{self.url}: device ready but returned no data (hung up)")
                return data
            self._ser.timeout = max(timeout, 0.0)
            n = self._ser.in_waiting
            return self._ser.read(n if n else 1)
        except ConnectionLost:
            self.close()
            raise
        except (serial.SerialException, OSError) as exc:
            self.close()
            raise ConnectionLost(f"{self.url}: read failed: {exc}") from exc

    def discard_input(self) -> None:
        self._require_open()
        try:
            self._ser.reset_input_buffer()
        except (serial.SerialException, OSError) as exc:
            self.close()
            raise ConnectionLost(f"{self.url}: flush failed: {exc}") from exc


def _options(query: str, parsers: dict, url: str) -> dict[str, object]:
    """The query options of ``url``, each typed by its parser; ValueError naming the URL and
    the option for an unknown one or a bad value."""
    out: dict[str, object] = {}
    for key, text in parse_qsl(query, keep_blank_values=True, strict_parsing=False):
        if key not in parsers:
            raise ValueError(f"{url}: unknown option {key!r}; allowed: {sorted(parsers)}")
        try:
            out[key] = parsers[key](text)
        except ValueError as exc:
            reason = str(exc) if str(exc).startswith("expected") else "not a number"
            raise ValueError(f"{url}: bad value {key}={text!r}: {reason}") from None
    return out


def open_transport(url: str, timeout: float | None = None) -> Transport:
    """Build (not open) the transport named by ``url``; see the module docstring.

    Parameters
    ----------
    url : str
    timeout : float, optional
        Default read timeout in seconds; a ``timeout=`` query option overrides it.
    """
    if not isinstance(url, str) or not url:
        raise ValueError(f"device URL must be a non-empty string, got {url!r}")
    default = DEFAULT_TIMEOUT_S if timeout is None else float(timeout)
    if url.startswith("tcp://"):
        parts = urlsplit(url)
        if not parts.hostname or parts.port is None:
            raise ValueError(f"{url}: expected tcp://host:port")
        opts = _options(parts.query, TCP_OPTIONS, url)
        return TcpTransport(url, parts.hostname, parts.port, timeout=opts.get("timeout", default),
                            connect_timeout=opts.get("connect_timeout", 2.0))
    if "://" in url:  # loop://, socket://, rfc2217://, spy://, ... : pyserial parses these
        return SerialTransport(url, url, timeout=default)
    path, _, query = url.partition("?")
    settings = _options(query, SERIAL_OPTIONS, url)
    return SerialTransport(url, path, timeout=settings.pop("timeout", default),
                           write_timeout=settings.pop("write_timeout", 1.0), **settings)


class LineReader:
    """Read ``\\n``-terminated lines from a transport, each read bounded by a deadline.

    Parameters
    ----------
    transport : Transport
    max_line : int
        Longer lines are dropped and counted (:attr:`oversized`).
    """

    def __init__(self, transport: Transport, max_line: int = DEFAULT_MAX_LINE) -> None:
        self.transport = transport
        self._framer = LineFramer(max_line=max_line)
        self._lines: list[bytes] = []

    @property
    def oversized(self) -> int:
        return self._framer.oversized

    def read_line(self, timeout: float | None = None) -> bytes:
        """The next complete line (without terminator).

        Raises
        ------
        RigTimeout
            No complete line within ``timeout`` s (default: the transport's timeout).
        ConnectionLost
            The link broke while waiting.
        """
        if self._lines:
            return self._lines.pop(0)
        limit = self.transport.timeout if timeout is None else timeout
        deadline = time.monotonic() + limit
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise RigTimeout(f"{self.transport.url}: no complete line within {limit:.3g} s")
            data = self.transport.read_some(left)
            if data:
                self._lines.extend(self._framer.feed(data))
                if self._lines:
                    return self._lines.pop(0)

    def discard(self) -> None:
        """Drop queued lines, any partial line and unread input."""
        self._lines.clear()
        self._framer.reset()
        if self.transport.is_open:
            self.transport.discard_input()


__all__ = ["Transport", "TcpTransport", "SerialTransport", "LineReader", "open_transport", "SERIAL_OPTIONS"]
