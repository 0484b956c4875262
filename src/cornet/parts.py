"""Reference parts for the corner extractor: meshes built here, each with the corners a person
would count on it (apex and convexity).

The set covers what real CAD files look like: one solid and several separate bodies (a box of
six slabs, two blocks touching along an edge), thin sheet, sharp, chamfered and filleted
corners, pockets (concave corners), turned and rounded parts with no corners at all, and one
part written coarse, fine, and with duplicated vertices and shuffled winding as exporters do.
Corners with an edge shorter than the extractor's minimum (3% of the diameter: the ends of a
2 mm sheet) are not counted, by the corner definition. Built with manifold3d (exact
booleans) and trimesh.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import trimesh
from manifold3d import CrossSection, Manifold

from cornet.mesh import CadModel


@dataclass(frozen=True)
class ReferencePart:
    """A test part and its expected corners.

    Attributes:
        name: short identifier.
        model: the mesh (mm).
        apex: (K, 3) expected corner apexes (the virtual sharp corner where rounded).
        convex: (K,) expected convexity (True: every edge convex).
    """

    name: str
    model: CadModel
    apex: np.ndarray
    convex: np.ndarray


def _model(solid: Manifold | list[Manifold], name: str) -> CadModel:
    solids = solid if isinstance(solid, list) else [solid]
    meshes = []
    for s in solids:
        mesh = s.to_mesh()
        vertices = np.asarray(mesh.vert_properties)[:, :3]
        meshes.append(trimesh.Trimesh(vertices, np.asarray(mesh.tri_verts), process=False))
    merged = trimesh.util.concatenate(meshes)
    return CadModel(merged.vertices, merged.faces, name=name)


def _box_corners(lo, hi) -> np.ndarray:
    return np.array(list(itertools.product(*zip(lo, hi, strict=True))), dtype=float)


def _prism(outline: list[tuple[float, float]], depth: float) -> Manifold:
    """An outline in the (x, z) plane extruded along +y by ``depth``."""
    section = CrossSection([outline])
    # Extrusion runs along z; turn it so that the outline's second axis becomes z, depth y.
    return Manifold.extrude(section, depth).rotate((90.0, 0.0, 0.0)).translate((0.0, depth, 0.0))


def box() -> ReferencePart:
    size = (60.0, 40.0, 30.0)
    apex = _box_corners((0, 0, 0), size)
    return ReferencePart("box", _model(Manifold.cube(size), "box"), apex, np.ones(8, bool))


def l_bracket() -> ReferencePart:
    """An L profile 6 mm thick, legs 80 and 50 mm, 40 mm wide: the inner bend's two corners
    are concave."""
    outline = [(0, 0), (80, 0), (80, 6), (6, 6), (6, 50), (0, 50)]
    apex = np.array([(x, y, z) for x, z in outline for y in (0.0, 40.0)], dtype=float)
    convex = np.array([(x, z) != (6, 6) for x, z in outline for _ in (0, 1)])
    return ReferencePart("l_bracket", _model(_prism(outline, 40.0), "l_bracket"), apex, convex)


def flange_with_boss() -> ReferencePart:
    """A flange 120 × 60 × 16 mm with square ends and a round boss on top: 8 corners, none
    on the boss."""
    plate = Manifold.cube((120.0, 60.0, 16.0))
    boss = Manifold.cylinder(24.0, 15.0, circular_segments=48).translate((60.0, 30.0, 16.0))
    apex = _box_corners((0, 0, 0), (120, 60, 16))
    return ReferencePart("flange_with_boss", _model(plate + boss, "flange_with_boss"), apex, np.ones(8, bool))


def u_channel() -> ReferencePart:
    """A U channel of 2 mm sheet, 80 wide, 40 high, 100 long: 4 outer corners and 4 inner
    (concave) ones at its ends; the tops of the walls are 2 mm edges and do not count."""
    t = 2.0
    outline = [(0, 0), (80, 0), (80, 40), (80 - t, 40), (80 - t, t), (t, t), (t, 40), (0, 40)]
    outer = [(x, y, 0.0) for x in (0.0, 80.0) for y in (0.0, 100.0)]
    inner = [(x, y, t) for x in (t, 80 - t) for y in (0.0, 100.0)]
    apex = np.array(outer + inner)
    convex = np.array([True] * 4 + [False] * 4)
    return ReferencePart("u_channel", _model(_prism(outline, 100.0), "u_channel"), apex, convex)


def slab_box(lid: bool = True) -> ReferencePart:
    """A box 100 × 80 × 60 mm assembled from six separate 3 mm slabs, as a sheet-metal
    enclosure is exported: closed, the 8 outer corners (the inner ones are sealed inside);
    without its lid, the 4 outer bottom corners and the 4 of the floor inside (concave), the
    walls' tops being 3 mm edges."""
    t, (a, b, c) = 3.0, (100.0, 80.0, 60.0)
    slabs = [
        Manifold.cube((a, b, t)),
        Manifold.cube((a, t, c - 2 * t)).translate((0, 0, t)),
        Manifold.cube((a, t, c - 2 * t)).translate((0, b - t, t)),
        Manifold.cube((t, b - 2 * t, c - 2 * t)).translate((0, t, t)),
        Manifold.cube((t, b - 2 * t, c - 2 * t)).translate((a - t, t, t)),
    ]
    if lid:
        slabs.append(Manifold.cube((a, b, t)).translate((0, 0, c - t)))
        apex, convex = _box_corners((0, 0, 0), (a, b, c)), np.ones(8, bool)
    else:
        outer = [(x, y, 0.0) for x in (0.0, a) for y in (0.0, b)]
        floor = [(x, y, t) for x in (t, a - t) for y in (t, b - t)]
        apex, convex = np.array(outer + floor), np.array([True] * 4 + [False] * 4)
    name = "slab_box" if lid else "slab_box_open"
    return ReferencePart(name, _model(slabs, name), apex, convex)


