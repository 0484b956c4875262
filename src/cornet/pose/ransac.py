"""The RANSAC-like search of CorNet (Algorithm 1): every CAD corner × every detection ×
{I, Σ1, Σ2} gives a pose by PnP on 7 correspondences; a pose's inliers are the detections
that some CAD corner, under some relabelling, reprojects onto; poses with enough inliers
are refined on all their inlier correspondences. The relabellings tried (``orders``) are the
three cyclic ones, or all six (``cornet.corners.ALL_ORDERS``) for a detector that may label a
corner in a mirrored order; ``sigma`` indexes them.

Everything after the PnP calls is vectorised over hypotheses.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from cornet.corners import PERMUTATIONS
from cornet.geometry import Camera, project_posed, twist_jacobian
from cornet.threads import get_threads, split, thread_map

_CHUNK = 1024  # hypotheses matched at once: bounds memory to about CHUNK × C × D numbers
_CLUSTER_BLOCK = 64  # poses clustered at once: a (B, B) table, and few wasted when the limit is met


@dataclass(frozen=True)
class Hypotheses:
    """Poses (H,) with what produced them.

    Attributes:
        R: (H, 3, 3); t: (H, 3) mm, model to camera.
        corner: (H,) CAD corner index; detection: (H,) detection index; sigma: (H,) index of
            the relabelling of the detection (0, 1, 2: I, Σ1, Σ2; 3–5: mirrored).
    """

    R: np.ndarray
    t: np.ndarray
    corner: np.ndarray
    detection: np.ndarray
    sigma: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    def take(self, index: np.ndarray) -> Hypotheses:
        return Hypotheses(self.R[index], self.t[index], self.corner[index], self.detection[index], self.sigma[index])


def canonical_control_points(spacing: float) -> np.ndarray:
    """(7, 3) control points of a corner in its own frame: 0, +s e_k, −s e_k."""
    eye = spacing * np.eye(3)
    return np.concatenate([np.zeros((1, 3)), eye, -eye])


def solve_pnp(
    object_points: np.ndarray, image_points: np.ndarray, camera: Camera
) -> tuple[np.ndarray, np.ndarray] | None:
    """SQPnP; (R (3, 3), t (3,)) or None when it fails."""
    ok, rvec, tvec = cv2.solvePnP(
        np.ascontiguousarray(object_points, dtype=np.float64),
        np.ascontiguousarray(image_points, dtype=np.float64),
        camera.K,
        None,
        flags=cv2.SOLVEPNP_SQPNP,
    )
    if not ok or not np.all(np.isfinite(tvec)):
        return None
    return cv2.Rodrigues(rvec)[0], tvec.ravel()


def all_hypotheses(
    apex: np.ndarray,
    axes: np.ndarray,
    spacing: float,
    detected: np.ndarray,
    camera: Camera,
    orders: tuple[np.ndarray, ...] = PERMUTATIONS,
) -> Hypotheses:
    """The pose of every (CAD corner, detection, relabelling in ``orders``).

    All corners share one shape in their own frames (control points 0 and ±s along three
    orthonormal axes), so PnP runs once per (detection, permutation) for the corner's pose
    (R_c, t_c) in the camera; the object's pose for CAD corner i, with apex p and axes A
    (rows), is R = R_c A, t = t_c − R p: the answer PnP on corner i's own 7 points gives,
    for a C-th of the cost.

    Args:
        apex: (C, 3) and axes: (C, 3, 3) of the CAD corners (model frame).
        spacing: control-point spacing s (mm).
        detected: (D, 7, 2) detected control points (pixels).
    """
    canonical = canonical_control_points(spacing)
    rotations, translations, corners, detections, sigmas = [], [], [], [], []
    count = len(apex)
    for j in range(len(detected)):
        for s, permutation in enumerate(orders):
            solved = solve_pnp(canonical, detected[j][permutation], camera)
            if solved is None or solved[1][2] <= 0:
                continue
            R_c, t_c = solved
            R = R_c @ axes  # (C, 3, 3)
            rotations.append(R)
            translations.append(t_c - np.einsum("cij,cj->ci", R, apex))
            corners.append(np.arange(count))
            detections.append(np.full(count, j))
            sigmas.append(np.full(count, s))
    if not rotations:
        return Hypotheses(np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros(0, int), np.zeros(0, int), np.zeros(0, int))
    return Hypotheses(
        np.concatenate(rotations),
        np.concatenate(translations),
        np.concatenate(corners),
        np.concatenate(detections),
        np.concatenate(sigmas),
    )


@dataclass(frozen=True)
class Matches:
    """For each hypothesis (H) and detection (D): the best (corner, sigma) and its error."""

    error: np.ndarray  # (H, D) mean 7-point reprojection error relative to the detection's size
    corner: np.ndarray  # (H, D)
    sigma: np.ndarray  # (H, D)

    def inliers(self, tolerance: float) -> np.ndarray:
        """(H, D) bool: detection explained by the pose."""
        return self.error < tolerance

    def support(self, tolerance: float) -> np.ndarray:
        """(H,) inliers weighed by how well they fit, Σ max(0, 1 − (error / tolerance)²) (MSAC's
        truncated quadratic, turned into a score): chance matches near the tolerance count little."""
        return np.clip(1.0 - (self.error / tolerance) ** 2, 0.0, None).sum(axis=1)


@dataclass(frozen=True)
class MatchRule:
    """When a detection is explained by a CAD corner under a pose.

    The error of a (corner, detection) pair is relative to the detection's size (the mean
    distance of M1..M6 to M0): with ``arm_factor`` None, the weighted mean distance of the 7
    points (the apex counting ``apex_weight`` times, the others once), minimised over
    the relabellings; with an ``arm_factor`` f, max(apex distance, f × mean distance of the six
    other points under the best relabelling): the apex must be close, the arms only
    roughly right (a detector's arms are several times less precise than its apexes). The
    pair is an inlier when its error is below ``tolerance``.
    """

    tolerance: float
    apex_weight: float = 1.0
    arm_factor: float | None = None

    @property
    def reach(self) -> float:
        """× size: the farthest apex distance that can pass (the 7-point rule can pass a far
        apex on its arms; the apex-led rule cannot)."""
        return (2.0 if self.arm_factor is None else 1.0) * self.tolerance

    def with_tolerance(self, tolerance: float) -> MatchRule:
        return MatchRule(tolerance, self.apex_weight, self.arm_factor)


def match_detections(
    hypotheses: Hypotheses,
    model_points: np.ndarray,
    facing: np.ndarray | None,
    detected: np.ndarray,
    camera: Camera,
    rules: list[MatchRule],
    orders: tuple[np.ndarray, ...] = PERMUTATIONS,
    detection_weights: np.ndarray | None = None,
) -> list[Matches]:
    """Reproject every CAD corner under every hypothesis and match it to the detections, by
    each rule (one projection shared by all). Pairs whose apexes are further apart than a
    rule's reach are not compared. A detection's errors are divided by its weight, where
    given: a detection weighed 0.5 must fit twice as closely to count as an inlier, and
    supports its pose less.

    Args:
        model_points: (C, 7, 3) CAD control points.
        facing: (C, 3) outward directions of the corners (model frame), or None; a corner
            facing away from the camera under a pose cannot match.
        detected: (D, 7, 2).
        orders: the relabellings of a detection tried.
        detection_weights: (D,) in (0, 1], or None (all 1).

    Returns:
        one :class:`Matches` per rule.
    """
    H, D = len(hypotheses), len(detected)
    outputs = [Matches(np.full((H, D), np.inf), np.zeros((H, D), int), np.zeros((H, D), int)) for _ in rules]
    if H == 0 or D == 0:
        return outputs
    size = np.maximum(np.linalg.norm(detected[:, 1:] - detected[:, :1], axis=2).mean(axis=1), 1.0)
    # float32: a pixel's ten-thousandth is far below any tolerance, and half the bytes. Every
    # relabelling keeps the apex, so the apexes once and the six arm points under each.
    apexes = detected[:, 0].astype(np.float32)  # (D, 2)
    arms = np.ascontiguousarray(detected[:, np.stack(orders)[:, 1:]], dtype=np.float32)  # (D, O, 6, 2)

    def match(rows: slice) -> None:  # each chunk writes its own rows of the outputs
        chunk = [Matches(m.error[rows], m.corner[rows], m.sigma[rows]) for m in outputs]
        _match_chunk(
            hypotheses.R[rows], hypotheses.t[rows], model_points, facing, apexes, arms, size, camera, rules, chunk
        )  # fmt: skip

    threads = get_threads()
    thread_map(match, split(H, threads * -(-H // (_CHUNK * threads))))  # chunks of at most _CHUNK, evenly
    if detection_weights is not None:
        for matches in outputs:
            matches.error[:] /= np.asarray(detection_weights, matches.error.dtype)[None, :]
    return outputs


def point_weights(apex_weight: float) -> np.ndarray:
    """(7,) weights of the control points, summing to 1: the apex ``apex_weight``, others 1."""
    weights = np.ones(7)
    weights[0] = apex_weight
    return weights / weights.sum()


def _match_chunk(R, t, model_points, facing, apexes, arms, size, camera, rules, outputs) -> None:
    """:func:`match_detections` for a slice of hypotheses, written into views of its outputs;
    ``apexes`` (D, 2) of the detections, their ``arms`` (D, O, 6, 2) under each relabelling."""
    K = camera.K
    # Apexes first (float32, squared distances): most (hypothesis, corner) pairs are far
    # from every detection and never reach the 7-point comparison.
    apex_cam = (np.matmul(R, model_points[:, 0].T).transpose(0, 2, 1) + t[:, None, :]).astype(np.float32)
    z = np.maximum(apex_cam[..., 2], 1e-6)
    u = (K[0, 0] * apex_cam[..., 0] + K[0, 1] * apex_cam[..., 1]) / z + K[0, 2]
    v = K[1, 1] * apex_cam[..., 1] / z + K[1, 2]
    usable = apex_cam[..., 2] > 1.0
    if facing is not None:
        outward = np.matmul(R, facing.T).transpose(0, 2, 1).astype(np.float32)
        usable &= np.sum(outward * -apex_cam, axis=2) > 0
    h, c, d = _close_pairs(u, v, usable, apexes, max(rule.reach for rule in rules) * size)
    if len(h) == 0:
        return
    # Pairs come grouped by projected apex, and one is near several detections: project each once.
    first = np.ones(len(h), bool)
    first[1:] = (h[1:] != h[:-1]) | (c[1:] != c[:-1])
    group = np.cumsum(first) - 1
    projected, points = project_posed(R[h[first]], t[h[first]], model_points[c[first]], K)  # (U, 7, 2), (U, 7, 3)
    projected, valid = projected.astype(np.float32)[group], np.all(points[..., 2] > 1.0, axis=1)[group]
    # The apex's distance once; the best relabelling, whose six arm points lie nearest in sum,
    # is the same for every rule.
    apex_offset = apexes[d] - projected[:, 0]  # (P, 2)
    apex_distance = np.sqrt(apex_offset[:, 0] ** 2 + apex_offset[:, 1] ** 2)  # (P,)
    offsets = np.take(arms, d, axis=0)  # (P, O, 6, 2); take: a row copy, not fancy indexing's
    offsets -= projected[:, None, 1:]
    arm_sum = np.sqrt(offsets[..., 0] ** 2 + offsets[..., 1] ** 2).sum(axis=2)  # (P, O)
    sigma = np.argmin(arm_sum, axis=1)
    arm_sum = arm_sum[np.arange(len(h)), sigma]
    for rule, out in zip(rules, outputs, strict=True):
        if rule.arm_factor is None:
            weights = point_weights(rule.apex_weight)
            best = weights[0] * apex_distance + weights[1] * arm_sum
        else:
            best = np.maximum(apex_distance, rule.arm_factor / 6 * arm_sum)
        within = np.flatnonzero(valid & (apex_distance < rule.reach * size[d]))
        relative = best[within] / size[d[within]]
        ho, do, chosen = _best_per_pair(h[within], d[within], relative, len(size))
        out.error[ho, do] = relative[chosen]
        out.corner[ho, do] = c[within[chosen]]
        out.sigma[ho, do] = sigma[within[chosen]]


def _best_per_pair(h: np.ndarray, d: np.ndarray, error: np.ndarray, count: int) -> tuple:
    """(h, d, k): for each (hypothesis h, detection d) among the (P,) pairs, the pair k of least
    ``error``, the first of equal ones; ``count`` detections. One stable sort of integer keys,
    which come in runs of one hypothesis, where a sort by (key, error) sorts the floats too."""
    key = h.astype(np.int64) * count + d
    if len(key) == 0:
        return key, key, key
    order = np.argsort(key, kind="stable")
    key, error = key[order], error[order]
    starts = np.r_[True, key[1:] != key[:-1]]
    group = np.cumsum(starts) - 1
    at_least = np.flatnonzero(error == np.minimum.reduceat(error, np.flatnonzero(starts))[group])
    first = at_least[np.r_[True, group[at_least[1:]] != group[at_least[:-1]]]]  # each group's first
    ho, do = np.divmod(key[first], count)
    return ho, do, order[first]


def _close_pairs(
    u: np.ndarray, v: np.ndarray, usable: np.ndarray, apexes: np.ndarray, radius: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(h, c, d) where projected apex (u, v)[h, c] is within radius[d] of detected apex d,
    the pairs of one (h, c) next to each other.

    A grid of cells as large as the largest radius, over the detections' extent (with a
    margin of one cell): a projected apex is compared only with the detections of its own and
    the 8 neighbouring cells, which each cell lists once (a run of a table sorted by cell).
    """
    cell = float(radius.max())
    origin = apexes.min(axis=0) - cell
    columns, rows = (np.ceil((apexes.max(axis=0) + cell - origin) / cell).astype(int) + 1).tolist()
    stride = rows + 2  # cells are numbered column × stride + row, the margin included
    dx = np.floor((apexes[:, 0] - origin[0]) / cell).astype(int) + 1
    dy = np.floor((apexes[:, 1] - origin[1]) / cell).astype(int) + 1
    around = np.array([a * stride + b for a in (-1, 0, 1) for b in (-1, 0, 1)])
    near_cells = ((dx * stride + dy)[:, None] + around[None]).ravel()  # (D × 9,): the cells each detection is near
    by_cell = np.argsort(near_cells, kind="stable")
    near_detections = by_cell // 9  # the detections near each cell, cell after cell
    near_count = np.bincount(near_cells, minlength=(columns + 2) * stride)
    near_first = np.cumsum(near_count) - near_count

    px = np.floor((u - origin[0]) / cell)
    py = np.floor((v - origin[1]) / cell)
    inside = usable & (px >= 0) & (px < columns) & (py >= 0) & (py < rows)
    hs, cs = np.nonzero(inside)
    home = (px[hs, cs].astype(int) + 1) * stride + py[hs, cs].astype(int) + 1
    counts = near_count[home]
    point = np.repeat(np.arange(len(home)), counts)  # the projected apex of each pair
    rank = np.arange(len(point)) - (np.cumsum(counts) - counts)[point]
    d = near_detections[near_first[home][point] + rank]
    apex_u, apex_v = u[hs, cs], v[hs, cs]
    near = (apex_u[point] - apexes[:, 0][d]) ** 2 + (apex_v[point] - apexes[:, 1][d]) ** 2 < (radius**2)[d]
    point, d = point[near], d[near]
    return hs[point], cs[point], d


def refine_poses(
    R: np.ndarray,
    t: np.ndarray,
    object_points: np.ndarray,
    image_points: np.ndarray,
    weights: np.ndarray,
    camera: Camera,
    iterations: int = 10,
) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg–Marquardt on the weighted squared reprojection errors of many poses at once.

    Each pose has its own points; a weight of 0 leaves a point out (padding). A step is
    taken where it lowers that pose's cost, and its damping falls; elsewhere the damping
    rises and the pose stays. A pose stops once a step gains less than a millionth of its
    cost, or its damping has risen to 1e4.

    Args:
        R: (H, 3, 3); t: (H, 3), model to camera.
        object_points: (H, M, 3) model frame; image_points: (H, M, 2) pixels.
        weights: (H, M) ≥ 0.

    Returns:
        R (H, 3, 3) and t (H, 3), refined.
    """
    R, t = np.array(R, dtype=np.float64), np.array(t, dtype=np.float64)
    X = np.asarray(object_points, dtype=np.float64)
    y = np.asarray(image_points, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    if len(R) == 0:
        return R, t
    K = camera.K

    def residuals(R: np.ndarray, t: np.ndarray, X: np.ndarray, y: np.ndarray, w: np.ndarray) -> tuple:
        uv, p = project_posed(R, t, X, K)
        r = uv - y
        return r, p, np.sum(w * np.sum(r**2, axis=-1), axis=1)

    r, p, cost = residuals(R, t, X, y, w)
    damping = np.full(len(R), 1e-3)
    active = np.arange(len(R))
    for _ in range(iterations):
        if len(active) == 0:
            break
        Xa, ya, wa, pa = X[active], y[active], w[active], p[active]
        # Turns about the points' weighted centre (camera frame), as in image_refine: rotation
        # and translation stay apart, so one damping suits both.
        centre = np.sum(wa[..., None] * pa, axis=1) / np.maximum(wa.sum(axis=1), 1e-12)[:, None]
        J = twist_jacobian(pa, pa - centre[:, None, :], K).reshape(len(active), 6, -1)  # (A, 6, 2M)
        Jw = J * np.concatenate([wa, wa], axis=1)[:, None, :]
        normal = Jw @ J.transpose(0, 2, 1)
        gradient = (Jw @ r[active].transpose(0, 2, 1).reshape(len(active), -1, 1))[..., 0]
        diagonal = np.einsum("hii->hi", normal)
        system = normal + (damping[active, None] * diagonal + 1e-9)[:, :, None] * np.eye(6)
        delta = -np.linalg.solve(system, gradient[..., None])[..., 0]
        turn = Rotation.from_rotvec(delta[:, :3]).as_matrix()
        R_new = turn @ R[active]
        t_new = np.einsum("hij,hj->hi", turn, t[active] - centre) + centre + delta[:, 3:]
        r_new, p_new, cost_new = residuals(R_new, t_new, Xa, ya, wa)
        better = cost_new < cost[active]
        settled = np.where(better, cost[active] - cost_new <= 1e-6 * cost[active], damping[active] >= 1e4)
        moved = active[better]
        R[moved], t[moved], r[moved], p[moved], cost[moved] = (
            R_new[better], t_new[better], r_new[better], p_new[better], cost_new[better]
        )  # fmt: skip
        damping[active] = np.where(better, damping[active] / 10, damping[active] * 10)
        active = active[~settled]
    return R, t


def cluster_poses(
    R: np.ndarray,
    t: np.ndarray,
    priority: np.ndarray,
    angle: float,
    distance: float,
    limit: int | None = None,
) -> np.ndarray:
    """Greedy clustering: representatives' indices by decreasing ``priority``; a pose within
    ``angle`` radians and ``distance`` mm of a representative joins it. Stops after
    ``limit`` representatives."""
    order = np.argsort(-priority, kind="stable")
    flat = R.reshape(len(R), 9)
    # The representatives' rotations and translations, kept contiguous.
    rep_R, rep_t = np.empty((len(order), 9)), np.empty((len(order), 3))
    chosen = np.zeros(len(order), int)
    count = 0
    trace_limit = 2 * np.cos(angle) + 1  # trace(Ra^T Rb) = sum(Ra * Rb) = 1 + 2 cos(angle)

    def near(poses: np.ndarray, rotations: np.ndarray, translations: np.ndarray) -> np.ndarray:
        turn = flat[poses] @ rotations.T > trace_limit  # (P, Q)
        return turn & (np.sum((t[poses][:, None] - translations[None]) ** 2, axis=2) < distance**2)

    # Poses in blocks, each block compared at once with the representatives chosen before it
    # and with itself; the greedy pass within a block then only reads that table.
    for start in range(0, len(order), _CLUSTER_BLOCK):
        block = order[start : start + _CLUSTER_BLOCK]
        if count:
            block = block[~near(block, rep_R[:count], rep_t[:count]).any(axis=1)]
        among = near(block, flat[block], t[block])  # (B, B)
        taken = np.zeros(len(block), bool)
        for i, k in enumerate(block):
            if (among[i] & taken).any():
                continue
            taken[i] = True
            chosen[count], rep_R[count], rep_t[count] = k, flat[k], t[k]
            count += 1
            if limit is not None and count >= limit:
                return chosen[:count]
    return chosen[:count]
