"""Poses of one object in one image from its CAD corners and the detected corners.

``estimate_poses`` runs Algorithm 1 of the paper, then goes beyond it:

1. PnP for every CAD corner × detection × {I, Σ1, Σ2} (``ransac.all_hypotheses``);
2. inliers of every pose: detections that a CAD corner facing the camera reprojects onto
   (each detection counts once), by two rules, each giving a pool of hypotheses: all 7
   points within ``inlier_tolerance`` × the detection's size, and the apex within
   ``apex_tolerance`` × size with the arms roughly right (``arm_factor``);
3. in each pool, the ``max_clustered`` poses with most inliers (at least ``min_inliers``;
   1: a single visible corner is enough) are clustered (near-identical poses are one); the
   best clusters (``max_refined`` in all) are refined by Levenberg-Marquardt on all their
   inlier correspondences (all at once, ``ransac.refine_poses``), and their inliers counted
   again by the last rule;
4. poses behind the camera or projecting outside the image are dropped, and refined poses
   that coincide are clustered again into one;
5. the best ``max_scored`` by inliers are rendered and scored against the image gradients
   and by how well their silhouettes separate the image's colours;
6. the ``image_refine_top`` best distinct ones (by score × sqrt(inliers / most inliers)) are
   refined against the image's edges (``cornet.pose.image_refine``, two passes of its
   rounds), each replaced by the best-scoring end of a pass where the image agrees better
   and its corners do not object (or where the image agrees better by far,
   ``ImageRefineSettings.image_overrules_corners_by``);
7. they are ranked by score × sqrt(inliers / most inliers) × the colour separation of their
   silhouettes (``cornet.pose.separation``), and non-maximum suppression
   between poses whose renderings overlap (IoU > ``nms_iou``) keeps several instances of
   the object, each once: of an instance's poses ranked within ``tie_margin`` of its best,
   the one whose projected apexes explain the detected ones best;
8. the ``depth_restart_top`` best of these, and as many best ranked without the separation,
   each with the next best distinct poses of its instance (``depth_restart_per_instance`` in
   all), are refined against the image again from nearer along their rays
   (``depth_restarts``, ``cornet.pose.depth_restart``), each kept where a restart scores
   better and its corners do not object; the suppression of step 7 then runs again.

With a depth image, the poses scored in step 5 are first aligned to it, each kept where its
alignment ranks higher (``cornet.pose.scored_alignment``), and every ranking above is
multiplied by each pose's agreement with it (``cornet.pose.depth_refine``).

With ``mirrored_search``, a cyclic search is followed by a second one under all six
relabellings (``label_orders`` "any"), and the two searches' results are ranked by confidence
and suppressed as in step 7: each reaches poses the other misses.

With ``stop_when_clear``, a search of ``fast()``'s budgets runs before them, and each search
after the first runs only while the best pose so far is not clear (``is_clear``: its
confidence below ``clear_confidence`` or fewer than ``clear_min_inliers`` inliers); a later
search takes the refinements against the image that an earlier one made from the same starts,
and the cyclic search the cheap one's hypotheses and refined clusters (``reuse_refinements``,
``cornet.pose.refinement_memo``). Past ``time_budget`` seconds the work still to come is left
out (``StageTimes.stop``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace

import numpy as np

from cornet.corners import LABEL_ORDERS, Corners
from cornet.errors import CornetError
from cornet.geometry import Camera, Pose, poses_near
from cornet.mesh import CadModel
from cornet.pose.depth_refine import DepthSettings, window_agreements
from cornet.pose.depth_restart import restart_in_depth
from cornet.pose.image_refine import CornerEvidence, ImageRefineSettings, apex_cost, refine_where_better
from cornet.pose.ransac import (
    Hypotheses,
    MatchRule,
    all_hypotheses,
    cluster_poses,
    match_detections,
    point_weights,
    refine_poses,
)
from cornet.pose.refinement_memo import ClusterMemo, RefinedClusters, RefinementMemo
from cornet.pose.score import image_gradients, masks_in_image, score_poses, score_poses_with_depth
from cornet.pose.scored_alignment import align_scored
from cornet.pose.separation import separations
from cornet.threads import run_beside, thread_map

# The least confidence and inliers of a clear pose (PoseSettings.clear_confidence,
# clear_min_inliers; bench/early_stop.py).
CLEAR_CONFIDENCE = 0.5
CLEAR_MIN_INLIERS = 4


@dataclass(frozen=True)
class PoseSettings:
    """The pose search's settings. Each comment gives the reason; the measurements behind the
    values are in docs/pose_settings.md."""

    spacing: float = 20.0
    inlier_tolerance: float = 0.3
    # The detector places apexes to a few pixels, the six other points to ~14 px.
    apex_weight: float = 3.0
    # A second pool whose inliers lean on the apexes (ransac.match_detections): the apex within
    # apex_tolerance × size, the arms within apex_tolerance / arm_factor; None: the 7-point
    # pool alone (0% found at noise (4, 14) px against 47% with both).
    arm_factor: float | None = 0.5
    apex_tolerance: float = 0.4
    apex_refine_weight: float = 3.0  # the apex's weight in the refinement of that pool
    # Inlier tolerance factors of the refinement rounds; two rounds halve its time and find
    # fewer among rough corners.
    refine_schedule: tuple[float, ...] = (3.0, 2.0, 1.5, 1.0)
    min_inliers: int = 1
    cluster_angle_deg: float = 10.0
    cluster_distance: float = 0.05  # × diameter
    max_clustered: int = 3000
    # The three budgets: clusters refined, poses scored against the image, poses refined
    # against it. Among false detections a wrong pose collects more chance inliers than the
    # true one, which smaller budgets cut off (54% of the single-object scenes against 40%).
    max_refined: int = 512
    # Matching errors divided by the detection's score to this power (0: scores ignored):
    # finds more alone in a clean scene, fewer in clutter, where occluded corners score low.
    score_exponent: float = 0.0
    max_scored: int = 256
    # The ranking times the colour separation of each pose's silhouette to this power
    # (cornet.pose.separation): a wrong outline that crosses the object finds edges as well
    # as the true one but holds the object's colours on both of its sides.
    separation_exponent: float = 1.0
    nms_iou: float = 0.5
    # Poses of one instance ranked within this of the best are more than the image can tell
    # apart (a pose a few mm off scores up to ~0.03 above the truth): the one whose projected
    # apexes explain the detected ones best wins (None: the ranking alone).
    tie_margin: float | None = 0.03
    max_results: int = 10
    score_crop: tuple[int, int] = (160, 120)
    score_mesh_cell: float = 0.015  # × diameter: simplification of the rendered model
    orientation_score: bool = True
    # Best-ranked distinct poses refined against the image's edges (0: none): a pose near the
    # truth often ranks low until the image has refined it.
    image_refine_top: int = 36
    # The best results refined again from their depth times each factor, the best restart
    # kept where the corners allow it (cornet.pose.depth_restart): the detector's arms come
    # out short, its poses too far, and edges hardly pull them nearer.
    depth_restarts: tuple[float, ...] = (0.8, 0.87, 0.94)
    depth_restart_top: int = 1
    # The best distinct poses of each restarted instance, not its best alone: a wrong pose
    # the image refined far may lead an instance whose true pose only a restart brings home.
    depth_restart_per_instance: int = 2
    # A second search counting the mirrored relabellings too ("any"), merged by confidence:
    # the detector reads a quarter of its corners mirrored (202 of 240 single-object scenes
    # against 182, at about twice the time). For a cyclic detector only; fast() leaves it out.
    mirrored_search: bool = True
    image_refine: ImageRefineSettings = field(default_factory=ImageRefineSettings)
    # The relabellings of a detection tried ("cyclic": I, Σ1, Σ2; "any": the mirrored ones
    # too, for a detector that was trained to label corners in either handedness).
    label_orders: str = "cyclic"
    # First poses only from CAD corners with at least this many convex edges (0: all); the
    # others still count as inliers. Leaving the poorly read ones out gained nothing.
    seed_min_convex_edges: int = 0
    # Run a search of fast()'s budgets first and stop where its best pose is clear: its
    # confidence at least clear_confidence and its inliers at least clear_min_inliers, the
    # least that bench/early_stop.py found right 95% of the time or more on validation scenes
    # (with these exponents: without the separation, confidences run higher). A pose of one
    # to three inliers can look clear on a part with few corners and be wrong.
    stop_when_clear: bool = True
    clear_confidence: float = CLEAR_CONFIDENCE
    clear_min_inliers: int = CLEAR_MIN_INLIERS
    # A later search of the image takes the refinements against it that an earlier one made
    # from the same start, and the hypotheses and refined clusters of one that differed in its
    # budgets alone (cornet.pose.refinement_memo), instead of making them again.
    reuse_refinements: bool = True
    # Seconds for the whole search (None: no limit): when they run out, the stages and
    # searches still to come are skipped and the best poses so far returned (StageTimes.stop).
    time_budget: float | None = None

    def __post_init__(self) -> None:
        if self.label_orders not in LABEL_ORDERS:
            raise CornetError(f"label_orders must be one of {tuple(LABEL_ORDERS)}, got {self.label_orders!r}")
        if not 0 <= self.seed_min_convex_edges <= 3:
            count = self.seed_min_convex_edges
            raise CornetError(f"seed_min_convex_edges: a corner has 0 to 3 convex edges, got {count}")
        if not self.score_exponent >= 0:
            raise CornetError(f"score_exponent must be 0 or more, got {self.score_exponent}")
        if self.depth_restart_per_instance < 1:
            count = self.depth_restart_per_instance
            raise CornetError(f"depth_restart_per_instance: at least the instance's best pose, got {count}")
        if not self.separation_exponent >= 0:
            raise CornetError(f"separation_exponent must be 0 or more, got {self.separation_exponent}")
        if self.time_budget is not None and not self.time_budget > 0:
            raise CornetError(f"time_budget: seconds for the search, more than 0, got {self.time_budget}")

    @property
    def orders(self) -> tuple[np.ndarray, ...]:
        return LABEL_ORDERS[self.label_orders]

    def fast(self) -> PoseSettings:
        """Smaller budgets (256 clusters refined, 32 poses scored, 12 refined against the image),
        one pass of the image refinement's rounds and no mirrored search: several times faster
        (bench/pose.py), and finds fewer among false detections (docs/pose_settings.md)."""
        return replace(self, max_refined=256, max_scored=32, image_refine_top=12, mirrored_search=False,
                       stop_when_clear=False, image_refine=replace(self.image_refine, passes=1))  # fmt: skip

    def searches(self) -> list[PoseSettings]:
        """The searches run in turn, each while the poses before it are not clear and time is
        left: the cheap one first (``stop_when_clear``: ``fast()``'s budgets, this refinement
        against the image), the search of these budgets under the cyclic orders, then the
        mirrored orders too (``mirrored_search``)."""
        one = replace(self, mirrored_search=False, stop_when_clear=False)
        # The cheap search keeps both passes of the refinement against the image: with one, a
        # clear pose was at times a little further off than the full search leaves it.
        cheap = replace(one.fast(), image_refine=self.image_refine)
        chain = [cheap, one] if self.stop_when_clear else [one]
        if self.mirrored_search and self.label_orders != "any":
            chain.append(replace(one, label_orders="any"))
        return chain

    @staticmethod
    def for_detector(detector) -> PoseSettings:
        """The defaults, with the spacing and label orders of a ``cornet.detector.Detector``."""
        return PoseSettings(spacing=detector.spacing, label_orders=detector.label_orders)

    def match_rules(self) -> list[MatchRule]:
        """The rules whose hypothesis pools are searched; the last one counts the final inliers."""
        rules = [MatchRule(self.inlier_tolerance, self.apex_weight, None)]
        if self.arm_factor is not None:
            rules.append(MatchRule(self.apex_tolerance, self.apex_refine_weight, self.arm_factor))
        return rules


@dataclass(frozen=True)
class PoseHypothesis:
    """An estimated pose with its evidence.

    Attributes:
        pose: model to camera.
        score: gradient agreement in [0, 1] (see ``cornet.pose.score``).
        separation: how well the silhouette separates the image's colours, in [0, 1]
            (``cornet.pose.separation``).
        confidence: what results are ranked by: score × support × separation **
            ``PoseSettings.separation_exponent`` (× depth_agreement ** ``DepthSettings.exponent``
            with depth).
        inliers: number of detections explained by the pose.
        inlier_detections: their indices; corners: the matched CAD corner of each.
        depth_agreement: with a depth image, the share of the silhouette's measured depth
            that agrees with the pose's (``cornet.pose.depth_score``). None without depth.
        support: sqrt(inliers / the most inliers of a pose of its search).
    """

    pose: Pose
    score: float
    separation: float
    confidence: float
    inliers: int
    inlier_detections: np.ndarray
    corners: np.ndarray
    depth_agreement: float | None = None  # with a depth image: cornet.pose.depth_score
    support: float = 1.0  # sqrt(inliers / most inliers) of its search, a factor of the confidence


@dataclass
class StageTimes:
    pnp: float = 0.0
    inliers: float = 0.0
    refinement: float = 0.0
    scoring: float = 0.0
    image_refinement: float = 0.0
    depth_restart: float = 0.0
    depth: float = 0.0  # the depth stage, where a depth image is given (cornet.pose.depth_refine)
    counts: dict = field(default_factory=dict)  # "searches": how many of PoseSettings.searches() ran
    # Why the search stopped before its last stage: "clear" (the cheap search's pose was clear),
    # "time budget" (PoseSettings.time_budget ran out), or None.
    stop: str | None = None

    @property
    def searches(self) -> int:
        return self.counts.get("searches", 0)

    @property
    def total(self) -> float:
        return (
            self.pnp + self.inliers + self.refinement + self.scoring + self.image_refinement + self.depth_restart
            + self.depth
        )  # fmt: skip

    def add(self, other: StageTimes) -> None:
        """Adds ``other``'s seconds and counts to these (a second search of the same image)."""
        for stage in fields(self):
            if stage.name not in ("counts", "stop"):
                setattr(self, stage.name, getattr(self, stage.name) + getattr(other, stage.name))
        for name, count in other.counts.items():
            self.counts[name] = self.counts.get(name, 0) + count
        self.stop = self.stop or other.stop


