"""The one place that imports open3d (the optional ``pointcloud`` extra), with a one-line error."""

from __future__ import annotations

from types import ModuleType

from maniskill_recon.model.errors import ReconError

INSTALL_HINT = (
    "depth docking needs open3d: .venv/bin/python -m pip install 'open3d-cpu>=0.18' "
    "(the 'pointcloud' extra; open3d also needs the system library libusb-1.0-0)"
)


def require_open3d() -> ModuleType:
    """``open3d``, or :class:`ReconError` with the install hint when it is missing or does not load
    (a missing shared library such as libusb shows up as an ``OSError`` at import)."""
    try:
        import open3d
    except (ImportError, OSError) as err:
        raise ReconError(f"{INSTALL_HINT}: {err}") from None
    return open3d
