"""3D corners of a CAD model: apex, frame, control points and the Σ permutations.

A corner is where three planar faces of the model meet along three feature edges, edges
whose dihedral angle is far from flat (the faces' normals differ by more than
``feature_angle``). The planar faces come from planar_faces.py (grown over the mesh) or from
a STEP file's B-rep (step.py); tessellated curved surfaces make no faces and no corners. Two
faces meet where their outlines run along the line of their two planes within
``merge_radius``: on it at a sharp edge, short of it across a fillet or a small chamfer, and
whether they belong to one body or to two bodies that touch. The apex is the point where the
three planes meet (the sharp corner a rounding removed), so one rounded corner gives one
corner, not several.

The frame (a1, a2, a3) of a corner is the rotation nearest (polar decomposition) to the
matrix whose columns are its three unit edge directions, pointing away from the apex, in an
order that makes their triple product positive: no edge is privileged. The 7 control points
with spacing s are

    M0 = p,  M1..M3 = p + s·a1, p + s·a2, p + s·a3,  M4..M6 = p − s·a1, p − s·a2, p − s·a3

and Σ1 maps the frame (a1, a2, a3) to (a2, a3, a1): on point indices [0, 2, 3, 1, 5, 6, 4].
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.ndimage import binary_fill_holes

from cornet.geometry import nearest_rotation
from cornet.mesh import CadModel
from cornet.planar_faces import FaceCensus, PlanarFace, planar_faces, prepared_mesh

IDENTITY = np.array([0, 1, 2, 3, 4, 5, 6])
SIGMA1 = np.array([0, 2, 3, 1, 5, 6, 4])
SIGMA2 = SIGMA1[SIGMA1]
PERMUTATIONS = (IDENTITY, SIGMA1, SIGMA2)
"""Index arrays p such that ``points[..., p, :]`` relabels the corner by I, Σ1, Σ2."""
MIRRORED = tuple(np.array([0, 1, 3, 2, 4, 6, 5])[p] for p in PERMUTATIONS)
"""The three non-cyclic orders: axes 2 and 3 swapped, then I, Σ1, Σ2. A corner's image does
not always tell its handedness (a convex corner and a concave one can look alike), so a
detector may label the right points in a mirrored order."""
ALL_ORDERS = PERMUTATIONS + MIRRORED


def _reversed_orders() -> tuple[np.ndarray, ...]:
    """The relabellings by the rotations of the corner's frame that reverse some axes (a_k →
    −a_σ(k), two or none of them reversed, σ even or odd to match): 21, the 24 rotations that
    map the seven points onto themselves (an octahedron and its centre) less the three cyclic."""
    orders = []
    for perm in itertools.permutations(range(3)):
        parity = 1 if sum(perm[i] > perm[j] for i in range(3) for j in range(i + 1, 3)) % 2 == 0 else -1
        for signs in itertools.product((1, -1), repeat=3):
            if parity * np.prod(signs) == 1 and min(signs) < 0:
                plus = [(1 if s > 0 else 4) + perm[k] for k, s in enumerate(signs)]
                minus = [(4 if s > 0 else 1) + perm[k] for k, s in enumerate(signs)]
                orders.append(np.array([0, *plus, *minus]))
    return tuple(orders)


REVERSED = _reversed_orders()
"""Relabellings that swap the points p + s·a and p − s·a of some axes: seven points read with
their arms on the wrong sides of the apex are the image of a corner turned by one of these
rotations. Neither the loss nor the pose search forgives them; the breakdown counts them."""
LABEL_ORDERS = {"cyclic": PERMUTATIONS, "any": ALL_ORDERS}
"""The relabellings a detector's loss forgives, by name; the pose search must then try them all."""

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
class CornerSettings:
    """How corners are found. Lengths in mm; ``None`` means a share of the diameter.

    Attributes:
        feature_angle_deg: the smallest angle between two faces' normals at a corner's edge.
            Tessellated curved surfaces bend less than this between facets.
        merge_radius: fillets, chamfers and gaps narrower than this are bridged: the two
            faces on either side still meet. Default: 6% of the diameter.
        min_edge_length: faces narrower than this are not faces (fillets, chamfers, sheet
            edges), and corners with a shorter edge are dropped: tiny steps, grooves and
            bosses that no image shows as a corner. Default: 3% of the diameter.
        plane_tolerance_deg: how far a triangle's normal may turn from its face's.
    """

    feature_angle_deg: float = 30.0
    merge_radius: float | None = None
    min_edge_length: float | None = None
    plane_tolerance_deg: float = 8.0

    def resolved(self, diameter: float) -> tuple[float, float]:
        """(merge_radius, min_edge_length) in mm for a model of this diameter."""
        reach = 0.06 * diameter if self.merge_radius is None else float(self.merge_radius)
        shortest = 0.03 * diameter if self.min_edge_length is None else float(self.min_edge_length)
        return reach, shortest


