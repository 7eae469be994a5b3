"""``RealUR5Env``: the shared suction env over a hardware backend that goes through safety.

:class:`HardwareBackend` implements :class:`~csar_torchrl.envs.suction_env.SuctionBackend` with
three drivers (arm, gripper, RGB-D camera) and a camera calibration. It wraps the arm in a
:class:`~csar_torchrl.envs.real.safety.SafetyLayer` itself and keeps only that wrapper, so the env
cannot reach the raw arm driver. :class:`RealUR5Env` is
:class:`~csar_torchrl.envs.suction_env.SuctionPickEnv` over it; by default over
:class:`~csar_torchrl.envs.real.sim_hardware.SimulatedHardware` (the simulated cell with a reality
gap), so ``RealUR5Env()`` runs anywhere.

The pick primitive (all arm moves linear, tool top-down, through the safety layer):

1. above the suction point by ``approach_height``; 2. down to ``press_depth`` below the surface
the depth heightmap shows (the cup's bellows take it up); 3. suction on; 4. up by
``lift_height``; 5. success = the gripper still detects the object (``r_s``; the reward is
binary, no ground-truth centre exists); 6. put a held object in the next free bin slot beside
the workspace; 7. home.

A protective stop at any point ends the step as a failed transition flagged
``PickOutcome.protective_stop`` (``env.last_outcome``; the env truncates the episode); the
backend then recovers (unlock, release, retreat upwards, home) — up to
``max_recovery_attempts`` times, after which it raises :class:`RobotFaultError`.

Reset ("reposition objects"): ``reset_mode="robot"`` picks each cube back out of its bin slot and
puts it down at a random free spot of the workspace (free = nothing higher than 1 cm within the
cube's footprint plus a margin in the current depth heightmap); ``"operator"`` asks a person
(``operator_prompt``, default ``input()``) and waits; ``"none"`` leaves the scene as it is.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import cv2
import numpy as np
import torch

from csar_torchrl.envs.heightmap import Workspace
from csar_torchrl.envs.real.calibration import CameraCalibration
from csar_torchrl.envs.real.interfaces import (
    ArmDriver,
    ArmMotionError,
    GripperDriver,
    HardwareError,
    HardwareSet,
    ProtectiveStopError,
    RGBDCamera,
)
from csar_torchrl.envs.real.real_heightmap import RealHeightmapProjector
from csar_torchrl.envs.real.safety import SafetyLayer, SafetyLimits
from csar_torchrl.envs.real.transforms import top_down_pose
from csar_torchrl.envs.rewards import RewardFn
from csar_torchrl.envs.suction_env import Heightmaps, PickOutcome, SuctionBackend, SuctionPickEnv

__all__ = ["HardwareBackend", "HardwareSet", "RealUR5Env", "RobotFaultError", "RESET_MODES"]

logger = logging.getLogger(__name__)

RESET_MODES = ("robot", "operator", "none")


class RobotFaultError(HardwareError):
    """The robot could not be brought back into a usable state; a person must intervene."""


class HardwareBackend(SuctionBackend):
    """A :class:`SuctionBackend` over hardware drivers, every arm command through safety.

    Args:
        arm: the raw arm driver (it is wrapped here; a :class:`SafetyLayer` is accepted as is).
        gripper: the gripper driver.
        camera: the RGB-D camera.
        calibration: the camera-to-base :class:`CameraCalibration` (or a path to its file).
        workspace: the heightmap grid in the robot base frame.

    Keyword Args:
        safety_limits: the :class:`SafetyLimits` (default: :meth:`SafetyLimits.around` the
            workspace, home and bin).
        dry_run: log arm commands instead of sending them (gripper untouched).
        num_objects: objects in the cell (for the object count bookkeeping).
        object_height: height of the objects (for bin place/pick heights).
        bin_slots: ``(x, y)`` put-down places outside the workspace, >= ``num_objects``.
        home_pose: where the arm waits while the camera looks (default: its pose now).
        reset_mode: ``"robot"``, ``"operator"`` or ``"none"``.
        operator_prompt: ``f(message)`` that returns once a person has reset the scene.
        approach_height, press_depth, lift_height: pick geometry (metres).
        travel_speed, travel_acceleration, descent_speed: linear move parameters.
        grip_timeout: seconds for the gripper to seal.
        max_recovery_attempts: protective-stop recoveries before :class:`RobotFaultError`.
        fill_holes: fill unobserved heightmap cells (as the sim does).
        seed: seed of the free-spot choice.
    """

    def __init__(
        self,
        arm: ArmDriver,
        gripper: GripperDriver,
        camera: RGBDCamera,
        calibration: CameraCalibration | str | Path,
        workspace: Workspace,
        *,
        safety_limits: SafetyLimits | None = None,
        dry_run: bool = False,
        num_objects: int = 10,
        object_height: float = 0.065,
        bin_slots=None,
        home_pose=None,
        reset_mode: str = "robot",
        operator_prompt=None,
        approach_height: float = 0.10,
        press_depth: float = 0.012,
        lift_height: float = 0.15,
        travel_speed: float = 0.5,
        travel_acceleration: float = 1.2,
        descent_speed: float = 0.1,
        grip_timeout: float = 1.0,
        max_recovery_attempts: int = 3,
        recovery_timeout: float = 30.0,
        fill_holes: bool = True,
        seed: int = 0,
    ):
        if reset_mode not in RESET_MODES:
            raise ValueError(f"reset_mode {reset_mode!r} unknown; use one of {RESET_MODES}.")
        if int(max_recovery_attempts) < 1:
            raise ValueError("max_recovery_attempts must be >= 1.")
        if not isinstance(calibration, CameraCalibration):
            calibration = CameraCalibration.load(calibration)
        self.workspace = workspace
        self.num_objects = int(num_objects)
        self.object_height = float(object_height)
        if home_pose is None:
            home_pose = np.asarray(arm.get_tcp_pose(), dtype=np.float64)
        self.home_pose = np.asarray(home_pose, dtype=np.float64)
        if bin_slots is None:
            (x0, _), (y0, _), _ = workspace.bounds
            pitch = object_height + 0.02
            bin_slots = [(x0 + 0.05 + pitch * (k % 5), y0 - 0.07 - pitch * (k // 5))
                         for k in range(self.num_objects)]
        if len(bin_slots) < self.num_objects:
            raise ValueError(
                f"{len(bin_slots)} bin_slots for {self.num_objects} objects; give one put-down "
                "place per object."
            )
        self.bin_slots = [tuple(map(float, s)) for s in bin_slots]
        if isinstance(arm, SafetyLayer):
            self.arm = arm
        else:
            limits = safety_limits or SafetyLimits.around(
                workspace, points=[self.home_pose[:3], *self.bin_slots]
            )
            self.arm = SafetyLayer(arm, limits=limits, dry_run=dry_run)
        del arm  # from here on only the safety-wrapped arm exists in this object
        self.limits = self.arm.limits
        self.dry_run = self.arm.dry_run
        self.gripper = gripper
        self.camera = camera
        self.calibration = calibration
        self.projector = RealHeightmapProjector(calibration.T_base_camera, workspace,
                                                fill=fill_holes)
        self.reset_mode = reset_mode
        self.operator_prompt = operator_prompt or (lambda msg: input(msg))
        self.approach_height = float(approach_height)
        self.press_depth = float(press_depth)
        self.lift_height = float(lift_height)
        self.travel = dict(speed=float(travel_speed), acceleration=float(travel_acceleration))
        self.descent = dict(speed=float(descent_speed), acceleration=float(travel_acceleration))
        self.grip_timeout = float(grip_timeout)
        self.max_recovery_attempts = int(max_recovery_attempts)
        self.recovery_timeout = float(recovery_timeout)
        self._rng = np.random.default_rng(seed)
        self._bin: dict[int, bool] = {k: False for k in range(len(self.bin_slots))}
        self.protective_stops = 0
        self.bin_pick_failures = 0
        self._last_maps: Heightmaps | None = None
        self._check_configuration()
        if not self.dry_run:
            self.gripper.activate()

    # ------------------------------------------------------------------ geometry helpers
    def _z_safe(self, z: float) -> float:
        lo, hi = self.limits.box_min[2], self.limits.box_max[2]
        return float(min(max(z, lo), hi - 0.002))

    def _pose(self, x, y, z) -> np.ndarray:
        return top_down_pose(x, y, self._z_safe(z))

    def _check_configuration(self) -> None:
        """Every waypoint the backend can plan must pass the safety checks (fail early)."""
        z0 = self.workspace.table_z
        cells = self.workspace.corners(z0)
        points = [*cells, *[(x, y, z0) for x, y in self.bin_slots]]
        for x, y, _ in points:
            for z in (z0, z0 + self.workspace.max_height + self.approach_height):
                try:
                    self.arm.check_linear(self._pose(x, y, z), **self.travel)
                except Exception as err:  # noqa: BLE001 - re-raised with context
                    raise ValueError(
                        f"the safety limits refuse a waypoint the env needs ({x:.3f}, {y:.3f}, "
                        f"{z:.3f}): {err}. Enlarge SafetyLimits' box (SafetyLimits.around) or "
                        "move the workspace/bin."
                    ) from err
        self.arm.check_linear(top_down_pose(*self.home_pose[:3]), **self.travel)

    # ------------------------------------------------------------------ backend API
    def seed(self, seed: int) -> None:
        self._rng = np.random.default_rng(int(seed))

    def observe(self) -> Heightmaps:
        frame = self.camera.capture()
        self._last_maps = self.projector(frame)
        return self._last_maps

    def object_count(self) -> int:
        """Objects not in the bin (bookkeeping; the cell has no ground truth)."""
        return max(0, self.num_objects - sum(self._bin.values()))

    def close(self) -> None:
        for part in (self.gripper, self.camera, self.arm):
            try:
                part.close()
            except Exception:  # noqa: BLE001
                logger.exception("closing %s", type(part).__name__)

    def _move(self, pose, *, descent: bool = False) -> None:
        self.arm.move_linear(pose, **(self.descent if descent else self.travel))

    def _grip(self) -> bool:
        return False if self.dry_run else bool(self.gripper.grip(timeout=self.grip_timeout))

    def _release(self) -> None:
        if not self.dry_run:
            self.gripper.release()

    def _held(self) -> bool:
        return False if self.dry_run else bool(self.gripper.object_detected())

    def go_home(self) -> None:
        """Up to a safe height, then home."""
        p = np.asarray(self.arm.get_tcp_pose(), dtype=np.float64)
        z_travel = self.workspace.table_z + self.workspace.max_height
        if p[2] < z_travel - 1e-3:
            self._move(self._pose(p[0], p[1], z_travel))
        self._move(top_down_pose(*self.home_pose[:3]))

    # ------------------------------------------------------------------ the pick
    def pick(self, pixel: tuple[int, int], position: np.ndarray) -> PickOutcome:
        x, y, z = (float(v) for v in position)
        info: dict = {"pixel": tuple(int(v) for v in pixel), "suction_z": z}
        try:
            self._move(self._pose(x, y, z + self.approach_height))
            self._move(self._pose(x, y, z - self.press_depth), descent=True)
            self._grip()
            self._move(self._pose(x, y, z + self.lift_height))
            success = self._held()
            if success:
                self._put_in_bin()
            else:
                self._release()
            self.go_home()
        except ProtectiveStopError as err:
            self.protective_stops += 1
            logger.warning("protective stop during a pick: %s", err)
            self._recover(err)
            return PickOutcome(False, protective_stop=True,
                               info={**info, "protective_stop": True, "error": str(err)})
        except ArmMotionError as err:
            logger.warning("arm motion failed during a pick: %s", err)
            self._retreat()
            return PickOutcome(False, needs_reset=True, info={**info, "error": str(err)})
        return PickOutcome(bool(success), distance=None, info=info)

    def _put_in_bin(self) -> None:
        free = [k for k, used in self._bin.items() if not used]
        if not free:
            raise RobotFaultError("all bin slots are full; empty the bin (or add bin_slots).")
        k = free[0]
        bx, by = self.bin_slots[k]
        top = self.workspace.table_z + self.object_height
        self._move(self._pose(bx, by, top + self.approach_height + self.object_height))
        self._move(self._pose(bx, by, top + 0.005), descent=True)
        self._release()
        self._bin[k] = True
        self._move(self._pose(bx, by, top + self.approach_height))

    def _retreat(self) -> None:
        try:
            self._release()
            self.go_home()
        except HardwareError as err:  # noqa: BLE001 - best effort
            logger.warning("retreat failed: %s", err)

    def _recover(self, first_error: Exception) -> None:
        """Recover from a protective stop, up to ``max_recovery_attempts`` times."""
        last = first_error
        for attempt in range(1, self.max_recovery_attempts + 1):
            try:
                if not self.arm.recover_from_protective_stop(timeout=self.recovery_timeout):
                    raise ProtectiveStopError("the controller did not release the stop")
                self._release()
                self.go_home()
                logger.info("recovered from the protective stop (attempt %d)", attempt)
                return
            except ProtectiveStopError as err:
                self.protective_stops += 1
                last = err
                logger.warning("recovery attempt %d failed: %s", attempt, err)
        raise RobotFaultError(
            f"the robot did not recover from a protective stop after "
            f"{self.max_recovery_attempts} attempts (last: {last}); inspect the cell, clear the "
            "stop on the teach pendant and restart."
        ) from last

    # ------------------------------------------------------------------ reset
    def reset_scene(self) -> None:
        if not any(self._bin.values()) or self.reset_mode == "none":
            return
        if self.reset_mode == "operator":
            n = sum(self._bin.values())
            self.operator_prompt(
                f"[RealUR5Env] Put the {n} objects from the bin back into the workspace at "
                "random places (not touching), step back, then press Enter: "
            )
            self._bin = {k: False for k in self._bin}
            return
        maps = self.observe()
        occupied = self._occupancy(maps.depth[0])
        for k in [k for k, used in self._bin.items() if used]:
            try:
                self._reposition_one(k, occupied)
            except ProtectiveStopError as err:
                self.protective_stops += 1
                self._recover(err)
        self.go_home()

    def _occupancy(self, depth: np.ndarray) -> np.ndarray:
        res = self.workspace.resolution
        # a put-down centre keeps half a side plus a margin from anything already there
        radius_px = int(math.ceil((0.5 * self.object_height + 0.012) / res))
        occ = (depth > 0.01).astype(np.uint8)
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1,) * 2)
        occ = cv2.dilate(occ, kernel).astype(bool)
        occ[:radius_px], occ[-radius_px:] = True, True
        occ[:, :radius_px], occ[:, -radius_px:] = True, True
        return occ

    def _reposition_one(self, k: int, occupied: np.ndarray) -> None:
        bx, by = self.bin_slots[k]
        top = self.workspace.table_z + self.object_height
        self._move(self._pose(bx, by, top + self.approach_height))
        self._move(self._pose(bx, by, top - self.press_depth), descent=True)
        self._grip()
        self._move(self._pose(bx, by, top + self.approach_height + self.object_height))
        if not self._held():
            self._release()
            self.bin_pick_failures += 1
            logger.warning("could not pick the object back out of bin slot %d", k)
            return
        free = np.argwhere(~occupied)
        if free.size == 0:
            self._move(self._pose(bx, by, top + 0.005), descent=True)
            self._release()
            raise RobotFaultError("no free spot left in the workspace to put an object down.")
        i, j = free[self._rng.integers(len(free))]
        x, y, _ = self.workspace.pixel_to_world(i, j)
        self._move(self._pose(x, y, top + self.approach_height + self.object_height))
        self._move(self._pose(x, y, top + 0.004), descent=True)
        self._release()
        self._bin[k] = False
        res = self.workspace.resolution
        r = int(math.ceil((self.object_height * math.sqrt(2) / 2 + 0.5 * self.object_height
                           + 0.012) / res))
        cv2.circle(occupied.view(np.uint8), (int(j), int(i)), r, 1, -1)
        self._move(self._pose(x, y, top + self.approach_height))


class RealUR5Env(SuctionPickEnv):
    """The real UR5 suction env: same keys, shapes and dtypes as :class:`SimUR5Env`.

    ``RealUR5Env()`` runs over :class:`~csar_torchrl.envs.real.sim_hardware.SimulatedHardware`
    (PyBullet cell with a reality gap, 1280x720 distorted Kinect-like camera, 6.5 cm cubes,
    binary reward, imperfect calibration). For a robot pass ``hardware=HardwareSet(...)`` (or
    use :meth:`from_robot`); :meth:`fast` is a small, quick configuration for training on a CPU.

    Keyword Args:
        hardware: ``None`` (build a simulated cell), a
            :class:`~csar_torchrl.envs.real.sim_hardware.SimulatedHardware` (the caller keeps
            it, e.g. to read ground truth in tests) or a :class:`HardwareSet` of drivers.
        calibration: a :class:`CameraCalibration` or a path (overrides ``hardware``'s).
        heightmap_size, heightmap_resolution, workspace_size, workspace_center, table_height:
            the heightmap grid, as in ``SimUR5Env``.
        reality_gap: a :class:`~csar_torchrl.envs.real.sim_hardware.RealityGap` or its scale
            (simulated hardware only).
        num_objects, object_size: the cubes (simulated: created; real: counted).
        camera_resolution: simulated camera ``(width, height)``.
        safety_limits, dry_run, reset_mode, operator_prompt, max_recovery_attempts: see
            :class:`HardwareBackend`.
        reward: ``"binary"`` (default; the real robot has no ground-truth centre) or a callable.
        max_steps, max_consecutive_failures, empty_threshold, action_mask, device: as in
            :class:`~csar_torchrl.envs.suction_env.SuctionPickEnv`.
        seed: seed of the simulated cell and the backend.
        backend_kwargs: more :class:`HardwareBackend` options (pick geometry, speeds).

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = RealUR5Env.fast(num_objects=4)
        >>> check_env_specs(env)
        >>> td = env.rand_step(env.reset())
        >>> td["next", "reward"].item() in (0.0, 2000.0)
        True
        >>> env.close()
    """

    def __init__(
        self,
        *,
        hardware=None,
        calibration: CameraCalibration | str | Path | None = None,
        heightmap_size: int = 224,
        heightmap_resolution: float = 0.002,
        workspace_size: float = 0.448,
        workspace_center: tuple[float, float] = (0.45, 0.0),
        table_height: float = 0.0,
        reality_gap=1.0,
        num_objects: int = 10,
        object_size: float = 0.065,
        camera_resolution: tuple[int, int] = (1280, 720),
        safety_limits: SafetyLimits | None = None,
        dry_run: bool = False,
        reset_mode: str = "robot",
        operator_prompt=None,
        max_recovery_attempts: int = 3,
        reward: str | RewardFn = "binary",
        max_steps: int | None = 30,
        max_consecutive_failures: int | None = 10,
        empty_threshold: int = 1,
        action_mask: bool = False,
        seed: int = 0,
        device: torch.device | str | None = "cpu",
        **backend_kwargs,
    ):
        n = workspace_size / heightmap_resolution
        if abs(n - round(n)) > 1e-6 or round(n) != heightmap_size:
            raise ValueError(
                f"heightmap_size {heightmap_size} does not match the workspace: "
                f"{workspace_size} m at {heightmap_resolution} m/px is {n:.3f} px; pass "
                f"heightmap_resolution={workspace_size / heightmap_size:.6g}."
            )
        workspace = Workspace.centered(
            workspace_center, size=workspace_size, resolution=heightmap_resolution,
            z_min=table_height, z_max=table_height + 0.3,
        )
        owned = None  # hardware built here is closed here if the env cannot be built
        if hardware is None:
            from csar_torchrl.envs.real.sim_hardware import SimulatedHardware

            hardware = owned = SimulatedHardware(
                workspace, reality_gap=reality_gap, num_objects=num_objects,
                object_size=object_size, camera_resolution=camera_resolution, seed=seed,
            )
        if hasattr(hardware, "hardware_set"):  # SimulatedHardware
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
        calibration = calibration if calibration is not None else hardware.calibration
        if calibration is None:
            raise ValueError(
                "RealUR5Env needs a camera calibration: pass calibration='camera_calibration.json'"
                " (made with `csar-calibrate`) or HardwareSet(calibration=...)."
            )
        try:
            backend = HardwareBackend(
                hardware.arm, hardware.gripper, hardware.camera, calibration, workspace,
                safety_limits=safety_limits, dry_run=dry_run, num_objects=num_objects,
                object_height=object_size, bin_slots=hardware.bin_slots,
                home_pose=hardware.home_pose, reset_mode=reset_mode,
                operator_prompt=operator_prompt, max_recovery_attempts=max_recovery_attempts,
                seed=seed, **backend_kwargs,
            )
        except Exception:
            if owned is not None:
                owned.close()
            raise
        del hardware, owned  # the env keeps only the backend (and the backend only the safe arm)
        self.config = dict(
            heightmap_size=int(heightmap_size), heightmap_resolution=heightmap_resolution,
            workspace_size=workspace_size, num_objects=num_objects, object_size=object_size,
            camera_resolution=tuple(camera_resolution), reset_mode=reset_mode, seed=seed,
            reality_gap=getattr(reality_gap, "scale", reality_gap), dry_run=dry_run,
        )
        try:
            super().__init__(
                backend, reward=reward, max_steps=max_steps,
                max_consecutive_failures=max_consecutive_failures,
                empty_threshold=empty_threshold, action_mask=action_mask, device=device,
            )
        except Exception:
            backend.close()
            raise

    @property
    def protective_stop(self) -> bool:
        """Whether the last step ended in a protective stop (a flagged, failed transition)."""
        return bool(self.last_outcome is not None and self.last_outcome.protective_stop)

    @classmethod
    def fast(cls, **kwargs) -> RealUR5Env:
        """A small, quick configuration: 64x64 heightmaps (7 mm/px), a 320x180 camera."""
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
        **kwargs,
    ) -> RealUR5Env:
        """A robot cell: ur_rtde arm, EPick (``"epick-socket"``, ``"epick-modbus"``) or
        ``"valve"`` gripper, ``"kinect"``/``"realsense"`` camera, a calibration file."""
        from csar_torchrl.envs.real.cameras import AzureKinectCamera, RealSenseCamera
        from csar_torchrl.envs.real.epick import (
            EPickModbusGripper,
            EPickSocketGripper,
            ToolDigitalOutputGripper,
        )
        from csar_torchrl.envs.real.ur_arm import URRTDEArm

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
                         cams[camera](), calibration)
        return cls(hardware=hw, **kwargs)
