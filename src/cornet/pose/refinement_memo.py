"""What the first search of an image made, for the searches after it: refinements against the
image by their start, and the hypotheses and clusters of a search of other budgets.

The searches of one object in one image (``PoseSettings.searches``: the cheap one, the cyclic
orders, the mirrored ones too) reach many of the same poses, and refining a pose against the
image's edges is the largest cost of a search (about half of it). A search's refinement of a
start within ``within`` of one refined before (the refinement's own ``merge_within``: poses
that close follow one another to one end anyway) is taken from here instead of being made
again. Only the refinement is taken; whether its end is kept stays each search's decision,
made from its own corners (``image_refine.best_allowed``).

The cheap search and the full one under the same orders differ in their budgets alone: the
later one takes the earlier one's hypotheses, pools and clusters refined on the corners
(``ClusterMemo``) and refines only the clusters its larger budget adds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cornet.geometry import Pose
from cornet.pose.score import ScoreWindows


@dataclass(frozen=True)
class Refinement:
    """Where one start's refinement stood at the end of each pass of the rounds (P,) and how
    those ends scored: scores (P,), crop masks (P, h, w) and windows (P,) as ``score_poses``
    gives them."""

    ends: list[Pose]
    scores: np.ndarray
    masks: np.ndarray
    windows: ScoreWindows


class RefinementMemo:
    """The refinements made so far against one image, by start pose and by what else they
    depend on (``key``: the refinement's settings, the scoring crop and orientation)."""

    def __init__(self, within: tuple[float, float] | None) -> None:
        # None (no merging in the refinement): only a start met again to a nanometre is the same.
        degrees, mm = within if within is not None else (1e-9, 1e-6)
        self._cos_within, self._mm_within = np.cos(np.radians(degrees)), mm
        self._entries: dict[object, tuple[list[np.ndarray], list[np.ndarray], list[Refinement]]] = {}
        self.hits = 0

    def find(self, key: object, start: Pose) -> Refinement | None:
        """The refinement of a start within reach of ``start`` under ``key``, or None."""
        if key not in self._entries:
            return None
        rotations, translations, refinements = self._entries[key]
        R, t = np.stack(rotations), np.stack(translations)  # (M, 3, 3), (M, 3)
        cos_angle = (np.einsum("mij,ij->m", R, start.R) - 1.0) / 2.0  # trace(Rᵀ R_start)
        near = (cos_angle >= self._cos_within) & (np.linalg.norm(t - start.t, axis=1) <= self._mm_within)
        if not near.any():
            return None
        self.hits += 1
        return refinements[int(np.flatnonzero(near)[0])]

    def add(self, key: object, start: Pose, refinement: Refinement) -> None:
        rotations, translations, refinements = self._entries.setdefault(key, ([], [], []))
        rotations.append(start.R)
        translations.append(start.t)
        refinements.append(refinement)


@dataclass(frozen=True)
class RefinedClusters:
    """A pool's clusters refined on the corners: the hypotheses' indices (C,), in the order the
    clustering chose them, and their refined rotations (C, 3, 3) and translations (C, 3)."""

    starts: np.ndarray
    R: np.ndarray
    t: np.ndarray


class ClusterMemo:
    """What the first steps of a search of one image made, for a later search whose settings
    differ only in its budgets (``key``): its hypotheses and pools, and each pool's clusters
    refined on the corners. The clustering is greedy, so a larger budget's clusters begin with
    a smaller one's; only those past them are refined again."""

    def __init__(self) -> None:
        self._pools: dict[object, tuple] = {}
        self._refined: dict[tuple[object, int], RefinedClusters] = {}
        self.hits = 0

    def pools(self, key: object) -> tuple | None:
        """(hypotheses, pools) of an earlier search under ``key``, or None."""
        found = self._pools.get(key)
        self.hits += found is not None
        return found

    def add_pools(self, key: object, hypotheses, pools) -> None:
        self._pools[key] = (hypotheses, pools)

    def refined(self, key: object, pool: int) -> RefinedClusters | None:
        return self._refined.get((key, pool))

    def add_refined(self, key: object, pool: int, clusters: RefinedClusters) -> None:
        known = self._refined.get((key, pool))
        if known is None or len(clusters.starts) > len(known.starts):
            self._refined[(key, pool)] = clusters