@dataclass(frozen=True)
class CornerCensus:
    """Why a model has the corners it has: counts at each step of the search.

    Attributes:
        faces: the planar-face census (faces kept, and set aside as thin or faceted).
        meeting_pairs: pairs of faces that meet along an edge.
        triples: triples of faces meeting pairwise, each a candidate corner.
        flat: candidates rejected because their three normals are nearly coplanar (a fold).
        apart: candidates whose edges do not reach the point where the planes meet.
        short: candidates with an edge shorter than ``min_edge_length``.
        hidden: corners no camera can see (inside a closed assembly).
        merged: corners merged into a neighbour within ``merge_radius``.
        corners: corners found.
        merge_radius, min_edge_length: the values used (mm).
    """

    faces: FaceCensus
    meeting_pairs: int = 0
    triples: int = 0
    flat: int = 0
    apart: int = 0
    short: int = 0
    hidden: int = 0
    merged: int = 0
    corners: int = 0
    merge_radius: float = 0.0
    min_edge_length: float = 0.0

    def explain(self) -> list[str]:
        """Lines for a person: what was found, what was set aside, and what would change it."""
        f = self.faces
        lines = [
            f"{f.planar} planar faces (of {f.regions} flat regions); set aside: {f.thin} narrower than "
            f"{self.min_edge_length:.3g} mm (fillets, chamfers, sheet edges, facets), {f.faceted} facets of "
            f"curved surfaces",
            f"{self.meeting_pairs} pairs of faces meet along an edge; {self.triples} triples meet pairwise; "
            f"rejected: {self.flat} nearly flat, {self.apart} edges not reaching the apex, {self.short} with an "
            f"edge under {self.min_edge_length:.3g} mm, {self.hidden} hidden inside the model, {self.merged} merged",
        ]
        if self.corners:
            return lines
        if f.planar < 3:
            if f.thin and f.widest_thin > 0:
                lines.append(
                    f"too few planar faces: the widest face set aside is {f.widest_thin:.3g} mm wide; "
                    f"--min-edge {0.9 * f.widest_thin:.2g} (min_edge_length) would keep it"
                )
            else:
                lines.append("too few planar faces: the model is curved or blended (no corners by definition)")
        elif self.meeting_pairs == 0 or self.triples == 0:
            lines.append(
                f"no three planar faces meet within --merge-radius {self.merge_radius:.3g} mm: rounded corners "
                "with a larger radius are not corners; a larger --merge-radius bridges them"
            )
        elif self.short:
            lines.append("every candidate has a short edge; a smaller --min-edge (min_edge_length) keeps them")
        return lines


@dataclass(frozen=True)
class CornerSearch:
    """The corners of a model and the census that explains them."""

    corners: Corners
    census: CornerCensus


@dataclass(frozen=True)
class _Meeting:
    """Where two planar faces meet: runs along the line of their planes.

    ``runs`` (K, 2) are parameter intervals t along ``point + t · direction`` where both
    outlines follow the line (within the merge radius); ``convex`` (K,) per run.
    """

    point: np.ndarray
    direction: np.ndarray
    runs: np.ndarray
    convex: np.ndarray


