"""Rotational symmetries of a CAD model, found from its geometry.

A rotation about an axis through the surface centroid is a symmetry when it maps the
surface onto itself: rotated surface samples lie on the surface, on average within
``tolerance`` × diameter (and nearly all within three times that). Candidate axes are the
principal axes of the surface's second moments; where two or three principal moments are
equal (any axis of that plane or space is principal), candidates are spread over the plane
or the sphere. An axis for which several unrelated angles all pass is continuous.

Results follow BOP's models_info.json: ``symmetries_discrete`` as 4×4 transforms (identity
left out), ``symmetries_continuous`` as {axis, offset} with offset a point on the axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize
from scipy.spatial import cKDTree

from cornet.geometry import axis_angle_to_matrix, rotation_angle
from cornet.mesh import CadModel

MAX_ORDER = 12
_CONTINUOUS_TEST_ANGLES_DEG = (17.0, 43.0, 101.0, 137.0)
_MAX_GROUP = 120


@dataclass(frozen=True)
class Symmetries:
    """The symmetry group of a model, in BOP's form (mm, model frame)."""

    discrete: list[np.ndarray] = field(default_factory=list)  # (4, 4) each, identity excluded
    continuous: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)  # (axis, offset)

    def to_bop(self) -> dict:
        out: dict = {}
        if self.discrete:
            out["symmetries_discrete"] = [np.round(T, 8).ravel().tolist() for T in self.discrete]
        if self.continuous:
            out["symmetries_continuous"] = [
                {"axis": np.round(a, 8).tolist(), "offset": np.round(o, 6).tolist()} for a, o in self.continuous
            ]
        return out


def surface_moments(model: CadModel) -> tuple[np.ndarray, np.ndarray]:
    """Exact area-weighted centroid (3,) and second-moment matrix (3, 3) of the surface."""
    tri = model.vertices[model.faces]
    areas = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    total = areas.sum()
    centroid = (areas[:, None] * tri.mean(axis=1)).sum(0) / total
    local = tri - centroid
    summed = local.sum(axis=1)
    # ∫ x xᵀ dA over a triangle = A / 12 · (Σ vᵢ vᵢᵀ + (Σ vᵢ)(Σ vᵢ)ᵀ)
    second = np.einsum("fvi,fvj->fij", local, local) + np.einsum("fi,fj->fij", summed, summed)
    moments = (areas[:, None, None] * second).sum(0) / (12.0 * total)
    return centroid, moments


def _fibonacci_sphere(count: int) -> np.ndarray:
    """``count`` nearly uniform directions on the upper hemisphere (axes are unsigned)."""
    i = np.arange(count) + 0.5
    z = 1.0 - i / count
    phi = math.pi * (3.0 - math.sqrt(5.0)) * i
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def _candidate_axes(moments: np.ndarray, equal: float = 0.03) -> np.ndarray:
    values, vectors = np.linalg.eigh(moments)
    axes = [vectors[:, k] for k in range(3)]
    close = [
        abs(values[a] - values[b]) <= equal * max(values[a], values[b], 1e-12) for a, b in ((0, 1), (1, 2), (0, 2))
    ]
    if all(close):
        axes.extend(_fibonacci_sphere(600))
    else:
        for (a, b), is_close in zip(((0, 1), (1, 2), (0, 2)), close, strict=True):
            if is_close:
                for angle in np.radians(np.arange(0.0, 180.0, 1.0)):
                    axes.append(math.cos(angle) * vectors[:, a] + math.sin(angle) * vectors[:, b])
    return np.array(axes)


