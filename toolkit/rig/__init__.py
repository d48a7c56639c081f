"""The physical rig: transports, device drivers, the contour tracker and device emulators.

Modules: :mod:`~toolkit.rig.errors` (exception hierarchy), :mod:`~toolkit.rig.transport`
(devices named by URL), :mod:`~toolkit.rig.framing` (pure byte parsers), :mod:`~toolkit.rig.adept`
(Adept Cobra over TCP), :mod:`~toolkit.rig.joystick` (force sensor), :mod:`~toolkit.rig.barrett`
(Barrett BH8 hand), :mod:`~toolkit.rig.tracker` (hybrid force/position tracking),
:mod:`~toolkit.rig.monitor` (protective stop during a move),
:mod:`~toolkit.rig.world` and :mod:`~toolkit.rig.emulators` (simulated devices),
:mod:`~toolkit.rig.demo` (end-to-end demo) and :mod:`~toolkit.rig.cli` (``touchpatch rig``).
"""

from .adept import AdeptCobra, MoveInterrupted, Pose, Workspace
from .errors import (
    CommandRejected,
    ConnectionLost,
    ForceLimit,
    LimitViolation,
    ProtocolError,
    RigError,
    RigTimeout,
    SafetyStop,
)
from .joystick import JoystickCalibration, JoystickSensor, SensorMount
from .monitor import ForceMonitor
from .tracker import ContactLog, ContourTracker, TrackerConfig, TrackingAborted, TrackResult, load_contact_log
from .transport import open_transport

__all__ = [
    "AdeptCobra", "MoveInterrupted", "ForceMonitor", "Pose", "Workspace", "JoystickCalibration", "JoystickSensor", "SensorMount",
    "ContourTracker", "TrackerConfig", "TrackResult", "TrackingAborted", "ContactLog",
    "load_contact_log", "open_transport", "RigError", "ConnectionLost", "RigTimeout",
    "ProtocolError", "CommandRejected", "SafetyStop", "LimitViolation", "ForceLimit",
]