def find_corners(model: CadModel, settings: CornerSettings | None = None) -> CornerSearch:
    """Find the 3D corners of ``model`` and say why they are what they are.

    Planar faces come from the B-rep where the model was read from a STEP file, else from
    the mesh (planar_faces.py). Two faces meet where their outlines run side by side along
    the line of their two planes, within ``merge_radius`` of it and on its near side: at a
    sharp edge the outlines lie on the line; across a fillet or chamfer narrower than the
    radius they stop short of it. Three faces that meet pairwise, with normals well apart,
    give a corner at the point where their planes meet, when each of the three edges starts
    there: the vertex itself for a sharp corner, the virtual sharp apex for a rounded or
    bevelled one. Corners that no camera could see (inside a closed assembly) are dropped.
    """
    settings = settings or CornerSettings()
    diameter = model.diameter
    reach, shortest = settings.resolved(diameter)
    mesh = prepared_mesh(model)
    if model.brep_faces is not None:
        faces, face_census = model.brep_faces.planar_faces(shortest)
    else:
        faces, face_census = planar_faces(mesh, shortest, settings.feature_angle_deg, settings.plane_tolerance_deg)
    census = {"faces": face_census, "merge_radius": reach, "min_edge_length": shortest}
    # One closed body hides nothing from itself; bodies that touch can cover each other's
    # outlines and seal air between them.
    one_body = mesh.is_watertight and mesh.body_count == 1
    occupancy = None if one_body else _Occupancy(mesh, diameter / 128.0)
    if occupancy is not None:
        faces = occupancy.exposed_outlines(faces)  # a floor can be all covered outline
    contact = None if occupancy is None else 1e-3 * diameter
    meetings = _meetings(faces, reach, settings.feature_angle_deg, contact)
    census["meeting_pairs"] = len(meetings)
    neighbours: dict[int, set[int]] = {}
    for i, j in meetings:
        neighbours.setdefault(i, set()).add(j)
        neighbours.setdefault(j, set()).add(i)

    found, rejected = [], {"flat": 0, "apart": 0, "short": 0}
    triples = 0
    for i, j in sorted(meetings):
        for k in sorted(neighbours[i] & neighbours[j]):
            if k <= j:
                continue
            triples += 1
            corner = _corner_of(faces, (i, j, k), meetings, reach, shortest, diameter)
            if isinstance(corner, str):
                rejected[corner] += 1
            else:
                found.append(corner)
    census.update(triples=triples, **rejected)
    if not found:
        return CornerSearch(Corners.empty(), CornerCensus(**census))
    apex, axes, convex, edge_convex, edge_length, outward = (np.array(v) for v in zip(*found, strict=True))
    corners = Corners(apex, axes, convex, edge_convex, edge_length, outward)
    if occupancy is not None:
        seen = ~occupancy.sealed(corners.apex, corners.outward)
        census["hidden"] = int((~seen).sum())
        corners = corners.subset(np.flatnonzero(seen))
    before = len(corners)
    # Rounded corners give several near-identical apexes; distinct corners are at least an
    # edge apart.
    corners = _drop_duplicates(corners, 0.5 * shortest)
    census.update(merged=before - len(corners), corners=len(corners))
    order = np.lexsort(np.round(corners.apex, 3).T)
    return CornerSearch(corners.subset(order), CornerCensus(**census))


def extract_corners(
    model: CadModel,
    feature_angle_deg: float = 30.0,
    merge_radius: float | None = None,
    min_edge_length: float | None = None,
    plane_tolerance_deg: float = 8.0,
) -> Corners:
    """The 3D corners of ``model`` (see :func:`find_corners` and :class:`CornerSettings`).

    Returns:
        :class:`Corners`, sorted by apex (z, then y, then x) so that output is stable.
    """
    settings = CornerSettings(feature_angle_deg, merge_radius, min_edge_length, plane_tolerance_deg)
    return find_corners(model, settings).corners


# Outline segments within this angle of two planes' line run along it.
_PARALLEL_DEG = 15.0


def _meetings(
    faces: list[PlanarFace], reach: float, feature_angle_deg: float, contact: float | None = None
) -> dict[tuple[int, int], _Meeting]:
    """The pairs of faces that meet along an edge, and where. With ``contact`` (mm), also
    where one body stands on another: one face's outline lies on the other's plane, within
    ``contact``, and the other face runs on under it."""
    if len(faces) < 2:
        return {}
    normals = np.array([f.normal for f in faces])
    lower = np.array([f.lower for f in faces]) - reach
    upper = np.array([f.upper for f in faces]) + reach
    overlap = np.all((lower[:, None] <= upper[None]) & (lower[None] <= upper[:, None]), axis=2)
    turn = np.abs(normals @ normals.T) < math.cos(math.radians(feature_angle_deg))
    out = {}
    for i, j in zip(*np.nonzero(np.triu(overlap & turn, 1)), strict=True):
        meeting = _meeting(faces[i], faces[j], reach, contact)
        if meeting is not None:
            out[(int(i), int(j))] = meeting
    return out


