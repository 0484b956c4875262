"""Procedurally generated moulded parts: trays whose inner corners face the camera.

The corners that the detector reads worst on unseen objects are those with one convex edge
or none (a wall's foot, a pocket's floor; docs/detector_directions.md). The machined family
(:mod:`cornet.synth.random_parts`) holds few of them in view: an inner corner is seen only
from within the octant that its cut opened. A moulded part is built the other way round, as
injection-moulded housings are: a floor plate, walls along some of its sides, ribs standing
on the floor (from wall to wall, or from one wall to a free end) and bosses, so that half of
its corners have one convex edge or none, and it is placed with its opening towards the sky
(:func:`upright_rotation`), where a camera above the table looks into it.

Every part is a pure function of its index and seed, built with manifold3d's exact booleans;
its object id is that of a random part (:func:`cornet.synth.random_parts.random_part_id`).
"""

from __future__ import annotations

import math

import numpy as np
from manifold3d import Manifold

from cornet.geometry import axis_angle_to_matrix
from cornet.mesh import CadModel

# How far a placed moulded part may lean from upright: its floor still faces the camera.
MAX_TILT_DEG = 35.0


def moulded_part(index: int, seed: int = 0) -> CadModel:
    """Moulded part ``index`` (≥ 0) of the family ``seed``, in millimetres, its opening
    towards +z and its bounding box centred on the origin: a floor 3–10 mm thick and 50–140 mm
    a side, walls 3–8 mm thick rising 10–35% of the floor's shorter side above it."""
    if index < 0:
        raise ValueError(f"a moulded part's index is ≥ 0, got {index}")
    rng = np.random.default_rng([seed, index, 0x7EA7])
    length, width = rng.uniform(50.0, 140.0, 2)
    floor = float(rng.uniform(3.0, 10.0))
    height = floor + min(length, width) * float(rng.uniform(0.1, 0.35))
    thickness = float(rng.uniform(3.0, 8.0))
    half = np.array([length, width]) / 2

    walls = rng.random(4) < 0.75  # along x = −, x = +, y = −, y = +
    if not walls.any():
        walls[int(rng.integers(4))] = True
    solid = _box([-half[0], -half[1], 0.0], [half[0], half[1], floor])
    for side in np.flatnonzero(walls):
        axis, sign = divmod(int(side), 2)
        lo, hi = np.array([-half[0], -half[1], 0.0]), np.array([half[0], half[1], height])
        if sign == 0:
            hi[axis] = -half[axis] + thickness
        else:
            lo[axis] = half[axis] - thickness
        solid = solid + _box(lo, hi)
    inner_lo = -half + thickness * walls[[0, 2]]
    inner_hi = half - thickness * walls[[1, 3]]

    for _ in range(int(rng.integers(1, 6))):  # ribs across each other make inner corners by fours
        solid = solid + _rib(rng, inner_lo, inner_hi, walls, floor, height)
    for _ in range(int(rng.integers(1, 5))):
        solid = solid + _boss(rng, inner_lo, inner_hi, floor, height)

    solid = max(solid.decompose(), key=lambda piece: piece.volume())
    if rng.random() < 0.7:  # T-LESS's convex edges are rounded; a third stays sharp
        solid = solid.minkowski_sum(Manifold.sphere(float(rng.uniform(0.8, 2.0)), 16))
    mesh = solid.to_mesh()
    vertices = np.asarray(mesh.vert_properties)[:, :3].astype(np.float64)
    vertices -= (vertices.min(axis=0) + vertices.max(axis=0)) / 2
    return CadModel(vertices, np.asarray(mesh.tri_verts).astype(np.int64), name=f"moulded_part_{seed}_{index}")


def upright_rotation(rng: np.random.Generator, max_tilt_deg: float = MAX_TILT_DEG) -> np.ndarray:
    """(3, 3) a rotation that keeps +z within ``max_tilt_deg`` of up: a random turn about z,
    then a lean of up to ``max_tilt_deg`` about a random horizontal axis."""
    turn = axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), rng.uniform(0.0, 2 * math.pi))
    heading = rng.uniform(0.0, 2 * math.pi)
    lean = axis_angle_to_matrix(
        np.array([math.cos(heading), math.sin(heading), 0.0]), math.radians(rng.uniform(0.0, max_tilt_deg))
    )
    return lean @ turn


def _box(lo, hi) -> Manifold:
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    return Manifold.cube(tuple(hi - lo)).translate(tuple(lo))


def _rib(
    rng: np.random.Generator,
    inner_lo: np.ndarray,
    inner_hi: np.ndarray,
    walls: np.ndarray,
    floor: float,
    height: float,
) -> Manifold:
    """A rib on the floor, lower than the walls, across the inside from side to side or from
    one side to a free end: inner corners where it meets a wall and the floor, one-convex-edge
    corners where its top meets a wall and at the foot of its free end."""
    along = int(rng.integers(2))
    across = 1 - along
    margin = 0.2 * (inner_hi[across] - inner_lo[across])
    position = rng.uniform(inner_lo[across] + margin, inner_hi[across] - margin)
    half_thickness = float(rng.uniform(1.25, 3.0))
    start, end = float(inner_lo[along]), float(inner_hi[along])
    reach = float(rng.uniform(0.3, 0.7)) * (end - start)
    kind = rng.random()
    if kind < 0.35:
        end = start + reach
    elif kind < 0.7:
        start = end - reach
    # Into the wall it meets by a millimetre, for a clean union; flush where there is none.
    start -= 1.0 * (walls[2 * along] and start == inner_lo[along])
    end += 1.0 * (walls[2 * along + 1] and end == inner_hi[along])
    lo, hi = np.zeros(3), np.zeros(3)
    lo[along], hi[along] = start, end
    lo[across], hi[across] = position - half_thickness, position + half_thickness
    lo[2], hi[2] = floor - 1.0, floor + (height - floor) * float(rng.uniform(0.35, 0.9))
    return _box(lo, hi)


def _boss(
    rng: np.random.Generator, inner_lo: np.ndarray, inner_hi: np.ndarray, floor: float, height: float
) -> Manifold:
    """A block standing on the floor, turned about the vertical on some parts: one-convex-edge
    corners at its foot."""
    room = inner_hi - inner_lo
    extent = rng.uniform(6.0, max(6.5, 0.35 * float(room.min())), 2)
    rise = (height - floor) * float(rng.uniform(0.3, 1.0))
    slack = np.maximum(room - extent - 4.0, 0.0)
    centre = inner_lo + extent / 2 + 2.0 + rng.uniform(0.0, 1.0, 2) * slack
    boss = Manifold.cube((float(extent[0]), float(extent[1]), rise + 1.0), center=True)
    if rng.random() < 0.3:
        boss = boss.rotate((0.0, 0.0, float(rng.uniform(10.0, 80.0))))
    return boss.translate((float(centre[0]), float(centre[1]), floor + (rise + 1.0) / 2 - 1.0))
