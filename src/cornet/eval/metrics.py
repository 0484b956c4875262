"""Pose error functions, as plain functions of poses and model points (BOP toolkit style).

All distances in mm (pixels for MSPD and proj); ``pts`` are model points (N, 3); poses are
(R, t) with x_cam = R x + t. Symmetries are 4×4 transforms S (model frame) such that the
model looks the same under S; the identity is added where a function needs the full set.

These reproduce ``bop_toolkit_lib.pose_error`` (``add``, ``adi``, ``mssd``, ``mspd``, ``re``,
``te``, ``proj``) and ``misc.get_symmetry_transformations`` to 1e-6 relative on the BOP
toolkit's own output (``tests/test_eval_bop_reference.py``), given the same points: BOP
evaluates on the vertices of the ``models_eval`` meshes, as stored in the file.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from cornet.geometry import axis_angle_to_matrix, project_points

# BOP 2019's discretisation of continuous symmetries: the model point farthest from the axis
# moves at most this fraction of the diameter between two consecutive sampled rotations.
MAX_SYM_DISC_STEP = 0.01


def transform(pts: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    return pts @ np.asarray(R).T + np.asarray(t).reshape(1, 3)


def add(R_est, t_est, R_gt, t_gt, pts: np.ndarray) -> float:
    """Average Distance of model points: mean ||(R_e x + t_e) − (R_g x + t_g)||."""
    return float(np.linalg.norm(transform(pts, R_est, t_est) - transform(pts, R_gt, t_gt), axis=1).mean())


def adi(R_est, t_est, R_gt, t_gt, pts: np.ndarray) -> float:
    """ADD for indistinguishable views: mean distance from each ground-truth point to the
    nearest estimated point (KD-tree)."""
    estimated = transform(pts, R_est, t_est)
    distances, _ = cKDTree(estimated).query(transform(pts, R_gt, t_gt), k=1)
    return float(distances.mean())


def symmetry_transforms(
    discrete: Sequence[np.ndarray],
    continuous: Sequence[tuple[np.ndarray, np.ndarray]],
    max_sym_disc_step: float = MAX_SYM_DISC_STEP,
) -> list[np.ndarray]:
    """Every symmetry transform of a model as BOP's evaluation expands them: the identity, the
    discrete ones, each composed with a continuous rotation sampled every 2π / ceil(π / step).

    Args:
        discrete: (4, 4) transforms, as models_info.json's ``symmetries_discrete``.
        continuous: (axis (3,), offset (3,)) pairs, as its ``symmetries_continuous``.
        max_sym_disc_step: fraction of the diameter; 0.01 gives 315 rotations per axis.

    Returns:
        (4, 4) transforms, the identity first.
    """
    base = with_identity(list(discrete))
    if not continuous:
        return base
    steps = math.ceil(math.pi / max_sym_disc_step)
    rotations = []
    for axis, offset in continuous:
        offset = np.asarray(offset, float).reshape(3)
        for k in range(1, steps):
            C = np.eye(4)
            C[:3, :3] = axis_angle_to_matrix(np.asarray(axis, float), 2.0 * math.pi * k / steps)
            C[:3, 3] = offset - C[:3, :3] @ offset  # a rotation about the axis through ``offset``
            rotations.append(C)
    return [*base, *(C @ D for D in base for C in rotations)]


def with_identity(symmetries: list[np.ndarray]) -> list[np.ndarray]:
    """The symmetry set including the identity transform."""
    identity = np.eye(4)
    rest = [np.asarray(S, float).reshape(4, 4) for S in symmetries if not np.allclose(S, identity)]
    return [identity, *rest]


def symmetric_poses(R_gt, t_gt, symmetries: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
    """The ground-truth pose composed with each symmetry S (identity first): (R S_R, R S_t + t)."""
    R_gt, t_gt = np.asarray(R_gt, float), np.asarray(t_gt, float).reshape(3)
    return [(R_gt @ S[:3, :3], R_gt @ S[:3, 3] + t_gt) for S in with_identity(symmetries)]


def add_symmetric(R_est, t_est, R_gt, t_gt, pts: np.ndarray, symmetries: list[np.ndarray]) -> float:
    """min over symmetries S of ADD between the estimate and the ground truth composed with S."""
    return min(add(R_est, t_est, R, t, pts) for R, t in symmetric_poses(R_gt, t_gt, symmetries))


def mssd(R_est, t_est, R_gt, t_gt, pts: np.ndarray, symmetries: list[np.ndarray]) -> float:
    """Maximum Symmetry-aware Surface Distance (BOP 2019): min over S of the max distance."""
    estimated = transform(pts, R_est, t_est)
    best = np.inf
    for R, t in symmetric_poses(R_gt, t_gt, symmetries):
        best = min(best, float(np.linalg.norm(estimated - transform(pts, R, t), axis=1).max()))
    return best


def mspd(R_est, t_est, R_gt, t_gt, K: np.ndarray, pts: np.ndarray, symmetries: list[np.ndarray]) -> float:
    """Maximum Symmetry-aware Projection Distance (BOP 2019), pixels."""
    estimated = project_points(transform(pts, R_est, t_est), K)
    best = np.inf
    for R, t in symmetric_poses(R_gt, t_gt, symmetries):
        best = min(best, float(np.linalg.norm(estimated - project_points(transform(pts, R, t), K), axis=1).max()))
    return best


def proj(R_est, t_est, R_gt, t_gt, K: np.ndarray, pts: np.ndarray) -> float:
    """Mean 2D distance between the model points projected at the two poses, pixels (no
    symmetry: BOP's ``proj``, the "2D projection" error of Brachmann et al. 2016)."""
    estimated = project_points(transform(pts, R_est, t_est), K)
    truth = project_points(transform(pts, R_gt, t_gt), K)
    return float(np.linalg.norm(estimated - truth, axis=1).mean())


def rotation_error_deg(R_est, R_gt) -> float:
    """Angle of R_est^T R_gt in degrees."""
    cos = (np.trace(np.asarray(R_est).T @ np.asarray(R_gt)) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def translation_error(t_est, t_gt) -> float:
    return float(np.linalg.norm(np.asarray(t_est).reshape(3) - np.asarray(t_gt).reshape(3)))


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks (0 when both are empty)."""
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 0.0


def vsd(
    depth_est: np.ndarray,
    depth_gt: np.ndarray,
    depth_test: np.ndarray,
    visib_gt: np.ndarray,
    delta: float,
    taus: np.ndarray,
    diameter: float | None = None,
) -> np.ndarray:
    """Visible Surface Discrepancy (BOP 2019) for each τ in ``taus`` (mm, or × diameter when
    ``diameter`` is given: the normalised variant).

    Args:
        depth_est, depth_gt: (H, W) depth of the model rendered alone at each pose (0 empty).
        depth_test: (H, W) the test image's depth (0 where missing).
        visib_gt: (H, W) bool, the ground-truth visibility mask of the object.
        delta: mm, tolerance of the visibility test.
    """
    valid = depth_test > 0
    visib_est = (depth_est > 0) & valid & ((depth_est <= depth_test + delta) | visib_gt)
    visib_gt = visib_gt & valid
    union = visib_est | visib_gt
    count = union.sum()
    taus = np.asarray(taus, float) * (diameter if diameter else 1.0)
    if count == 0:
        return np.zeros(len(taus))
    both = visib_est & visib_gt
    difference = np.abs(depth_est[both] - depth_gt[both])
    return np.array([1.0 - (np.sum(difference < tau)) / count for tau in taus])