def _meeting(a: PlanarFace, b: PlanarFace, reach: float, contact: float | None) -> _Meeting | None:
    direction = np.cross(a.normal, b.normal)
    direction /= np.linalg.norm(direction)
    # The point of the line nearest the origin: n_a·x = o_a, n_b·x = o_b, d·x = 0.
    point = np.linalg.solve(np.array([a.normal, b.normal, direction]), [a.offset, b.offset, 0.0])
    runs_a, side_a = _along(a, point, direction, b.normal, reach)
    runs_b, side_b = _along(b, point, direction, a.normal, reach)
    gap = 0.25 * reach  # a T-junction or a short stretch of another face breaks no run
    runs, convex = np.zeros((0, 2)), np.zeros(0, bool)
    if len(runs_a) and len(runs_b):
        runs = _intersect(_union(runs_a, gap), _union(runs_b, gap))
        convex = np.array(
            [_side_within(runs_a, side_a, run) < 0 and _side_within(runs_b, side_b, run) < 0 for run in runs], bool
        )
    if contact is not None:
        standing = [_standing(a, b, point, direction, contact), _standing(b, a, point, direction, contact)]
        standing = [r for r in standing if len(r)]
        if standing:
            extra = _union(np.concatenate(standing), gap)
            runs = np.concatenate([runs, extra])
            convex = np.concatenate([convex, np.zeros(len(extra), bool)])  # a wall on a floor: concave
    if not len(runs):
        return None
    return _Meeting(point, direction, runs, convex)


def _standing(upright: PlanarFace, base: PlanarFace, point, direction, contact) -> np.ndarray:
    """t intervals (M, 2) where ``upright``'s outline lies on the line and ``base`` runs on
    under it, on its front side: a wall of one body standing on a face of another."""
    segments = upright.outline
    relative = segments - point
    t = relative @ direction
    on_line = np.linalg.norm(relative - t[..., None] * direction, axis=2).max(axis=1) <= contact
    in_front = upright.inward @ base.normal > 0.5
    keep = on_line & in_front
    if not keep.any():
        return np.zeros((0, 2))
    # The base must run on in front of the upright face, where the corner is seen.
    ahead = 10.0 * contact * upright.normal
    quarter = segments[keep, 0] * 0.75 + segments[keep, 1] * 0.25 + ahead
    three_quarters = segments[keep, 0] * 0.25 + segments[keep, 1] * 0.75 + ahead
    under = base.covers(quarter, contact) & base.covers(three_quarters, contact)
    return np.sort(t[keep][under], axis=1)


def _along(face: PlanarFace, point, direction, other_normal, reach) -> tuple[np.ndarray, np.ndarray]:
    """The outline segments of ``face`` that run along the line, as t intervals (M, 2), and
    for each the side of the other plane the face lies on (inward · other normal, (M,))."""
    segments = face.outline
    along = segments[:, 1] - segments[:, 0]
    length = np.linalg.norm(along, axis=1)
    parallel = np.abs(along @ direction) > math.cos(math.radians(_PARALLEL_DEG)) * np.maximum(length, 1e-12)
    relative = segments - point
    t = relative @ direction  # (S, 2)
    off = relative - t[..., None] * direction
    near = np.linalg.norm(off, axis=2).max(axis=1) < reach
    # The line lies outside the face (or on its outline), not across it: a sheet's far side or
    # a wall behind a fold runs parallel too, but the line then crosses the face itself.
    beyond = np.einsum("ij,ij->i", -off.mean(axis=1), face.inward) <= 0.02 * reach
    keep = parallel & near & beyond & (length > 0)
    return np.sort(t[keep], axis=1), face.inward[keep] @ other_normal


def _union(intervals: np.ndarray, gap: float) -> np.ndarray:
    """Merge intervals (M, 2) that overlap or lie within ``gap`` of each other."""
    intervals = intervals[np.argsort(intervals[:, 0])]
    merged = [list(intervals[0])]
    for lo, hi in intervals[1:]:
        if lo <= merged[-1][1] + gap:
            merged[-1][1] = max(merged[-1][1], hi)
        else:
            merged.append([lo, hi])
    return np.array(merged)


