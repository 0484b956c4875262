"""The planar faces of a CAD model: where its corners can come from.

A mesh exported by another tool says nothing about faces: a flat face is any number of
triangles, split however the exporter liked, and a curved surface is a strip of facets. This
module finds the flat faces again. Triangles join a face across a shared edge when their
normals agree; a face is planar when all its triangles are within a tolerance of one plane.
Tessellated curved surfaces give narrow facets side by side at small angles: they are set
aside, as are faces too narrow to carry a corner (fillets, chamfers, sheet edges).

A :class:`PlanarFace` keeps what the corner search needs: its plane, its width, and its
outline as segments, each with the in-plane direction that points into the face. The outline
is what tells where two faces meet (corners.py): found from the face's own boundary, not from
mesh connectivity, so separate bodies, T-junctions and duplicated vertices do not matter.

B-rep faces from a STEP file (step.py) give the same objects, exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from cornet.mesh import CadModel

# Triangles whose normals differ by less than this join one face directly; faces of a curved
# surface whose facets turn less than this between neighbours are split again below.
_JOIN_DEG = 1.0


@dataclass(frozen=True)
class PlanarFace:
    """One flat face of a model (mm).

    Attributes:
        normal: (3,) unit outward normal.
        offset: n · x for points x of the plane.
        width: the face's narrower in-plane extent (√12 σ: exact for a rectangle).
        area: mm².
        outline: (S, 2, 3) the boundary segments.
        inward: (S, 3) unit vectors in the plane, perpendicular to each segment, pointing
            into the face.
        triangles: (T, 3, 3) the face's triangles.
    """

    normal: np.ndarray
    offset: float
    width: float
    area: float
    outline: np.ndarray
    inward: np.ndarray
    triangles: np.ndarray

    def covers(self, points: np.ndarray, tolerance: float) -> np.ndarray:
        """(N,) True where points (N, 3), within ``tolerance`` of the plane, lie on the face."""
        on_plane = np.abs(points @ self.normal - self.offset) <= tolerance
        a, b, c = self.triangles[:, 0], self.triangles[:, 1], self.triangles[:, 2]
        # Barycentric signs of each point in each triangle, in the plane (normal n).
        def side(p, q, x):
            return np.einsum("tk,ntk->nt", np.cross(q - p, np.broadcast_to(self.normal, p.shape)), x[:, None] - p)

        inside = np.ones((len(points), len(a)), bool)
        for p, q in ((a, b), (b, c), (c, a)):
            inside &= side(p, q, points) <= tolerance * np.linalg.norm(q - p, axis=1)
        return on_plane & inside.any(axis=1)

    @property
    def lower(self) -> np.ndarray:
        return self.triangles.reshape(-1, 3).min(axis=0)

    @property
    def upper(self) -> np.ndarray:
        return self.triangles.reshape(-1, 3).max(axis=0)


@dataclass(frozen=True)
class FaceCensus:
    """What the face search saw, for explaining a model with few or no corners.

    Attributes:
        regions: flat regions grown over the mesh (curved facets included).
        planar: kept as planar faces.
        thin: set aside as narrower than the minimum width (fillets, chamfers, sheet edges,
            facets of curved surfaces).
        faceted: set aside as facets of a tessellated curved surface (wide, but turning
            little from a neighbour).
        widest_thin: the width (mm) of the widest face set aside as thin (0 when none).
    """

    regions: int
    planar: int
    thin: int
    faceted: int
    widest_thin: float


def prepared_mesh(model: CadModel) -> trimesh.Trimesh:
    """The model's mesh as the face search needs it: duplicated vertices merged, degenerate
    triangles dropped, and winding made consistent and outward (per body) where it was not.
    The model itself is left as it is."""
    mesh = trimesh.Trimesh(model.vertices.copy(), model.faces.copy(), process=True, validate=True)
    if not mesh.is_winding_consistent:
        trimesh.repair.fix_normals(mesh, multibody=True)
    elif mesh.is_watertight and mesh.volume < 0:
        mesh.invert()
    return mesh


def planar_faces(
    mesh: trimesh.Trimesh, min_width: float, feature_angle_deg: float = 30.0, plane_tolerance_deg: float = 8.0
) -> tuple[list[PlanarFace], FaceCensus]:
    """The planar faces of a mesh, and a census of what was set aside.

    Args:
        mesh: a mesh from :func:`prepared_mesh` (mm).
        min_width: faces narrower than this (mm) are set aside.
        feature_angle_deg: two wide neighbouring regions whose normals differ by less than
            this are facets of one curved surface; both are set aside.
        plane_tolerance_deg: how far a triangle's normal may turn from its face's.

    Returns:
        (faces, census).
    """
    normals = np.asarray(mesh.face_normals, dtype=np.float64)
    areas = np.asarray(mesh.area_faces, dtype=np.float64)
    pairs = np.asarray(mesh.face_adjacency).reshape(-1, 2)
    label = _regions(normals, areas, pairs, plane_tolerance_deg)
    count = int(label.max()) + 1 if len(label) else 0

    region_normal = np.stack([np.bincount(label, weights=areas * normals[:, k], minlength=count) for k in range(3)], 1)
    region_normal /= np.maximum(np.linalg.norm(region_normal, axis=1, keepdims=True), 1e-12)
    width = region_widths(mesh, label, region_normal)

    wide = width >= min_width
    # Faceted curved surfaces: wide regions side by side at small angles.
    a, b = label[pairs[:, 0]], label[pairs[:, 1]]
    across = (a != b) & wide[a] & wide[b]
    cos_feature = math.cos(math.radians(feature_angle_deg))
    bends = np.einsum("ij,ij->i", region_normal[a[across]], region_normal[b[across]]) > cos_feature
    faceted = np.zeros(count, bool)
    faceted[a[across][bends]] = True
    faceted[b[across][bends]] = True
    keep = wide & ~faceted

    faces = region_faces(mesh, label, np.flatnonzero(keep), region_normal, width)
    thin_widths = width[~wide]
    census = FaceCensus(
        regions=count,
        planar=len(faces),
        thin=int((~wide).sum()),
        faceted=int(faceted.sum()),
        widest_thin=float(thin_widths.max()) if len(thin_widths) else 0.0,
    )
    return faces, census


def _regions(normals: np.ndarray, areas: np.ndarray, pairs: np.ndarray, tolerance_deg: float) -> np.ndarray:
    """(F,) region label of each triangle.

    Triangles join across edges where their normals differ by less than ``_JOIN_DEG``
    (connected components: fast, and exact for the flat faces of CAD exports). A component
    whose normals spread beyond ``tolerance_deg`` is a smoothly tessellated curved surface or
    a face running into a tangent fillet; it is split again by growing regions from its
    largest triangles, each within ``tolerance_deg`` of its seed's normal.
    """
    n = len(normals)
    cos_join = math.cos(math.radians(_JOIN_DEG))
    join = np.einsum("ij,ij->i", normals[pairs[:, 0]], normals[pairs[:, 1]]) > cos_join
    joined = pairs[join]
    graph = coo_matrix((np.ones(len(joined)), (joined[:, 0], joined[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)

    mean = np.stack([np.bincount(label, weights=areas * normals[:, k]) for k in range(3)], 1)
    mean /= np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-12)
    cos_tolerance = math.cos(math.radians(tolerance_deg))
    spread = np.einsum("ij,ij->i", normals, mean[label]) < cos_tolerance
    curved = np.unique(label[spread])
    if len(curved):
        label = _regrow(label, np.isin(label, curved), normals, areas, pairs, cos_tolerance)
    _, label = np.unique(label, return_inverse=True)
    return label.ravel()


def _regrow(label, members, normals, areas, pairs, cos_tolerance) -> np.ndarray:
    """Split the triangles ``members`` into regions grown from their largest triangles."""
    label = label.copy()
    inside = members[pairs[:, 0]] & members[pairs[:, 1]]
    local = pairs[inside]
    n = len(normals)
    graph = coo_matrix((np.ones(2 * len(local)), (local.ravel(), local[:, ::-1].ravel())), shape=(n, n)).tocsr()
    fresh = np.full(n, -1)
    next_label = int(label.max()) + 1
    for seed in np.flatnonzero(members)[np.argsort(-areas[members], kind="stable")]:
        if fresh[seed] >= 0:
            continue
        fresh[seed] = next_label
        frontier = [int(seed)]
        while frontier:
            face = frontier.pop()
            for other in graph.indices[graph.indptr[face] : graph.indptr[face + 1]]:
                if fresh[other] < 0 and normals[other] @ normals[seed] > cos_tolerance:
                    fresh[other] = next_label
                    frontier.append(int(other))
        next_label += 1
    label[members] = fresh[members]
    return label


def region_widths(mesh: trimesh.Trimesh, label: np.ndarray, region_normal: np.ndarray) -> np.ndarray:
    """(R,) the narrower in-plane width of each region, √12 σ of its area distribution.

    Args:
        mesh: F triangles.
        label: (F,) region of each triangle, 0..R-1.
        region_normal: (R, 3) unit normal of each region.
    """
    count = len(region_normal)
    areas = np.asarray(mesh.area_faces, dtype=np.float64)
    triangles = np.asarray(mesh.triangles, dtype=np.float64)
    triangles = triangles - triangles.reshape(-1, 3).mean(axis=0)
    summed = triangles.sum(axis=1)
    # ∫ x xᵀ dA over a triangle = A / 12 · (Σ vᵢ vᵢᵀ + (Σ vᵢ)(Σ vᵢ)ᵀ); ∫ x dA = A · centroid
    second = (np.einsum("fvi,fvj->fij", triangles, triangles) + np.einsum("fi,fj->fij", summed, summed)) / 12.0
    total = np.maximum(np.bincount(label, weights=areas, minlength=count), 1e-12)
    moment = np.zeros((count, 3, 3))
    np.add.at(moment, label, areas[:, None, None] * second)
    first = np.zeros((count, 3))
    np.add.at(first, label, areas[:, None] * summed / 3.0)
    centroid = first / total[:, None]
    covariance = moment / total[:, None, None] - np.einsum("ri,rj->rij", centroid, centroid)
    # Project onto the plane, then the smaller of the two in-plane spreads.
    projector = np.eye(3) - np.einsum("ri,rj->rij", region_normal, region_normal)
    in_plane = projector @ covariance @ projector
    spread = np.linalg.eigvalsh(in_plane)  # one ~0 (the normal), then the two widths
    return np.sqrt(12.0 * np.maximum(spread[:, 1], 0.0))


def region_faces(
    mesh: trimesh.Trimesh, label: np.ndarray, kept: np.ndarray, region_normal: np.ndarray, width: np.ndarray
) -> list[PlanarFace]:
    """PlanarFace objects for the regions ``kept`` (K,) of a labelled mesh (see
    :func:`region_widths`): each region's outline is its triangles' edges that no other of
    its triangles shares, with the in-plane direction into the region."""
    faces = np.asarray(mesh.faces)
    areas = np.asarray(mesh.area_faces, dtype=np.float64)
    region_area = np.bincount(label, weights=areas, minlength=len(region_normal))
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    chosen = np.isin(label, kept)
    face_ids = np.flatnonzero(chosen)
    # Each triangle's three edges (a, b) and the opposite vertex c.
    tri = faces[face_ids]
    a = tri[:, [0, 1, 2]].ravel()
    b = tri[:, [1, 2, 0]].ravel()
    c = tri[:, [2, 0, 1]].ravel()
    region = np.repeat(label[face_ids], 3)
    key = np.stack([region, np.minimum(a, b), np.maximum(a, b)], axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    boundary = counts[inverse.ravel()] == 1
    a, b, c, region = a[boundary], b[boundary], c[boundary], region[boundary]
    start, end, opposite = vertices[a], vertices[b], vertices[c]
    direction = end - start
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)
    toward = opposite - start
    inward = toward - np.einsum("ij,ij->i", toward, direction)[:, None] * direction
    inward /= np.maximum(np.linalg.norm(inward, axis=1, keepdims=True), 1e-12)
    order = np.argsort(region, kind="stable")
    region, start, end, inward = region[order], start[order], end[order], inward[order]
    splits = np.searchsorted(region, kept)
    stops = np.searchsorted(region, kept, side="right")

    out = []
    for r, lo, hi in zip(kept, splits, stops, strict=True):
        if hi <= lo:
            continue
        normal = region_normal[r]
        members = faces[label == r]
        offset = float(np.mean(vertices[np.unique(members)] @ normal))
        outline = np.stack([start[lo:hi], end[lo:hi]], axis=1)
        triangles = vertices[members]
        area = float(region_area[r])
        out.append(PlanarFace(normal, offset, float(width[r]), area, outline, inward[lo:hi], triangles))
    return out
