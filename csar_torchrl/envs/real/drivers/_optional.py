"""Lazy imports of the optional hardware packages, with an error that names the extra."""

from __future__ import annotations

import importlib
from types import ModuleType

#: python module -> (pip distribution, csar_torchrl extra)
_EXTRAS = {
    "rtde_control": ("ur-rtde", "ur"),
    "rtde_receive": ("ur-rtde", "ur"),
    "rtde_io": ("ur-rtde", "ur"),
    "dashboard_client": ("ur-rtde", "ur"),
    "pymodbus": ("pymodbus[serial]", "epick"),
    "pymodbus.client": ("pymodbus[serial]", "epick"),
    "pyk4a": ("pyk4a", "kinect"),
    "pyrealsense2": ("pyrealsense2", "realsense"),
}

#: what a module needs from the system besides pip (shown when it is missing or fails to load)
_SYSTEM = {
    "pyk4a": "Microsoft's Azure Kinect Sensor SDK (libk4a1.4 and libk4a1.4-dev from Microsoft's "
             "package repository) must be installed before pip can build pyk4a",
    "pyrealsense2": "pyrealsense2 loads the system libusb-1.0 (`sudo apt-get install "
                    "libusb-1.0-0`)",
}


def require(module: str) -> ModuleType:
    """Import an optional hardware module or raise an ``ImportError`` naming the extra.

    Args:
        module: the python module name, e.g. ``"rtde_control"``.

    Examples:
        >>> require("json").__name__
        'json'
    """
    try:
        return importlib.import_module(module)
    except ImportError as err:
        dist, extra = _EXTRAS.get(module, (module, "real"))
        system = _SYSTEM.get(module.split(".")[0])
        if "cannot open shared object file" in str(err):  # installed, a system library missing
            raise ImportError(
                f"The optional package {dist!r} is installed but cannot load a system library "
                f"({err}). " + (f"{system}." if system else "Install that library.")
            ) from err
        hint = f" Note: {system}." if system else ""
        raise ImportError(
            f"The hardware driver needs the optional package {dist!r} (module {module!r}), which "
            f"is not installed. Install it with `pip install csar_torchrl[{extra}]` (or "
            f"`pip install csar_torchrl[real]` for the UR, EPick and RealSense extras; the "
            f"Azure Kinect has its own extra, `[kinect]`).{hint}"
        ) from err