def two_blocks_on_an_edge() -> ReferencePart:
    """Two blocks that touch along one vertical edge (non-manifold there): 14 corners, the two
    on the shared edge counted once."""
    first = Manifold.cube((40.0, 40.0, 20.0))
    second = Manifold.cube((40.0, 40.0, 20.0)).translate((40.0, 40.0, 0.0))
    both = [_box_corners((0, 0, 0), (40, 40, 20)), _box_corners((40, 40, 0), (80, 80, 20))]
    apex = np.unique(np.concatenate(both), axis=0)
    model = _model([first, second], "two_blocks_on_an_edge")
    return ReferencePart("two_blocks_on_an_edge", model, apex, np.ones(len(apex), bool))


def chamfered_block(width: float = 1.5) -> ReferencePart:
    """A block 60 × 40 × 30 mm with every edge and corner cut by a chamfer ``width`` wide: the
    8 corners at the virtual sharp apexes."""
    half = np.array([30.0, 20.0, 15.0])
    points = []
    for sign in itertools.product((-1, 1), repeat=3):
        for axis in range(3):
            p = (half - width) * sign
            p[axis] = half[axis] * sign[axis]
            points.append(p)
    solid = Manifold.hull_points(np.array(points))
    model = _model(solid, "chamfered_block")
    return ReferencePart("chamfered_block", model, _box_corners(-half, half), np.ones(8, bool))


def filleted_block(radius: float = 3.0) -> ReferencePart:
    """A block 60 × 40 × 30 mm with every edge and corner rounded by ``radius``: the 8
    corners at the virtual sharp apexes."""
    half = np.array([30.0, 20.0, 15.0])
    centres = [(half - radius) * np.array(s) for s in itertools.product((-1, 1), repeat=3)]
    balls = [Manifold.sphere(radius, 32).translate(tuple(c)) for c in centres]
    solid = Manifold.batch_hull(balls)
    model = _model(solid, "filleted_block")
    return ReferencePart("filleted_block", model, _box_corners(-half, half), np.ones(8, bool))


def pocket_block() -> ReferencePart:
    """A block 80 × 60 × 30 mm with a 40 × 30 × 15 pocket in its top: 8 outer corners, 4 at
    the pocket's rim (two convex edges, one concave) and 4 at its floor (concave)."""
    block = Manifold.cube((80.0, 60.0, 30.0))
    pocket = Manifold.cube((40.0, 30.0, 20.0)).translate((20.0, 15.0, 15.0))
    rim = np.array([(x, y, 30.0) for x in (20.0, 60.0) for y in (15.0, 45.0)])
    floor = np.array([(x, y, 15.0) for x in (20.0, 60.0) for y in (15.0, 45.0)])
    apex = np.concatenate([_box_corners((0, 0, 0), (80, 60, 30)), rim, floor])
    convex = np.array([True] * 8 + [False] * 8)
    return ReferencePart("pocket_block", _model(block - pocket, "pocket_block"), apex, convex)


