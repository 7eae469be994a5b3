"""``HardwareBackend``: the :class:`~csar_torchrl.envs.suction_env.SuctionBackend` over three
hardware drivers (arm, gripper, RGB-D camera) and a camera calibration.

It wraps the arm in a :class:`~csar_torchrl.envs.real.safety.layer.SafetyLayer` and the gripper in a
:class:`~csar_torchrl.envs.real.safety.gripper.SafetyGripper` itself and keeps only those
wrappers, so nothing reaches the raw arm driver. The work is done by small parts, each in its
own module: :class:`~csar_torchrl.envs.real.cell.tool_motion.ToolMotion` (moves, home, retreats,
recovery), :class:`~csar_torchrl.envs.real.cell.pick.SuctionPick` (the pick primitive),
:class:`~csar_torchrl.envs.real.cell.bin_slots.BinSlots` (the bin's bookkeeping),
:class:`~csar_torchrl.envs.real.cell.placement.FreeSpotPlanner` (free put-down spots) and a
:class:`~csar_torchrl.envs.real.cell.reset_policy.ResetPolicy`; the options are the dataclasses of
:mod:`~csar_torchrl.envs.real.cell.backend_options`.

A protective stop during a pick ends the step as a failed transition flagged
``PickOutcome.protective_stop`` (the env truncates the episode) after the recovery (unlock,
release, retreat upwards, home), tried up to ``RecoveryOptions.max_attempts`` times, after
which :class:`~csar_torchrl.envs.real.interfaces.RobotFaultError` is raised. A failed move
(:class:`~csar_torchrl.envs.real.interfaces.ArmMotionError`) ends the step as a failed
transition that needs a reset, after a release and a retreat home. **Any other fault during a
pick or a reset** (a :class:`~csar_torchrl.envs.real.interfaces.GripperError`, an
:class:`~csar_torchrl.envs.real.safety.limits.UnsafeCommandError`, any exception) first
retreats the tool straight up to the travel height (``table_z + max_height``) and then
propagates, with a note on the error if the retreat failed too.

Home: an explicit ``home_pose`` is used as given (and checked by the safety layer). Without one,
the arm's current pose becomes home only if it is *verified safe*: finite, top-down within the
orientation tolerance, inside the safety box, and at least ``home_clearance`` above the travel
height — higher than anywhere the backend leaves the arm after a fault, so a pose left behind by
a fault (the tool pressed on the table, or retreated to the travel height) never becomes home.
Otherwise construction fails and asks for ``home_pose``.

Dry run: every arm command is checked and logged, none is sent; gripper commands are checked and
logged by a dry-run ``SafetyGripper`` and never reach the gripper (not even ``activate``). This
holds whatever arm is passed: an arm that is already a live ``SafetyLayer`` is replaced by its
dry-run view, and ``safety_limits`` that differ from such a layer's limits raise ``ValueError``.

Diagnostics go to :mod:`logging` (logger ``csar_torchrl.envs.real.real_env``, for every part):
protective stops, failed bin picks and failed recoveries at WARNING, routine events at
INFO/DEBUG; the backend never prints.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from csar_torchrl.envs.heightmap import Workspace
from csar_torchrl.envs.real.calibration import CameraCalibration
from csar_torchrl.envs.real.cell.backend_options import (
    CellObjects,
    MotionOptions,
    PickOptions,
    RecoveryOptions,
    ResetOptions,
    as_options,
)
from csar_torchrl.envs.real.cell.bin_slots import BinSlots, cube_bin_slots
from csar_torchrl.envs.real.cell.pick import SuctionPick
from csar_torchrl.envs.real.cell.placement import FreeSpotPlanner
from csar_torchrl.envs.real.cell.real_heightmap import RealHeightmapProjector
from csar_torchrl.envs.real.cell.reset_policy import make_reset_policy
from csar_torchrl.envs.real.cell.tool_motion import ToolMotion
from csar_torchrl.envs.real.interfaces import ArmDriver, GripperDriver, RGBDCamera
from csar_torchrl.envs.real.safety import SafetyLayer
from csar_torchrl.envs.real.safety.checks import finite6, read_twice
from csar_torchrl.envs.real.safety.gripper import SafetyGripper
from csar_torchrl.envs.real.safety.limits import SafetyLimits
from csar_torchrl.envs.real.se3 import top_down_pose
from csar_torchrl.envs.suction_env import Heightmaps, PickOutcome, SuctionBackend

__all__ = ["HardwareBackend"]

logger = logging.getLogger("csar_torchrl.envs.real.real_env")

#: the most an implicit home may be asked to clear above the travel height (metres)
MAX_HOME_CLEARANCE = 0.5


class HardwareBackend(SuctionBackend):
    """A :class:`SuctionBackend` over hardware drivers, every arm command through safety.

    Args:
        arm: the raw arm driver (it is wrapped here). A :class:`SafetyLayer` is accepted: its
            limits are kept (``safety_limits`` must then be ``None`` or equal to them), and with
            ``dry_run=True`` its dry-run view is used.
        gripper: the gripper driver; commands go through a :class:`SafetyGripper`
            (``self.safe_gripper``); ``self.gripper`` is the raw driver, for reads only.
        camera: the RGB-D camera.
        calibration: the camera-to-base :class:`CameraCalibration` (or a path to its file).
        workspace: the heightmap grid in the robot base frame.

    Keyword Args:
        safety_limits: the :class:`SafetyLimits` (default: :meth:`SafetyLimits.around` the
            workspace, whose padding leaves room for a home and a bin beside it). The home pose
            and every bin slot are checked against this box, never used to widen it.
        dry_run: log arm and gripper commands instead of sending them; nothing moves, the
            gripper is not even activated.
        objects: :class:`~csar_torchrl.envs.real.cell.backend_options.CellObjects` (count, height,
            footprint radius, measured heights).
        pick: :class:`~csar_torchrl.envs.real.cell.backend_options.PickOptions` (approach, press
            and lift heights, grip timeout).
        motion: :class:`~csar_torchrl.envs.real.cell.backend_options.MotionOptions` (speeds).
        reset: :class:`~csar_torchrl.envs.real.cell.backend_options.ResetOptions` (mode, operator
            prompt, placement margin, free-spot samples, bin-pick attempts).
        recovery: :class:`~csar_torchrl.envs.real.cell.backend_options.RecoveryOptions`.
        bin_slots: ``(x, y)`` put-down places outside the workspace, >= ``objects.count``
            (default: :func:`~csar_torchrl.envs.real.cell.bin_slots.cube_bin_slots`).
        home_pose: where the arm waits while the camera looks. Default: the arm's pose now, but
            only if it is verified safe (finite, top-down, inside the safety box, at least
            ``home_clearance`` above the travel height ``table_z + max_height``); otherwise
            ``ValueError`` asks for an explicit one.
        home_clearance: how far above the travel height an implicit home must be (metres).
        reseed: ``f(seed)`` called by :meth:`seed` to re-seed a simulated cell (it may return
            a new :class:`CameraCalibration`, which then replaces the current one).
        ground_truth: ``f()`` -> a simulated cell's ground truth (kept as the backend's
            optional ``ground_truth``, see :class:`~csar_torchrl.envs.suction_env.SuctionBackend`);
            ``None`` (a robot): the backend has none.
        fill_holes: fill unobserved heightmap cells (as the sim does).
        seed: seed of the free-spot choice.

    Examples:
        >>> from csar_torchrl.envs.real.simulated import SimulatedHardware
        >>> ws = Workspace.centered((0.45, 0.0), size=0.448, resolution=0.007)
        >>> hw = SimulatedHardware(ws, camera_resolution=(320, 180), num_objects=3)
        >>> be = HardwareBackend(hw.arm, hw.gripper, hw.camera, hw.calibration, ws,
        ...                      bin_slots=hw.bin_slots(3), home_pose=hw.home_pose,
        ...                      objects=CellObjects(count=3))
        >>> be.observe().depth.shape
        (1, 64, 64)
        >>> be.close()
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
        objects: CellObjects | Mapping | None = None,
        pick: PickOptions | Mapping | None = None,
        motion: MotionOptions | Mapping | None = None,
        reset: ResetOptions | Mapping | None = None,
        recovery: RecoveryOptions | Mapping | None = None,
        bin_slots: Sequence[Sequence[float]] | None = None,
        home_pose: Sequence[float] | None = None,
        home_clearance: float = 0.05,
        reseed: Callable[[int], object] | None = None,
        ground_truth: Callable[[], object] | None = None,
        fill_holes: bool = True,
        seed: int = 0,
    ):
        self.objects = as_options(CellObjects, objects)
        self.pick_options = as_options(PickOptions, pick)
        self.motion_options = as_options(MotionOptions, motion)
        self.reset_options = as_options(ResetOptions, reset)
        self.recovery_options = as_options(RecoveryOptions, recovery)
        if not isinstance(calibration, CameraCalibration):
            calibration = CameraCalibration.load(calibration)
        self.workspace = workspace
        self.num_objects = int(self.objects.count)  # objects in the cell
        self._reseed = reseed
        #: a simulated cell's ground truth (``SuctionBackend``'s optional method); None: a robot
        self.ground_truth = ground_truth
        self.home_clearance = float(home_clearance)
        if not 0.0 <= self.home_clearance <= MAX_HOME_CLEARANCE:
            raise ValueError(f"home_clearance must be in [0, {MAX_HOME_CLEARANCE}] m, got "
                             f"{home_clearance!r}.")
        implicit_home = home_pose is None
        self.home_pose = self._home_pose(arm, home_pose)
        if bin_slots is None:
            bin_slots = cube_bin_slots(workspace, self.num_objects, self.objects.height)
        if len(bin_slots) < self.num_objects:
            raise ValueError(
                f"{len(bin_slots)} bin_slots for {self.num_objects} objects; give one put-down "
                "place per object."
            )
        self.bins = BinSlots(bin_slots)
        self.bin_slots = list(self.bins.slots)  # the (x, y) put-down places (read only)
        self.arm = self._safe_arm(arm, safety_limits, dry_run)
        del arm  # from here on only the safety-wrapped arm exists in this object
        self.limits = self.arm.limits
        self.dry_run = self.arm.dry_run
        self.gripper = gripper  # the raw driver: reads only; commands go through safe_gripper
        self.safe_gripper = (gripper if isinstance(gripper, SafetyGripper) else
                             SafetyGripper(gripper, limits=self.limits, dry_run=self.dry_run))
        self.camera = camera
        self.calibration = calibration
        self.projector = RealHeightmapProjector(calibration.T_base_camera, workspace,
                                                fill=fill_holes)
        self.motion = ToolMotion(self.arm, self.safe_gripper, workspace, home_pose=self.home_pose,
                                 motion=self.motion_options, pick=self.pick_options,
                                 recovery=self.recovery_options)
        self.planner = FreeSpotPlanner(workspace, object_radius=self.objects.footprint_radius,
                                       margin=self.reset_options.placement_margin,
                                       samples=self.reset_options.free_spot_samples, seed=seed)
        self.picker = SuctionPick(self.motion, self.bins, workspace, pick=self.pick_options,
                                  objects=self.objects)
        self.reset_policy = make_reset_policy(
            self.reset_options, self.bins, motion=self.motion, planner=self.planner,
            observe=self.observe, workspace=workspace, pick=self.pick_options,
            objects=self.objects,
        )
        if implicit_home:
            self._verify_implicit_home()
        self._check_configuration()
        if not self.dry_run:
            self.safe_gripper.activate()

    # ------------------------------------------------------------------ construction
    @staticmethod
    def _home_pose(arm: ArmDriver, home_pose) -> np.ndarray:
        if home_pose is None:
            home_pose = read_twice(arm.get_tcp_pose, finite6)
            if home_pose is None:
                raise ValueError(
                    "no home_pose given and the arm's current pose cannot be read (failed or "
                    "non-finite twice); pass home_pose=[x, y, z, rx, ry, rz] measured on the "
                    "teach pendant."
                )
        home_pose = np.asarray(home_pose, dtype=np.float64)
        if home_pose.shape != (6,) or not np.all(np.isfinite(home_pose)):
            raise ValueError(
                f"home_pose must be 6 finite numbers [x, y, z, rx, ry, rz], got "
                f"{home_pose.tolist()}."
            )
        return home_pose

    def _safe_arm(self, arm: ArmDriver, safety_limits: SafetyLimits | None,
                  dry_run: bool) -> SafetyLayer:
        if isinstance(arm, SafetyLayer):
            if safety_limits is not None and safety_limits != arm.limits:
                raise ValueError(
                    "the arm is already a SafetyLayer with other limits than safety_limits; "
                    "pass the raw driver with safety_limits=..., or drop safety_limits to keep "
                    f"the layer's ({arm.limits})."
                )
            # a dry run never moves: a live layer is replaced by its dry-run view
            return arm.as_dry_run() if dry_run and not arm.dry_run else arm
        # the box comes from the workspace alone; home and bin slots are checked against it
        # (_check_configuration, _verify_implicit_home), never used to build it
        limits = safety_limits or SafetyLimits.around(self.workspace)
        return SafetyLayer(arm, limits=limits, dry_run=dry_run)

    def _verify_implicit_home(self) -> None:
        """The arm's pose becomes home only if verified safe (see the module docstring)."""
        p = self.home_pose
        need = self.travel_height + self.home_clearance
        problems = []
        if not p[2] >= need:
            problems.append(
                f"z={p[2]:.3f} m is below the travel height {self.travel_height:.3f} m + "
                f"home_clearance {self.home_clearance:.3f} m (a pose a fault may have left)"
            )
        try:
            self.arm.check_linear(p, **self.motion_options.travel)
        except Exception as err:  # noqa: BLE001 - reported below
            problems.append(f"the safety layer refuses it ({err})")
        if problems:
            raise ValueError(
                f"no home_pose given and the arm's current pose {np.round(p, 4).tolist()} is "
                f"not a verified-safe home: {'; '.join(problems)}. Pass home_pose=[x, y, z, "
                "rx, ry, rz] (top-down, above the workspace, outside the camera's view), or jog "
                "the arm there first."
            )
        logger.info("home taken from the arm's current pose %s", np.round(p, 4).tolist())

    def _check_configuration(self) -> None:
        """Every waypoint the backend can plan must pass the safety checks (fail early): the
        workspace corners, every bin slot and the home, each at table and travel height."""
        z0 = self.workspace.table_z
        travel_z = z0 + self.workspace.max_height + self.pick_options.approach_height
        travel = self.motion_options.travel
        places = [(f"workspace corner {k}", x, y) for k, (x, y, _) in
                  enumerate(self.workspace.corners(z0))]
        places += [(f"bin slot {k}", x, y) for k, (x, y) in enumerate(self.bins.slots)]
        checks = [(what, self.motion.pose(x, y, z)) for what, x, y in places
                  for z in (z0, travel_z)]
        checks.append(("home_pose", top_down_pose(*self.home_pose[:3])))  # as motion.home()
        for what, pose in checks:
            xyz = pose[:3]
            try:
                self.arm.check_linear(pose, **travel)
            except Exception as err:  # noqa: BLE001 - re-raised with context
                raise ValueError(
                    f"the safety limits refuse the {what} at ({xyz[0]:.3f}, {xyz[1]:.3f}, "
                    f"{xyz[2]:.3f}) m: {str(err).rstrip('.')}. The safety box is box_min "
                    f"{np.round(self.limits.box_min, 3).tolist()} to box_max "
                    f"{np.round(self.limits.box_max, 3).tolist()} and is never widened to fit "
                    "the configuration: fix the home/bin slot (a typo?), or pass "
                    "safety_limits=SafetyLimits(workspace_min=..., workspace_max=...) measured "
                    "in your cell."
                ) from err

    # ------------------------------------------------------------------ read-only views
    @property
    def object_radius(self) -> float:
        """Largest footprint radius of an object (the put-down clearance's radius)."""
        return self.objects.footprint_radius

    @property
    def placement_margin(self) -> float:
        """Free gap kept around a put-down object (metres)."""
        return float(self.reset_options.placement_margin)

    @property
    def bin_pick_attempts(self) -> int:
        """Bin picks tried per object in a reset before it counts as a bin-pick failure."""
        return int(self.reset_options.bin_pick_attempts)

    @property
    def travel_height(self) -> float:
        """The height the tool travels at between picks (``table_z + max_height``)."""
        return self.motion.travel_height

    @property
    def protective_stops(self) -> int:
        """Protective stops seen so far (failed recovery attempts included)."""
        return self.motion.protective_stops

    @property
    def bin_pick_failures(self) -> int:
        """Objects a robot reset left in the bin because no bin pick sealed."""
        return self.reset_policy.bin_pick_failures

    # ------------------------------------------------------------------ backend API
    def seed(self, seed: int) -> None:
        """Seed the free-spot choice and, for a simulated cell, the cell itself (objects,
        layout, noise, seal failures, calibration error): after ``seed(s)`` the next reset is
        reproducible whatever happened before. A robot cell's physical state cannot be
        re-seeded; there only the backend's own choices are."""
        self.planner.seed(int(seed))
        if self._reseed is None:
            return
        calibration = self._reseed(int(seed))
        # the simulated cell was laid out afresh: everything is back in the workspace
        self.bins.empty_all()
        if isinstance(calibration, CameraCalibration):
            self.calibration = calibration
            self.projector = RealHeightmapProjector(calibration.T_base_camera, self.workspace,
                                                    fill=self.projector.fill)

    def observe(self) -> Heightmaps:
        """Capture a frame and project it to heightmaps."""
        return self.projector(self.camera.capture())

    def object_count(self) -> int:
        """Objects not in the bin (bookkeeping; the cell has no ground truth)."""
        return max(0, self.num_objects - self.bins.count())

    def go_home(self) -> None:
        """Up to a safe height, then home."""
        self.motion.go_home()

    def pick(self, pixel: tuple[int, int], position: np.ndarray) -> PickOutcome:
        """One pick (:class:`~csar_torchrl.envs.real.cell.pick.SuctionPick`); a fault that is not a
        handled stop or failed move retreats up and propagates."""
        return self.picker(pixel, position)

    def reset_scene(self) -> None:
        """Put the objects back (the :class:`~csar_torchrl.envs.real.cell.reset_policy.ResetPolicy`
        ``reset.mode`` names); a fault retreats up first."""
        try:
            if self.bins.count():
                self.reset_policy.reset()
        except Exception as err:  # any fault: up first, then propagate
            logger.warning("fault during the scene reset (%s: %s); retreating",
                           type(err).__name__, err)
            self.motion.retreat_up(err)
            raise

    def close(self) -> None:
        """Close the gripper, camera and arm (each attempted; failures logged)."""
        for part in (self.gripper, self.camera, self.arm):
            try:
                part.close()
            except Exception:  # noqa: BLE001
                logger.exception("closing %s", type(part).__name__)
