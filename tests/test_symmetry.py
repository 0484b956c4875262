"""Rotational symmetries found from geometry, on shapes whose answer is plain."""

from __future__ import annotations

import math

import numpy as np
from conftest import cylinder, l_block

from cornet.data.bop import model_info_from_bop, model_info_to_bop
from cornet.mesh import box_mesh
from cornet.symmetry import find_symmetries


def _angles_deg(symmetries) -> list[int]:
    return sorted(
        round(math.degrees(math.acos(np.clip((np.trace(T[:3, :3]) - 1) / 2, -1, 1)))) for T in symmetries.discrete
    )


def _axis(T: np.ndarray) -> np.ndarray:
    values, vectors = np.linalg.eig(T[:3, :3])
    return np.real(vectors[:, np.argmin(np.abs(values - 1))])


def test_box_with_three_different_sides_has_three_half_turns():
    found = find_symmetries(box_mesh((40, 30, 20), center=(7, 0, -3)))
    assert _angles_deg(found) == [180, 180, 180]
    assert not found.continuous
    for T in found.discrete:  # each maps the box centre to itself
        assert np.allclose(T[:3, :3] @ [7, 0, -3] + T[:3, 3], [7, 0, -3], atol=1e-6)


def test_cube_has_the_23_rotations_of_the_octahedral_group():
    assert len(find_symmetries(box_mesh((30, 30, 30))).discrete) == 23


def test_cylinder_has_a_continuous_axis_and_a_flip():
    found = find_symmetries(cylinder())
    assert len(found.continuous) == 1
    axis, offset = found.continuous[0]
    assert abs(axis[2]) > 0.9999 and np.allclose(offset, 0, atol=0.05)
    assert _angles_deg(found) == [180]
    assert abs(_axis(found.discrete[0])[2]) < 1e-3  # the flip is about a horizontal axis


def test_l_block_has_no_symmetry():
    found = find_symmetries(l_block())
    assert not found.discrete and not found.continuous


def test_tless_symmetries_where_the_shape_makes_them_plain(tless_models):
    # obj 27: a square junction box whose lid screws sit at its four corners: quarter turns
    # about its vertical (z) axis.
    found = find_symmetries(tless_models[27])
    assert _angles_deg(found) == [90, 90, 180]
    assert all(abs(_axis(T)[2]) > 0.999 for T in found.discrete)
    # obj 19: a two-pin plug adapter, pins along y side by side: a half turn about y only.
    found = find_symmetries(tless_models[19])
    assert _angles_deg(found) == [180] and abs(_axis(found.discrete[0])[1]) > 0.999
    # obj 25: a switch box with a cable gland on one side only: no symmetry.
    found = find_symmetries(tless_models[25])
    assert not found.discrete and not found.continuous


def test_symmetries_survive_the_models_info_round_trip():
    model = box_mesh((40, 30, 20))
    found = find_symmetries(model)
    info = model.info()
    info = type(info)(info.diameter, info.min_xyz, info.size_xyz, found.discrete, found.continuous)
    entry = model_info_to_bop(info)
    assert len(entry["symmetries_discrete"]) == 3 and len(entry["symmetries_discrete"][0]) == 16
    back = model_info_from_bop(entry, "test")
    assert np.allclose(back.symmetries_discrete[0], found.discrete[0])
    assert back.diameter == model.diameter
