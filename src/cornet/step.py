"""STEP files: the B-rep's own faces for the corner search, and a mesh from the same B-rep.

A STEP file knows its faces exactly: which are planes, and where each ends. The corner
search (corners.py) then needs no face finding on a mesh: the planar B-rep faces are its
faces, so sharp corners sit at the B-rep's vertices and filleted or chamfered ones at the
virtual apex of the three planes, and curved faces never pass for flat ones. The mesh that
renders the model is tessellated from the same B-rep, so both agree.

Reading STEP needs OpenCASCADE through the optional extra ``pip install 'cornet[step]'``
(the ``cadquery-ocp`` wheel).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from cornet.mesh import CadModel, MeshError
from cornet.planar_faces import FaceCensus, PlanarFace, region_faces, region_widths

STEP_SUFFIXES = (".step", ".stp")
STEP_EXTRA = "pip install 'cornet[step]'"


@dataclass(frozen=True)
class BrepFaces:
    """The planar faces of a B-rep, tessellated: what :func:`cornet.corners.find_corners`
    takes instead of faces found on the mesh.

    Attributes:
        mesh: the planar faces' triangles only.
        label: (F,) B-rep face of each triangle, 0..P-1.
        normal: (P, 3) exact outward normal of each planar face.
        curved: how many faces of the B-rep are not planes (cylinders, fillets, splines, ...).
    """

    mesh: trimesh.Trimesh
    label: np.ndarray
    normal: np.ndarray
    curved: int

    def planar_faces(self, min_width: float) -> tuple[list[PlanarFace], FaceCensus]:
        """The planar faces at least ``min_width`` mm wide, and the census."""
        if len(self.normal) == 0:
            return [], FaceCensus(self.curved, 0, 0, 0, 0.0)
        width = region_widths(self.mesh, self.label, self.normal)
        wide = width >= min_width
        faces = region_faces(self.mesh, self.label, np.flatnonzero(wide), self.normal, width)
        thin = width[~wide]
        census = FaceCensus(
            regions=len(self.normal) + self.curved,
            planar=len(faces),
            thin=int((~wide).sum()),
            faceted=0,
            widest_thin=float(thin.max()) if len(thin) else 0.0,
        )
        return faces, census


def load_step(path: str | Path, scale: float | None = None, name: str | None = None) -> CadModel:
    """Read a STEP file as a :class:`CadModel` in millimetres with its B-rep's planar faces.

    STEP files carry their unit; OpenCASCADE converts to millimetres, so ``scale`` is only
    for a file whose unit is wrong.

    Raises:
        MeshError: no OpenCASCADE (the message names the extra), a missing, unreadable or
            empty file.
    """
    path = Path(path)
    if not path.is_file():
        raise MeshError(f"{path}: no such file")
    try:
        from OCP.IFSelect import IFSelect_RetDone
        from OCP.STEPControl import STEPControl_Reader
    except ImportError:
        raise MeshError(f"{path}: reading STEP files needs OpenCASCADE: {STEP_EXTRA}") from None
    reader = STEPControl_Reader()
    if reader.ReadFile(str(path)) != IFSelect_RetDone:
        raise MeshError(f"{path}: not a readable STEP file")
    reader.TransferRoots()
    shape = reader.OneShape()
    if shape is None or shape.IsNull():
        raise MeshError(f"{path}: the STEP file holds no shape")
    vertices, faces, planar_label, planar_normal, curved = _tessellate(shape)
    if len(faces) == 0:
        raise MeshError(f"{path}: the STEP file holds no faces (wireframe or points only)")
    factor = 1.0 if scale is None else float(scale)
    if not np.isfinite(factor) or factor <= 0:
        raise MeshError(f"{path}: scale must be a positive number. Got {scale}")
    vertices = vertices * factor
    mesh = trimesh.Trimesh(vertices, faces, process=True)
    planar = planar_label >= 0
    planar_mesh = trimesh.Trimesh(vertices, faces[planar], process=False)
    brep = BrepFaces(planar_mesh, planar_label[planar], planar_normal, curved)
    label = name or path.stem
    return CadModel(np.asarray(mesh.vertices), np.asarray(mesh.faces), name=label, path=path, brep_faces=brep)


def _tessellate(shape) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Triangulate every face of ``shape``.

    Returns:
        vertices (V, 3), triangles (F, 3) wound outward, planar label (F,) (index of the
        planar face, -1 on curved faces), planar normals (P, 3), number of curved faces.
    """
    from OCP.Bnd import Bnd_Box
    from OCP.BRep import BRep_Tool
    from OCP.BRepAdaptor import BRepAdaptor_Surface
    from OCP.BRepBndLib import BRepBndLib
    from OCP.BRepMesh import BRepMesh_IncrementalMesh
    from OCP.GeomAbs import GeomAbs_Plane
    from OCP.TopAbs import TopAbs_FACE, TopAbs_REVERSED
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopLoc import TopLoc_Location
    from OCP.TopoDS import TopoDS

    box = Bnd_Box()
    BRepBndLib.Add_s(shape, box)
    lo, hi = np.array(box.CornerMin().Coord()), np.array(box.CornerMax().Coord())
    diagonal = float(np.linalg.norm(hi - lo)) or 1.0
    # 0.05% of the size: curved faces within a fraction of a pixel in any view cornet renders.
    BRepMesh_IncrementalMesh(shape, 5e-4 * diagonal, False, math.radians(12.0), True)

    vertices, triangles, labels, normals = [], [], [], []
    offset, curved = 0, 0
    explorer = TopExp_Explorer(shape, TopAbs_FACE)
    while explorer.More():
        face = TopoDS.Face(explorer.Current())
        explorer.Next()
        location = TopLoc_Location()
        triangulation = BRep_Tool.Triangulation_s(face, location)
        if triangulation is None or triangulation.NbTriangles() == 0:
            continue
        transform = location.Transformation()
        nodes = np.array(
            [triangulation.Node(i).Transformed(transform).Coord() for i in range(1, triangulation.NbNodes() + 1)]
        )
        tris = np.array([triangulation.Triangle(i).Get() for i in range(1, triangulation.NbTriangles() + 1)]) - 1
        if face.Orientation() == TopAbs_REVERSED:
            tris = tris[:, ::-1]
        surface = BRepAdaptor_Surface(face)
        if surface.GetType() == GeomAbs_Plane:
            axis = np.array(surface.Plane().Axis().Direction().Coord())
            facing = np.cross(nodes[tris[:, 1]] - nodes[tris[:, 0]], nodes[tris[:, 2]] - nodes[tris[:, 0]]).sum(0)
            normals.append(axis if axis @ facing >= 0 else -axis)  # exact, and outward as wound
            labels.append(np.full(len(tris), len(normals) - 1))
        else:
            curved += 1
            labels.append(np.full(len(tris), -1))
        vertices.append(nodes)
        triangles.append(tris + offset)
        offset += len(nodes)
    if not triangles:
        return np.zeros((0, 3)), np.zeros((0, 3), int), np.zeros(0, int), np.zeros((0, 3)), curved
    return (
        np.concatenate(vertices),
        np.concatenate(triangles),
        np.concatenate(labels),
        np.array(normals).reshape(-1, 3),
        curved,
    )
