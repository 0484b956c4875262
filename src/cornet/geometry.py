"""Cameras, poses, projection and rotation helpers.

Conventions (BOP / OpenCV): 3D in millimetres, camera x right, y down, z forward;
a pose (R, t) maps model to camera, ``x_cam = R @ x_model + t``; pixel (u, v) with the
origin at the top-left corner of the image, pixel centres at integer + 0.5 as in OpenCV's
``projectPoints`` when cx = width / 2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cornet.errors import CornetError


class GeometryError(CornetError, ValueError):
    """A camera, pose or point array that does not satisfy the expected form."""


def _check_shape(name: str, array: np.ndarray, tail: tuple[int, ...]) -> None:
    if array.ndim < len(tail) or tuple(array.shape[array.ndim - len(tail) :]) != tail:
        expected = "(*, " + ", ".join(str(d) for d in tail) + ")"
        raise GeometryError(f"{name} must have shape {expected}. Got {tuple(array.shape)}")


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: intrinsics ``K`` (3, 3) and the image size in pixels."""

    K: np.ndarray
    width: int
    height: int

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64)
        if K.shape != (3, 3):
            raise GeometryError(f"camera K must have shape (3, 3). Got {K.shape}")
        if not np.all(np.isfinite(K)):
            raise GeometryError(f"camera K must be finite. Got {K.tolist()}")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise GeometryError(f"camera focal lengths must be positive. Got fx={K[0, 0]}, fy={K[1, 1]}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise GeometryError(f"camera image size must be positive. Got {self.width}x{self.height}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def size(self) -> tuple[int, int]:
        """(width, height)."""
        return self.width, self.height

    def crop(self, x0: float, y0: float, width: int, height: int, scale: float = 1.0) -> Camera:
        """The camera seeing the window of this one from (x0, y0) (this image's pixels),
        resampled by ``scale`` to ``width`` × ``height`` pixels: it spans width / scale of
        this image's pixels across."""
        K = self.K.copy()
        K[:2] *= scale
        K[0, 2] -= x0 * scale
        K[1, 2] -= y0 * scale
        return Camera(K, width, height)

    def scale(self, factor: float) -> Camera:
        """The camera of this image resized by ``factor`` (both axes)."""
        K = self.K.copy()
        K[:2] *= factor
        return Camera(K, round(self.width * factor), round(self.height * factor))

    def check_image(self, image: np.ndarray, name: str = "image") -> None:
        """Raise unless ``image`` is (height, width[, C]) of this camera."""
        if image.ndim < 2 or image.shape[:2] != (self.height, self.width):
            raise GeometryError(
                f"{name} has shape {tuple(image.shape)}, but the camera is "
                f"{self.width}x{self.height} (expected ({self.height}, {self.width}, ...))"
            )


# How far a pose's R may be from orthonormal with determinant +1 (one pose or many at once).
_POSE_ROTATION_TOLERANCE = 1e-4


@dataclass(frozen=True)
class Pose:
    """A rigid transform from model to camera: ``x_cam = R @ x_model + t`` (t in mm)."""

    R: np.ndarray
    t: np.ndarray

    def __post_init__(self) -> None:
        R = np.asarray(self.R, dtype=np.float64).reshape(3, 3)
        t = np.asarray(self.t, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(R)) or not np.all(np.isfinite(t)):
            raise GeometryError("pose R and t must be finite")
        if not is_rotation(R, tol=_POSE_ROTATION_TOLERANCE):
            raise GeometryError(
                f"pose R must be a rotation (orthonormal, det +1). Got det={np.linalg.det(R):.6f},"
                f" |R^T R - I|={np.abs(R.T @ R - np.eye(3)).max():.2e}"
            )
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)

    @staticmethod
    def identity() -> Pose:
        return Pose(np.eye(3), np.zeros(3))

    @staticmethod
    def many(R: np.ndarray, t: np.ndarray) -> list[Pose]:
        """The poses (R (N, 3, 3), t (N, 3)), checked as the constructor checks one, all at once
        (the search makes thousands of poses; the check of each alone cost more than its step)."""
        R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
        t = np.asarray(t, dtype=np.float64).reshape(-1, 3)
        if len(R) != len(t):
            raise GeometryError(f"{len(R)} rotations for {len(t)} translations")
        if not np.all(np.isfinite(R)) or not np.all(np.isfinite(t)):
            raise GeometryError("pose R and t must be finite")
        off = np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(axis=(1, 2), initial=0.0)
        tol = _POSE_ROTATION_TOLERANCE
        bad = np.flatnonzero((off >= tol) | (np.abs(np.linalg.det(R) - 1.0) >= tol)) if len(R) else []
        if len(bad):
            Pose(R[bad[0]], t[bad[0]])  # raises the constructor's error for the first one
        poses = []
        for rotation, translation in zip(R, t, strict=True):
            pose = object.__new__(Pose)
            object.__setattr__(pose, "R", rotation)
            object.__setattr__(pose, "t", translation)
            poses.append(pose)
        return poses

    @staticmethod
    def from_matrix(T: np.ndarray) -> Pose:
        T = np.asarray(T, dtype=np.float64)
        if T.shape != (4, 4):
            raise GeometryError(f"a pose matrix must have shape (4, 4). Got {T.shape}")
        return Pose(T[:3, :3], T[:3, 3])

    def matrix(self) -> np.ndarray:
        """The (4, 4) homogeneous matrix."""
        T = np.eye(4)
        T[:3, :3] = self.R
        T[:3, 3] = self.t
        return T

    def inverse(self) -> Pose:
        return Pose(self.R.T, -self.R.T @ self.t)

    def compose(self, other: Pose) -> Pose:
        """``self ∘ other``: first ``other``, then ``self``."""
        return Pose(self.R @ other.R, self.R @ other.t + self.t)

    def apply(self, points: np.ndarray) -> np.ndarray:
        return transform_points(points, self.R, self.t)


