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
    "pymodbus": ("pymodbus", "epick"),
    "pymodbus.client": ("pymodbus", "epick"),
    "pyk4a": ("pyk4a", "kinect"),
    "pyrealsense2": ("pyrealsense2", "realsense"),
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
        raise ImportError(
            f"The hardware driver needs the optional package {dist!r} (module {module!r}), which "
            f"is not installed. Install it with `pip install csar_torchrl[{extra}]` (or "
            f"`pip install csar_torchrl[real]` for every hardware extra)."
        ) from err
