"""Exception hierarchy of the rig layer.

Every failure of a transport, a device or the tracker is a :class:`RigError`, so callers can
catch one type and still tell the cases apart::

    RigError
    +-- ConnectionLost      the link went away (socket closed, serial device vanished)
    +-- RigTimeout          no (complete) answer within the deadline
    +-- ProtocolError       bytes that do not parse, a wrong sequence number, ...
    |   +-- CommandRejected the device understood the command and refused it (its error code)
    +-- MissedTarget        the pose reported after a move is off its target
    +-- CalibrationRefused  a sensor tare or calibration whose readings show contact or noise
    +-- SafetyStop          the host stopped motion on purpose
        +-- LimitViolation  a command outside the workspace or speed limits, never sent
        +-- ForceLimit      contact force above the safety limit, or sensor saturation

Drivers raise nothing else for a device fault: :func:`device_faults` turns the low-level
failures of an OS port (``OSError``, ``termios.error``, ``serial.SerialException``) into
:class:`ConnectionLost` (a write timeout into :class:`RigTimeout`).
"""

from __future__ import annotations

import termios
from contextlib import contextmanager
from typing import Iterator

import serial

LOW_LEVEL_ERRORS: tuple[type[BaseException], ...] = (OSError, termios.error, serial.SerialException)
"""What an OS port or pyserial raises when a device fails (``termios.error`` is no ``OSError``)."""


class RigError(Exception):
    """Base class of every rig failure."""


class ConnectionLost(RigError):
    """The transport was closed by the other end, or the device disappeared."""


class RigTimeout(RigError):
    """A read did not complete before its deadline."""


class ProtocolError(RigError):
    """Received bytes that do not follow the protocol."""


class CommandRejected(ProtocolError):
    """The device answered a command with an error.

    Attributes
    ----------
    code : int
        The device's error code (see ``docs/adept-protocol.md`` for the Adept codes).
    device_message : str
        The device's own text.
    """

    def __init__(self, code: int, device_message: str, command: str = "") -> None:
        self.code = int(code)
        self.device_message = device_message
        self.command = command
        where = f" to {command!r}" if command else ""
        super().__init__(f"device error {self.code}{where}: {device_message}")


class MissedTarget(RigError):
    """The arm reported a pose after a move that is off the move's target beyond tolerance."""


class CalibrationRefused(RigError):
    """A tare or calibration was refused: the readings show contact, noise or saturation."""


class SafetyStop(RigError):
    """Motion was stopped (or refused) by the host for safety."""


class LimitViolation(SafetyStop):
    """A commanded pose or speed lies outside the configured limits; nothing was sent."""


class ForceLimit(SafetyStop):
    """The contact force exceeded the safety limit, or the force sensor saturated."""


def as_rig_error(exc: BaseException, where: str) -> RigError:
    """The :class:`RigError` for a device fault ``exc`` (itself when it already is one).

    ``where`` names the device and the operation, e.g. ``"/dev/ttyUSB0: joystick read"``.
    """
    if isinstance(exc, RigError):
        return exc
    if isinstance(exc, serial.SerialTimeoutException):
        return RigTimeout(f"{where}: {exc}")
    return ConnectionLost(f"{where} failed: {type(exc).__name__}: {exc}")


@contextmanager
def device_faults(where: str) -> Iterator[None]:
    """Re-raise the low-level failures of :data:`LOW_LEVEL_ERRORS` as :func:`as_rig_error`."""
    try:
        yield
    except LOW_LEVEL_ERRORS as exc:
        raise as_rig_error(exc, where) from exc
