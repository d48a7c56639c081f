"""Protective stop during a move: a thread reads the force sensor while a MOVE is in flight
and sends STOP the moment the force passes the limit (``docs/adept-protocol.md``, v2).

Usage, around every move that can touch::

    monitor = ForceMonitor(robot, sensor, limit_n=3.5)
    with monitor.guard() as watch:
        robot.move_to(pose, speed)      # raises MoveInterrupted when the monitor stopped it
    if watch.tripped: ...               # retract (after RESET), then STOP

Locking: the sensor driver is not thread-safe, so only one thread reads it at a time: the
monitor thread from entering :meth:`ForceMonitor.guard` until its exit joins it, the
caller otherwise. The robot driver (:class:`~toolkit.rig.adept.AdeptCobra`) is safe to call
from both. A :class:`Watch` is written by the monitor thread only and read by the caller
after the join.
"""

from __future__ import annotations

import threading
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Iterator

from .errors import RigError
from .joystick import ForceReading

if TYPE_CHECKING:  # the tracker imports this module: protocols for the annotations only
    from .tracker import ForceSensor, Robot


@dataclass
class Watch:
    """What the monitor saw during one guarded move.

    Attributes
    ----------
    readings : int
        Sensor readings taken during the move.
    peak_n : float
        Largest force magnitude read, N.
    tripped : ForceReading or None
        The reading that made the monitor send STOP: saturated, above the limit, or rising
        fast enough to pass it by the next reading.
    error : RigError or None
        A sensor fault during the move (the monitor then sent STOP too), or a failed STOP.
    stopped : bool
        The monitor sent STOP (and the controller answered).
    fired : threading.Event
        Set once the monitor has tripped or failed and sent its STOP.
    """

    readings: int = 0
    peak_n: float = 0.0
    tripped: ForceReading | None = None
    error: RigError | None = None
    stopped: bool = False
    fired: threading.Event = field(default_factory=threading.Event, repr=False)
    _done: threading.Event = field(default_factory=threading.Event, repr=False)


class ForceMonitor:
    """Reads ``sensor`` as fast as it answers (the joystick's rate) while a move is guarded.

    Parameters
    ----------
    robot : Robot
        The arm, sent STOP from the monitor thread.
    sensor : ForceSensor
        The force sensor (:class:`~toolkit.rig.joystick.JoystickSensor`).
    limit_n : float
        Force magnitude along the sensing axes above which the arm is stopped, N (also when
        the last two readings say it will be above it at the next one).

    Attributes
    ----------
    trips : int
        Guarded moves the monitor stopped.
    readings : int
        Sensor readings taken by the monitor over all guarded moves (on the rig they overlap
        the moves; the instantly modelled emulator adds each to its clock).
    """

    def __init__(self, robot: Robot, sensor: ForceSensor, limit_n: float) -> None:
        if not limit_n > 0:
            raise ValueError(f"limit_n must be > 0 N, got {limit_n}")
        self.robot, self.sensor, self.limit_n = robot, sensor, float(limit_n)
        self.trips = 0
        self.readings = 0

    @contextmanager
    def guard(self) -> Iterator[Watch]:
        """Monitor the force for the duration of the ``with`` block (one move)."""
        watch = Watch()
        thread = threading.Thread(target=self._watch, args=(watch,), name="force-monitor", daemon=True)
        thread.start()
        try:
            yield watch
        finally:
            watch._done.set()
            thread.join()
            self.readings += watch.readings
            if watch.tripped is not None:
                self.trips += 1

    def _watch(self, watch: Watch) -> None:
        """Read until the move ends; trip on a saturated reading, a force above the limit, or
        one that will be above it at the next reading at its present rate of rise (the
        overshoot is then the rise over the STOP's latency only, not over a reading period
        as well)."""
        prev = None
        while not watch._done.is_set():
            try:
                reading = self.sensor.read()
            except RigError as exc:
                watch.error = exc
                break
            watch.readings += 1
            mag = reading.magnitude
            watch.peak_n = max(watch.peak_n, mag)
            ahead = mag if prev is None else 2.0 * mag - prev
            prev = mag
            if reading.saturated or max(mag, ahead) > self.limit_n:
                watch.tripped = reading
                break
        else:
            return
        try:  # a trip or a sensor fault: stop the arm now
            self.robot.stop()
            watch.stopped = True
        except RigError as exc:
            watch.error = watch.error or exc
        watch.fired.set()