def _intersect(first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """Pairwise intersections of two sets of disjoint intervals, nonempty ones."""
    lo = np.maximum(first[:, None, 0], second[None, :, 0])
    hi = np.minimum(first[:, None, 1], second[None, :, 1])
    good = hi > lo
    runs = np.stack([lo[good], hi[good]], axis=1)
    return runs[np.argsort(runs[:, 0])] if len(runs) else runs.reshape(0, 2)


def _side_within(intervals: np.ndarray, side: np.ndarray, run: np.ndarray) -> float:
    inside = (intervals[:, 1] > run[0]) & (intervals[:, 0] < run[1])
    return float(side[inside].mean()) if inside.any() else float(side.mean())


def _corner_of(faces, triple, meetings, reach, min_edge_length, diameter):
    """The corner where three faces meet, or the reason they make none
    ("flat", "apart", "short")."""
    normals = np.array([faces[i].normal for i in triple])
    if abs(np.linalg.det(normals)) < _MIN_SPREAD:
        return "flat"  # nearly coplanar normals: a fold, not a corner
    apex = np.linalg.solve(normals, [faces[i].offset for i in triple])
    directions, convex, lengths = [], [], []
    for a, b in ((0, 1), (1, 2), (2, 0)):
        meeting = meetings[tuple(sorted((triple[a], triple[b])))]
        t_apex = float((apex - meeting.point) @ meeting.direction)
        ahead = meeting.runs[:, 1] - t_apex
        behind = t_apex - meeting.runs[:, 0]
        # A run starts at the apex when the apex lies within reach of one of its ends.
        starts = np.minimum(np.abs(ahead), np.abs(behind)) <= reach
        inside = (ahead > 0) & (behind > 0)
        usable = starts | inside
        if not usable.any():
            return "apart"
        reach_ahead = np.where(usable, ahead, -np.inf)
        reach_behind = np.where(usable, behind, -np.inf)
        if reach_ahead.max() >= reach_behind.max():
            index, sign, length = int(np.argmax(reach_ahead)), 1.0, float(reach_ahead.max())
        else:
            index, sign, length = int(np.argmax(reach_behind)), -1.0, float(reach_behind.max())
        if length < min_edge_length:
            return "short"
        directions.append(sign * meeting.direction)
        lengths.append(min(length, diameter))
        convex.append(bool(meeting.convex[index]))
    directions = np.array(directions)
    axes, order = frame_from_edges(directions)
    outward = normals.sum(0)
    outward /= max(np.linalg.norm(outward), 1e-12)
    edge_convex = np.array(convex)[order]
    return apex, axes, bool(edge_convex.all()), edge_convex, np.array(lengths)[order], outward


class _Occupancy:
    """The model's material and any air sealed inside it, on a voxel grid of ``pitch``, and
    which outlines another body covers."""

    def __init__(self, mesh: trimesh.Trimesh, pitch: float) -> None:
        self.pitch = pitch
        self.origin = mesh.bounds[0] - 8 * pitch
        self.shape = np.ceil((mesh.bounds[1] + 8 * pitch - self.origin) / pitch).astype(int)
        shell = np.zeros(self.shape, bool)
        index = np.floor((_surface_points(mesh, pitch / 2) - self.origin) / pitch).astype(int)
        shell[tuple(index.T)] = True
        self.solid = binary_fill_holes(shell)  # the shell, the material inside it, sealed air

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(N,) True where points (N, 3) fall in material or sealed air."""
        index = np.floor((points - self.origin) / self.pitch).astype(int)
        inside = np.all((index >= 0) & (index < self.shape), axis=1)
        out = np.zeros(len(points), bool)
        out[inside] = self.solid[tuple(index[inside].T)]
        return out

    def exposed_outlines(self, faces: list[PlanarFace]) -> list[PlanarFace]:
        """The faces without the outline segments that another body covers: where a slab sits
        on another, the lower one's outline runs under it and is no edge anyone sees. A
        segment is covered when a point above its face, just inside it, falls in a filled
        cell: in material, or in a gap between bodies narrower than a few cells, which no
        camera sees into either."""
        out = []
        for f in faces:
            probe = f.outline.mean(axis=1) + 1.5 * self.pitch * f.inward + 2.5 * self.pitch * f.normal
            seen = ~self.contains(probe)
            out.append(dataclasses.replace(f, outline=f.outline[seen], inward=f.inward[seen]))
        return out

    def sealed(self, apex: np.ndarray, outward: np.ndarray) -> np.ndarray:
        """(N,) True where the air just outside each corner is sealed inside the model."""
        out = np.ones(len(apex), bool)
        for distance in (2.5 * self.pitch, 4.5 * self.pitch):
            out &= self.contains(apex + distance * outward)
        return out


def _surface_points(mesh: trimesh.Trimesh, spacing: float) -> np.ndarray:
    """(M, 3) points on every triangle, no two neighbours more than ``spacing`` apart: a
    regular barycentric grid per triangle, as fine as its longest edge needs."""
    triangles = np.asarray(mesh.triangles, dtype=np.float64)
    longest = np.linalg.norm(triangles - np.roll(triangles, 1, axis=1), axis=2).max(axis=1)
    steps = np.maximum(np.ceil(longest / spacing).astype(int), 1)
    points = [triangles.reshape(-1, 3)]
    for n in np.unique(steps[steps > 1]):  # a triangle of one step is its vertices
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = i + j <= n
        weights = np.stack([i[keep], j[keep], n - i[keep] - j[keep]], axis=1) / n  # (K, 3)
        points.append((weights[None] @ triangles[steps == n]).reshape(-1, 3))
    return np.concatenate(points)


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
