"""Simulated hardware with a reality gap: the "real robot" wherever no robot is attached.

The three drivers (:class:`SimulatedArm`, :class:`SimulatedSuctionGripper`,
:class:`SimulatedRGBDCamera`) implement the same interfaces as the ur_rtde / EPick / Kinect
drivers and act on one PyBullet world (:class:`~csar_torchrl.envs.sim.world.PyBulletWorld`, with
the UR5 model of :mod:`csar_torchrl.envs.sim` moved kinematically). The environment sees only
what a real cell would give it:

* 6.5 cm cubes (the paper's real cubes) by default, or cylinders / novel shapes of different
  heights (``object_set``) whose flat tops a real 13 mm-rim cup seals on: the sim's shapes with
  the tops enlarged by ``footprint_scale`` (default
  :data:`~csar_torchrl.envs.objects.REAL_CELL_FOOTPRINT_SCALE`: every top leaves >= 5 mm of play
  around the rim); with ``porous_fraction``, a share of them porous (pale; no cup seals on
  them);
* a 1280x720 RGB-D camera (default) with lens distortion ``(k1, k2, p1, p2, k3)`` — the env gets
  the true intrinsics/distortion, like a factory calibration, and must undistort;
* Kinect-like depth: noise growing with distance, 1 mm quantisation, missing pixels (random and
  at depth edges), 0 = invalid;
* extrinsics known only up to the residual of a hand-eye calibration (2 mm and 0.25 degree at
  scale 1, see :class:`RealityGap`): the env projects with :attr:`SimulatedHardware.calibration`,
  the camera renders from the true pose;
* a colour response and lighting shift (per-channel gain/offset, a lighting gradient, per-frame
  brightness flicker);
* a stricter suction seal than the sim's and occasional seal failures;
* protective stops when the tool is driven too deep into something (and optionally at random);
* a rigid top-down hold: a carried object keeps its yaw and its offset from the cup (the tool
  never turns about its axis), so the robot finds it where it put it down;
* no ground truth at all reaches the env: rewards are binary, object counts are the backend's
  own bookkeeping.

:class:`RealityGap` holds every number; ``RealityGap(scale=s)`` multiplies all gap magnitudes by
``s`` (0 = no gap besides the cube size, 1 = default, 2 = twice as hard) so ablations can vary
one knob.
"""

from __future__ import annotations

import math

import numpy as np

from csar_torchrl.envs.camera import CameraIntrinsics, CameraPose, PinholeCamera
from csar_torchrl.envs.heightmap import Workspace
from csar_torchrl.envs.objects import OBJECT_SETS, REAL_CELL_FOOTPRINT_SCALE
from csar_torchrl.envs.real.calibration import CameraCalibration
from csar_torchrl.envs.real.cell.backend_options import REAL_CUBE_SIZE
from csar_torchrl.envs.real.cell.bin_slots import cube_bin_slots
from csar_torchrl.envs.real.drivers.kinematic_arm import KinematicArm
from csar_torchrl.envs.real.drivers.lens import distort_image
from csar_torchrl.envs.real.interfaces import (
    GripperDriver,
    GripperError,
    HardwareSet,
    HardwareSource,
    ProtectiveStopError,
    RGBDCamera,
    RGBDFrame,
)
from csar_torchrl.envs.real.safety.limits import SafetyLimits
from csar_torchrl.envs.real.se3 import rotvec_to_matrix, top_down_pose
from csar_torchrl.envs.real.simulated.cell import SimulatedCell
from csar_torchrl.envs.real.simulated.gap import RealityGap
from csar_torchrl.envs.sim.ground_truth import GroundTruth
from csar_torchrl.envs.sim.ur5_urdf import CUP_LENGTH

__all__ = [
    "SIM_CELL_PADDING",
    "SimulatedHardware",
    "SimulatedArm",
    "SimulatedSuctionGripper",
    "SimulatedRGBDCamera",
]


