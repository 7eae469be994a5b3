"""Camera configs: projection, OpenGL matrices that reproduce the intrinsics."""

import numpy as np
import pytest

from csar_torchrl.envs.camera import (
    CameraIntrinsics,
    CameraPose,
    PinholeCamera,
    depth_buffer_to_metric,
    opengl_projection_matrix,
    opengl_view_matrix,
)


def test_gl_matrices_match_pinhole_projection():
    k = CameraIntrinsics(640, 480, 450.0, 455.0, 330.0, 235.0)
    pose = CameraPose.look_at((0.4, 0.1, 0.7), (0.45, 0.0, 0.0), up=(1.0, 0.0, 0.0))
    cam = PinholeCamera(k, pose, near=0.1, far=2.0)
    pts = np.array([[0.45, 0.0, 0.0], [0.3, -0.1, 0.05], [0.6, 0.2, 0.1]])
    u, v, z = cam.project(pts)
    homogeneous = np.c_[pts, np.ones(3)].T
    clip = opengl_projection_matrix(k, 0.1, 2.0) @ opengl_view_matrix(pose) @ homogeneous
    ndc = clip[:3] / clip[3]
    # OpenGL pixel centres are at half-integers: u_gl = u + 0.5 with u from the left,
    # rows counted from the top.
    np.testing.assert_allclose((ndc[0] + 1) / 2 * 640, u + 0.5, atol=1e-6)
    np.testing.assert_allclose((1 - ndc[1]) / 2 * 480, v + 0.5, atol=1e-6)
    buf = (ndc[2] + 1) / 2
    np.testing.assert_allclose(depth_buffer_to_metric(buf, 0.1, 2.0), z, rtol=1e-9)


def test_top_down_camera_and_validation():
    cam = PinholeCamera.top_down(center=(0.45, 0.0), height=0.6)
    u, v, z = cam.project(np.array([[0.45, 0.0, 0.0], [0.55, 0.0, 0.0]]))
    assert abs(u[0] - cam.intrinsics.cx) < 1e-9 and abs(z[0] - 0.6) < 1e-12
    assert v[1] < v[0]  # +x world is towards the image top
    with pytest.raises(ValueError, match="Focal lengths"):
        CameraIntrinsics(640, 480, -1.0, 1.0, 0, 0)
    with pytest.raises(ValueError, match="near < far"):
        PinholeCamera(cam.intrinsics, cam.pose, near=1.0, far=0.5)
    with pytest.raises(ValueError, match="orthonormal"):
        CameraPose((0, 0, 0), ((1, 0, 0), (0, 2, 0), (0, 0, 1)))
    np.testing.assert_allclose(CameraPose.from_matrix(cam.pose.matrix).matrix, cam.pose.matrix)
