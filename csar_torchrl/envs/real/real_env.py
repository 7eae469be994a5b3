"""``RealUR5Env``: the shared suction env over a hardware backend that goes through safety.

:class:`RealUR5Env` is :class:`~csar_torchrl.envs.suction_env.SuctionPickEnv` over a
:class:`~csar_torchrl.envs.real.cell.hardware_backend.HardwareBackend` (the drivers behind a safety
layer; the pick, the recovery, the bin, the free-spot planner and the reset policy are its
parts, see there); by default over
:class:`~csar_torchrl.envs.real.simulated.hardware.SimulatedHardware` (the simulated cell with a
reality gap), so ``RealUR5Env()`` runs anywhere.

Reset ("reposition objects"): ``reset=ResetOptions(mode="robot")`` (default) picks each object
back out of its bin slot and puts it down at a random free spot of the workspace
(:mod:`~csar_torchrl.envs.real.cell.reset_policy`, :mod:`~csar_torchrl.envs.real.cell.placement`);
``"operator"`` asks a person (``operator_prompt``, default ``input()``) and waits; ``"none"``
leaves the scene as it is.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import torch

from csar_torchrl.envs.heightmap import DEFAULT_WORKSPACE_CENTER, PAPER_WORKSPACE_SIZE, Workspace
from csar_torchrl.envs.objects import MAX_OBJECT_HEIGHT
from csar_torchrl.envs.real.calibration import CameraCalibration
from csar_torchrl.envs.real.cell.backend_options import (
    REAL_CUBE_SIZE,
    CellObjects,
    MotionOptions,
    PickOptions,
    RecoveryOptions,
    ResetOptions,
    as_options,
)
from csar_torchrl.envs.real.cell.backend_options import RESET_MODES as RESET_MODES
from csar_torchrl.envs.real.cell.hardware_backend import HardwareBackend
from csar_torchrl.envs.real.interfaces import HardwareSet, HardwareSource
from csar_torchrl.envs.real.interfaces import RobotFaultError as RobotFaultError
from csar_torchrl.envs.real.safety.limits import SafetyLimits
from csar_torchrl.envs.rewards import RewardFn, make_reward, reward_measure
from csar_torchrl.envs.suction_env import SuctionPickEnv

# HardwareBackend, HardwareSet, RobotFaultError and RESET_MODES import from here too
# (re-exported from their modules, not documented twice)
__all__ = ["RealUR5Env"]

class RealUR5Env(SuctionPickEnv):
    """The real UR5 suction env: same keys, shapes and dtypes as :class:`SimUR5Env`.

    ``RealUR5Env()`` runs over :class:`~csar_torchrl.envs.real.simulated.hardware.SimulatedHardware`
    (PyBullet cell with a reality gap, 1280x720 distorted Kinect-like camera, 6.5 cm cubes,
    binary reward, imperfect calibration). For a robot pass ``hardware=HardwareSet(...)`` (or
    use :meth:`from_robot`); :meth:`fast` is a small, quick configuration for training on a CPU.

    Keyword Args:
        hardware: ``None`` (build a simulated cell), a
            :class:`~csar_torchrl.envs.real.simulated.hardware.SimulatedHardware` (or any
            :class:`~csar_torchrl.envs.real.interfaces.HardwareSource`; the caller keeps it, e.g.
            to read ground truth in tests) or a :class:`HardwareSet` of drivers.
        calibration: a :class:`CameraCalibration` or a path (overrides ``hardware``'s).
        heightmap_size, heightmap_resolution, workspace_size, workspace_center, table_height:
            the heightmap grid, as in ``SimUR5Env``.
        reality_gap: a :class:`~csar_torchrl.envs.real.simulated.gap.RealityGap` or its scale
            (simulated hardware only).
        object_set: the simulated cell's objects: ``"cubes"`` (default), ``"cylinders"``,
            ``"novel"``, ``"unseen"`` (the sim's sets, :mod:`csar_torchrl.envs.objects`);
            simulated only.
        porous_fraction: share of the simulated cell's objects that are porous (pale; no cup
            seals on them); simulated only (a real cell's objects are what lies on its table).
        num_objects, object_size: the objects (simulated: created; real: counted) and the cube
            side.
        camera_resolution: simulated camera ``(width, height)``.
        safety_limits, dry_run: see :class:`HardwareBackend`.
        pick, motion, reset, recovery: the backend's
            :class:`~csar_torchrl.envs.real.cell.backend_options.PickOptions`,
            :class:`~csar_torchrl.envs.real.cell.backend_options.MotionOptions`,
            :class:`~csar_torchrl.envs.real.cell.backend_options.ResetOptions` and
            :class:`~csar_torchrl.envs.real.cell.backend_options.RecoveryOptions` (or dicts of
            their fields, as a hydra config gives them).
        reward: ``"binary"`` (default; the real robot has no ground-truth centre) or a callable.
        max_steps, max_consecutive_failures, empty_threshold, action_mask, device: as in
            :class:`~csar_torchrl.envs.suction_env.SuctionPickEnv`.
        seed: seed of the simulated cell and the backend. ``env.set_seed(s)`` re-seeds both
            (a simulated cell is laid out afresh), so ``set_seed(s); reset()`` followed by the
            same actions gives the same observations and rewards, as in ``SimUR5Env``.
        batch_size, run_type_checks, allow_done_after_reset: ``EnvBase`` options (see
            :class:`~csar_torchrl.envs.SuctionPickEnv`; the env is unbatched).

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = RealUR5Env.fast(num_objects=4, reset=ResetOptions(placement_margin=0.02))
        >>> check_env_specs(env)
        >>> td = env.rand_step(env.reset())
        >>> td["next", "reward"].item() in (0.0, 2000.0)
        True
        >>> env.close()
    """

    def __init__(
        self,
        *,
        hardware: HardwareSource | HardwareSet | None = None,
        calibration: CameraCalibration | str | Path | None = None,
        heightmap_size: int = 224,
        heightmap_resolution: float = 0.002,
        workspace_size: float = PAPER_WORKSPACE_SIZE,
        workspace_center: tuple[float, float] = DEFAULT_WORKSPACE_CENTER,
        table_height: float = 0.0,
        reality_gap=1.0,
        object_set: str = "cubes",
        porous_fraction: float = 0.0,
        num_objects: int = 10,
        object_size: float = REAL_CUBE_SIZE,
        camera_resolution: tuple[int, int] = (1280, 720),
        safety_limits: SafetyLimits | None = None,
        dry_run: bool = False,
        pick: PickOptions | Mapping | None = None,
        motion: MotionOptions | Mapping | None = None,
        reset: ResetOptions | Mapping | None = None,
        recovery: RecoveryOptions | Mapping | None = None,
        reward: str | RewardFn = "binary",
        max_steps: int | None = 30,
        max_consecutive_failures: int | None = 10,
        empty_threshold: int = 1,
        action_mask: bool = False,
        seed: int = 0,
        device: torch.device | str | None = "cpu",
        batch_size: Sequence[int] | None = None,
        run_type_checks: bool = False,
        allow_done_after_reset: bool = False,
    ):
        if reward_measure(make_reward(reward)) == "clearance":
            raise ValueError(
                "reward='clearance' pays a pick by the rim's play on the top, which only a "
                "simulator knows; a real robot (simulated hardware too) reports success only. "
                "Use reward='binary' (the default).")
        if porous_fraction and hardware is not None:
            raise ValueError(
                f"porous_fraction={porous_fraction} makes porous objects in a simulated cell "
                "that this env builds; with hardware= given, the objects are whatever lies in "
                "that cell (build SimulatedHardware(porous_fraction=...) yourself instead).")
        reset = as_options(ResetOptions, reset)
        workspace = Workspace.for_heightmap(
            workspace_center, heightmap_size=heightmap_size, resolution=heightmap_resolution,
            size=workspace_size, table_height=table_height,
        )
        owned = None  # hardware built here is closed here if the env cannot be built
        if hardware is None:
            from csar_torchrl.envs.real.simulated import SimulatedHardware

            hardware = owned = SimulatedHardware(
                workspace, reality_gap=reality_gap, object_set=object_set,
                porous_fraction=porous_fraction, num_objects=num_objects,
                object_size=object_size, camera_resolution=camera_resolution, seed=seed,
            )
        if isinstance(hardware, HardwareSource):
            if hardware.workspace != workspace:
                raise ValueError(
                    f"the simulated hardware was built for {hardware.workspace}, the env's "
                    f"workspace is {workspace}; build both from the same grid."
                )
            hardware = hardware.hardware_set()
        if not isinstance(hardware, HardwareSet):
            raise ValueError(
                f"hardware must be None, a SimulatedHardware or a HardwareSet, got "
                f"{type(hardware).__name__}."
            )
        if hardware.num_objects is not None:
            num_objects = int(hardware.num_objects)
        reseed = hardware.reseed
        if calibration is not None and reseed is not None:  # keep the caller's calibration
            sim_reseed = reseed

            def reseed(seed):
                sim_reseed(seed)

        # objects of different heights (the sim's cylinders and novel shapes): the bin moves
        # clear the tallest one any of those sets makes
        object_height = (max(float(object_size), MAX_OBJECT_HEIGHT) if hardware.measure_heights
                         else float(object_size))
        objects = CellObjects(count=num_objects, height=object_height,
                              radius=hardware.object_radius,
                              measure_heights=bool(hardware.measure_heights))
        calibration = calibration if calibration is not None else hardware.calibration
        if calibration is None:
            raise ValueError(
                "RealUR5Env needs a camera calibration: pass calibration='camera_calibration.json'"
                " (made with `csar-calibrate`) or HardwareSet(calibration=...)."
            )
        try:
            backend = HardwareBackend(
                hardware.arm, hardware.gripper, hardware.camera, calibration, workspace,
                safety_limits=(safety_limits if safety_limits is not None
                               else hardware.safety_limits),
                dry_run=dry_run, objects=objects, pick=pick,
                motion=motion, reset=reset, recovery=recovery, bin_slots=hardware.bin_slots,
                home_pose=hardware.home_pose, reseed=reseed,
                ground_truth=hardware.ground_truth, seed=seed,
            )
        except Exception:
            if owned is not None:
                owned.close()
            raise
        del hardware, owned  # the env keeps only the backend (and the backend only the safe arm)
        self.config = dict(
            heightmap_size=int(heightmap_size), heightmap_resolution=heightmap_resolution,
            workspace_size=workspace_size, object_set=object_set,
            porous_fraction=float(porous_fraction), num_objects=num_objects,
            object_size=object_size,
            camera_resolution=tuple(camera_resolution), reset_mode=reset.mode, seed=seed,
            reality_gap=getattr(reality_gap, "scale", reality_gap), dry_run=dry_run,
        )
        super().__init__(
            backend, reward=reward, max_steps=max_steps,
            max_consecutive_failures=max_consecutive_failures,
            empty_threshold=empty_threshold, action_mask=action_mask, device=device,
            batch_size=batch_size, run_type_checks=run_type_checks,
            allow_done_after_reset=allow_done_after_reset,
        )

    @property
    def protective_stop(self) -> bool:
        """Whether the last step ended in a protective stop (a flagged, failed transition)."""
        return bool(self.last_outcome is not None and self.last_outcome.protective_stop)

    @classmethod
    def fast(cls, **kwargs) -> RealUR5Env:
        """A small, quick configuration: 64x64 heightmaps (7 mm/px), a 320x180 camera.

        Every other keyword (``object_set``, ``num_objects``, ``seed``, ...) is passed on."""
        cfg = dict(heightmap_size=64, heightmap_resolution=0.007, camera_resolution=(320, 180))
        cfg.update(kwargs)
        return cls(**cfg)

    @classmethod
    def from_robot(
        cls,
        robot_ip: str,
        *,
        calibration: str | Path | CameraCalibration,
        camera: str = "kinect",
        gripper: str = "epick-socket",
        tcp_offset=(0.0, 0.0, 0.15, 0.0, 0.0, 0.0),
        modbus_port: str = "/dev/ttyUSB0",
        valve_output: int = 0,
        home_pose=None,
        **kwargs,
    ) -> RealUR5Env:
        """A robot cell: ur_rtde arm, EPick (``"epick-socket"``, ``"epick-modbus"``) or
        ``"valve"`` gripper, ``"kinect"``/``"realsense"`` camera, a calibration file.

        ``home_pose`` (UR pose, top-down, above the workspace) is where the arm waits while the
        camera looks; without it the arm's current pose is used only if verified safe (see
        :class:`HardwareBackend`), so a pose left behind by a fault never becomes home."""
        from csar_torchrl.envs.real.drivers.cameras import AzureKinectCamera, RealSenseCamera
        from csar_torchrl.envs.real.drivers.epick import EPickSocketGripper
        from csar_torchrl.envs.real.drivers.epick_modbus import EPickModbusGripper
        from csar_torchrl.envs.real.drivers.ur_arm import URRTDEArm
        from csar_torchrl.envs.real.drivers.valve_gripper import ToolDigitalOutputGripper

        cams = {"kinect": AzureKinectCamera, "realsense": RealSenseCamera}
        grips = {
            "epick-socket": lambda: EPickSocketGripper(robot_ip),
            "epick-modbus": lambda: EPickModbusGripper(modbus_port),
            "valve": lambda: ToolDigitalOutputGripper(robot_ip, output=valve_output),
        }
        if camera not in cams or gripper not in grips:
            raise ValueError(f"camera must be one of {list(cams)} and gripper one of "
                             f"{list(grips)}; got {camera!r}, {gripper!r}.")
        hw = HardwareSet(URRTDEArm(robot_ip, tcp_offset=tcp_offset), grips[gripper](),
                         cams[camera](), calibration, home_pose=home_pose)
        return cls(hardware=hw, **kwargs)
