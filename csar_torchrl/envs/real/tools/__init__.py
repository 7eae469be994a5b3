"""Tools for setting up a real cell: the bring-up checklist and the camera calibration.

- :mod:`~csar_torchrl.envs.real.tools.bringup`: :func:`run_checklist`, the ten bring-up checks
  in order (``csar-bringup``: :mod:`~csar_torchrl.envs.real.tools.bringup_cli`).
- :mod:`~csar_torchrl.envs.real.tools.calibrate`: the ArUco camera-to-robot procedures
  (:class:`BoardSpec`, :func:`calibrate_from_board`, :func:`calibrate_hand_eye`), writing the
  file of :class:`~csar_torchrl.envs.real.calibration.CameraCalibration`
  (``csar-calibrate``: :mod:`~csar_torchrl.envs.real.tools.calibrate_cli`).
"""

from csar_torchrl.envs.real.tools.bringup import STEPS, CheckResult, run_checklist
from csar_torchrl.envs.real.tools.calibrate import (
    BoardSpec,
    calibrate_from_board,
    calibrate_hand_eye,
    detect_board_pose,
    render_board_view,
)

__all__ = [
    "BoardSpec",
    "CheckResult",
    "STEPS",
    "calibrate_from_board",
    "calibrate_hand_eye",
    "detect_board_pose",
    "render_board_view",
    "run_checklist",
]
