"""Point-to-plane ICP of a model's visible surface to a depth image, with a robust loss.

Each iteration pairs every model point (moved by the current pose) with the measured point
of the pixel it projects to (projective association, as depth-camera trackers do: no search,
and a pose too far along its ray still pairs with the part's own surface), weighs the pair by
Tukey's biweight of its point-to-plane residual along the model's normal, and takes the
6 × 6 Gauss-Newton step of the weighted residuals (Low, "Linear least-squares optimization
for point-to-plane ICP", 2004). The cut-off shrinks from ``start_distance`` to
``end_distance`` over the iterations: wide at first to reach a pose some millimetres off,
narrow at the end so that occluders and the table beside the part stop pulling. The model's
normals are exact (rendered); the measured ones would be noisy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from cornet.geometry import Camera, Pose


@dataclass(frozen=True)
class IcpResult:
    """The aligned pose, its pairs within the last cut-off and their RMS point-to-plane
    residual (mm)."""

    pose: Pose
    inliers: int
    rms: float


def icp_point_to_plane(
    points: np.ndarray,
    normals: np.ndarray,
    pose: Pose,
    measured: np.ndarray,
    camera: Camera,
    iterations: int = 20,
    start_distance: float = 20.0,
    end_distance: float = 4.0,
) -> IcpResult:
    """Align model ``points`` (N, 3) mm with unit ``normals`` (N, 3), both in the model frame,
    starting from ``pose`` (model to camera), to ``measured`` (H, W, 3): the camera-frame
    points of ``camera``'s depth image (``cornet.depth.backproject``; z = 0 where none)."""
    points = np.asarray(points, np.float64)
    normals = np.asarray(normals, np.float64)
    if points.shape != normals.shape or points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points and normals must both be (N, 3); got {points.shape} and {normals.shape}")
    if measured.shape != (camera.height, camera.width, 3):
        raise ValueError(f"measured points {measured.shape} are not of the {camera.width}x{camera.height} camera")
    R, t = pose.R.copy(), pose.t.copy()
    shrink = (end_distance / start_distance) ** (1.0 / max(1, iterations - 1))
    inliers, rms = 0, float("nan")
    for k in range(iterations):
        bound = max(end_distance, start_distance * shrink**k)
        moved = points @ R.T + t
        in_front = moved[:, 2] > 1.0
        u = np.floor(moved[:, 0] / np.where(in_front, moved[:, 2], 1.0) * camera.fx + camera.cx).astype(np.int64)
        v = np.floor(moved[:, 1] / np.where(in_front, moved[:, 2], 1.0) * camera.fy + camera.cy).astype(np.int64)
        inside = in_front & (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
        q = measured[v[inside], u[inside]].astype(np.float64)
        paired = q[:, 2] > 0
        p, q = moved[inside][paired], q[paired]
        n = (normals @ R.T)[inside][paired]
        residual = np.einsum("ij,ij->i", p - q, n)
        weight = np.clip(1.0 - (residual / bound) ** 2, 0.0, None) ** 2  # Tukey's biweight, cut-off = bound
        inliers = int(np.count_nonzero(weight > 0))
        if inliers < 6:
            break
        rms = float(np.sqrt(np.average(residual**2, weights=weight)))
        # Turned about the points' centroid, not the camera's centre: a turn and a shift apart.
        centre = p.mean(axis=0)
        J = np.concatenate([np.cross(p - centre, n), n], axis=1)  # d residual / d (rotation vector, shift)
        H = (J * weight[:, None]).T @ J
        g = (J * weight[:, None]).T @ residual
        step = -np.linalg.solve(H + 1e-6 * np.trace(H) / 6 * np.eye(6), g)
        turn = Rotation.from_rotvec(step[:3]).as_matrix()
        R, t = turn @ R, turn @ (t - centre) + centre + step[3:]
        if bound == end_distance and np.linalg.norm(step[:3]) < 1e-5 and np.linalg.norm(step[3:]) < 1e-3:
            break
    return IcpResult(Pose(_orthonormal(R), t), inliers, rms)


def _orthonormal(R: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(R)
    return u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
