"""Joint-path verification: the whole path of a joint move keeps the TCP in the box and the
tool near top-down, not only its target.

Along ``q0 + s (q - q0)`` the path is sampled densely enough (:func:`path_samples`) that the
continuous path between two samples cannot leave what the samples show:
:func:`check_path_positions` keeps every sample in the workspace box shrunk by ``margin`` and
:func:`check_path_orientations` bounds the tool's tilt between two samples.
:class:`~csar_torchrl.envs.real.safety.layer.SafetyLayer` runs :func:`check_joint_path` for
every joint move.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from csar_torchrl.envs.real.safety.limits import SafetyLimits, UnsafeCommandError
from csar_torchrl.envs.real.se3 import UR5_DH_A, UR5_DH_D

__all__ = ["FLANGE_REACH", "check_joint_path", "check_path_orientations",
           "check_path_positions", "path_samples"]

#: an upper bound on the distance from any UR5 joint axis to the flange (sum of the DH lengths)
FLANGE_REACH = float(np.sum(np.abs(UR5_DH_A)) + np.sum(np.abs(UR5_DH_D)))

#: joint paths: samples per ``orientation_tolerance`` of tool turn (see :func:`path_samples`); at 6
#: the default limits (3 degrees, 1 cm margin) need no more samples than the TCP spacing does
_TILT_SAMPLES_PER_TOLERANCE = 6.0

#: joint paths needing more samples than this are refused as too long to check
_MAX_PATH_SAMPLES = 5000


def path_samples(travel: float, *, limits: SafetyLimits, reach: float) -> int:
    """How many configurations to check on a joint path of ``travel`` rad (L1 norm).

    Along ``q0 + s (q - q0)``, per radian of L1 joint travel ``|dq|_1``: each joint turns
    the TCP about its own axis, at most ``reach`` m away (the sum of the DH lengths plus the
    TCP offset), so the TCP moves at most ``reach * |dq|_1`` m; and each joint turns the
    tool about a unit axis, so the tool turns by at most ``|dq|_1`` rad (its angular
    velocity is a sum of unit axes times joint rates) and its geodesic angle to top-down
    changes by at most that (triangle inequality on SO(3)). The samples are spaced so that
    between two the TCP moves at most ``margin`` and the tool turns at most
    ``orientation_tolerance / 6``.

    Raises:
        UnsafeCommandError: more than 5000 samples would be needed (or ``travel`` is inf
            for a wild joint reading).
    """
    lim = limits
    per_rad = max(reach / max(lim.margin, 1e-3),
                  _TILT_SAMPLES_PER_TOLERANCE / lim.orientation_tolerance)
    needed = travel * per_rad + 1.0
    if not needed <= _MAX_PATH_SAMPLES:  # NaN and inf refuse (math.ceil(inf) would raise)
        raise UnsafeCommandError(
            f"the joint move is too long to check ({travel * reach:.2f} m of TCP "
            f"travel bound, {travel:.2f} rad of joint travel); move in shorter steps."
        )
    return max(lim.joint_path_samples, math.ceil(needed))


def check_joint_path(q0: np.ndarray, q: np.ndarray, *, limits: SafetyLimits, reach: float,
                     R_ref: np.ndarray, tcp_from_joints: Callable) -> None:
    """Refuse unless the joint path from ``q0`` to ``q`` keeps the TCP in the box and the
    tool near top-down, between the checked samples too (spacing: :func:`path_samples`).

    Args:
        q0, q: the arm's current and target joints.

    Keyword Args:
        limits: the enforced limits.
        reach: a bound on the distance from any joint axis to the TCP (metres).
        R_ref: the top-down tool rotation.
        tcp_from_joints: ``q [..., 6] -> T [..., 4, 4]`` base <- TCP.

    Raises:
        UnsafeCommandError: the path leaves the box or tilts the tool, or is too long to check.
    """
    with np.errstate(over="ignore"):  # a wild reading: inf travel, refused as too long
        travel = float(np.sum(np.abs(q - q0)))
    n = path_samples(travel, limits=limits, reach=reach)
    s = np.linspace(0.0, 1.0, n)[:, None]
    T = tcp_from_joints(q0[None] + s * (q - q0)[None])
    check_path_positions(T[:, :3, 3], limits)
    check_path_orientations(T[:, :3, :3], travel / (n - 1), limits=limits, R_ref=R_ref)


def check_path_positions(path: np.ndarray, limits: SafetyLimits) -> None:
    """Every sample in the box shrunk by ``margin``, at most ``margin`` apart: the
    continuous path stays inside the workspace box. A path from outside is refused (a
    curved joint path could enter the box and leave it again)."""
    n = len(path)
    lo, hi = limits.box_min, limits.box_max
    inside = np.all((path >= lo) & (path <= hi), axis=1)  # NaN is outside
    if not inside[0]:
        raise UnsafeCommandError(
            f"the arm's TCP is outside the workspace box (at {np.round(path[0], 4).tolist()}"
            f", box {np.round(lo, 4).tolist()} - {np.round(hi, 4).tolist()}), so no joint "
            "path from there can be verified; bring it back with a linear move (a straight "
            "line into the box never leaves it) or on the teach pendant."
        )
    if not np.all(inside):
        k = int(np.argmin(inside))
        raise UnsafeCommandError(
            f"the joint path leaves the workspace box at {k}/{n - 1} of the way (TCP at "
            f"{np.round(path[k], 4).tolist()}); move in shorter steps or linearly."
        )


def check_path_orientations(R: np.ndarray, step: float, *, limits: SafetyLimits,
                            R_ref: np.ndarray) -> None:
    """The tool within ``orientation_tolerance`` of top-down all along the path.

    Samples ``k`` and ``k + 1`` are ``step`` rad of L1 joint travel apart, so the tool turns
    at most ``step`` between them: at a point ``t * step`` past sample ``k`` its angle to
    top-down is at most ``min(a_k + t step, a_{k+1} + (1 - t) step)``, which is at most
    ``(a_k + a_{k+1} + step) / 2``; that bound must be within the tolerance for every pair.
    """
    n = len(R)
    tol = limits.orientation_tolerance
    # the angle of R_ref^T R from its trace, sum(R_ref * R): no matrix products
    cos = 0.5 * (np.einsum("ij,nij->n", R_ref, R) - 1.0)
    angles = np.arccos(np.clip(cos, -1.0, 1.0))
    if not angles[0] <= tol:
        raise UnsafeCommandError(
            f"the arm's tool is tilted {math.degrees(angles[0]):.2f} deg from the top-down "
            f"orientation (limit orientation_tolerance={math.degrees(tol):.2f} deg), so no "
            "joint path from there can be verified; bring it back with a linear move to a "
            "top-down pose or on the teach pendant."
        )
    bound = 0.5 * (angles[:-1] + angles[1:] + step)
    ok = bound <= tol  # NaN is not ok
    if not np.all(ok):
        k = int(np.argmin(ok))
        raise UnsafeCommandError(
            f"the joint path tilts the tool up to {math.degrees(bound[k]):.2f} deg from the "
            f"top-down orientation at {k}/{n - 1} of the way (limit orientation_tolerance="
            f"{math.degrees(tol):.2f} deg, between the samples too); move linearly "
            "(the tool turns on the shortest arc, inside the tolerance) or via top-down "
            "waypoints in shorter joint steps."
        )