#: the stand-in cell's declared safety box beside its workspace, ``(x, y)`` metres: a fixed
#: property of the cell (as a measured box is of a robot's), wide enough for its home and for
#: the bin rows of :meth:`SimulatedHardware.bin_slots` on both y sides (up to 15 objects)
SIM_CELL_PADDING = (0.1, 0.3)


class SimulatedArm(KinematicArm):
    """A kinematic UR5 that drives the PyBullet model and protective-stops on hard contact.

    A descending linear move is checked against the highest surface under the cup: up to
    ``cup_compliance`` past first contact the cup compresses and the move completes; deeper,
    the arm stops at contact and raises :class:`ProtectiveStopError` (as a UR does when its
    force limit trips). ``protective_stop_prob`` adds spurious stops.
    """

    def __init__(self, cell: SimulatedCell):
        self.cell = cell
        home = top_down_pose(*cell.robot.home_position)
        super().__init__(home_pose=home, tcp_offset=(0, 0, CUP_LENGTH, 0, 0, 0),
                         contact_check=self._contact)
        cell.move_model(self.home_pose[:3])

    def reset_home(self) -> None:
        """Back at home, no protective stop (after the cell was re-laid out)."""
        self._q = self.home_q.copy()
        self._pose = self.home_pose.copy()
        self._pstop = False
        self.cell.move_model(self.home_pose[:3])

    def _contact(self, start, target):
        if target[2] >= start[2] - 1e-6:
            return target
        gap = self.cell.gap
        contact = self.cell.tip_contact_height(target[:2], top=start[2],
                                               bottom=target[2] - 0.05)
        if gap.protective_stop_prob > 0 and self.cell.rng.random() < gap.s(
                gap.protective_stop_prob):
            stopped = target.copy()
            stopped[2] = max(contact, target[2])
            self._pose = stopped
            self.cell.move_model(stopped[:3])
            raise ProtectiveStopError("simulated spurious protective stop during descent.")
        if contact - target[2] > gap.cup_compliance:
            stopped = target.copy()
            stopped[2] = contact
            self._pose = stopped
            self.cell.move_model(stopped[:3])
            raise ProtectiveStopError(
                f"protective stop: tool driven {1000 * (contact - target[2]):.0f} mm past "
                f"contact (limit {1000 * gap.cup_compliance:.0f} mm)."
            )
        return target

    def move_linear(self, pose, *, speed, acceleration, timeout=None) -> None:
        super().move_linear(pose, speed=speed, acceleration=acceleration, timeout=timeout)
        tip = self._pose[:3].copy()
        contact = self.cell.tip_contact_height(tip[:2], top=tip[2] + 0.1, bottom=tip[2] - 0.05)
        tip[2] = max(tip[2], contact - 0.001)  # a compressed cup rests on the surface
        self.cell.move_model(tip)

    def move_joint(self, q, *, speed, acceleration, timeout=None) -> None:
        super().move_joint(q, speed=speed, acceleration=acceleration, timeout=timeout)
        self.cell.move_model(self._pose[:3])

    def close(self) -> None:
        """Switching the arm off ends the simulated cell (disconnects the physics client)."""
        self.cell.world.close()


