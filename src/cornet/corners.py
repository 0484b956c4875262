"""3D corners of a CAD model: apex, frame, control points and the Σ permutations.

A corner is where three planar faces of the model meet along three feature edges, edges
whose dihedral angle is far from flat (the faces' normals differ by more than
``feature_angle``). Planar faces are regions of the mesh grown over triangles whose normals
agree, so coplanar triangulation edges are inside a face, and tessellated curved surfaces,
whose facets are thin strips, make no faces and no corners. Faces meet where their
boundaries come within ``merge_radius``: directly at a sharp edge, or across a fillet or a
tiny chamfer; the apex is then the point where the three planes meet (the sharp corner the
rounding removed), so one rounded corner gives one corner, not several.

The frame (a1, a2, a3) of a corner is the rotation nearest (polar decomposition) to the
matrix whose columns are its three unit edge directions, pointing away from the apex, in an
order that makes their triple product positive: no edge is privileged. The 7 control points
with spacing s are

    M0 = p,  M1..M3 = p + s·a1, p + s·a2, p + s·a3,  M4..M6 = p − s·a1, p − s·a2, p − s·a3

and Σ1 maps the frame (a1, a2, a3) to (a2, a3, a1): on point indices [0, 2, 3, 1, 5, 6, 4].
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from cornet.geometry import nearest_rotation
from cornet.mesh import CadModel

IDENTITY = np.array([0, 1, 2, 3, 4, 5, 6])
SIGMA1 = np.array([0, 2, 3, 1, 5, 6, 4])
SIGMA2 = SIGMA1[SIGMA1]
PERMUTATIONS = (IDENTITY, SIGMA1, SIGMA2)
"""Index arrays p such that ``points[..., p, :]`` relabels the corner by I, Σ1, Σ2."""

NUM_CONTROL_POINTS = 7
CORNERS_FORMAT = "cornet-corners/1"

# |det(n1, n2, n3)| below this: the three faces' normals are nearly coplanar, no corner.
_MIN_SPREAD = 0.25


@dataclass(frozen=True)
class Corners:
    """The 3D corners of one model, in its frame (mm).

    Attributes:
        apex: (N, 3) corner points p.
        axes: (N, 3, 3); ``axes[i, k]`` is the unit axis a_{k+1} of corner i. Each frame is
            right-handed and orthonormal (rows of a rotation matrix).
        convex: (N,) True where every edge of the corner is convex (an outer corner).
        edge_convex: (N, 3) convexity of each of the three edges, in axis order.
        edge_length: (N, 3) length (mm) of the feature line along each axis, up to the
            model's diameter.
        outward: (N, 3) unit mean normal of the surface around the apex (where it faces).
    """

    apex: np.ndarray
    axes: np.ndarray
    convex: np.ndarray
    edge_convex: np.ndarray
    edge_length: np.ndarray
    outward: np.ndarray

    def __len__(self) -> int:
        return len(self.apex)

    def control_points(self, spacing: float) -> np.ndarray:
        """(N, 7, 3) control points with spacing ``spacing`` mm."""
        return control_points(self.apex, self.axes, spacing)

    def subset(self, index: np.ndarray) -> Corners:
        return Corners(
            self.apex[index],
            self.axes[index],
            self.convex[index],
            self.edge_convex[index],
            self.edge_length[index],
            self.outward[index],
        )

    @staticmethod
    def empty() -> Corners:
        return Corners(
            np.zeros((0, 3)),
            np.zeros((0, 3, 3)),
            np.zeros(0, bool),
            np.zeros((0, 3), bool),
            np.zeros((0, 3)),
            np.zeros((0, 3)),
        )


def control_points(apex: np.ndarray, axes: np.ndarray, spacing: float) -> np.ndarray:
    """The 7 control points of corners.

    Args:
        apex: (*, 3).
        axes: (*, 3, 3), ``axes[..., k, :]`` = a_{k+1}.
        spacing: s in mm.

    Returns:
        (*, 7, 3): [p, p + s·a1, p + s·a2, p + s·a3, p − s·a1, p − s·a2, p − s·a3].
    """
    apex = np.asarray(apex, dtype=np.float64)
    axes = np.asarray(axes, dtype=np.float64)
    if apex.shape[-1:] != (3,) or axes.shape[-2:] != (3, 3) or apex.shape[:-1] != axes.shape[:-2]:
        raise ValueError(
            f"apex must be (*, 3) and axes (*, 3, 3) with the same batch shape. Got {apex.shape} and {axes.shape}"
        )
    offsets = spacing * axes
    return np.concatenate([apex[..., None, :], apex[..., None, :] + offsets, apex[..., None, :] - offsets], axis=-2)


def permute(points: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Relabel control points (*, 7, D) by a permutation of :data:`PERMUTATIONS`."""
    return np.asarray(points)[..., sigma, :]