def stepped_shaft() -> ReferencePart:
    """Three coaxial cylinders (turned part): no corners."""
    shaft = (
        Manifold.cylinder(30.0, 20.0, circular_segments=64)
        + Manifold.cylinder(25.0, 14.0, circular_segments=64).translate((0, 0, 30.0))
        + Manifold.cylinder(20.0, 9.0, circular_segments=64).translate((0, 0, 55.0))
    )
    return ReferencePart("stepped_shaft", _model(shaft, "stepped_shaft"), np.zeros((0, 3)), np.zeros(0, bool))


def rounded_plate() -> ReferencePart:
    """A plate 100 × 60 × 8 mm whose outline corners are rounded with a 12 mm radius: no three
    planar faces meet, so no corners."""
    section = CrossSection.square((76.0, 36.0)).translate((12.0, 12.0)).offset(12.0, circular_segments=64)
    plate = Manifold.extrude(section, 8.0)
    return ReferencePart("rounded_plate", _model(plate, "rounded_plate"), np.zeros((0, 3)), np.zeros(0, bool))


def finely_tessellated(part: ReferencePart, edge: float = 3.0) -> ReferencePart:
    """The same part with every triangle split until its edges are under ``edge`` mm."""
    vertices, faces = trimesh.remesh.subdivide_to_size(part.model.vertices, part.model.faces, max_edge=edge)
    name = f"{part.name}_fine"
    return ReferencePart(name, CadModel(vertices, faces, name=name), part.apex, part.convex)


def as_exported(part: ReferencePart, seed: int = 0) -> ReferencePart:
    """The same part as a careless exporter writes it: every triangle with its own three
    vertices (an STL), triangles in random order, and half of them wound the wrong way."""
    rng = np.random.default_rng(seed)
    triangles = part.model.vertices[part.model.faces][rng.permutation(len(part.model.faces))]
    flip = rng.random(len(triangles)) < 0.5
    triangles[flip] = triangles[flip][:, ::-1]
    faces = np.arange(3 * len(triangles)).reshape(-1, 3)
    name = f"{part.name}_exported"
    return ReferencePart(name, CadModel(triangles.reshape(-1, 3), faces, name=name), part.apex, part.convex)


PARTS: dict[str, Callable[[], ReferencePart]] = {
    "box": box,
    "l_bracket": l_bracket,
    "flange_with_boss": flange_with_boss,
    "u_channel": u_channel,
    "slab_box": slab_box,
    "slab_box_open": lambda: slab_box(lid=False),
    "two_blocks_on_an_edge": two_blocks_on_an_edge,
    "chamfered_block": chamfered_block,
    "filleted_block": filleted_block,
    "pocket_block": pocket_block,
    "pocket_block_fine": lambda: finely_tessellated(pocket_block()),
    "pocket_block_exported": lambda: as_exported(pocket_block()),
    "stepped_shaft": stepped_shaft,
    "rounded_plate": rounded_plate,
}
"""Every reference part by name, built on demand."""


def match_corners(expected: np.ndarray, found: np.ndarray, tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """Pair expected and found apexes one to one within ``tolerance`` (mm), nearest first.

    Returns:
        (pairs (M, 2) of [expected index, found index], distances (M,)).
    """
    if len(expected) == 0 or len(found) == 0:
        return np.zeros((0, 2), int), np.zeros(0)
    distance = np.linalg.norm(expected[:, None] - found[None], axis=2)
    pairs, used_e, used_f = [], set(), set()
    for e, f in zip(*np.unravel_index(np.argsort(distance, axis=None), distance.shape), strict=True):
        if distance[e, f] > tolerance:
            break
        if e not in used_e and f not in used_f:
            pairs.append((int(e), int(f)))
            used_e.add(e)
            used_f.add(f)
    pairs_array = np.array(pairs, dtype=int).reshape(-1, 2)
    return pairs_array, distance[pairs_array[:, 0], pairs_array[:, 1]]
