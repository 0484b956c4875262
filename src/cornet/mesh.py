"""CAD models: loading (PLY, OBJ, STL, ...), units, diameter, bounding box, surface samples."""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError

from cornet.errors import CornetError


class MeshError(CornetError, ValueError):
    """A CAD file that cannot serve as a model; the message names the file."""


class MeshWarning(UserWarning):
    """A CAD file with a defect that cornet can work around."""


# Part sizes that cornet expects in millimetres; outside them the file's unit is suspect.
_METRES_BELOW_MM = 2.0
_INCHES_BELOW_MM = 15.0
_MAX_PLAUSIBLE_MM = 20000.0


@dataclass(frozen=True)
class ModelInfo:
    """What BOP's models_info.json stores of one model (mm)."""

    diameter: float
    min_xyz: np.ndarray
    size_xyz: np.ndarray
    symmetries_discrete: list[np.ndarray] = field(default_factory=list)  # (4, 4) each
    symmetries_continuous: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)

    @property
    def is_symmetric(self) -> bool:
        return bool(self.symmetries_discrete or self.symmetries_continuous)


@dataclass(eq=False)
class CadModel:
    """A triangle mesh in millimetres, in its model frame.

    Attributes:
        vertices: (V, 3) float64, mm.
        faces: (F, 3) int64 vertex indices, counter-clockwise seen from outside.
        name: a label (the file stem by default).
        path: where it was read from, if anywhere.
        brep_faces: for a model read from a STEP file, the B-rep's planar faces
            (:class:`cornet.step.BrepFaces`): the corner search takes its faces from them
            instead of finding them again on the mesh.
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str = "model"
    path: Path | None = None
    brep_faces: object | None = None

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64)
        where = f" ({self.path})" if self.path else ""
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3 or len(self.vertices) == 0:
            raise MeshError(f"model {self.name}{where} has no vertices")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or len(self.faces) == 0:
            raise MeshError(f"model {self.name}{where} has no triangle faces")
        if not np.all(np.isfinite(self.vertices)):
            raise MeshError(f"model {self.name}{where} has non-finite vertex coordinates")
        if self.faces.min() < 0 or self.faces.max() >= len(self.vertices):
            raise MeshError(f"model {self.name}{where} has face indices out of range")

    @functools.cached_property
    def trimesh(self) -> trimesh.Trimesh:
        """The trimesh view (built once, vertices merged, unused ones kept)."""
        return trimesh.Trimesh(self.vertices, self.faces, process=False)

    @functools.cached_property
    def diameter(self) -> float:
        """The largest distance between two vertices (exact, over the convex hull)."""
        return diameter(self.vertices)

    @functools.cached_property
    def bounding_box(self) -> tuple[np.ndarray, np.ndarray]:
        """(min_xyz, max_xyz), each (3,)."""
        used = self.vertices[np.unique(self.faces)]
        return used.min(axis=0), used.max(axis=0)

    def bbox_corners(self) -> np.ndarray:
        """The 8 corners (8, 3) of the axis-aligned bounding box, x fastest."""
        lo, hi = self.bounding_box
        grid = np.array([[i & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], dtype=float)
        return lo + grid * (hi - lo)

    def info(self) -> ModelInfo:
        lo, hi = self.bounding_box
        return ModelInfo(diameter=self.diameter, min_xyz=lo, size_xyz=hi - lo)

    def sample_points(self, count: int, seed: int = 0) -> np.ndarray:
        """``count`` points (count, 3) spread evenly over the surface (area-weighted)."""
        points, _ = trimesh.sample.sample_surface(self.trimesh, count, seed=seed)
        return np.asarray(points, dtype=np.float64)

    def simplified(self, cell: float) -> CadModel:
        """:func:`simplify` of this model, made once per cell size."""
        cache = self.__dict__.setdefault("_simplified", {})
        if cell not in cache:
            cache[cell] = simplify(self, cell)
        return cache[cell]

    def face_normals(self) -> np.ndarray:
        """(F, 3) unit normals of the faces."""
        return np.asarray(self.trimesh.face_normals, dtype=np.float64)


def diameter(points: np.ndarray) -> float:
    """The largest distance between two of ``points`` (N, 3), via their convex hull."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) < 2:
        return 0.0
    try:
        hull = points[ConvexHull(points).vertices]
    except QhullError:  # flat or degenerate sets: fall back to all points
        hull = points
    best = 0.0
    for start in range(0, len(hull), 1024):  # chunks keep memory at 1024 × H
        block = hull[start : start + 1024]
        d2 = ((block[:, None, :] - hull[None, :, :]) ** 2).sum(-1)
        best = max(best, float(d2.max()))
    return float(np.sqrt(best))


