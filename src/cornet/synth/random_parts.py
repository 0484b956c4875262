"""Procedurally generated corner-rich parts, to train the detector on more corners than the
five training objects hold.

A part is a block worked like a machined or moulded part: notches and steps cut at its
edges, pockets cut into its faces, bosses standing on them (some turned about the face's
normal), slanted cuts (corners whose edges do not meet at right angles), round holes (no
corners, but outlines), and, on most parts, every convex edge rounded by a few millimetres
as T-LESS's are. Built with manifold3d's exact booleans; each part is a pure function of its
index and seed. They are never the test objects: their ids start at
:data:`RANDOM_PART_ID_BASE`, above every T-LESS id.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from manifold3d import Manifold

from cornet.geometry import random_rotation
from cornet.mesh import CadModel
from cornet.synth.moulded_parts import moulded_part, upright_rotation

RANDOM_PART_ID_BASE = 1000  # random part k (0-based) has object id RANDOM_PART_ID_BASE + 1 + k


def random_part_id(index: int) -> int:
    return RANDOM_PART_ID_BASE + 1 + index


def is_random_part(obj_id: int) -> bool:
    return obj_id > RANDOM_PART_ID_BASE


def random_parts(count: int, family: str = "machined") -> dict[int, CadModel]:
    """The first ``count`` random parts of ``family`` (one of :data:`PART_FAMILIES`; seed 0),
    by object id."""
    if family not in PART_FAMILIES:
        raise ValueError(f"random part family must be one of {', '.join(PART_FAMILIES)}. Got {family!r}")
    make_part = PART_FAMILIES[family].make_part
    return {random_part_id(k): make_part(k) for k in range(count)}


def random_part(index: int, seed: int = 0) -> CadModel:
    """Random part ``index`` (≥ 0) of the family ``seed``, in millimetres: a block of 30–110 mm
    a side before it is worked (diameters of 80–190 mm in the first twelve)."""
    if index < 0:
        raise ValueError(f"a random part's index is ≥ 0, got {index}")
    rng = np.random.default_rng([seed, index, 0xC0A7])
    size = rng.uniform(30.0, 110.0, 3)
    solid = Manifold.cube(tuple(size), center=True)
    for _ in range(int(rng.integers(2, 7))):
        operation = _OPERATIONS[int(rng.choice(len(_OPERATIONS), p=_OPERATION_ODDS))]
        worked = operation(solid, size, rng)
        if not worked.is_empty():
            solid = worked
    solid = max(solid.decompose(), key=lambda piece: piece.volume())  # a cut may leave a crumb
    if rng.random() < 0.7:  # T-LESS's edges are rounded; a third stays sharp
        radius = float(rng.uniform(0.8, 3.0))
        solid = solid.minkowski_sum(Manifold.sphere(radius, 16))
    mesh = solid.to_mesh()
    return CadModel(
        np.asarray(mesh.vert_properties)[:, :3].astype(np.float64),
        np.asarray(mesh.tri_verts).astype(np.int64),
        name=f"random_part_{seed}_{index}",
    )


def _box(extent: np.ndarray, centre: np.ndarray) -> Manifold:
    return Manifold.cube(tuple(extent), center=True).translate(tuple(centre))


def _notch(solid: Manifold, size: np.ndarray, rng: np.random.Generator) -> Manifold:
    """A box cut at one of the block's edges or corners: a step (concave corners)."""
    extent = size * rng.uniform(0.2, 0.6, 3)
    sides = rng.choice([-1.0, 1.0], 3)
    axes = rng.permutation(3)[: int(rng.integers(2, 4))]  # two axes: along an edge; three: a corner
    centre = np.zeros(3)
    centre[axes] = sides[axes] * size[axes] / 2
    extent[[a for a in range(3) if a not in axes]] = size[[a for a in range(3) if a not in axes]] * 1.2
    return solid - _box(2 * extent, centre)


def _pocket(solid: Manifold, size: np.ndarray, rng: np.random.Generator) -> Manifold:
    """A box cut into one face, short of its edges."""
    axis, side = int(rng.integers(3)), float(rng.choice([-1.0, 1.0]))
    extent = size * rng.uniform(0.2, 0.55, 3)
    extent[axis] = 2 * size[axis] * rng.uniform(0.15, 0.45)
    centre = size * rng.uniform(-0.2, 0.2, 3)
    centre[axis] = side * size[axis] / 2
    return solid - _box(extent, centre)


def _boss(solid: Manifold, size: np.ndarray, rng: np.random.Generator) -> Manifold:
    """A box standing on one face, turned about the face's normal on some parts."""
    axis, side = int(rng.integers(3)), float(rng.choice([-1.0, 1.0]))
    extent = size * rng.uniform(0.2, 0.5, 3)
    height = size[axis] * rng.uniform(0.15, 0.5)
    extent[axis] = 2 * height
    boss = Manifold.cube(tuple(extent), center=True)
    if rng.random() < 0.3:
        turn = np.zeros(3)
        turn[axis] = rng.uniform(10.0, 80.0)
        boss = boss.rotate(tuple(turn))
    centre = size * rng.uniform(-0.25, 0.25, 3)
    centre[axis] = side * size[axis] / 2
    return solid + boss.translate(tuple(centre))


def _slant(solid: Manifold, size: np.ndarray, rng: np.random.Generator) -> Manifold:
    """A plane cut across an edge, tilted 20–70° from either face: corners whose edges do
    not meet at right angles."""
    first, second = rng.permutation(3)[:2]
    tilt = np.radians(rng.uniform(20.0, 70.0))
    normal = np.zeros(3)
    normal[first] = -np.cos(tilt) * rng.choice([-1.0, 1.0])
    normal[second] = -np.sin(tilt) * rng.choice([-1.0, 1.0])
    # Keep the side away from the edge the normal points from; cut 10–40% into the block.
    reach = float(np.abs(normal) @ (size / 2))
    return solid.trim_by_plane(tuple(normal), -reach * (1.0 - rng.uniform(0.1, 0.4)))


def _hole(solid: Manifold, size: np.ndarray, rng: np.random.Generator) -> Manifold:
    """A round hole through the block."""
    axis = int(rng.integers(3))
    radius = float(min(size[a] for a in range(3) if a != axis) * rng.uniform(0.08, 0.22))
    hole = Manifold.cylinder(2 * size[axis], radius, circular_segments=32, center=True)
    turn = [(0.0, 90.0, 0.0), (90.0, 0.0, 0.0), (0.0, 0.0, 0.0)][axis]  # the cylinder runs along z
    offset = size * rng.uniform(-0.25, 0.25, 3)
    offset[axis] = 0.0
    return solid - hole.rotate(turn).translate(tuple(offset))


_OPERATIONS = [_notch, _pocket, _boss, _slant, _hole]
_OPERATION_ODDS = [0.3, 0.2, 0.2, 0.2, 0.1]


@dataclass(frozen=True)
class PartFamily:
    """How a family's parts are built (by index) and placed in a scene (a rotation, world frame)."""

    make_part: Callable[[int], CadModel]
    placed_rotation: Callable[[np.random.Generator], np.ndarray]


# "machined", this module's blocks, at any orientation; "moulded", trays with ribs and bosses
# (cornet.synth.moulded_parts), placed opening up so that the camera sees their inner corners.
PART_FAMILIES: dict[str, PartFamily] = {
    "machined": PartFamily(random_part, random_rotation),
    "moulded": PartFamily(moulded_part, upright_rotation),
}
