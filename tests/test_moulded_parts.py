"""Moulded parts: trays with ribs and bosses whose corners are mostly inner ones, placed with
their opening up so that a camera above the table sees into them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cornet.corners import extract_corners
from cornet.synth.moulded_parts import MAX_TILT_DEG, moulded_part, upright_rotation
from cornet.synth.random_parts import is_random_part, random_parts
from cornet.synth.scene import SceneSettings, primitive_library, sample_scene


def test_moulded_parts_are_closed_solids_whose_corners_are_mostly_not_outer():
    by_convex_edges = np.zeros(4, int)
    for index in range(8):
        part = moulded_part(index)
        assert part.trimesh.is_watertight, index
        assert 50.0 <= part.diameter <= 220.0, (index, part.diameter)
        lo, hi = part.bounding_box
        np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-6)
        corners = extract_corners(part)
        by_convex_edges += np.bincount(corners.edge_convex.sum(axis=1), minlength=4)
    # The machined family's corners are 58% outer ones (three quarters of those in view); these, 38%.
    assert by_convex_edges[3] < 0.5 * by_convex_edges.sum(), by_convex_edges
    assert by_convex_edges[0] >= 20 and by_convex_edges[1] >= 20, by_convex_edges


def test_an_upright_rotation_keeps_up_within_the_tilt():
    rng = np.random.default_rng(0)
    ups = np.array([upright_rotation(rng)[:, 2] for _ in range(500)])
    np.testing.assert_allclose(np.linalg.norm(ups, axis=1), 1.0)
    tilt = np.degrees(np.arccos(np.clip(ups[:, 2], -1, 1)))
    assert tilt.max() <= MAX_TILT_DEG + 1e-6 and tilt.max() > 0.8 * MAX_TILT_DEG
    turned = np.array([upright_rotation(rng)[:, 0] for _ in range(500)])
    assert np.ptp(np.arctan2(turned[:, 1], turned[:, 0])) > math.radians(300)  # every heading


@pytest.mark.parametrize("family", ["moulded", "machined"])
def test_only_moulded_parts_are_placed_with_their_opening_up(family):
    settings = SceneSettings(
        objects=(25,), instances=(8, 8), primitives=(0, 0), random_parts=4, random_part_share=1.0,
        random_part_family=family,
    )  # fmt: skip
    models = random_parts(4, family)
    tilts = []
    for seed in range(6):
        spec = sample_scene(np.random.default_rng(seed), settings, models, primitive_library())
        for placed in spec.objects:
            assert is_random_part(placed.obj_id)
            in_world = spec.world_to_camera.inverse().compose(placed.pose)
            tilts.append(math.degrees(math.acos(np.clip(in_world.R[2, 2], -1, 1))))
    if family == "moulded":
        assert max(tilts) <= MAX_TILT_DEG + 1e-6
    else:
        assert max(tilts) > 90.0  # at any orientation, some upside down


def test_an_unknown_part_family_is_refused():
    with pytest.raises(ValueError, match="random_part_family"):
        SceneSettings(random_parts=4, random_part_family="cast")
    with pytest.raises(ValueError, match="family"):
        random_parts(2, "cast")