class SimulatedSuctionGripper(GripperDriver):
    """Suction on the PyBullet model with the gap's stricter seal and random seal failures."""

    def __init__(self, cell: SimulatedCell):
        self.cell = cell
        self.active = False
        self._hold: tuple[float, float, float] | None = None  # (dx, dy, yaw) at the grip

    def activate(self, *, timeout: float = 5.0) -> None:
        self.active = True

    def grip(self, *, timeout: float = 2.0) -> bool:
        if not self.active:
            raise GripperError("simulated gripper not activated; call activate() first.")
        cell = self.cell
        if cell.robot.attached is not None:
            return True
        tip, _ = cell.robot.tip_pose()
        result = cell.seal.check(cell.world, cell.robot.robot_id, cell.robot.CUP_LINK, tip,
                                 list(cell.world.object_ids))
        if not result.sealed:
            return False
        if cell.rng.random() < cell.gap.s(cell.gap.seal_failure_prob):
            return False
        pos, orn = cell.world.client.getBasePositionAndOrientation(result.body)
        yaw = cell.world.client.getEulerFromQuaternion(orn)[2]
        self._hold = (pos[0] - tip[0], pos[1] - tip[1], yaw)
        cell.robot.attach(result.body)
        return True

    def release(self, *, timeout: float = 2.0) -> None:
        cell = self.cell
        body = cell.robot.attached
        if body is None:
            return
        cell.robot.release()
        # a top-down tool never turns about its axis: the object lands with the yaw and the
        # offset from the cup it had when gripped (the UR5 model's wrist may turn, the cell not)
        tip, _ = cell.robot.tip_pose()
        dx, dy, yaw = self._hold
        self._hold = None
        cell.world.place_object(body, tip[0] + dx, tip[1] + dy, yaw)  # falls flat

    def object_detected(self) -> bool:
        return self.cell.robot.attached is not None


class SimulatedRGBDCamera(RGBDCamera):
    """TinyRenderer RGB-D at the true camera pose, then the gap's lens, colour and depth
    artefacts."""

    def __init__(self, cell: SimulatedCell, camera: PinholeCamera):
        self.cell = cell
        self.true_camera = camera
        gap = cell.gap
        self._distortion = np.asarray([gap.s(v) for v in gap.distortion], dtype=np.float64)
        self.draw_response()

    def draw_response(self) -> None:
        """Draw the colour response and lighting gradient from the cell's generator."""
        gap, rng, camera = self.cell.gap, self.cell.rng, self.true_camera
        self.gain = 1.0 + rng.normal(0.0, gap.s(gap.color_gain_std), 3)
        self.offset = rng.normal(0.0, gap.s(gap.color_offset_std), 3)
        k = camera.intrinsics
        v, u = np.indices((k.height, k.width), dtype=np.float32)
        ang = rng.uniform(0, 2 * math.pi)
        ramp = (np.cos(ang) * (u / k.width - 0.5) + np.sin(ang) * (v / k.height - 0.5))
        self.lighting = (1.0 + gap.s(gap.lighting_gradient) * ramp)[..., None].astype(np.float32)

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self.true_camera.intrinsics

    @property
    def distortion(self) -> np.ndarray:
        return self._distortion

    def capture(self) -> RGBDFrame:
        gap, rng = self.cell.gap, self.cell.rng
        rgb, depth = self.cell.world.render_pinhole(self.true_camera)
        k = self.intrinsics
        if gap.scale > 0:
            bright = 1.0 + rng.normal(0.0, gap.s(gap.brightness_jitter))
            col = rgb.astype(np.float32) * (self.gain * bright) * self.lighting + self.offset
            rgb = np.clip(col, 0, 255).astype(np.uint8)
            valid = depth > 0
            sigma = gap.s(gap.depth_noise_base) + gap.s(gap.depth_noise_quadratic) * depth**2
            depth = depth + rng.standard_normal(depth.shape, dtype=np.float32) * sigma
            # edge dropout: a large jump to a neighbour invalidates the pixel
            jump = np.zeros_like(valid)
            dx = np.abs(np.diff(depth, axis=1)) > gap.edge_threshold
            dy = np.abs(np.diff(depth, axis=0)) > gap.edge_threshold
            jump[:, 1:] |= dx
            jump[1:, :] |= dy
            missing = rng.random(depth.shape) < gap.s(gap.missing_fraction)
            depth = np.where(valid & ~jump & ~missing, depth, 0.0)
        if gap.depth_quantization > 0:
            depth = np.round(depth / gap.depth_quantization) * gap.depth_quantization
        rgb = distort_image(rgb, k.matrix, self._distortion)
        depth = distort_image(depth.astype(np.float32), k.matrix, self._distortion, depth=True)
        return RGBDFrame(rgb, depth.astype(np.float32), k, self._distortion)


