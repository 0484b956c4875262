"""Restarts of the refinement against the image from nearer along each pose's ray.

A pose from detected corners takes its depth from the lengths of their arms, and a detector
whose arms come out short puts the object too far: the shipped detector's arms are 0.92 of
the labels' on the unseen objects and 0.84 on its own training objects (median, apex-matched
detections). Of the rendered protocol's detected instances that ended more than 10% of the
diameter off, 39 of 46 lay too far (median 0.65 of the diameter), and two thirds would have
been within 10% at the true depth. Edges fix depth weakly: refined against the image from
there, a pose stays where its rotation and depth compensate each other. Started again
nearer, it often finds the image's optimum (one of those instances: from 66% of the diameter
off to 2%, its score from 0.48 to 0.82)."""

from __future__ import annotations

import numpy as np

from cornet.eval.metrics import add
from cornet.geometry import Camera, Pose
from cornet.mesh import CadModel
from cornet.pose.image_refine import (
    CornerEvidence,
    ImageRefineSettings,
    best_allowed,
    refined_ends,
)
from cornet.pose.refinement_memo import RefinementMemo


def along_ray(pose: Pose, factor: float) -> Pose:
    """``pose`` with its translation scaled by ``factor``: the model's origin moved along its
    ray, so its projection stays and the model's image grows by about 1 / ``factor``."""
    return Pose(pose.R, pose.t * factor)


def displacement(model: CadModel, a: Pose, b: Pose) -> float:
    """Mean distance (mm) between the corners of ``model``'s bounding box under poses ``a`` and
    ``b``: their ADD on those eight points."""
    return add(a.R, a.t, b.R, b.t, model.bbox_corners())


def restart_in_depth(
    model: CadModel,
    poses: list[Pose],
    scores: np.ndarray,
    image: np.ndarray,
    gradient: np.ndarray,
    camera: Camera,
    factors: tuple[float, ...],
    settings: ImageRefineSettings,
    crop: tuple[int, int] = (160, 120),
    orientation: bool = True,
    evidence: list[CornerEvidence] | None = None,
    scoring_model: CadModel | None = None,
    margin: float = 0.0,
    same_within_mm: float = 0.0,
    memo: RefinementMemo | None = None,
) -> tuple[list[Pose], np.ndarray, np.ndarray]:
    """Each of ``poses`` (N) moved along its ray by each of ``factors`` (:func:`along_ray`),
    refined against the image (all N × F at once, ``image_refine.refined_ends``: from ``memo``
    where an earlier search of the image refined the same start), and replaced by
    the best-scoring of its restarts (where each pass of the rounds ended) that beats it and
    does not contradict the corners it was found from, ``evidence``
    (``consistent_with_corners``, against the pose itself, not against its moved start).

    A restart beats a pose by scoring above its score ``scores`` (N,), and by more than
    ``margin`` where it ends within ``same_within_mm`` of it (:func:`displacement`): within a
    few hundredths the image cannot tell poses a few millimetres apart, while a restart that
    found another optimum of the image, farther off, wins by any margin.

    Returns:
        the poses (N,), their scores (N,), and which were replaced (N,) bool.
    """
    scores = np.asarray(scores, dtype=float)
    if not poses or not factors:
        return list(poses), scores.copy(), np.zeros(len(poses), bool)
    starts = [along_ray(pose, f) for pose in poses for f in factors]
    refinements = refined_ends(model, starts, gradient, camera, settings, image, crop, orientation, scoring_model,
                               memo)  # fmt: skip
    chosen, chosen_scores = list(poses), scores.copy()
    replaced = np.zeros(len(poses), bool)
    for k, pose in enumerate(poses):
        restarts = refinements[k * len(factors) : (k + 1) * len(factors)]
        own = [r.ends[p] for p in range(settings.passes) for r in restarts]  # by pass, then by factor
        own_scores = np.array([r.scores[p] for p in range(settings.passes) for r in restarts])

        def eligible(end: Pose, end_score: float, k: int = k, pose: Pose = pose) -> bool:
            return end_score > scores[k] + margin or displacement(model, pose, end) > same_within_mm

        j = best_allowed(pose, scores[k], own, own_scores, None if evidence is None else evidence[k], camera,
                         settings.corner_noise_px, eligible)  # fmt: skip
        if j is not None:
            chosen[k], chosen_scores[k], replaced[k] = own[j], own_scores[j], True
    return chosen, chosen_scores, replaced
