"""The fast path: labelled marker positions from projection, ray casts and triangulation.

Per frame, for all cameras and markers at once: project (numpy pinhole), keep markers in
the image and imaged at least ``min_marker_px`` across, test line of sight with one
``rayTestBatch`` call, add Gaussian centroid noise, drop a random fraction, triangulate
the markers seen by two or more cameras. Markers keep their identity (Motive labels them
with its rigid-body and skeleton models; we label by construction).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .markers import MarkerSet
from .occlusion import line_of_sight
from .rig import Rig
from .triangulate import ray_residuals, triangulate


@dataclass
class MocapFrame:
    """One captured frame.

    Attributes:
        time: capture time, s.
        positions: (m, 3) triangulated world positions, m; NaN rows for missing markers.
        views: (m,) number of cameras that detected each marker.
        seen: (c, m) bool detections per camera.
        pixels: (c, m, 2) detected centroids (noisy), px; meaningless where not seen.
        rigid_body: (position (3,), quaternion xyzw (4,)) of the head, or None.
    """

    time: float
    positions: np.ndarray
    views: np.ndarray
    seen: np.ndarray
    pixels: np.ndarray
    rigid_body: tuple[np.ndarray, np.ndarray] | None


class FastPath:
    """Emulated tracking of one marker set by one rig in one pybullet world.

    Args:
        rig: the cameras and tracking settings (noise_px, min_marker_px).
        markers: the marker set (names, diameters, rigid body).
        client: pybullet client id of the world, for occlusion; None skips occlusion.
        rng: noise source (``np.random.default_rng(seed)``).
        dropout: probability that a camera misses a visible marker, per frame.
    """

    def __init__(self, rig: Rig, markers: MarkerSet, client: int | None,
                 rng: np.random.Generator | None = None, dropout: float = 0.0):
        self.rig = rig
        self.markers = markers
        self.client = client
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.dropout = float(dropout)
        cams = rig.cameras
        self._rot = np.stack([c.rotation for c in cams])             # (c, 3, 3)
        self._t = np.stack([c.translation for c in cams])            # (c, 3)
        self._f = np.array([[c.fx, c.fy] for c in cams])             # (c, 2)
        self._cxy = np.array([[c.cx, c.cy] for c in cams])           # (c, 2)
        self._size = np.array([[c.width, c.height] for c in cams])   # (c, 2)
        self._ext = np.concatenate([self._rot, self._t[:, :, None]], axis=2)
        self._centres = rig.positions

    def detect(self, world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Detections of markers at known world positions.

        Args:
            world: (m, 3) true marker positions, m.

        Returns:
            (seen (c, m) bool, pixels (c, m, 2) noisy centroids in px).
        """
        pc = np.einsum("cij,mj->cmi", self._rot, world) + self._t[:, None, :]
        depth = pc[:, :, 2]
        safe = np.where(depth > 1e-6, depth, 1e-6)
        uv = pc[:, :, :2] / safe[:, :, None] * self._f[:, None, :] + self._cxy[:, None, :]
        size_px = self._f[:, None, 0] * self.markers.diameters[None, :] / safe
        cand = ((depth > 1e-6) & (size_px >= self.rig.min_marker_px)
                & (uv >= 0).all(axis=2) & (uv < self._size[:, None, :]).all(axis=2))
        if self.dropout > 0:
            cand &= self.rng.random(cand.shape) >= self.dropout
        ci, mi = np.nonzero(cand)
        if self.client is not None and len(ci):
            clear = line_of_sight(self.client, self._centres[ci], world[mi],
                                  0.5 * self.markers.diameters[mi])
            cand[ci[~clear], mi[~clear]] = False
        if self.rig.noise_px > 0:
            uv = uv + self.rng.normal(0.0, self.rig.noise_px, uv.shape)
        return cand, uv

    def reconstruct(self, seen: np.ndarray, pixels: np.ndarray) -> np.ndarray:
        """(m, 3) triangulated positions (NaN where seen by fewer than two cameras)."""
        norm = (pixels - self._cxy[:, None, :]) / self._f[:, None, :]
        return triangulate(self._ext, norm, seen)

    def residuals(self, frame: MocapFrame) -> np.ndarray:
        """(m,) each marker's residual (mean distance of its rays from it), m; NaN where
        missing."""
        norm = (frame.pixels - self._cxy[:, None, :]) / self._f[:, None, :]
        return ray_residuals(self._rot, self._centres, norm, frame.seen, frame.positions)

    def capture(self, world: np.ndarray, time: float = 0.0) -> MocapFrame:
        """Track markers at true world positions ``world`` (m, 3) m at ``time`` s."""
        world = np.asarray(world, dtype=float)
        seen, uv = self.detect(world)
        pos = self.reconstruct(seen, uv)
        return MocapFrame(time, pos, seen.sum(axis=0), seen, uv,
                          self.markers.rigid_body_pose(pos))
