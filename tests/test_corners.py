"""Corner extraction, frames, control points and the Σ permutations."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import chamfered_box, cylinder, l_block

from cornet.corners import (
    PERMUTATIONS,
    SIGMA1,
    SIGMA2,
    CornerSettings,
    corners_from_json,
    corners_to_json,
    extract_corners,
    find_corners,
    frame_from_edges,
    permute,
)
from cornet.geometry import axis_angle_to_matrix, is_rotation
from cornet.mesh import box_mesh
from cornet.parts import PARTS, match_corners

TLESS_ALL = Path(__file__).resolve().parents[2] / "shared" / "data" / "tless" / "models_cad"


def _assert_axis_aligned_frames(corners, center: np.ndarray) -> None:
    for apex, axes in zip(corners.apex, corners.axes, strict=True):
        assert is_rotation(axes.T, tol=1e-6)
        # Every axis runs along a coordinate axis and points from the apex into the box.
        assert np.allclose(np.sort(np.abs(axes), axis=1), [[0, 0, 1]] * 3, atol=0.02)
        assert np.all(axes @ (center - apex) > 0)


def test_box_has_eight_convex_corners_with_frames_along_its_edges():
    box = box_mesh((40, 30, 20), center=(5, -3, 2))
    corners = extract_corners(box)
    assert len(corners) == 8
    assert corners.convex.all()
    expected = {(5 + sx * 20, -3 + sy * 15, 2 + sz * 10) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)}
    assert {tuple(np.round(p, 6)) for p in corners.apex} == expected
    _assert_axis_aligned_frames(corners, np.array([5.0, -3.0, 2.0]))
    assert np.allclose(corners.edge_length.min(axis=1), 20.0)


def test_l_block_has_ten_convex_and_two_concave_corners_in_place():
    corners = extract_corners(l_block())
    assert len(corners) == 12
    concave = {tuple(np.round(p, 6)) for p in corners.apex[~corners.convex]}
    assert concave == {(20.0, 20.0, 0.0), (20.0, 20.0, 30.0)}
    convex = {tuple(np.round(p[:2], 6)) for p in corners.apex[corners.convex]}
    assert convex == {(0.0, 0.0), (60.0, 0.0), (60.0, 20.0), (20.0, 50.0), (0.0, 50.0)}
    # At the reflex vertex, the vertical edge is the concave one.
    for axes, edge_convex in zip(corners.axes[~corners.convex], corners.edge_convex[~corners.convex], strict=True):
        vertical = int(np.argmax(np.abs(axes[:, 2])))
        assert not edge_convex[vertical]
        assert edge_convex[[k for k in range(3) if k != vertical]].all()


def test_cylinder_has_no_corners_on_its_curved_side():
    assert len(extract_corners(cylinder(sections=64))) == 0


def test_tiny_chamfers_merge_into_one_corner_each():
    corners = extract_corners(chamfered_box(width=1.0))
    assert len(corners) == 8
    assert corners.convex.all()
    _assert_axis_aligned_frames(corners, np.zeros(3))
    # The apex is where the three planes meet: the sharp corner the chamfer cut off.
    assert np.allclose(np.abs(corners.apex), [30, 20, 15], atol=1e-6)


def test_sigma1_applied_three_times_is_the_identity():
    assert np.array_equal(SIGMA1[SIGMA1[SIGMA1]], np.arange(7))
    assert np.array_equal(SIGMA2, SIGMA1[SIGMA1])
    assert len({tuple(p) for p in PERMUTATIONS}) == 3


def test_sigma1_rotates_cube_corner_control_points_by_120_degrees_about_the_diagonal():
    corners = extract_corners(box_mesh((30, 30, 30)))
    spacing = 12.0
    points = corners.control_points(spacing)
    for i in range(len(corners)):
        apex, axes = corners.apex[i], corners.axes[i]
        R = axis_angle_to_matrix(axes.sum(axis=0), 2 * math.pi / 3)
        assert np.allclose(R @ axes[0], axes[1]) and np.allclose(R @ axes[2], axes[0])
        rotated = (points[i] - apex) @ R.T + apex
        assert np.allclose(permute(points[i], SIGMA1), rotated, atol=1e-9)
        assert not np.allclose(points[i], rotated)


def test_control_points_follow_the_design_formula():
    corners = extract_corners(box_mesh((10, 10, 10)))
    points = corners.control_points(5.0)
    assert points.shape == (8, 7, 3)
    p, a = corners.apex[0], corners.axes[0]
    assert np.allclose(
        points[0],
        [p, p + 5 * a[0], p + 5 * a[1], p + 5 * a[2], p - 5 * a[0], p - 5 * a[1], p - 5 * a[2]],
    )


def test_frame_favours_no_edge():
    rng = np.random.default_rng(0)
    edges = np.eye(3) + 0.25 * rng.normal(size=(3, 3))
    edges /= np.linalg.norm(edges, axis=1, keepdims=True)
    axes, _ = frame_from_edges(edges)
    shifted, _ = frame_from_edges(edges[[1, 2, 0]])
    # Relabelling the edges cyclically relabels the axes the same way, nothing else.
    assert np.allclose(shifted, axes[[1, 2, 0]], atol=1e-9)
    assert is_rotation(axes.T)
    # Every edge is equally far from its axis.
    deviations = np.degrees(np.arccos(np.sum(axes * edges, axis=1)))
    assert deviations.max() - deviations.min() < 8.0


def test_corners_json_round_trip():
    model = l_block()
    corners = extract_corners(model)
    data = corners_to_json(corners, model, spacing=20.0)
    back = corners_from_json(data)
    assert np.allclose(back.apex, corners.apex, atol=1e-3)
    assert np.allclose(back.axes, corners.axes, atol=1e-5)
    assert np.array_equal(back.convex, corners.convex)
    assert len(data["corners"][0]["control_points"]) == 7


def _assert_near_box(corners, model) -> None:
    # Rounded corners have their apex where the planes meet, just outside the surface.
    lo, hi = model.bounding_box
    margin = 0.06 * model.diameter
    assert np.all(corners.apex >= lo - margin) and np.all(corners.apex <= hi + margin)


@pytest.mark.parametrize("obj_id", [6, 7, 8, 19, 20, 25, 26, 27, 28, 29])
def test_bundled_tless_training_and_new_objects_have_a_plausible_number_of_corners(tless_models, obj_id):
    corners = extract_corners(tless_models[obj_id])
    assert 8 <= len(corners) <= 250
    assert np.allclose(np.linalg.det(corners.axes), 1.0)
    _assert_near_box(corners, tless_models[obj_id])


@pytest.mark.skipif(not TLESS_ALL.is_dir(), reason="the 30 T-LESS models of ../shared are not on this machine")
def test_every_tless_model_gives_corners_inside_its_box():
    from cornet.mesh import MeshWarning, load_mesh

    counts, warned = {}, set()
    for path in sorted(TLESS_ALL.glob("obj_*.ply")):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            model = load_mesh(path)
        if any(issubclass(w.category, MeshWarning) for w in caught):
            warned.add(path.stem)
        corners = extract_corners(model)
        counts[path.stem] = len(corners)
        assert len(corners) <= 250
        _assert_near_box(corners, model)
    assert len(counts) == 30
    assert warned == {"obj_07", "obj_11"}  # the two files with non-manifold edges
    # Box-like parts have corners; turned, round parts (1 to 4: knobs and caps) have few.
    boxes = (5, 6, 7, 8, 9, 10, 12, 16, 19, 20, 25, 26, 27, 28, 29)
    assert all(counts[f"obj_{i:02d}"] >= 8 for i in boxes)
    assert all(counts[f"obj_{i:02d}"] <= 15 for i in (1, 2, 3, 4))


@pytest.mark.parametrize("name", sorted(PARTS))
def test_reference_part_gives_every_expected_corner_within_one_percent_and_no_other(name):
    part = PARTS[name]()
    corners = extract_corners(part.model)
    pairs, _ = match_corners(part.apex, corners.apex, 0.01 * part.model.diameter)
    assert len(corners) == len(part.apex), f"{name}: found {len(corners)} corners, expected {len(part.apex)}"
    assert len(pairs) == len(part.apex)
    assert np.array_equal(part.convex[pairs[:, 0]], corners.convex[pairs[:, 1]])


def test_rounded_outline_explains_that_no_three_faces_meet_and_names_the_setting():
    search = find_corners(PARTS["rounded_plate"]().model)
    text = " ".join(search.census.explain())
    assert len(search.corners) == 0
    assert "--merge-radius" in text
    # A merge radius wider than the rounding bridges it: the plate's 8 virtual corners.
    wider = find_corners(PARTS["rounded_plate"]().model, CornerSettings(merge_radius=20.0))
    assert len(wider.corners) == 8


def test_thin_faces_set_aside_are_counted_and_the_width_that_keeps_them_is_named():
    plate = box_mesh((200, 150, 2))  # a 2 mm sheet: its edges are narrower than 3% of 250 mm
    search = find_corners(plate)
    assert len(search.corners) == 0
    assert search.census.faces.thin == 4 and search.census.faces.widest_thin == pytest.approx(2.0, rel=1e-6)
    assert "--min-edge 1.8" in " ".join(search.census.explain())
    assert len(find_corners(plate, CornerSettings(min_edge_length=1.8)).corners) == 8