@dataclass(frozen=True)
class Deadline:
    """The moment (``time.perf_counter``) after which a search leaves out the work still to
    come; None: no limit."""

    at: float | None

    @staticmethod
    def after(seconds: float | None) -> Deadline:
        return Deadline(None if seconds is None else time.perf_counter() + seconds)

    def passed(self) -> bool:
        return self.at is not None and time.perf_counter() >= self.at


def _check_detections(points: np.ndarray) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 3 or points.shape[1:] != (7, 2):
        raise CornetError(f"detected control points must have shape (N, 7, 2). Got {points.shape}")
    bad = np.flatnonzero(~np.all(np.isfinite(points), axis=(1, 2)))
    if len(bad):
        raise CornetError(f"detections {bad.tolist()} have non-finite (NaN or infinite) control points")
    return points


def _detection_weights(scores: np.ndarray | None, count: int, exponent: float) -> np.ndarray | None:
    """(D,) weights of the detections from their scores (D,) in [0, 1], or None (all alike)."""
    if scores is None or exponent == 0:  # unused: scores of another range are no error then
        return None
    scores = np.asarray(scores, dtype=np.float64)
    if scores.shape != (count,):
        raise CornetError(f"detection scores must have shape ({count},), one per detection. Got {scores.shape}")
    if not np.all((scores >= 0) & (scores <= 1)):
        raise CornetError(f"detection scores must lie in [0, 1] to weigh the detections (score_exponent {exponent})")
    # A score of 0 would make every error infinite: such a detection still counts, barely.
    return np.maximum(scores, 1e-3) ** exponent