def is_rotation(R: np.ndarray, tol: float = 1e-6) -> bool:
    """Whether ``R`` (3, 3) is orthonormal with determinant +1, within ``tol``."""
    R = np.asarray(R, dtype=np.float64)
    return (
        R.shape == (3, 3) and bool(np.abs(R.T @ R - np.eye(3)).max() < tol) and bool(abs(np.linalg.det(R) - 1.0) < tol)
    )


def transform_points(points: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Apply a rigid transform.

    Args:
        points: (*, 3).
        R: (3, 3).
        t: (3,).

    Returns:
        (*, 3): ``R @ p + t`` for every point.
    """
    points = np.asarray(points, dtype=np.float64)
    _check_shape("points", points, (3,))
    return points @ np.asarray(R, dtype=np.float64).T + np.asarray(t, dtype=np.float64)


def project_points(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Project camera-frame points to pixels.

    Args:
        points_cam: (*, 3) in the camera frame, z > 0.
        K: (3, 3) intrinsics.

    Returns:
        (*, 2) pixels, ``u = fx * X / Z + s * Y / Z + cx``, ``v = fy * Y / Z + cy``.
    """
    points_cam = np.asarray(points_cam, dtype=np.float64)
    _check_shape("points_cam", points_cam, (3,))
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise GeometryError(f"K must have shape (3, 3). Got {K.shape}")
    z = points_cam[..., 2:3]
    xy = points_cam[..., :2] / np.where(np.abs(z) < 1e-12, 1e-12, z)
    u = K[0, 0] * xy[..., 0] + K[0, 1] * xy[..., 1] + K[0, 2]
    v = K[1, 1] * xy[..., 1] + K[1, 2]
    return np.stack([u, v], axis=-1)


def project(points_model: np.ndarray, pose: Pose, camera: Camera) -> np.ndarray:
    """Project model points (*, 3) under ``pose`` into ``camera``; returns (*, 2)."""
    return project_points(pose.apply(points_model), camera.K)


def project_posed(R: np.ndarray, t: np.ndarray, X: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Many poses at once, each with its own points.

    Args:
        R: (N, 3, 3); t: (N, 3), model to camera.
        X: (N, M, 3) model points.
        K: (3, 3) intrinsics.

    Returns:
        pixels (N, M, 2) and camera-frame points (N, M, 3) (depth clamped to 1e-6 mm for
        the division: callers test the depth themselves).
    """
    p = np.einsum("nmj,nij->nmi", X, R, optimize=True) + t[:, None, :]  # optimize: 2× matmul's speed
    z = np.maximum(p[..., 2], 1e-6)
    u = (K[0, 0] * p[..., 0] + K[0, 1] * p[..., 1]) / z + K[0, 2]
    v = K[1, 1] * p[..., 1] / z + K[1, 2]
    return np.stack([u, v], axis=-1), p


def twist_jacobian(p: np.ndarray, q: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Derivatives of the pixels of camera-frame points by a small twist (ω, v) about a
    centre c: p ← exp(ω)(p − c) + c + v. Turning about the object rather than the camera
    keeps rotation and translation apart (a turn about the camera moves the object sideways).

    A turn moves a point by ω × q, so a pixel coordinate with gradient g (over the point)
    changes by ω · (q × g).

    Args:
        p: (N, M, 3) camera-frame points; q: (N, M, 3) the same less the centre.
        K: (3, 3) intrinsics.

    Returns:
        (N, 6, 2, M): parameter (ω, v), pixel coordinate (u, v), point; parameter-first, so
        that each row is contiguous.
    """
    fx, skew, fy = K[0, 0], K[0, 1], K[1, 1]
    inverse_z = 1.0 / np.maximum(p[..., 2], 1e-6)
    du = (fx * inverse_z, skew * inverse_z, -(fx * p[..., 0] + skew * p[..., 1]) * inverse_z**2)
    dv = (0.0, fy * inverse_z, -fy * p[..., 1] * inverse_z**2)
    qx, qy, qz = q[..., 0], q[..., 1], q[..., 2]
    J = np.empty((p.shape[0], 6, 2, p.shape[1]))
    for row, (gx, gy, gz) in enumerate((du, dv)):
        J[:, 0, row] = qy * gz - qz * gy
        J[:, 1, row] = qz * gx - qx * gz
        J[:, 2, row] = qx * gy - qy * gx
        J[:, 3, row], J[:, 4, row], J[:, 5, row] = gx, gy, gz
    return J


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """The rotation closest to ``M`` in the Frobenius norm (polar decomposition).

    Args:
        M: (*, 3, 3).

    Returns:
        (*, 3, 3) rotations, det +1.
    """
    M = np.asarray(M, dtype=np.float64)
    _check_shape("M", M, (3, 3))
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    d = np.where(d == 0, 1.0, d)
    D = np.zeros(M.shape)
    D[..., 0, 0] = 1.0
    D[..., 1, 1] = 1.0
    D[..., 2, 2] = d
    return U @ D @ Vt


def axis_angle_to_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation (3, 3) of ``angle`` radians about ``axis`` (3,), Rodrigues' formula."""
    axis = np.asarray(axis, dtype=np.float64).reshape(3)
    norm = np.linalg.norm(axis)
    if norm < 1e-12:
        raise GeometryError("rotation axis must be non-zero")
    k = axis / norm
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    # R = I + sin θ [k]x + (1 - cos θ) [k]x²
    return np.eye(3) + np.sin(angle) * Kx + (1 - np.cos(angle)) * Kx @ Kx


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Angle in radians of ``R_a^T R_b``; (*, 3, 3) × (*, 3, 3) → (*)."""
    R_rel = np.swapaxes(np.asarray(R_a), -1, -2) @ np.asarray(R_b)
    cos = (np.trace(R_rel, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


def poses_near(a: Pose, b: Pose, angle_deg: float, distance: float) -> bool:
    """Whether poses ``a`` and ``b`` are within ``angle_deg`` of rotation and ``distance`` (mm)
    of translation of each other."""
    return bool(np.degrees(rotation_angle(a.R, b.R)) < angle_deg and np.linalg.norm(a.t - b.t) < distance)


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> Pose:
    """The world-to-camera pose of a camera at ``eye`` looking at ``target``.

    ``up`` (3,) is the world direction that appears upwards (towards -y) in the image.
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    if np.linalg.norm(z) < 1e-9:
        raise GeometryError("look_at: eye and target coincide")
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        raise GeometryError("look_at: up is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])  # rows: camera axes in world coordinates
    return Pose(R, -R @ eye)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A rotation (3, 3) drawn uniformly (from a uniform unit quaternion)."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
