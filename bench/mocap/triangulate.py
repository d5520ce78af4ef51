"""Multi-view triangulation of labelled markers (linear DLT, all markers at once).

OpenCV's ``cv2.triangulatePoints`` takes exactly two views; a marker here may be seen by
two to four. The same linear (DLT) method is written out for n views and batched over the
markers with numpy (inhomogeneous form, cheaper than an SVD per marker); with two views it gives what ``cv2.triangulatePoints`` gives (the
tests check that). Rows are built from normalised image coordinates for conditioning.
"""

from __future__ import annotations

import numpy as np


def triangulate(extrinsics: np.ndarray, normalized: np.ndarray,
                seen: np.ndarray) -> np.ndarray:
    """Triangulate every marker seen by two or more cameras.

    Args:
        extrinsics: (c, 3, 4) [R | t] of each camera (world -> camera).
        normalized: (c, m, 2) normalised image coordinates ((u - cx)/fx, (v - cy)/fy).
        seen: (c, m) bool, which camera saw which marker.

    Returns:
        (m, 3) world positions, m; NaN rows for markers seen by fewer than two cameras.
    """
    c, m = seen.shape
    out = np.full((m, 3), np.nan)
    ok = seen.sum(axis=0) >= 2
    if not ok.any():
        return out
    x = normalized[:, ok, 0]                              # (c, k)
    y = normalized[:, ok, 1]
    w = seen[:, ok].astype(float)
    r0, r1, r2 = extrinsics[:, 0, :], extrinsics[:, 1, :], extrinsics[:, 2, :]  # (c, 4)
    # x * P3 - P1 = 0 and y * P3 - P2 = 0 per view, zeroed for views that did not see it.
    a1 = (x[..., None] * r2[:, None, :] - r0[:, None, :]) * w[..., None]  # (c, k, 4)
    a2 = (y[..., None] * r2[:, None, :] - r1[:, None, :]) * w[..., None]
    a = np.concatenate([a1, a2], axis=0).transpose(1, 0, 2)  # (k, 2c, 4)
    # Least squares A [X; 1] = 0 (the DLT with the last coordinate fixed at 1, which only
    # excludes points at infinity): the 3x3 normal equations, solved in one batch.
    m4 = np.einsum("kri,krj->kij", a, a)
    out[ok] = np.linalg.solve(m4[:, :3, :3], -m4[:, :3, 3:4])[:, :, 0]
    return out


def ray_residuals(rotations: np.ndarray, centres: np.ndarray, normalized: np.ndarray,
                  seen: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Motive's marker residual: the mean distance of a marker's rays from its point.

    Args:
        rotations: (c, 3, 3) world -> camera rotations; centres: (c, 3) camera centres, m.
        normalized: (c, m, 2) normalised image coordinates of the detections.
        seen: (c, m) bool detections.
        points: (m, 3) triangulated positions, m (NaN rows where not reconstructed).

    Returns:
        (m,) mean ray-to-point distance, m; NaN where the point is missing.
    """
    c, m = seen.shape
    rays = np.concatenate([normalized, np.ones((c, m, 1))], axis=2)      # camera frame
    d = np.einsum("cji,cmj->cmi", rotations, rays)                       # world frame
    d /= np.linalg.norm(d, axis=2, keepdims=True)
    v = points[None, :, :] - centres[:, None, :]                         # (c, m, 3)
    dist = np.linalg.norm(np.cross(v, d), axis=2)
    n = seen.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(seen, dist, 0.0).sum(axis=0) / n
    out[np.isnan(points).any(axis=1) | (n < 2)] = np.nan
    return out