def _unit_problem(diam: float, path: Path) -> str | None:
    if diam < _METRES_BELOW_MM:
        return (
            f"{path}: the model's diameter is {diam:.4g} units; cornet works in millimetres and "
            f"this looks like metres. Pass --scale 1000 (or scale=1000.0) to convert, or "
            f"--scale 1 if the part really is that small"
        )
    if diam < _INCHES_BELOW_MM:
        return (
            f"{path}: the model's diameter is {diam:.4g} units; cornet works in millimetres and "
            f"this may be inches or centimetres. Pass --scale 25.4 for inches, --scale 10 for "
            f"centimetres, or --scale 1 if it is millimetres"
        )
    if diam > _MAX_PLAUSIBLE_MM:
        return (
            f"{path}: the model's diameter is {diam:.4g} units, over 20 m if millimetres; "
            f"pass --scale (e.g. --scale 0.001 for micrometres) to convert to millimetres"
        )
    return None


def load_mesh(path: str | Path, scale: float | None = None, name: str | None = None) -> CadModel:
    """Read a CAD file (PLY, OBJ, STL, OFF, GLB, ..., or STEP) as a :class:`CadModel` in mm.

    A STEP file (.step, .stp) is read with its B-rep (:func:`cornet.step.load_step`, the
    optional extra ``cornet[step]``): its unit is in the file.

    Args:
        path: the file.
        scale: factor from the file's unit to millimetres. ``None`` means the file is in
            millimetres, and a model whose size suggests metres or inches is refused.
        name: label for the model (default: the file stem).

    Raises:
        MeshError: missing, unreadable or empty file, a point cloud, a mesh with no faces,
            or a size that suggests another unit.
    """
    path = Path(path)
    if path.suffix.lower() in (".step", ".stp"):
        from cornet.step import load_step

        return load_step(path, scale=scale, name=name)
    loaded = _read_file(path)
    if isinstance(loaded, trimesh.Scene):
        geometries = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)]
        if not geometries and any(isinstance(g, trimesh.PointCloud) for g in loaded.geometry.values()):
            raise MeshError(f"{path}: holds a point cloud, not a mesh: cornet needs triangle faces")
        loaded = trimesh.util.concatenate(geometries) if geometries else None
    if isinstance(loaded, trimesh.PointCloud):
        raise MeshError(f"{path}: holds a point cloud, not a mesh: cornet needs triangle faces")
    if loaded is None or not hasattr(loaded, "faces") or len(loaded.vertices) == 0:
        raise MeshError(f"{path}: holds no mesh geometry (corrupt, or not a PLY/OBJ/STL/OFF mesh)")
    if len(loaded.faces) == 0:
        raise MeshError(f"{path}: the mesh has no faces (a point cloud?); cornet needs triangles")
    mesh = trimesh.Trimesh(loaded.vertices, loaded.faces, process=True, validate=True)
    if len(mesh.faces) == 0:
        raise MeshError(f"{path}: all faces are degenerate (zero area)")
    if not np.all(np.isfinite(mesh.vertices)):
        raise MeshError(f"{path}: vertex coordinates are not finite")

    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    size = None
    if scale is None:
        size = diameter(vertices)
        problem = _unit_problem(size, path)
        if problem:
            raise MeshError(problem)
    else:
        if not np.isfinite(scale) or scale <= 0:
            raise MeshError(f"{path}: scale must be a positive number. Got {scale}")
        vertices = vertices * float(scale)

    if not mesh.is_winding_consistent:
        warnings.warn(
            f"{path}: faces are not consistently oriented; convex/concave labels of corners may be wrong",
            MeshWarning,
            stacklevel=2,
        )
    edges = np.sort(mesh.edges, axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    if np.any(counts > 2):
        warnings.warn(
            f"{path}: the mesh is not manifold ({int(np.sum(counts > 2))} edges shared by more "
            f"than two faces); normals and corners next to them may be unreliable",
            MeshWarning,
            stacklevel=2,
        )
    model = CadModel(vertices, np.asarray(mesh.faces), name=name or path.stem, path=path)
    if size is not None:
        model.__dict__["diameter"] = size  # measured above, on the same vertices
    return model


def _read_file(path: Path):
    """What trimesh reads from ``path`` unprocessed (a mesh, a scene, a point cloud)."""
    if not path.exists():
        raise MeshError(f"{path}: no such file")
    if not path.is_file():
        raise MeshError(f"{path}: not a file")
    if path.stat().st_size == 0:
        raise MeshError(f"{path}: the file is empty")
    try:
        return trimesh.load(path, process=False)
    except Exception as error:  # trimesh raises many types for corrupt files
        raise MeshError(f"{path}: cannot read it as a mesh ({type(error).__name__}: {error})") from None


def read_vertices(path: str | Path) -> np.ndarray:
    """The vertices (V, 3) of a mesh file exactly as stored, duplicates kept: the points the
    BOP toolkit evaluates ADD, ADI, MSSD and MSPD on (``load_mesh`` merges duplicates)."""
    path = Path(path)
    loaded = _read_file(path)
    if isinstance(loaded, trimesh.Scene):
        loaded = trimesh.util.concatenate(list(loaded.dump())) if loaded.geometry else None
    vertices = np.asarray(getattr(loaded, "vertices", np.empty((0, 3))), dtype=np.float64)
    if len(vertices) == 0:
        raise MeshError(f"{path}: holds no vertices")
    return vertices


def simplify(model: CadModel, cell: float) -> CadModel:
    """A coarser copy of ``model`` by vertex clustering on a grid of ``cell`` mm.

    Every vertex moves by less than ``cell`` · √3; faces that collapse are dropped. Fast, and
    enough for renderings whose pixels are larger than ``cell`` (pose scoring).
    """
    if cell <= 0:
        return model
    keys = np.floor((model.vertices - model.vertices.min(0)) / cell).astype(np.int64)
    _, cluster, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    cluster = cluster.ravel()
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, cluster, model.vertices)
    vertices = sums / counts[:, None]
    faces = cluster[model.faces]
    keep = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    faces = faces[keep]
    _, first = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)
    faces = faces[np.sort(first)]
    if len(faces) == 0:
        return model
    return CadModel(vertices, faces, name=f"{model.name}@{cell:g}mm", path=model.path)


def box_mesh(size: tuple[float, float, float], center: tuple[float, float, float] = (0, 0, 0)):
    """A closed box (12 triangles) of ``size`` mm centred at ``center``, outward faces."""
    box = trimesh.creation.box(extents=size)
    box.apply_translation(center)
    return CadModel(box.vertices, box.faces, name="box")


def from_trimesh(mesh: trimesh.Trimesh, name: str = "model") -> CadModel:
    """Wrap a trimesh mesh (mm) as a CadModel."""
    return CadModel(np.asarray(mesh.vertices), np.asarray(mesh.faces), name=name)