class _SurfaceTest:
    """How far a rotation about the centroid moves the surface off itself."""

    def __init__(self, model: CadModel, tolerance: float, samples: int, seed: int) -> None:
        self.centroid, self.moments = surface_moments(model)
        self.tree = cKDTree(model.sample_points(5 * samples, seed=seed))
        self.points = model.sample_points(samples, seed=seed + 1) - self.centroid
        self.coarse = self.points[:: max(1, samples // 800)]
        self.limit = tolerance * model.diameter

    def error(self, R: np.ndarray, coarse: bool = False) -> tuple[float, float]:
        """(mean, 95th percentile) distance from the rotated samples to the surface."""
        points = self.coarse if coarse else self.points
        distances, _ = self.tree.query(points @ R.T + self.centroid)
        return float(distances.mean()), float(np.quantile(distances, 0.95))

    def passes(self, R: np.ndarray, coarse: bool = False) -> bool:
        mean, high = self.error(R, coarse)
        return mean < self.limit and high < 3 * self.limit

    def refine(self, axis: np.ndarray, angle: float) -> np.ndarray:
        """The axis near ``axis`` that best maps the surface onto itself by ``angle``."""
        u = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(axis, u)

        def tilted(p: np.ndarray) -> np.ndarray:
            a = axis + p[0] * u + p[1] * v
            return a / np.linalg.norm(a)

        result = minimize(
            lambda p: self.error(axis_angle_to_matrix(tilted(p), angle))[0],
            np.zeros(2),
            method="Nelder-Mead",
            options={
                "initial_simplex": [[0, 0], [0.02, 0], [0, 0.02]],
                "xatol": 1e-4,
                "fatol": 1e-4,
            },
        )
        return tilted(result.x)


def _near(axis: np.ndarray, axes: list[np.ndarray], degrees: float) -> bool:
    return any(abs(float(axis @ a)) > math.cos(math.radians(degrees)) for a in axes)


def find_symmetries(model: CadModel, tolerance: float = 0.01, samples: int = 4000, seed: int = 0) -> Symmetries:
    """The rotational symmetries of ``model``.

    Args:
        model: the CAD mesh.
        tolerance: mean surface deviation allowed, as a fraction of the diameter.
        samples: surface points tested per rotation.
        seed: for the surface sampling.
    """
    test = _SurfaceTest(model, tolerance, samples, seed)
    continuous_angles = [math.radians(d) for d in _CONTINUOUS_TEST_ANGLES_DEG]
    found: list[tuple[float, int, np.ndarray]] = []  # (error, order (0: continuous), axis)
    for axis in _candidate_axes(test.moments):
        axis = axis / np.linalg.norm(axis)
        if all(test.passes(axis_angle_to_matrix(axis, a), coarse=True) for a in continuous_angles):
            found.append((test.error(axis_angle_to_matrix(axis, continuous_angles[0]), True)[0], 0, axis))
            continue
        for order in range(MAX_ORDER, 1, -1):
            R = axis_angle_to_matrix(axis, 2 * math.pi / order)
            if test.passes(R, coarse=True):
                found.append((test.error(R, coarse=True)[0], order, axis))
                break

    # Near-identical candidate axes passing the same test are one axis: keep the best of
    # each, refine it, and confirm it on all samples.
    continuous: list[np.ndarray] = []
    generators: list[np.ndarray] = []
    kept: list[np.ndarray] = []
    for _, order, axis in sorted(found, key=lambda item: (item[1] != 0, item[0])):
        if _near(axis, kept, 5.0):
            continue
        kept.append(axis)
        if order == 0:
            axis = _nearest_principal_axis(axis, test.moments)
            if all(test.passes(axis_angle_to_matrix(axis, a)) for a in continuous_angles):
                continuous.append(axis)
            continue
        if continuous and (_near(axis, continuous, 5.0) or order != 2):
            continue  # rotations about a continuous axis are already in it
        axis = test.refine(axis, 2 * math.pi / order)
        R = axis_angle_to_matrix(axis, 2 * math.pi / order)
        if test.passes(R):
            generators.append(R)
    if continuous and generators:
        # With a continuous axis, one flip perpendicular to it generates all the others.
        generators = generators[:1]

    c = test.centroid
    discrete = []
    for R in _close_group(generators):
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = c - R @ c
        discrete.append(T)
    return Symmetries(discrete=discrete, continuous=[(_canonical_sign(a), c) for a in continuous])


def _nearest_principal_axis(axis: np.ndarray, moments: np.ndarray) -> np.ndarray:
    """A continuous symmetry axis is a principal axis: snap to the closest one."""
    _, vectors = np.linalg.eigh(moments)
    best = vectors[:, int(np.argmax(np.abs(vectors.T @ axis)))]
    return best if abs(float(best @ axis)) > math.cos(math.radians(5.0)) else axis


def _canonical_sign(axis: np.ndarray) -> np.ndarray:
    k = int(np.argmax(np.abs(axis)))
    return axis if axis[k] > 0 else -axis


def _close_group(generators: list[np.ndarray]) -> list[np.ndarray]:
    """All products of the generators (rotations), identity excluded, duplicates merged."""
    same = math.radians(1.0)
    group = [np.eye(3)]
    frontier = [np.eye(3)]
    while frontier and len(group) < _MAX_GROUP:
        new = []
        for A in frontier:
            for G in generators:
                P = G @ A
                if not any(rotation_angle(P, Q) < same for Q in group):
                    group.append(P)
                    new.append(P)
        frontier = new
    return group[1:]
