"""Pinhole cameras in the OpenCV / COLMAP convention.

Conventions (shared by every loader in :mod:`gs2m.datasets`):

- ``viewmat`` is world-to-camera, ``x_cam = R @ x_world + t``, camera axes
  x right, y down, z forward (OpenCV / COLMAP).
- ``K`` maps camera coordinates to pixels, ``x_img ~ K @ x_cam``, with the
  pixel-centre convention of COLMAP: pixel (0, 0) covers [0, 1)² and its
  centre is at (0.5, 0.5), so a centred principal point is (W/2, H/2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InputError

__all__ = ["Camera"]

_ROTATION_TOL = 1e-4


@dataclass
class Camera:
    """A pinhole camera without distortion.

    Attributes:
        K: (3, 3) float64 intrinsics, ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``.
        viewmat: (4, 4) float64 world-to-camera transform (OpenCV axes).
        width: image width in pixels.
        height: image height in pixels.
        name: image name, used in error messages and to match images.
    """

    K: np.ndarray
    viewmat: np.ndarray
    width: int
    height: int
    name: str

    def __post_init__(self) -> None:
        """Convert the matrices to float64 and validate them.

        Raises:
            InputError: wrong shapes, non-finite values, non-positive focal
                length or image size, a principal point outside the image, or
                a rotation that is not orthonormal with determinant +1 (within
                1e-4).
        """
        self.K = np.array(self.K, dtype=np.float64)
        self.viewmat = np.array(self.viewmat, dtype=np.float64)
        self.width = int(self.width)
        self.height = int(self.height)
        self._validate()

    @classmethod
    def from_rt(
        cls, K: np.ndarray, R: np.ndarray, t: np.ndarray, width: int, height: int, name: str
    ) -> Camera:
        """Build a camera from a world-to-camera rotation and translation.

        Args:
            K: (3, 3) intrinsics.
            R: (3, 3) world-to-camera rotation.
            t: (3,) world-to-camera translation.
            width: image width in pixels.
            height: image height in pixels.
            name: image name.

        Returns:
            The camera.

        Raises:
            InputError: as in the constructor.
        """
        viewmat = np.eye(4)
        viewmat[:3, :3] = R
        viewmat[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
        return cls(K=K, viewmat=viewmat, width=width, height=height, name=name)

    @classmethod
    def from_c2w(cls, K: np.ndarray, c2w: np.ndarray, width: int, height: int, name: str) -> Camera:
        """Build a camera from an OpenCV camera-to-world matrix.

        Args:
            K: (3, 3) intrinsics.
            c2w: (4, 4) or (3, 4) camera-to-world transform, OpenCV axes.
            width: image width in pixels.
            height: image height in pixels.
            name: image name.

        Returns:
            The camera.

        Raises:
            InputError: as in the constructor.
        """
        c2w = np.asarray(c2w, dtype=np.float64)
        if c2w.shape not in ((4, 4), (3, 4)):
            raise InputError(
                f"camera {name!r}: camera-to-world matrix must be 3x4 or 4x4, got shape "
                f"{c2w.shape}; fix the pose in the input file"
            )
        if not np.all(np.isfinite(c2w)):
            raise InputError(
                f"camera {name!r}: the camera-to-world matrix has values that are not finite "
                f"(NaN or inf at {np.argwhere(~np.isfinite(c2w)).tolist()}); fix the pose in the input file"
            )
        rot = c2w[:3, :3]
        return cls.from_rt(K, rot.T, -rot.T @ c2w[:3, 3], width, height, name)

    @property
    def R(self) -> np.ndarray:
        """(3, 3) world-to-camera rotation."""
        return self.viewmat[:3, :3]

    @property
    def t(self) -> np.ndarray:
        """(3,) world-to-camera translation."""
        return self.viewmat[:3, 3]

    @property
    def center(self) -> np.ndarray:
        """(3,) camera centre in world coordinates, ``-R^T t``."""
        return -self.R.T @ self.t

    @property
    def c2w(self) -> np.ndarray:
        """(4, 4) camera-to-world transform (OpenCV axes)."""
        out = np.eye(4)
        out[:3, :3] = self.R.T
        out[:3, 3] = self.center
        return out

    def project(self, points: np.ndarray) -> np.ndarray:
        """Project world points to pixel coordinates.

        Args:
            points: (N, 3) world points (any float dtype).

        Returns:
            (N, 2) float64 pixel coordinates (pixel-centre convention above).
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        cam = pts @ self.R.T + self.t
        img = cam @ self.K.T
        return img[:, :2] / img[:, 2:3]

    def scaled(self, factor: float) -> Camera:
        """Return the camera of the image resampled by ``factor``.

        With pixel (0, 0)'s centre at (0.5, 0.5), resampling by ``s`` maps a
        pixel coordinate ``u`` to ``u * s``, so the first two rows of K are
        multiplied by ``s`` (fx' = fx·s, cx' = cx·s). The new size is
        ``floor(width·s)`` × ``floor(height·s)``, matching a downscale that
        drops the right/bottom remainder.

        Args:
            factor: scale ``s > 0``; 0.5 halves the resolution.

        Returns:
            A new camera with the same pose.

        Raises:
            InputError: ``factor`` is not a positive finite number.
        """
        if not (math.isfinite(factor) and factor > 0):
            raise InputError(f"camera {self.name!r}: scale factor must be > 0, got {factor}")
        K = self.K.copy()
        K[:2] *= factor
        return Camera(
            K=K,
            viewmat=self.viewmat.copy(),
            width=max(1, math.floor(self.width * factor + 1e-9)),
            height=max(1, math.floor(self.height * factor + 1e-9)),
            name=self.name,
        )

    def _validate(self) -> None:
        """Raise InputError naming the first thing wrong with this camera."""
        where = f"camera {self.name!r}"
        if self.K.shape != (3, 3) or self.viewmat.shape != (4, 4):
            raise InputError(
                f"{where}: K must be 3x3 and viewmat 4x4, got {self.K.shape} and "
                f"{self.viewmat.shape}"
            )
        if not (np.all(np.isfinite(self.K)) and np.all(np.isfinite(self.viewmat))):
            raise InputError(f"{where}: intrinsics or pose contain NaN/inf; fix the input file")
        if self.width <= 0 or self.height <= 0:
            raise InputError(f"{where}: image size {self.width}x{self.height} must be positive")
        if self.K[0, 0] <= 0 or self.K[1, 1] <= 0:
            raise InputError(
                f"{where}: focal lengths must be positive, got fx={self.K[0, 0]}, "
                f"fy={self.K[1, 1]}; check the intrinsics in the input file"
            )
        cx, cy = self.K[0, 2], self.K[1, 2]
        if not (0.0 <= cx <= self.width and 0.0 <= cy <= self.height):
            raise InputError(
                f"{where}: the principal point ({cx:g}, {cy:g}) lies outside the {self.width}x{self.height} "
                "image; the intrinsics are corrupt or belong to another image size"
            )
        if not np.allclose(self.K[2], [0.0, 0.0, 1.0], atol=1e-9) or abs(self.K[1, 0]) > 1e-9:
            raise InputError(f"{where}: K must be upper triangular with K[2] = (0, 0, 1)")
        if not np.allclose(self.viewmat[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
            raise InputError(f"{where}: the last row of viewmat must be (0, 0, 0, 1)")
        rot = self.R
        orth_err = float(np.abs(rot @ rot.T - np.eye(3)).max())
        det = float(np.linalg.det(rot))
        if orth_err > _ROTATION_TOL or abs(det - 1.0) > _ROTATION_TOL:
            raise InputError(
                f"{where}: the pose's 3x3 block is not a rotation (|R R^T - I| = {orth_err:.2e}, "
                f"det = {det:.6f}); the pose must be rigid and right-handed (no scale, no "
                "mirroring) in OpenCV axes"
            )


def core_camera(K: np.ndarray, viewmat: np.ndarray, width: int, height: int) -> dict:
    """A camera as the native module takes it: float32 C-order ``K`` and ``viewmat``, the size."""
    return {"K": np.ascontiguousarray(K, np.float32), "viewmat": np.ascontiguousarray(viewmat, np.float32),
            "width": int(width), "height": int(height)}
