"""The one place that imports Open3D.

Open3D's wheel links against ``libusb-1.0.so.0``, which minimal systems lack. The
``libusb-package`` wheel ships that library; we load it globally before importing Open3D so
the dynamic linker finds it. Import Open3D in the toolkit only as
``from toolkit._open3d import o3d``.

Open3D's own import also imports its plotly viewer (``open3d.visualization.draw_plotly``),
which imports plotly and Dash: about 40% of Open3D's import time, for a viewer the toolkit
never uses. Until something calls it, that module is stood in for by one whose functions
load the real module on their first call (:func:`_defer_plotly_viewer`), so
``o3d.visualization.draw_plotly(...)`` and the others still work as Open3D documents them.
"""

from __future__ import annotations

import ctypes
import importlib.util
import sys
import types
from pathlib import Path
from typing import Any, Callable

#: Open3D's plotly viewer, and the names ``open3d.visualization`` imports from it.
PLOTLY_VIEWER = "open3d.visualization.draw_plotly"
PLOTLY_NAMES = ("get_plotly_fig", "draw_plotly", "draw_plotly_server")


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


class _DeferredViewer(types.ModuleType):
    """Stands in for :data:`PLOTLY_VIEWER` until its first use, then loads the real module
    from ``source`` (into ``sys.modules``) and forwards to it."""

    def __init__(self, source: Path) -> None:
        super().__init__(PLOTLY_VIEWER, "Open3D's plotly viewer, loaded on first use (see toolkit._open3d).")
        self._source = source
        self._real: types.ModuleType | None = None
        for name in PLOTLY_NAMES:
            setattr(self, name, self._forward(name))

    def load(self) -> types.ModuleType:
        """The real viewer module, imported now if it was not yet (plotly and Dash with it)."""
        if self._real is None:
            spec = importlib.util.spec_from_file_location(PLOTLY_VIEWER, self._source)
            if spec is None or spec.loader is None:  # pragma: no cover - the file was checked at start-up
                raise ImportError(f"cannot load {PLOTLY_VIEWER} from {self._source}")
            real = importlib.util.module_from_spec(spec)
            sys.modules[PLOTLY_VIEWER] = real
            try:
                spec.loader.exec_module(real)
            except BaseException:
                sys.modules[PLOTLY_VIEWER] = self
                raise
            self._real = real
        return self._real

    def _forward(self, name: str) -> Callable[..., Any]:
        def forward(*args: Any, **kwargs: Any) -> Any:
            return getattr(self.load(), name)(*args, **kwargs)

        forward.__name__ = forward.__qualname__ = name
        forward.__doc__ = f"Open3D's ``{PLOTLY_VIEWER}.{name}``, loaded on first call."
        return forward

    def __getattr__(self, name: str) -> Any:  # any other name: the real module's
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self.load(), name)


def _defer_plotly_viewer() -> None:
    """Put a :class:`_DeferredViewer` in ``sys.modules`` for Open3D's plotly viewer, unless
    Open3D (or the viewer) is already imported or its file is not where it is expected."""
    if "open3d" in sys.modules or PLOTLY_VIEWER in sys.modules:
        return
    spec = importlib.util.find_spec("open3d")
    if spec is None or spec.origin is None:
        return  # no Open3D: its import below raises the usual error
    source = Path(spec.origin).parent / "visualization" / "draw_plotly.py"
    if source.is_file():
        sys.modules[PLOTLY_VIEWER] = _DeferredViewer(source)


_ensure_libusb()
_defer_plotly_viewer()

import open3d as o3d  # noqa: E402  (must follow the libusb load)

__all__ = ["o3d"]
