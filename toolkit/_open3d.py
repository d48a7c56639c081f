"""The one place that imports Open3D.

Open3D's wheel links against ``libusb-1.0.so.0``, which minimal systems lack. The
``libusb-package`` wheel ships that library; we load it globally before importing Open3D so
the dynamic linker finds it. Import Open3D in the toolkit only as
``from toolkit._open3d import o3d``.
"""

from __future__ import annotations

import ctypes


def _ensure_libusb() -> None:
    """Make ``libusb-1.0.so.0`` resolvable for Open3D, from the system or ``libusb-package``."""
    try:
        ctypes.CDLL("libusb-1.0.so.0")
        return
    except OSError:
        pass
    try:
        import libusb_package
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "Open3D needs libusb-1.0.so.0: install the system libusb or the "
            "'libusb-package' wheel"
        ) from exc
    path = libusb_package.get_library_path()
    if path is None:  # pragma: no cover - depends on the platform wheel
        raise ImportError("libusb-package ships no libusb-1.0 library for this platform")
    ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)


_ensure_libusb()

import open3d as o3d  # noqa: E402  (must follow the libusb load)

__all__ = ["o3d"]
