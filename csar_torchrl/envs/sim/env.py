"""``SimUR5Env``: the simulated UR5 suction environment (the shared env over PyBullet), as
:mod:`~csar_torchrl.envs.real.real_env` is the real one."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from csar_torchrl.envs.camera import PinholeCamera
from csar_torchrl.envs.heightmap import DEFAULT_WORKSPACE_CENTER, PAPER_WORKSPACE_SIZE, Workspace
from csar_torchrl.envs.rewards import RewardFn
from csar_torchrl.envs.sim.backend import PyBulletBackend
from csar_torchrl.envs.sim.suction import SealCheck
from csar_torchrl.envs.suction_env import SuctionPickEnv

__all__ = ["SimUR5Env"]


class SimUR5Env(SuctionPickEnv):
    """Simulated UR5 suction pick-and-place (PyBullet) as a TorchRL environment.

    ``SimUR5Env()`` is the paper's set-up: 224x224 heightmaps at 0.002 m/px over a 0.448 m
    workspace, 10 cubes of 5 cm, a 640x480 pinhole RGB-D camera, physics motion, graded reward.

    Keyword Args:
        heightmap_size: heightmap side ``H = W`` in pixels.
        heightmap_resolution: metres per pixel; ``heightmap_size * heightmap_resolution`` must
            equal ``workspace_size``.
        workspace_size: side of the square workspace (metres), default 0.448.
        workspace_center: ``(x, y)`` of the workspace centre in the robot base frame.
        table_height: z of the table surface.
        object_set: a set of :mod:`~csar_torchrl.envs.objects`: ``"cubes"``, ``"cylinders"``,
            ``"novel"``, ``"mixed"`` or ``"unseen"``.
        num_objects: objects per episode (default 10).
        object_size: cube side (metres), default 0.05 (the paper's real cubes: 0.065).
        footprint_scale: top enlargement of every shape but cubes (default 1, the sim's
            sizes), or ``(lo, hi)``: one scale drawn uniformly per scene (domain
            randomization; ``(1.0, 1.5)`` spans the sim's sizes and the simulated real
            cell's, :data:`~csar_torchrl.envs.objects.REAL_CELL_FOOTPRINT_SCALE`).
        porous_fraction: share of each scene's objects that are porous: pale, and no cup
            seals on them (default 0; :mod:`~csar_torchrl.envs.objects`). Their material shows
            in the colour heightmap only, not in the depth one.
        camera: ``"pinhole"`` (640x480 RGB-D + projection) or ``"orthographic"`` (fast:
            renders the heightmap directly).
        pinhole_camera: a :class:`~csar_torchrl.envs.camera.PinholeCamera` overriding the
            default top-down camera 0.6 m above the workspace centre.
        motion: ``"physics"`` (joint position control, counted in physics steps) or
            ``"kinematic"`` (fast: joint states set along the path).
        seal: :class:`~csar_torchrl.envs.sim.suction.SealCheck` parameters.
        max_motion_steps: physics-step budget of one arm move.
        reward: ``"graded"`` (default), ``"binary"``, ``"clearance"`` (paid by the play the
            rim leaves on the top: :class:`~csar_torchrl.envs.rewards.ClearanceReward`) or a
            callable ``(success, distance)``.
        max_steps: picks per episode before truncation (default 30; ``None``: no limit).
        max_consecutive_failures: failed picks in a row before truncation (default 10).
        empty_threshold: terminate when fewer objects remain (default 1: empty workspace).
        action_mask: also emit ``"action_mask"`` (cells with an object under them) and keep
            it on the action spec, so random actions respect it.
        reward_map: also emit ``"reward_map"`` float32 ``[H, W]``: the reward a pick at each
            cell would earn in the observed scene, from the sim's ground truth
            (:meth:`~csar_torchrl.envs.sim.PyBulletBackend.reward_map`). Privileged: for a
            dense loss (``AgentConfig(dense_reward_weight=...)``), never a policy input.
        seed: initial seed of the scene generator.
        device: torch device of the tensors.
        batch_size, run_type_checks, allow_done_after_reset: ``EnvBase`` options (see
            :class:`~csar_torchrl.envs.SuctionPickEnv`; the env is unbatched).

    Examples:
        >>> from csar_torchrl.envs import SimUR5Env
        >>> env = SimUR5Env(heightmap_size=64, heightmap_resolution=0.007,
        ...                 camera="orthographic", motion="kinematic")
        >>> td = env.reset()
        >>> td["depth_heightmap"].shape, td["color_heightmap"].dtype
        (torch.Size([1, 64, 64]), torch.uint8)
        >>> center = env.workspace.world_to_pixel(*env.object_positions()[0][:2])
        >>> td["action"] = torch.tensor(int(center[0]) * 64 + int(center[1]))
        >>> bool(env.step(td)["next", "suction_success"])
        True
        >>> env.close()
    """

    def __init__(
        self,
        *,
        heightmap_size: int = 224,
        heightmap_resolution: float = 0.002,
        workspace_size: float = PAPER_WORKSPACE_SIZE,
        workspace_center: tuple[float, float] = DEFAULT_WORKSPACE_CENTER,
        table_height: float = 0.0,
        object_set: str = "cubes",
        num_objects: int = 10,
        object_size: float = 0.05,
        footprint_scale: float | Sequence[float] = 1.0,
        porous_fraction: float = 0.0,
        camera: str = "pinhole",
        pinhole_camera: PinholeCamera | None = None,
        motion: str = "physics",
        seal: SealCheck | None = None,
        max_motion_steps: int = 1200,
        reward: str | RewardFn = "graded",
        max_steps: int | None = 30,
        max_consecutive_failures: int | None = 10,
        empty_threshold: int = 1,
        action_mask: bool = False,
        reward_map: bool = False,
        seed: int = 0,
        device: torch.device | str | None = "cpu",
        batch_size: Sequence[int] | None = None,
        run_type_checks: bool = False,
        allow_done_after_reset: bool = False,
    ) -> None:
        workspace = Workspace.for_heightmap(
            workspace_center, heightmap_size=heightmap_size, resolution=heightmap_resolution,
            size=workspace_size, table_height=table_height,
        )
        backend = PyBulletBackend(
            workspace, object_set=object_set, num_objects=num_objects,
            object_size=object_size, footprint_scale=footprint_scale,
            porous_fraction=porous_fraction, camera=camera, pinhole_camera=pinhole_camera,
            motion=motion, seal=seal, max_motion_steps=max_motion_steps, seed=seed,
        )
        self.config = dict(
            heightmap_size=int(heightmap_size), heightmap_resolution=heightmap_resolution,
            workspace_size=workspace_size, object_set=object_set, num_objects=num_objects,
            object_size=object_size, footprint_scale=backend.footprint_scale,
            porous_fraction=backend.porous_fraction, camera=camera, motion=motion, seed=seed,
        )
        super().__init__(
            backend, reward=reward, max_steps=max_steps,
            max_consecutive_failures=max_consecutive_failures,
            empty_threshold=empty_threshold, action_mask=action_mask,
            reward_map=reward_map, device=device,
            batch_size=batch_size, run_type_checks=run_type_checks,
            allow_done_after_reset=allow_done_after_reset,
        )

    def object_positions(self) -> list[tuple[float, float, float]]:
        """World positions (bounding-box centres) of the objects inside the workspace."""
        world = self.backend.world
        return [tuple(world.object_position(b).tolist()) for b in world.objects_in_workspace()]
