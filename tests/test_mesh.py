"""CAD loading: units, diameter, bounding box, and clear errors on bad files."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import trimesh
from conftest import l_block

from cornet.mesh import MeshError, MeshWarning, box_mesh, diameter, load_mesh


def test_diameter_is_the_largest_vertex_distance():
    box = box_mesh((40, 30, 20))
    assert box.diameter == pytest.approx(np.sqrt(40**2 + 30**2 + 20**2))
    points = np.random.default_rng(1).normal(size=(500, 3))
    brute = np.max(np.linalg.norm(points[:, None] - points[None], axis=-1))
    assert diameter(points) == pytest.approx(brute)


def test_bounding_box_and_info():
    info = l_block().info()
    assert np.allclose(info.min_xyz, [0, 0, 0])
    assert np.allclose(info.size_xyz, [60, 50, 30])


@pytest.mark.parametrize("suffix", [".ply", ".obj", ".stl"])
def test_loads_ply_obj_stl_in_millimetres(tmp_path, suffix):
    path = tmp_path / f"part{suffix}"
    trimesh.creation.box(extents=(40, 30, 20)).export(path)
    model = load_mesh(path)
    assert len(model.faces) == 12
    assert model.diameter == pytest.approx(np.sqrt(40**2 + 30**2 + 20**2), rel=1e-5)


def test_mesh_in_metres_is_refused_with_the_scale_option_named(tmp_path):
    path = tmp_path / "metres.stl"
    trimesh.creation.box(extents=(0.04, 0.03, 0.02)).export(path)
    with pytest.raises(MeshError, match=r"metres.*--scale 1000"):
        load_mesh(path)
    assert load_mesh(path, scale=1000).diameter == pytest.approx(53.85, abs=0.01)


def test_mesh_in_inches_is_refused(tmp_path):
    path = tmp_path / "inches.stl"
    trimesh.creation.box(extents=(3, 2, 1)).export(path)
    with pytest.raises(MeshError, match=r"inches.*--scale 25.4"):
        load_mesh(path)


def test_missing_empty_and_corrupt_files_name_the_file(tmp_path):
    with pytest.raises(MeshError, match="no such file"):
        load_mesh(tmp_path / "absent.ply")
    empty = tmp_path / "empty.ply"
    empty.write_bytes(b"")
    with pytest.raises(MeshError, match=r"empty\.ply.*empty"):
        load_mesh(empty)
    corrupt = tmp_path / "corrupt.stl"
    corrupt.write_text("this is not a mesh\n")
    with pytest.raises(MeshError, match=r"corrupt\.stl"):
        load_mesh(corrupt)


def test_point_cloud_is_refused(tmp_path):
    path = tmp_path / "cloud.ply"
    trimesh.PointCloud(np.random.default_rng(0).uniform(0, 50, (100, 3))).export(path)
    with pytest.raises(MeshError, match="point cloud"):
        load_mesh(path)


def test_non_manifold_mesh_warns_and_still_loads(tmp_path):
    a = trimesh.creation.box(extents=(40, 40, 40))
    # A fin sharing one edge of the box makes that edge belong to three faces.
    v = a.vertices
    edge = [i for i in range(8) if v[i, 0] > 0 and v[i, 1] > 0]
    fin = trimesh.Trimesh(np.vstack([v, v[edge[0]] + [30, 30, 0]]), [[edge[0], edge[1], 8]], process=False)
    path = tmp_path / "fin.ply"
    trimesh.util.concatenate([a, fin]).export(path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = load_mesh(path)
    assert any(issubclass(w.category, MeshWarning) and "not manifold" in str(w.message) for w in caught)
    assert len(model.faces) == 13
