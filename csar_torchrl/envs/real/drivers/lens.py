"""Lens distortion with OpenCV: undistort captured images, or distort ideal renders.

Both directions are ``cv2.remap`` with maps cached per (camera matrix, distortion, size):

* :func:`undistort_image` — ``cv2.initUndistortRectifyMap`` (captured, distorted -> pinhole);
* :func:`distort_image` — for every distorted output pixel, ``cv2.undistortPoints`` finds the
  ideal pinhole pixel to sample (pinhole render -> what a real lens would have captured).

Depth images are resampled with nearest-neighbour interpolation so that invalid pixels (0) and
depth edges never blend into made-up depths.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np


def _key(K, dist, size):
    return (
        tuple(np.round(np.asarray(K, np.float64).ravel(), 9)),
        tuple(np.round(np.asarray(dist, np.float64).ravel(), 12)),
        (int(size[0]), int(size[1])),
    )


@lru_cache(maxsize=16)
def _undistort_maps(key):
    K = np.array(key[0]).reshape(3, 3)
    dist = np.array(key[1])
    w, h = key[2]
    return cv2.initUndistortRectifyMap(K, dist, None, K, (w, h), cv2.CV_32FC1)


@lru_cache(maxsize=16)
def _distort_maps(key):
    K = np.array(key[0]).reshape(3, 3)
    dist = np.array(key[1])
    w, h = key[2]
    v, u = np.indices((h, w), dtype=np.float32)
    pts = np.stack([u.ravel(), v.ravel()], axis=1)[:, None, :]
    ideal = cv2.undistortPoints(pts, K, dist, P=K).reshape(h, w, 2)
    return (np.ascontiguousarray(ideal[..., 0], dtype=np.float32),
            np.ascontiguousarray(ideal[..., 1], dtype=np.float32))


def _remap(image, maps, *, depth: bool):
    interp = cv2.INTER_NEAREST if depth else cv2.INTER_LINEAR
    return cv2.remap(np.ascontiguousarray(image), maps[0], maps[1], interp,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def has_distortion(dist) -> bool:
    """True when any distortion coefficient is non-zero."""
    return bool(np.any(np.abs(np.asarray(dist, dtype=np.float64)) > 0))


def undistort_image(image: np.ndarray, K, dist, *, depth: bool = False) -> np.ndarray:
    """Remove lens distortion; the result is a pinhole image with the same camera matrix ``K``.

    Pixels whose source falls outside the captured image become 0 (invalid depth / black).

    Examples:
        >>> K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
        >>> img = np.full((480, 640), 1.0, np.float32)
        >>> undistort_image(img, K, [0.1, 0, 0, 0, 0], depth=True).shape
        (480, 640)
    """
    if not has_distortion(dist):
        return image
    h, w = image.shape[:2]
    return _remap(image, _undistort_maps(_key(K, dist, (w, h))), depth=depth)


def distort_image(image: np.ndarray, K, dist, *, depth: bool = False) -> np.ndarray:
    """Apply lens distortion to an ideal pinhole image (the inverse of :func:`undistort_image`)."""
    if not has_distortion(dist):
        return image
    h, w = image.shape[:2]
    return _remap(image, _distort_maps(_key(K, dist, (w, h))), depth=depth)


@lru_cache(maxsize=8)
def _model_maps(key, distort_normalized):
    K = np.array(key[0]).reshape(3, 3)
    w, h = key[2]
    v, u = np.indices((h, w), dtype=np.float64)
    x = (u - K[0, 2]) / K[0, 0]
    y = (v - K[1, 2]) / K[1, 1]
    xd, yd = distort_normalized(x, y, np.array(key[1]))
    return (np.ascontiguousarray(xd * K[0, 0] + K[0, 2], dtype=np.float32),
            np.ascontiguousarray(yd * K[1, 1] + K[1, 2], dtype=np.float32))


def undistort_with_model(image: np.ndarray, K, coeffs, distort_normalized, *,
                         depth: bool = False) -> np.ndarray:
    """Remove a lens model OpenCV does not have (e.g. librealsense's inverse Brown-Conrady).

    ``distort_normalized(x, y, coeffs) -> (xd, yd)`` maps ideal normalized image coordinates to
    where the lens put them; every output pixel samples the captured image there, so no model
    inversion is needed. The result is a pinhole image with camera matrix ``K``.

    Examples:
        >>> K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
        >>> shift = lambda x, y, c: (x + c[0], y)  # a lens that moves everything right
        >>> img = np.zeros((80, 100), np.float32); img[40, 60] = 1.0
        >>> out = undistort_with_model(img, K, (0.1,), shift, depth=True)
        >>> int(out[40].argmax())
        50
    """
    if not has_distortion(coeffs):
        return image
    h, w = image.shape[:2]
    maps = _model_maps(_key(K, coeffs, (w, h)), distort_normalized)
    return _remap(image, maps, depth=depth)