def _refine_hypotheses(
    hypotheses: Hypotheses,
    rule: MatchRule,
    settings: PoseSettings,
    model_points,
    corners: Corners,
    detected,
    camera,
    detection_weights: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg–Marquardt on the inliers of each hypothesis, coarse to fine: a pose from one
    corner is rough, so its first matches are sought further away; each round tightens the
    tolerance. A hypothesis left without inliers keeps its last pose. The matching of a
    round is one vectorised call for all hypotheses.

    Returns:
        R (H, 3, 3) and t (H, 3).
    """
    R, t = hypotheses.R.copy(), hypotheses.t.copy()
    active = np.arange(len(hypotheses))
    for round_index, factor in enumerate(settings.refine_schedule):
        if len(active) == 0:
            break
        tolerance = factor * rule.tolerance
        current = Hypotheses(R[active], t[active], hypotheses.corner[active], hypotheses.detection[active],
                             hypotheses.sigma[active])  # fmt: skip
        (found,) = match_detections(
            current, model_points, corners.outward, detected, camera, [rule.with_tolerance(tolerance)], settings.orders,
            detection_weights,
        )  # fmt: skip
        inliers = found.inliers(tolerance)
        keep = inliers.any(axis=1)
        active, inliers = active[keep], inliers[keep]
        if len(active) == 0:
            break
        # Each hypothesis's inlier detections first, padded to the most inliers (weight 0).
        most = int(inliers.sum(axis=1).max())
        members = np.argsort(~inliers, axis=1, kind="stable")[:, :most]  # (A, M) detection indices
        used = np.take_along_axis(inliers, members, axis=1)
        corner_ids = np.take_along_axis(found.corner[keep], members, axis=1)
        relabelled = np.stack(settings.orders)[np.take_along_axis(found.sigma[keep], members, axis=1)]  # (A, M, 7)
        object_points = model_points[corner_ids]  # (A, M, 7, 3)
        image_points = detected[members[..., None], relabelled]  # (A, M, 7, 2)
        weights = used[:, :, None] * point_weights(rule.apex_weight)[None, None, :]
        R[active], t[active] = refine_poses(
            R[active], t[active], object_points.reshape(len(active), -1, 3), image_points.reshape(len(active), -1, 2),
            weights.reshape(len(active), -1), camera,
            # The matches of a coarse round are sought again in the next: a few steps suffice.
            iterations=10 if round_index == len(settings.refine_schedule) - 1 else 3,
        )  # fmt: skip
    return R, t


def _distinct_best(poses: list[Pose], ranking: np.ndarray, count: int, angle_deg: float, distance: float) -> np.ndarray:
    """Indices of the ``count`` best-ranked poses, each farther than (angle, distance) from
    the better ones: the two pools of the search often reach one pose twice."""
    chosen: list[int] = []
    for k in np.argsort(-ranking, kind="stable"):
        if len(chosen) >= count:
            break
        if not any(poses_near(poses[k], poses[c], angle_deg, distance) for c in chosen):
            chosen.append(int(k))
    return np.array(chosen, int)


class _SilhouetteOverlaps:
    """The IoU of two of ``masks`` (N, h, w) bool, from each mask's bits packed once, on its
    first use: the same values as ``cornet.eval.metrics.mask_iou`` at a fifth of its time a
    pair (a search's suppressions compare some ten thousand pairs)."""

    def __init__(self, masks: np.ndarray) -> None:
        self._masks = masks
        self._packed: dict[int, tuple[np.ndarray, int]] = {}

    def _bits(self, k: int) -> tuple[np.ndarray, int]:
        if k not in self._packed:
            bits = np.packbits(self._masks[k].reshape(-1))
            self._packed[k] = (bits, int(np.bitwise_count(bits).sum()))
        return self._packed[k]

    def __call__(self, a: int, b: int) -> float:
        (bits_a, area_a), (bits_b, area_b) = self._bits(a), self._bits(b)
        both = int(np.bitwise_count(bits_a & bits_b).sum())
        union = area_a + area_b - both
        return both / union if union else 0.0


def _one_per_instance(
    ranking: np.ndarray, masks: np.ndarray, settings: PoseSettings, corner_cost: Callable[[int], float] | None
) -> list[int]:
    """Non-maximum suppression: the indices of the best-ranked poses (N,) whose silhouettes
    ``masks`` (N, h, w) overlap no better one's by more than ``settings.nms_iou``; where
    ``corner_cost`` (pose index → cost) is given, each instance's pose is the one of least
    cost among its poses ranked within ``settings.tie_margin`` of its best (asked only of
    the poses of a tie)."""
    iou = _SilhouetteOverlaps(masks)

    def overlap(a: int, b: int) -> bool:
        return iou(a, b) > settings.nms_iou

    order = [int(k) for k in np.argsort(-ranking, kind="stable")]
    chosen: list[int] = []
    passed_over = np.zeros(len(ranking), bool)  # another pose of an instance already chosen
    for k in order:
        if len(chosen) >= settings.max_results:
            break
        if passed_over[k] or any(overlap(k, c) for c in chosen):
            continue
        best = k
        if corner_cost is not None:
            same = [j for j in order if j != k and not passed_over[j] and overlap(k, j)]
            passed_over[same] = True
            tied = [k] + [j for j in same if ranking[j] >= ranking[k] - settings.tie_margin
                          and not any(overlap(j, c) for c in chosen)]  # fmt: skip
            if len(tied) > 1:
                best = min(tied, key=lambda j: (corner_cost(j), -ranking[j]))
        chosen.append(best)
    return chosen


def _instance_members(
    k: int, poses: list[Pose], ranking: np.ndarray, masks: np.ndarray, settings: PoseSettings, diameter: float
) -> list[int]:
    """Pose ``k`` and the best-ranked others (by ``ranking`` (N,)) whose silhouettes ``masks``
    (N, h, w) overlap its own by more than ``settings.nms_iou``, each farther than the
    clustering's (angle, distance) from the ones before: ``settings.depth_restart_per_instance``
    in all."""
    group = [k]
    reach = (settings.cluster_angle_deg, settings.cluster_distance * diameter)
    iou = _SilhouetteOverlaps(masks)
    for j in np.argsort(-ranking, kind="stable"):
        if len(group) >= settings.depth_restart_per_instance:
            break
        if j == k or iou(int(j), k) <= settings.nms_iou:
            continue
        if not any(poses_near(poses[j], poses[c], *reach) for c in group):
            group.append(int(j))
    return group


def seed_corners(corners: Corners, min_convex_edges: int) -> np.ndarray:
    """(S,) indices of the corners with at least ``min_convex_edges`` convex edges; all of
    them where none has that many."""
    seeds = np.flatnonzero(corners.edge_convex.sum(axis=1) >= min_convex_edges)
    return seeds if len(seeds) else np.arange(len(corners))


def is_clear(confidence: float, inliers: int, settings: PoseSettings) -> bool:
    """Whether a pose of this confidence and number of inliers ends the search after its cheap
    first one (``PoseSettings.stop_when_clear``)."""
    return confidence >= settings.clear_confidence and inliers >= settings.clear_min_inliers


def estimate_poses(
    model: CadModel,
    corners: Corners,
    detected_points: np.ndarray,
    image: np.ndarray,
    camera: Camera,
    settings: PoseSettings = PoseSettings(),
    times: StageTimes | None = None,
    image_gradient: np.ndarray | None = None,
    detection_scores: np.ndarray | None = None,
    depth: np.ndarray | None = None,
    depth_settings: DepthSettings | None = None,
) -> list[PoseHypothesis]:
    """Poses of ``model`` in ``image``, best first (one search, or two merged: ``settings.mirrored_search``).

    Args:
        model: the CAD model (mm).
        corners: its 3D corners (``cornet.corners.extract_corners``).
        detected_points: (D, 7, 2) control points of the detected corners (pixels).
        image: (H, W, 3) RGB uint8, matching ``camera``.
        camera: intrinsics and size of ``image``.
        settings: thresholds; ``spacing`` must be the detector's.
        times: filled with the seconds spent in each stage, if given.
        image_gradient: ``cornet.pose.score.image_gradients(image)``, when several objects
            are searched in one image (computed here otherwise).
        detection_scores: (D,) the detector's scores in [0, 1], weighing each detection by
            ``settings.score_exponent``; None: all alike.
        depth: (H, W) float32 mm of the same camera (0 where none), or None: every scored pose
            is then ranked by its agreement with it too (``cornet.pose.depth_refine``); the
            alignment to it after the search is ``depth_refine.rank_with_depth``
            (``cornet.pipeline.run_image`` runs both).
    """
    times = times if times is not None else StageTimes()
    deadline = Deadline.after(settings.time_budget)
    depth_settings = depth_settings or DepthSettings()
    if depth is not None:
        depth = np.asarray(depth, np.float32)
    chain = settings.searches()
    if len(chain) > 1 and image_gradient is None and len(corners) and len(detected_points):
        camera.check_image(image)
        image_gradient = image_gradients(image)  # once for every search and the merges
    memo = RefinementMemo(settings.image_refine.merge_within) if settings.reuse_refinements else None
    clusters = ClusterMemo() if settings.reuse_refinements else None
    results: list[PoseHypothesis] = []
    for index, search in enumerate(chain):
        if index and times.stop == "time budget":  # the search before was cut short
            break
        best = results[0] if results else None
        if index and settings.stop_when_clear and best and is_clear(best.confidence, best.inliers, settings):
            times.stop = "clear"
            break
        if index and deadline.passed():
            times.stop = "time budget"
            break
        search_times = times if index == 0 else StageTimes()
        found = _search(model, corners, detected_points, image, camera, search, search_times, image_gradient,
                        detection_scores, depth, depth_settings, deadline, memo, clusters)  # fmt: skip
        if index == 0:
            results = found
            continue
        times.add(search_times)
        start = time.perf_counter()
        results = _merge_searches(model, results + found, image, camera, settings, image_gradient)
        times.scoring += time.perf_counter() - start
    if memo is not None:
        times.counts["refinements reused"] = memo.hits
    return results


def _merge_searches(
    model: CadModel,
    results: list[PoseHypothesis],
    image: np.ndarray,
    camera: Camera,
    settings: PoseSettings,
    image_gradient: np.ndarray | None,
) -> list[PoseHypothesis]:
    """The results of several searches ranked by confidence, each instance once (the
    suppression of step 7, by the silhouettes of the results' renderings)."""
    if not results:
        return []
    scoring_model = model.simplified(settings.score_mesh_cell * model.diameter)
    _, masks, windows = score_poses(scoring_model, [h.pose for h in results], image, camera, settings.score_crop,
                                    settings.orientation_score, image_gradient)  # fmt: skip
    confidence = np.array([h.confidence for h in results])
    chosen = _one_per_instance(confidence, masks_in_image(masks, windows, camera), settings, None)
    return [results[k] for k in chosen]


def _search(
    model: CadModel,
    corners: Corners,
    detected_points: np.ndarray,
    image: np.ndarray,
    camera: Camera,
    settings: PoseSettings,
    times: StageTimes,
    image_gradient: np.ndarray | None,
    detection_scores: np.ndarray | None,
    depth: np.ndarray | None = None,
    depth_settings: DepthSettings | None = None,
    deadline: Deadline | None = None,
    memo: RefinementMemo | None = None,
    clusters: ClusterMemo | None = None,
) -> list[PoseHypothesis]:
    """One search of the steps above, under ``settings.label_orders``; with ``depth``, every
    ranking times each pose's depth agreement ** ``depth_settings.exponent``. Past the
    ``deadline``, the refinements against the image (steps 6 and 8) are left out; those in
    ``memo`` (an earlier search of the image) are taken from it, and so are the hypotheses,
    pools and refined clusters in ``clusters`` of a search that differed in its budgets alone."""
    if len(corners) == 0:
        raise CornetError(
            f"{model.name}: the model has no corners; CorNet estimates poses from 3D corners "
            f"(points where three planar faces meet), so it cannot handle this object"
        )
    camera.check_image(image)
    detected = _check_detections(detected_points)
    detection_weights = _detection_weights(detection_scores, len(detected), settings.score_exponent)
    times.counts["searches"] = times.counts.get("searches", 0) + 1
    deadline = deadline or Deadline.after(None)
    if len(detected) == 0:
        return []

    # The image's gradients are needed from the scoring on: the pool's threads make them meanwhile.
    pending_gradient = None if image_gradient is not None else run_beside(lambda: image_gradients(image))
    start = time.perf_counter()
    model_points = corners.control_points(settings.spacing)
    rules = settings.match_rules()
    # Everything up to the refined clusters depends on these settings alone, not on the budgets.
    cluster_key = replace(settings, max_refined=0, max_scored=0, image_refine_top=0)
    known = clusters.pools(cluster_key) if clusters is not None else None
    if known is not None:
        hypotheses, pools = known
    else:
        seeds = seed_corners(corners, settings.seed_min_convex_edges)
        hypotheses = all_hypotheses(corners.apex[seeds], corners.axes[seeds], settings.spacing, detected, camera,
                                    settings.orders)  # fmt: skip
        hypotheses = replace(hypotheses, corner=seeds[hypotheses.corner])
        times.pnp += time.perf_counter() - start

        start = time.perf_counter()
        pools = []
        all_matches = match_detections(hypotheses, model_points, corners.outward, detected, camera, rules,
                                       settings.orders, detection_weights)  # fmt: skip
        for rule, matches in zip(rules, all_matches, strict=True):
            inliers = matches.inliers(rule.tolerance)
            counts = inliers.sum(axis=1)
            # Ties in inliers are broken by the mean error, so the most precise pose leads a cluster.
            mean_error = np.where(inliers, matches.error, 0).sum(axis=1) / np.maximum(counts, 1)
            priority = counts - 0.5 * mean_error
            keep = np.flatnonzero(counts >= settings.min_inliers)
            keep = keep[np.argsort(-priority[keep], kind="stable")][: settings.max_clustered]
            pools.append((rule, keep, priority))
        if clusters is not None:
            clusters.add_pools(cluster_key, hypotheses, pools)
        times.inliers += time.perf_counter() - start
    times.counts["hypotheses"] = len(hypotheses)
    if all(len(keep) == 0 for _, keep, _ in pools):
        return []

    start = time.perf_counter()
    diameter = model.diameter

    def refine_pool(index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        rule, keep, priority = pools[index]
        starts = keep[cluster_poses(
            hypotheses.R[keep],
            hypotheses.t[keep],
            priority[keep],
            np.radians(settings.cluster_angle_deg),
            settings.cluster_distance * diameter,
            max(1, settings.max_refined // len(rules)),
        )]  # fmt: skip
        # Each cluster is refined on its own: those an earlier search refined are taken as they are.
        before = clusters.refined(cluster_key, index) if clusters is not None else None
        reused = 0 if before is None else min(len(before.starts), len(starts))
        if reused and not np.array_equal(before.starts[:reused], starts[:reused]):
            reused = 0
        R, t = _refine_hypotheses(hypotheses.take(starts[reused:]), rule, settings, model_points, corners, detected,
                                  camera, detection_weights)  # fmt: skip
        if reused:
            R, t = np.concatenate([before.R[:reused], R]), np.concatenate([before.t[:reused], t])
        if clusters is not None:
            clusters.add_refined(cluster_key, index, RefinedClusters(starts, R, t))
        return starts, R, t, reused

    rotations, translations, sources = [], [], []
    for starts, R, t, reused in thread_map(refine_pool, [k for k, pool in enumerate(pools) if len(pool[1])]):
        if reused:
            times.counts["clusters reused"] = times.counts.get("clusters reused", 0) + reused
        # The starts stay candidates beside their refinements (as in LO-RANSAC): where false
        # detections outnumber true ones, refining on all inliers can drag an exact pose away.
        rotations += [R, hypotheses.R[starts]]
        translations += [t, hypotheses.t[starts]]
        sources += [starts, starts]
    refined = hypotheses.take(np.concatenate(sources))
    refined = Hypotheses(np.concatenate(rotations), np.concatenate(translations), refined.corner, refined.detection,
                         refined.sigma)  # fmt: skip
    final_rule = rules[-1]
    rule_matches = match_detections(refined, model_points, corners.outward, detected, camera, rules, settings.orders,
                                    detection_weights)  # fmt: skip
    refined_matches = rule_matches[-1]
    refined_inliers = refined_matches.inliers(final_rule.tolerance)
    refined_counts = refined_inliers.sum(axis=1)
    support = np.stack([matches.support(rule.tolerance) for rule, matches in zip(rules, rule_matches, strict=True)])
    # Drop poses behind the camera or whose model centre projects outside the image.
    lo, hi = model.bounding_box
    centres = refined.R @ ((lo + hi) / 2) + refined.t
    centre_depth = np.maximum(centres[:, 2], 1e-6)
    u = centres[:, 0] / centre_depth * camera.fx + camera.cx
    v = centres[:, 1] / centre_depth * camera.fy + camera.cy
    valid = (centres[:, 2] > diameter) & (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
    valid &= refined_counts >= settings.min_inliers
    candidates = np.flatnonzero(valid)
    # Each rule nominates its best poses in turn: where false detections crowd the object, the
    # apex-led rule finds many chance inliers for wrong poses, the 7-point rule far fewer.
    rank = np.argsort(np.argsort(-support[:, candidates], axis=1, kind="stable"), axis=1, kind="stable")
    # Refinement brings many hypotheses to one pose: score each pose once, so that the budget
    # reaches the poses of other instances, which explain fewer corners.
    candidates = candidates[
        cluster_poses(refined.R[candidates], refined.t[candidates], -rank.min(axis=0).astype(float),
                      np.radians(settings.cluster_angle_deg), settings.cluster_distance * diameter)
    ]  # fmt: skip
    candidates = candidates[: settings.max_scored]
    times.refinement += time.perf_counter() - start
    times.counts["clusters"] = len(refined)
    times.counts["scored"] = len(candidates)
    if len(candidates) == 0:
        return []

    start = time.perf_counter()
    poses = Pose.many(refined.R[candidates], refined.t[candidates])
    scoring_model = model.simplified(settings.score_mesh_cell * diameter)
    gradient = image_gradient if pending_gradient is None else pending_gradient.result()
    scores, masks, windows, agreement = score_poses_with_depth(
        scoring_model, poses, image, camera, settings.score_crop, settings.orientation_score, gradient, depth,
        depth_settings.tolerance, depth_settings.min_seen,
    )  # fmt: skip
    # Rank by the image score, discounted for poses that explain fewer corners than the best
    # (by the rule kindest to them): between an object's pose and a near-symmetric one, the
    # image barely differs.
    shares = support[:, candidates] / np.maximum(support[:, candidates].max(axis=1, keepdims=True), 1e-12)
    discount = np.sqrt(shares.max(axis=0))
    separation = separations(image, masks, windows, settings.score_crop)
    agreement = np.ones(len(poses)) if agreement is None else agreement
    exponent = depth_settings.exponent if depth is not None else 0.0
    if depth is not None and depth_settings.align_scored:
        # Nearly right poses score low on every count until aligned (cornet.pose.scored_alignment):
        # each is replaced by its alignment where that one ranks higher.
        aligned = align_scored(scoring_model, poses, windows, settings.score_crop, depth, camera,
                               depth_settings.icp_start_distance, depth_settings.icp_end_fraction
                               * depth_settings.tolerance)  # fmt: skip
        aligned_scores, aligned_masks, aligned_windows, aligned_agreement = score_poses_with_depth(
            scoring_model, aligned, image, camera, settings.score_crop, settings.orientation_score, gradient, depth,
            depth_settings.tolerance, depth_settings.min_seen,
        )  # fmt: skip
        aligned_separation = separations(image, aligned_masks, aligned_windows, settings.score_crop)
        before = scores * separation**settings.separation_exponent * agreement**exponent
        after = aligned_scores * aligned_separation**settings.separation_exponent * aligned_agreement**exponent
        better = np.flatnonzero(after > before)
        times.counts["aligned"] = times.counts.get("aligned", 0) + len(better)
        for k in better:
            poses[k] = aligned[k]
        scores[better], masks[better] = aligned_scores[better], aligned_masks[better]
        separation[better], agreement[better] = aligned_separation[better], aligned_agreement[better]
        windows = windows.replaced(better, aligned_windows)

    def ranked() -> np.ndarray:
        return scores * discount * separation**settings.separation_exponent * agreement**exponent

    # The separation peaks sharply at the outline: a pose 10% of the diameter off, which the
    # image's refinement brings home, separates hardly better than a wrong one. So the poses
    # refined against the image are chosen without it, and the results ranked with it.
    ranking = scores * discount * agreement**exponent
    times.scoring += time.perf_counter() - start

    start = time.perf_counter()
    full_masks = masks_in_image(masks, windows, camera)
    out_of_time = deadline.passed()
    refined_count = 0 if out_of_time else settings.image_refine_top
    top = _distinct_best(poses, ranking, refined_count, settings.cluster_angle_deg,
                         settings.cluster_distance * diameter)  # fmt: skip

    def evidence_of(k: int) -> CornerEvidence:
        inliers = refined_inliers[candidates[k]]
        members = np.flatnonzero(inliers)
        relabelled = np.stack(settings.orders)[refined_matches.sigma[candidates[k], members]]  # (M, 7)
        matched = model_points[refined_matches.corner[candidates[k], members]]
        return CornerEvidence(corners, detected[:, 0], inliers, matched, detected[members[:, None], relabelled])

    if len(top):
        refined_poses, scores[top], replaced, refined_masks, refined_windows = refine_where_better(
            model, [poses[k] for k in top], scores[top], image, gradient, camera, settings.image_refine,
            settings.score_crop, settings.orientation_score, [evidence_of(k) for k in top], scoring_model, memo,
        )  # fmt: skip
        for k, pose in zip(top, refined_poses, strict=True):
            poses[k] = pose
        if replaced.any():  # their silhouettes, for the suppression below
            kept = np.flatnonzero(replaced)
            full_masks[top[kept]] = masks_in_image(refined_masks[kept], refined_windows.take(kept), camera)
            separation[top[kept]] = separations(image, refined_masks[kept], refined_windows.take(kept),
                                                settings.score_crop)  # fmt: skip
            if depth is not None:  # refine_where_better scored them without the depth
                agreement[top[kept]] = window_agreements(scoring_model, [poses[k] for k in top[kept]],
                                                         refined_windows.take(kept), settings.score_crop, depth,
                                                         depth_settings)  # fmt: skip
    ranking = ranked()
    times.image_refinement += time.perf_counter() - start

    start = time.perf_counter()
    fit = None
    if settings.tie_margin is not None:
        sigma = settings.image_refine.corner_noise_px[0]

        def fit(k: int) -> float:
            return apex_cost(corners, detected[:, 0], poses[k], camera, sigma)

    chosen = _one_per_instance(ranking, full_masks, settings, fit)
    times.scoring += time.perf_counter() - start

    start = time.perf_counter()
    out_of_time = out_of_time or deadline.passed()
    if out_of_time:
        times.stop = "time budget"
    restarted = [] if out_of_time else chosen[: settings.depth_restart_top]
    if restarted and settings.depth_restarts and settings.separation_exponent:
        # A pose too far in depth, which the restarts bring home, separates the colours poorly
        # and may rank below a wrong one: the best ranked without the separation restart too.
        plain = _one_per_instance(scores * discount * agreement**exponent, full_masks, settings, fit)
        plain = plain[: settings.depth_restart_top]
        restarted += [k for k in plain if k not in restarted]
    if restarted and settings.depth_restarts and settings.depth_restart_per_instance > 1:
        members = [j for k in restarted for j in _instance_members(k, poses, ranking, full_masks, settings, diameter)]
        restarted = list(dict.fromkeys(restarted + members))
    if restarted and settings.depth_restarts:
        moved_poses, scores[restarted], moved = restart_in_depth(
            model, [poses[k] for k in restarted], scores[restarted], image, gradient, camera,
            settings.depth_restarts, settings.image_refine, settings.score_crop, settings.orientation_score,
            [evidence_of(k) for k in restarted], scoring_model, settings.tie_margin or 0.0,
            settings.cluster_distance * diameter, memo,
        )  # fmt: skip
        for k, pose in zip(restarted, moved_poses, strict=True):
            poses[k] = pose
        if moved.any():
            again = [k for k, m in zip(restarted, moved, strict=True) if m]
            _, moved_masks, moved_windows, moved_agreement = score_poses_with_depth(
                scoring_model, [poses[k] for k in again], image, camera, settings.score_crop,
                settings.orientation_score, gradient, depth, depth_settings.tolerance, depth_settings.min_seen,
            )  # fmt: skip
            separation[again] = separations(image, moved_masks, moved_windows, settings.score_crop)
            full_masks[again] = masks_in_image(moved_masks, moved_windows, camera)
            if moved_agreement is not None:
                agreement[again] = moved_agreement
        ranking = ranked()
        chosen = _one_per_instance(ranking, full_masks, settings, fit)
    times.depth_restart += time.perf_counter() - start

    results = []
    for k in chosen:
        h = candidates[k]
        members = np.flatnonzero(refined_inliers[h])
        results.append(
            PoseHypothesis(
                poses[k],
                float(scores[k]),
                float(separation[k]),
                float(ranking[k]),
                len(members),
                members,
                refined_matches.corner[h, members],
                depth_agreement=float(agreement[k]) if depth is not None else None,
                support=float(discount[k]),
            )
        )
    return results
