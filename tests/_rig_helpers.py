"""Shared pieces of the rig tests (imported explicitly; not a conftest, to stay out of others' way)."""

from __future__ import annotations

import termios

import numpy as np
import pytest

from toolkit.analytic import Posed, Sphere
from toolkit.rig.adept import AdeptCobra
from toolkit.rig.emulators import AdeptEmulator, JoystickEmulator, SimulatedRig
from toolkit.rig.joystick import JoystickSensor
from toolkit.rig.world import AnalyticWorld

CENTRE = np.array([350.0, 0.0, 30.0])
RADIUS = 25.0
TOP = CENTRE + np.array([0.0, 0.0, RADIUS])


def sphere_surface():
    return Posed(Sphere(RADIUS), np.eye(3), CENTRE)


class BoxWorld:
    """Axis-aligned box ``lo..hi`` (mm): an object with edges, for contact-loss tests."""

    def __init__(self, lo, hi) -> None:
        self.lo, self.hi = np.asarray(lo, float), np.asarray(hi, float)

    def penetration(self, points):
        x = np.asarray(points, float)
        d = np.concatenate([x - self.lo, self.hi - x], axis=1)  # distance to the 6 faces
        inside = np.all(d > 0, axis=1)
        face = np.argmin(d, axis=1)
        normals = np.vstack([-np.eye(3), np.eye(3)])[face]
        return np.where(inside, d[np.arange(len(x)), face], 0.0), normals


class UnionWorld:
    """Deepest penetration of several worlds (an obstacle on an object)."""

    def __init__(self, *worlds) -> None:
        self.worlds = worlds

    def penetration(self, points):
        res = [w.penetration(points) for w in self.worlds]
        depth = np.stack([r[0] for r in res])
        k = np.argmax(depth, axis=0)
        idx = np.arange(depth.shape[1])
        return depth[k, idx], np.stack([r[1] for r in res])[k, idx]


class Bench:
    """Emulators plus opened drivers on one simulated rig."""

    def __init__(self, world=None, rig=None, **rig_kwargs) -> None:
        self.rig = rig if rig is not None else SimulatedRig(world, **rig_kwargs)
        self.adept_emu = AdeptEmulator(self.rig)
        self.joy_emu = JoystickEmulator(self.rig)

    def __enter__(self):
        self.adept_emu.start()
        self.joy_emu.start()
        # Timeouts long enough for emulator threads starved by a loaded machine (at 0.3 s a
        # mutation run beside other work timed the joystick out); the fault tests that want a
        # timeout mute a device and wait this long, or set a shorter one themselves.
        self.robot = AdeptCobra(self.adept_emu.url, timeout=1.0).open()
        self.sensor = JoystickSensor(self.joy_emu.url, calibration=self.rig.calibration, timeout=1.0).open()
        return self

    def __exit__(self, *exc):
        self.robot.close()
        self.sensor.close()
        self.joy_emu.stop()
        self.adept_emu.stop()


@pytest.fixture
def sphere_bench():
    with Bench(AnalyticWorld(sphere_surface()), stiffness_n_per_mm=50.0) as b:
        yield b


def table_with_an_infeasible_row(monkeypatch, stiffness: float, spacing: float, speed: float) -> dict:
    """Make :func:`toolkit.rig.quality.tracking_quality` read the committed table with one
    row made infeasible ("contact lost"), as a tracker that cannot hold the contact there
    would have measured it; returns that row. (The committed table has every setting
    feasible, so the infeasible path is tested on this copy.)"""
    import copy

    from toolkit.rig import quality
    from toolkit.rig.quality import QUALITY_FIGURES

    table = copy.deepcopy(quality.load_table())
    row = next(r for r in table["rows"]
               if (r["stiffness_n_per_mm"], r["spacing_mm"], r["speed_mm_s"]) == (stiffness, spacing, speed))
    row.update(dict.fromkeys(QUALITY_FIGURES), feasible=False, stops=["contact_lost"],
               reason=f"contact lost at {speed:g} mm/s with {spacing:g} mm steps on a {stiffness:g} N/mm "
                      "object (curve0, after 2 contacts)")
    monkeypatch.setattr(quality, "load_table", lambda: table)
    return row


class UnpluggedPort:
    """A pyserial port whose device vanished: termios calls fail (``termios.error``, not an
    ``OSError``), as on a real USB adapter."""

    def __init__(self, port) -> None:
        self._port = port

    def reset_input_buffer(self):
        raise termios.error(5, "Input/output error")

    def __getattr__(self, name):
        return getattr(self._port, name)
