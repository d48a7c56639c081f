"""Transports through real OS objects: loopback TCP, pyserial loop://, pseudo-terminals."""

from __future__ import annotations

import os
import socket
import threading
import time
import tty

import pytest

from toolkit.rig.errors import ConnectionLost, RigError, RigTimeout
from toolkit.rig.transport import LineReader, SerialTransport, TcpTransport, open_transport


def test_error_hierarchy():
    for exc in (ConnectionLost, RigTimeout):
        assert issubclass(exc, RigError)


def test_urls_select_the_transport_and_parse_options_without_connecting():
    t = open_transport("tcp://127.0.0.1:7001?timeout=0.25&connect_timeout=0.5")
    assert isinstance(t, TcpTransport) and (t.host, t.port, t.timeout, t.connect_timeout) == ("127.0.0.1", 7001, 0.25, 0.5)
    assert not t.is_open
    s = open_transport("/dev/ttyUSB0?baudrate=115200&parity=e&stopbits=1&timeout=0.1")
    assert isinstance(s, SerialTransport) and s.port == "/dev/ttyUSB0"
    assert s.settings == {"baudrate": 115200, "parity": "E", "stopbits": 1} and s.timeout == 0.1
    assert not s.is_open  # the device does not exist: constructing must not touch it
    loop = open_transport("loop://", timeout=0.2)
    assert isinstance(loop, SerialTransport) and loop.port == "loop://" and loop.timeout == 0.2


@pytest.mark.parametrize("url, message", [
    ("tcp://127.0.0.1", "host:port"),
    ("/dev/ttyS0?baud=9600", "unknown option"),
    ("tcp://127.0.0.1:1?speed=3", "unknown option"),
    ("", "non-empty"),
])
def test_bad_urls_are_rejected_with_a_reason(url, message):
    with pytest.raises(ValueError, match=message):
        open_transport(url)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_tcp_open_to_a_closed_port_raises_connection_lost():
    t = open_transport(f"tcp://127.0.0.1:{_free_port()}?connect_timeout=0.5")
    with pytest.raises(ConnectionLost, match="cannot connect"):
        t.open()
    assert not t.is_open


def test_reading_a_closed_transport_raises_connection_lost():
    with pytest.raises(ConnectionLost, match="not open"):
        open_transport("loop://").read_some(0.01)


def test_loop_round_trip_and_read_timeout():
    with open_transport("loop://", timeout=0.05) as t:
        reader = LineReader(t)
        t.write(b"1 OK\r\n2 O")
        assert reader.read_line() == b"1 OK"
        t0 = time.monotonic()
        with pytest.raises(RigTimeout, match="no complete line"):
            reader.read_line(0.05)  # "2 O" is incomplete
        assert time.monotonic() - t0 >= 0.045
        t.write(b"K\n")
        assert reader.read_line() == b"2 OK"


@pytest.fixture
def pty_pair():
    master, slave = os.openpty()
    tty.setraw(slave)
    yield master, os.ttyname(slave)
    for fd in (master, slave):
        try:
            os.close(fd)
        except OSError:
            pass


def test_pseudo_terminal_is_a_serial_device_both_ways(pty_pair):
    master, path = pty_pair
    with open_transport(f"{path}?baudrate=115200", timeout=0.5) as t:
        t.write(b"R\r\n")
        got = b""
        while not got.endswith(b"\n"):
            got += os.read(master, 16)
        assert got == b"R\r\n"
        os.write(master, b"$JS,1,2,3*00\r\n")
        assert LineReader(t).read_line() == b"$JS,1,2,3*00"


def test_pseudo_terminal_hang_up_raises_connection_lost(pty_pair):
    master, path = pty_pair
    t = open_transport(path, timeout=0.5)
    t.open()
    os.close(master)
    with pytest.raises(ConnectionLost):
        LineReader(t).read_line(0.5)
    assert not t.is_open


def test_tcp_peer_close_and_silence():
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    accepted = threading.Event()
    release = threading.Event()
    conns = []

    def serve():
        c, _ = srv.accept()
        conns.append(c)
        accepted.set()
        c.sendall(b"hello\n")
        release.wait(5)
        c.close()

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    t = open_transport(f"tcp://127.0.0.1:{srv.getsockname()[1]}", timeout=0.05)
    with t:
        reader = LineReader(t)
        assert reader.read_line() == b"hello"
        with pytest.raises(RigTimeout):
            reader.read_line(0.05)  # the peer is silent
        release.set()
        with pytest.raises(ConnectionLost, match="closed by the peer"):
            reader.read_line(2.0)
        assert not t.is_open
    th.join(2)
    srv.close()


def test_pyserial_standard_options_are_accepted_typed():
    # rtscts and xonxoff were refused as unknown options (issue 15)
    url = ("/dev/ttyUSB0?baudrate=9600&bytesize=7&parity=o&stopbits=1.5&timeout=0.2&write_timeout=0.3"
           "&inter_byte_timeout=0.01&xonxoff=0&rtscts=1&dsrdtr=no&exclusive=true")
    s = open_transport(url)
    assert (s.port, s.timeout, s.write_timeout) == ("/dev/ttyUSB0", 0.2, 0.3)
    assert s.settings == {"baudrate": 9600, "bytesize": 7, "parity": "O", "stopbits": 1.5,
                          "inter_byte_timeout": 0.01, "xonxoff": False, "rtscts": True, "dsrdtr": False,
                          "exclusive": True}


@pytest.mark.parametrize("url, message", [
    ("/dev/ttyS0?rtscts=maybe", "bad value rtscts='maybe': expected 1/0, true/false"),
    ("/dev/ttyS0?baudrate=fast", "bad value baudrate='fast': not a number"),
    ("/dev/ttyS0?baudrate=-9600", "bad value baudrate='-9600': expected a positive integer"),
    ("/dev/ttyS0?bytesize=9", "bad value bytesize='9': expected one of 5, 6, 7, 8"),
    ("/dev/ttyS0?parity=X", "bad value parity='X': expected one of N, E, O, M, S"),
    ("/dev/ttyS0?stopbits=3", "bad value stopbits='3'"),
    ("/dev/ttyS0?timeout=0", "bad value timeout='0': expected a positive number of seconds"),
    ("tcp://127.0.0.1:7000?connect_timeout=soon", "bad value connect_timeout='soon': not a number"),
    ("/dev/ttyS0?rts_cts=1", "unknown option 'rts_cts'"),
])
def test_bad_serial_option_values_are_named(url, message):
    with pytest.raises(ValueError, match=message) as info:
        open_transport(url)
    assert str(info.value).startswith(url.split("?")[0])


def test_flow_control_options_reach_pyserial_on_a_pseudo_terminal(pty_pair):
    master, path = pty_pair
    with open_transport(f"{path}?baudrate=115200&xonxoff=1&rtscts=0", timeout=0.5) as t:
        assert t._ser.xonxoff is True and t._ser.rtscts is False and t._ser.baudrate == 115200
