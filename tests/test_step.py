"""STEP input: the B-rep's planar faces give the corners; a missing extra is named."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import hide_package

from cornet.corners import find_corners
from cornet.mesh import CadModel, MeshError, load_mesh
from cornet.parts import chamfered_block, filleted_block, l_bracket, match_corners, pocket_block

try:
    import OCP  # noqa: F401

    HAVE_OCP = True
except ImportError:
    HAVE_OCP = False

needs_ocp = pytest.mark.skipif(not HAVE_OCP, reason="STEP needs the optional extra: pip install 'cornet[step]'")


def _write_step(shape, path) -> None:
    from OCP.Interface import Interface_Static
    from OCP.STEPControl import STEPControl_AsIs, STEPControl_Writer

    Interface_Static.SetCVal_s("write.step.unit", "MM")
    writer = STEPControl_Writer()
    writer.Transfer(shape, STEPControl_AsIs)
    writer.Write(str(path))


def _edges(shape):
    from OCP.TopAbs import TopAbs_EDGE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    explorer = TopExp_Explorer(shape, TopAbs_EDGE)
    while explorer.More():
        yield TopoDS.Edge(explorer.Current())
        explorer.Next()


def _box(lo, hi):
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeBox
    from OCP.gp import gp_Pnt

    return BRepPrimAPI_MakeBox(gp_Pnt(*map(float, lo)), gp_Pnt(*map(float, hi))).Shape()


def _brep_parts():
    """B-rep twins of reference parts: (name, shape, the mesh part with the same corners)."""
    from OCP.BRepAlgoAPI import BRepAlgoAPI_Cut
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace, BRepBuilderAPI_MakePolygon
    from OCP.BRepFilletAPI import BRepFilletAPI_MakeChamfer, BRepFilletAPI_MakeFillet
    from OCP.BRepPrimAPI import BRepPrimAPI_MakePrism
    from OCP.gp import gp_Pnt, gp_Vec

    block = _box((-30, -20, -15), (30, 20, 15))
    chamfer = BRepFilletAPI_MakeChamfer(block)
    for edge in _edges(block):
        chamfer.Add(1.5, edge)
    fillet = BRepFilletAPI_MakeFillet(block)
    for edge in _edges(block):
        fillet.Add(3.0, edge)
    pocket = BRepAlgoAPI_Cut(_box((0, 0, 0), (80, 60, 30)), _box((20, 15, 15), (60, 45, 35))).Shape()
    polygon = BRepBuilderAPI_MakePolygon()
    for x, z in [(0, 0), (80, 0), (80, 6), (6, 6), (6, 50), (0, 50)]:
        polygon.Add(gp_Pnt(float(x), 0.0, float(z)))
    polygon.Close()
    bracket = BRepPrimAPI_MakePrism(BRepBuilderAPI_MakeFace(polygon.Wire()).Face(), gp_Vec(0, 40, 0)).Shape()
    return [
        ("chamfered_block", chamfer.Shape(), chamfered_block()),
        ("filleted_block", fillet.Shape(), filleted_block()),
        ("pocket_block", pocket, pocket_block()),
        ("l_bracket", bracket, l_bracket()),
    ]


@needs_ocp
def test_step_parts_give_the_corners_a_person_counts_and_the_mesh_extractor_agrees(tmp_path):
    for name, shape, part in _brep_parts():
        path = tmp_path / f"{name}.step"
        _write_step(shape, path)
        model = load_mesh(path)
        assert model.brep_faces is not None
        assert math.isclose(model.diameter, part.model.diameter, rel_tol=2e-3), name
        tolerance = 0.01 * model.diameter
        brep = find_corners(model).corners
        pairs, distance = match_corners(part.apex, brep.apex, tolerance)
        assert len(pairs) == len(part.apex) == len(brep), f"{name}: {len(brep)} corners, expected {len(part.apex)}"
        assert np.array_equal(part.convex[pairs[:, 0]], brep.convex[pairs[:, 1]]), name
        # Sharp corners from the B-rep are exact; virtual apexes of roundings too (exact planes).
        assert distance.max() < 1e-6 * model.diameter, name
        # The same file's mesh, read without its B-rep, gives the same corners.
        mesh_only = find_corners(CadModel(model.vertices, model.faces, name=name)).corners
        pairs, _ = match_corners(brep.apex, mesh_only.apex, tolerance)
        assert len(pairs) == len(brep) == len(mesh_only), name


@needs_ocp
def test_step_curved_faces_are_never_planar_faces(tmp_path):
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeCylinder

    path = tmp_path / "cylinder.step"
    _write_step(BRepPrimAPI_MakeCylinder(20.0, 50.0).Shape(), path)
    search = find_corners(load_mesh(path))
    assert len(search.corners) == 0
    assert search.census.faces.planar == 2  # the two end discs; the side is curved
    assert search.census.faces.regions == 3


@needs_ocp
def test_step_file_that_is_not_step_is_refused_with_its_name(tmp_path):
    path = tmp_path / "broken.step"
    path.write_text("ISO-10303-21;\nthis is not a STEP body\n")
    with pytest.raises(MeshError, match=r"broken\.step"):
        load_mesh(path)


def test_step_without_the_extra_names_it(tmp_path, monkeypatch):
    path = tmp_path / "part.step"
    path.write_text("ISO-10303-21;\n")
    hide_package(monkeypatch, "OCP")
    with pytest.raises(MeshError, match=r"part\.step.*cornet\[step\]"):
        load_mesh(path)