def frame_from_edges(directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Right-handed orthonormal frame nearest to three edge directions.

    Args:
        directions: (3, 3), row k the unit direction of edge k, pointing away from the apex.

    Returns:
        (axes (3, 3) with rows a1, a2, a3, order (3,)): ``order`` says which input edge
        became which axis; two edges are swapped when their triple product is negative.
    """
    order = np.array([0, 1, 2])
    if np.linalg.det(directions) < 0:
        order = np.array([0, 2, 1])
    columns = directions[order].T
    axes = nearest_rotation(columns).T
    return axes, order


@dataclass(frozen=True)
class _Plane:
    """A planar region of the mesh: faces whose normals agree."""

    normal: np.ndarray  # (3,) unit, outward
    offset: float  # n · x for points x on the plane
    vertex_ids: np.ndarray  # (K,) the region's vertices
    vertices: np.ndarray  # (K, 3)


def _face_neighbours(model: CadModel) -> list[np.ndarray]:
    pairs = np.asarray(model.trimesh.face_adjacency)
    n = len(model.faces)
    graph = coo_matrix((np.ones(2 * len(pairs)), (pairs.ravel(), pairs[:, ::-1].ravel())), (n, n))
    graph = graph.tocsr()
    return [graph.indices[graph.indptr[f] : graph.indptr[f + 1]] for f in range(n)]


def _planar_regions(
    model: CadModel, plane_tolerance_deg: float, min_width: float, feature_angle_deg: float
) -> list[_Plane]:
    """The planar faces of the model.

    Regions grow over triangles within ``plane_tolerance_deg`` of their seed's normal,
    biggest triangles first. A region is a face when it is at least ``min_width`` wide both
    ways (thinner strips are fillets, chamfers or facets of curved surfaces) and no
    neighbouring region turns less than ``feature_angle_deg`` from it (else both are facets
    of a tessellated curved surface).
    """
    normals = model.face_normals()
    areas = np.asarray(model.trimesh.area_faces)
    neighbours = _face_neighbours(model)
    region = np.full(len(model.faces), -1)
    cos_tolerance = math.cos(math.radians(plane_tolerance_deg))
    candidates: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for seed in np.argsort(-areas, kind="stable"):
        if region[seed] >= 0:
            continue
        label = int(seed)
        region[seed] = label
        members, frontier = [label], [label]
        while frontier:
            face = frontier.pop()
            for other in neighbours[face]:
                if region[other] < 0 and normals[other] @ normals[seed] > cos_tolerance:
                    region[other] = label
                    members.append(int(other))
                    frontier.append(int(other))
        members_array = np.array(members)
        normal = (normals[members_array] * areas[members_array, None]).sum(0)
        normal /= max(np.linalg.norm(normal), 1e-12)
        if _narrower_width(model, members_array, normal) >= min_width:
            candidates[label] = (members_array, normal)

    # Faceted curved surfaces: wide facets side by side at small angles.
    pairs = np.asarray(model.trimesh.face_adjacency)
    a, b = region[pairs[:, 0]], region[pairs[:, 1]]
    cos_feature = math.cos(math.radians(feature_angle_deg))
    faceted: set[int] = set()
    for ra, rb in {(int(x), int(y)) for x, y in zip(a, b, strict=True) if x != y}:
        if ra in candidates and rb in candidates:
            if float(candidates[ra][1] @ candidates[rb][1]) > cos_feature:
                faceted.update((ra, rb))

    planes = []
    for label, (members_array, normal) in candidates.items():
        if label in faceted:
            continue
        vertex_ids = np.unique(model.faces[members_array])
        vertices = model.vertices[vertex_ids]
        offset = float(np.mean(vertices @ normal))
        planes.append(_Plane(normal, offset, vertex_ids, vertices))
    return planes


def _narrower_width(model: CadModel, faces: np.ndarray, normal: np.ndarray) -> float:
    """The smaller in-plane width of a set of faces: √12 σ, exact for a rectangle."""
    triangles = model.vertices[model.faces[faces]]
    areas = 0.5 * np.linalg.norm(np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]), axis=1)
    total = max(areas.sum(), 1e-12)
    centroid = (areas[:, None] * triangles.mean(axis=1)).sum(0) / total
    local = triangles - centroid
    local -= np.einsum("fvi,i->fv", local, normal)[..., None] * normal
    summed = local.sum(axis=1)
    # ∫ x xᵀ dA over a triangle = A / 12 · (Σ vᵢ vᵢᵀ + (Σ vᵢ)(Σ vᵢ)ᵀ)
    second = np.einsum("fvi,fvj->fij", local, local) + np.einsum("fi,fj->fij", summed, summed)
    covariance = (areas[:, None, None] * second).sum(0) / (12.0 * total)
    spread = np.linalg.eigvalsh(covariance)  # one ~0 (the normal), then the two widths
    return math.sqrt(12.0 * max(spread[1], 0.0))


def _distances_over_surface(model: CadModel, planes: list[_Plane], reach: float) -> np.ndarray:
    """(P, V): distance over the mesh edges from each plane's region to every vertex,
    inf beyond ``reach``. Measured over the surface, so that two faces facing each other
    across a thin wall do not meet."""
    edges = np.asarray(model.trimesh.edges_unique)
    lengths = np.asarray(model.trimesh.edges_unique_length)
    n = len(model.vertices)
    graph = coo_matrix((lengths, (edges[:, 0], edges[:, 1])), shape=(n, n)).tocsr()
    out = np.full((len(planes), n), np.inf)
    for index, plane in enumerate(planes):
        out[index] = dijkstra(graph, directed=False, indices=plane.vertex_ids, limit=reach, min_only=True)
    return out


def _shared_boundary(planes: list[_Plane], distances: np.ndarray, i: int, j: int, reach: float) -> np.ndarray:
    """Vertices (K, 3) of either region within ``reach`` of the other, over the surface."""
    a, b = planes[i], planes[j]
    near_b = a.vertices[distances[j, a.vertex_ids] < reach]
    near_a = b.vertices[distances[i, b.vertex_ids] < reach]
    return np.concatenate([near_b, near_a])


def _signed_side(plane: _Plane, points: np.ndarray) -> float:
    return float(np.mean(points @ plane.normal - plane.offset))


def extract_corners(
    model: CadModel,
    feature_angle_deg: float = 30.0,
    merge_radius: float | None = None,
    min_edge_length: float | None = None,
    plane_tolerance_deg: float = 8.0,
) -> Corners:
    """Find the 3D corners of ``model``: the points where three planar faces meet.

    The faces are found by growing planar regions over the mesh; two regions meet along an
    edge where their boundaries come within ``merge_radius`` of each other, directly (a
    sharp edge) or across a fillet or chamfer narrower than that. Three regions whose
    normals differ pairwise by more than ``feature_angle_deg`` and that meet pairwise give a
    corner at the intersection of their planes: at the vertex itself for a sharp corner,
    at the virtual sharp apex for a rounded or bevelled one.

    Args:
        model: the CAD mesh (mm).
        feature_angle_deg: the smallest angle between two faces' normals at a corner.
            Tessellated curved surfaces bend less than this between facets (and their
            facets are too thin to count as planar faces anyway).
        merge_radius: fillets, chamfers and gaps narrower than this (mm) are bridged.
            Default: 6% of the diameter.
        min_edge_length: corners with an edge shorter than this (mm) are dropped: tiny
            steps, grooves and bosses that no image shows as a corner. Default: 3% of the
            diameter.
        plane_tolerance_deg: how far a face's normal may turn from its region's seed.

    Returns:
        :class:`Corners`, sorted by apex (z, then y, then x) so that output is stable.
    """
    diameter = model.diameter
    reach = 0.06 * diameter if merge_radius is None else float(merge_radius)
    min_edge_length = 0.03 * diameter if min_edge_length is None else float(min_edge_length)
    planes = _planar_regions(model, plane_tolerance_deg, min_edge_length, feature_angle_deg)
    if len(planes) < 3:
        return Corners.empty()

    # Planes that meet: regions whose boundaries come within reach of each other.
    distances = _distances_over_surface(model, planes, reach)
    cos_feature = math.cos(math.radians(feature_angle_deg))
    meets: dict[tuple[int, int], np.ndarray] = {}
    for i, j in itertools.combinations(range(len(planes)), 2):
        if abs(float(planes[i].normal @ planes[j].normal)) > cos_feature:
            continue
        boundary = _shared_boundary(planes, distances, i, j, reach)
        if len(boundary):
            meets[(i, j)] = boundary
    neighbours: dict[int, set[int]] = {}
    for i, j in meets:
        neighbours.setdefault(i, set()).add(j)
        neighbours.setdefault(j, set()).add(i)

    found = []
    for (i, j), _ in meets.items():
        for k in sorted(neighbours[i] & neighbours[j]):
            if k <= j:
                continue
            corner = _corner_of(planes, (i, j, k), meets, reach, min_edge_length, diameter)
            if corner is not None:
                found.append(corner)
    if not found:
        return Corners.empty()
    apex, axes, convex, edge_convex, edge_length, outward = (np.array(v) for v in zip(*found, strict=True))
    corners = Corners(apex, axes, convex, edge_convex, edge_length, outward)
    corners = _drop_duplicates(corners, reach)
    order = np.lexsort(np.round(corners.apex, 3).T)
    return corners.subset(order)


def _corner_of(planes, triple, meets, reach, min_edge_length, diameter):
    """The corner where three planes meet, or None where they do not make one."""
    normals = np.array([planes[i].normal for i in triple])
    if abs(np.linalg.det(normals)) < _MIN_SPREAD:
        return None  # nearly coplanar normals: a fold, not a corner
    apex = np.linalg.solve(normals, [planes[i].offset for i in triple])
    directions, convex, lengths = [], [], []
    for a, b in ((0, 1), (1, 2), (2, 0)):
        pa, pb = planes[triple[a]], planes[triple[b]]
        boundary = meets[tuple(sorted((triple[a], triple[b])))]
        line = np.cross(pa.normal, pb.normal)
        line /= np.linalg.norm(line)
        along = (boundary - apex) @ line
        off_line = np.linalg.norm((boundary - apex) - np.outer(along, line), axis=1)
        along = along[off_line < 2 * reach]
        if len(along) == 0 or np.abs(along).min() > 2 * reach:
            return None  # the two faces meet, but not near this apex
        if np.mean(along) < 0:
            line, along = -line, -along
        length = float(along.max())
        if length < min_edge_length:
            return None
        directions.append(line)
        lengths.append(min(length, diameter))
        # Convex edge: each face lies behind the other's plane.
        convex.append(_signed_side(pa, pb.vertices) + _signed_side(pb, pa.vertices) < 0)
    # The three edge lines pair the faces (0,1), (1,2), (2,0); each is its own edge.
    directions = np.array(directions)
    axes, order = frame_from_edges(directions)
    outward = normals.sum(0)
    outward /= max(np.linalg.norm(outward), 1e-12)
    edge_convex = np.array(convex)[order]
    return apex, axes, bool(edge_convex.all()), edge_convex, np.array(lengths)[order], outward


def _drop_duplicates(corners: Corners, radius: float) -> Corners:
    """Keep one of corners with the same convexity whose apexes lie within ``radius``."""
    keep: list[int] = []
    for i in range(len(corners)):
        duplicate = any(
            np.linalg.norm(corners.apex[i] - corners.apex[j]) < radius and corners.convex[i] == corners.convex[j]
            for j in keep
        )
        if not duplicate:
            keep.append(i)
    return corners.subset(np.array(keep, dtype=int))


def corners_to_json(corners: Corners, model: CadModel, spacing: float, **settings) -> dict:
    """The documented JSON form of a model's corners (see docs/formats.md)."""
    points = corners.control_points(spacing)
    return {
        "format": CORNERS_FORMAT,
        "model": str(model.path) if model.path else model.name,
        "unit": "mm",
        "diameter": round(model.diameter, 4),
        "spacing": spacing,
        "settings": settings,
        "permutations": {"sigma1": SIGMA1.tolist(), "sigma2": SIGMA2.tolist()},
        "corners": [
            {
                "id": i,
                "apex": np.round(corners.apex[i], 4).tolist(),
                "axes": np.round(corners.axes[i], 6).tolist(),
                "convex": bool(corners.convex[i]),
                "edge_convex": corners.edge_convex[i].tolist(),
                "edge_length": np.round(corners.edge_length[i], 3).tolist(),
                "outward": np.round(corners.outward[i], 6).tolist(),
                "control_points": np.round(points[i], 4).tolist(),
            }
            for i in range(len(corners))
        ],
    }


def corners_from_json(data: dict, source: str = "corners JSON") -> Corners:
    """Read back what :func:`corners_to_json` wrote."""
    if data.get("format") != CORNERS_FORMAT:
        raise ValueError(f"{source}: not a {CORNERS_FORMAT} file (format={data.get('format')!r})")
    items = data["corners"]
    if not items:
        return Corners.empty()
    return Corners(
        np.array([c["apex"] for c in items], dtype=float),
        nearest_rotation(np.array([c["axes"] for c in items], dtype=float)),
        np.array([c["convex"] for c in items], dtype=bool),
        np.array([c["edge_convex"] for c in items], dtype=bool),
        np.array([c["edge_length"] for c in items], dtype=float),
        np.array([c["outward"] for c in items], dtype=float),
    )