class SimulatedHardware(HardwareSource):
    """A simulated UR5 cell: arm, suction gripper, RGB-D camera and an imperfect calibration.

    Args:
        workspace: the heightmap grid (robot base frame, ``z_min`` = table).

    Keyword Args:
        reality_gap: a :class:`RealityGap` or its ``scale`` as a float.
        object_set: ``"cubes"`` (default), ``"cylinders"``, ``"novel"``, ``"unseen"``: the
            sim's sets (:func:`~csar_torchrl.envs.objects.make_object_specs`).
        footprint_scale: top enlargement of the non-cube shapes (default
            :data:`~csar_torchrl.envs.objects.REAL_CELL_FOOTPRINT_SCALE`; 1 = the sim's sizes).
        porous_fraction: share of the objects that are porous (pale; no cup seals on them:
            :func:`~csar_torchrl.envs.objects.make_object_specs`); 0 (default): none.
        num_objects: objects on the table.
        object_size: cube side (default 0.065 m, the paper's real cubes; cubes only).
        camera_resolution: ``(width, height)`` (default 1280x720).
        camera_height: camera above the table (metres); ``fov_y_deg`` its vertical field of view.
        seed: all random draws (objects, layout, gap, noise, calibration error);
            :meth:`reseed` redraws them all, as a fresh ``SimulatedHardware(seed=...)`` would.

    Attributes:
        arm, gripper, camera: the drivers. ``calibration``: what a calibration procedure would
        have measured (true extrinsic + error). ``T_base_camera_true``: the truth (for tests).

    Examples:
        >>> from csar_torchrl.envs.heightmap import Workspace
        >>> ws = Workspace.centered((0.45, 0.0), size=0.448, resolution=0.007)
        >>> hw = SimulatedHardware(ws, camera_resolution=(320, 180), num_objects=3)
        >>> hw.camera.capture().color.shape
        (180, 320, 3)
        >>> hw.close()
    """

    def __init__(
        self,
        workspace: Workspace,
        *,
        reality_gap: RealityGap | float = 1.0,
        object_set: str = "cubes",
        num_objects: int = 10,
        object_size: float = REAL_CUBE_SIZE,
        footprint_scale: float = REAL_CELL_FOOTPRINT_SCALE,
        porous_fraction: float = 0.0,
        camera_resolution: tuple[int, int] = (1280, 720),
        camera_height: float = 0.70,
        fov_y_deg: float = 59.0,
        seed: int = 0,
    ):
        gap = reality_gap if isinstance(reality_gap, RealityGap) else RealityGap(
            scale=float(reality_gap))
        if object_set not in OBJECT_SETS:
            raise ValueError(
                f"SimulatedHardware: unknown object_set {object_set!r}; use one of "
                f"{', '.join(repr(o) for o in OBJECT_SETS)}."
            )
        if int(num_objects) < 1:
            raise ValueError(f"SimulatedHardware: num_objects must be >= 1, got {num_objects}.")
        self.gap = gap
        self.workspace = workspace
        self.object_set = object_set
        self.cell = SimulatedCell(workspace, gap, num_objects=num_objects, object_size=object_size,
                          object_set=object_set, seed=seed, footprint_scale=footprint_scale,
                          porous_fraction=porous_fraction)
        cx, cy = workspace.center
        w, h = camera_resolution
        # mounted a little off-centre and tilted, as a real camera on a frame would be
        eye = (cx - 0.06, cy + 0.03, workspace.table_z + camera_height)
        pose = CameraPose.look_at(eye, (cx, cy, workspace.table_z), up=(1.0, 0.0, 0.0))
        camera = PinholeCamera(CameraIntrinsics.from_fov(w, h, fov_y_deg=fov_y_deg), pose,
                               near=0.2, far=2.5)
        self.T_base_camera_true = pose.matrix
        self.arm = SimulatedArm(self.cell)
        self.gripper = SimulatedSuctionGripper(self.cell)
        self.camera = SimulatedRGBDCamera(self.cell, camera)
        self.calibration = self._draw_calibration()

    def _draw_calibration(self) -> CameraCalibration:
        """What a calibration would measure: the truth times a random error (a translation of
        the gap's norm and a rotation of its angle, in the camera frame)."""
        gap, rng = self.gap, self.cell.rng
        dt = rng.normal(size=3)
        dt *= gap.s(gap.extrinsic_translation_error) / max(np.linalg.norm(dt), 1e-12)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        dr = rotvec_to_matrix(axis * math.radians(gap.s(gap.extrinsic_rotation_error_deg)))
        err = np.eye(4)
        err[:3, :3], err[:3, 3] = dr, dt
        return CameraCalibration(
            self.T_base_camera_true @ err, self.camera.intrinsics, self.camera.distortion,
            method="simulated", meta={"reality_gap": gap.scale},
        )

    def reseed(self, seed: int) -> CameraCalibration:
        """Re-seed the cell: new objects and layout, colour response and calibration error,
        drawn exactly as ``SimulatedHardware(..., seed=seed)`` draws them; the arm goes home
        and the gripper lets go. Returns the new :attr:`calibration`."""
        self.cell.relayout(seed)
        self.arm.reset_home()
        self.camera.draw_response()
        self.calibration = self._draw_calibration()
        return self.calibration

    @property
    def home_pose(self) -> np.ndarray:
        """The arm's home (outside the camera's view of the workspace)."""
        return self.arm.home_pose.copy()

    def hardware_set(self) -> HardwareSet:
        """The drivers, calibration, home and bin as :class:`RealUR5Env` takes them."""
        n = len(self.cell.world.object_ids)
        return HardwareSet(self.arm, self.gripper, self.camera, self.calibration,
                           home_pose=self.home_pose, bin_slots=self.bin_slots(n), num_objects=n,
                           object_radius=self.cell.max_footprint_radius,
                           measure_heights=self.object_set != "cubes",
                           reseed=self.reseed,
                           safety_limits=SafetyLimits.around(self.workspace,
                                                             padding=SIM_CELL_PADDING),
                           ground_truth=self.ground_truth)

    def ground_truth(self) -> GroundTruth:
        """The cell's ground truth (object tops; where its cup, the gap's seal, seals)."""
        return GroundTruth(self.cell.world, self.cell.seal, self.workspace)

    def bin_slots(self, n: int) -> list[tuple[float, float]]:
        """Places beside the workspace where picked objects are put down.

        Cubes: rows of five on the ``-y`` side. Other shapes: slots far enough apart that the
        largest footprint never reaches a neighbour, rows of three alternating between the
        ``-y`` and ``+y`` sides (within the UR5's reach)."""
        (x0, _), (y0, y1), _ = self.workspace.bounds
        if self.object_set == "cubes":
            return cube_bin_slots(self.workspace, n, self.cell.object_size)
        r = self.cell.max_footprint_radius
        pitch = 2 * r + 0.015
        out = []
        for k in range(n):
            row, side = divmod(k // 3, 2)
            x = x0 + r + 0.01 + pitch * (k % 3)
            out.append((x, y0 - r - 0.03 - pitch * row) if side == 0
                       else (x, y1 + r + 0.03 + pitch * row))
        return out

    def true_object_positions(self) -> list[np.ndarray]:
        """Ground truth, for tests and diagnostics only (the env never reads it)."""
        return [self.cell.world.object_position(b) for b in self.cell.world.object_ids]

    def close(self) -> None:
        self.cell.world.close()

