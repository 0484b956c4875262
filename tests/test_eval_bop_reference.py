"""cornet's pose errors against the BOP toolkit's own output on the same inputs
(../shared/data/bop_reference/pose_errors.json: 48 cases, T-LESS models 7 and 26, poses
0.5°–180° off, a discrete and a continuous symmetry)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cornet.eval.metrics import (
    add,
    adi,
    mspd,
    mssd,
    proj,
    rotation_error_deg,
    symmetry_transforms,
    translation_error,
)
from cornet.mesh import diameter, read_vertices

REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "data" / "bop_reference" / "pose_errors.json"
pytestmark = pytest.mark.skipif(not REFERENCE.exists(), reason=f"needs {REFERENCE} (the project's shared folder)")
RELATIVE = 1e-6


@pytest.fixture(scope="module")
def reference():
    data = json.loads(REFERENCE.read_text())
    points = {int(k): read_vertices(REFERENCE.parent / v) for k, v in data["models"].items()}
    transforms = {}
    for key, info in data["symmetries_models_info"].items():
        discrete = [np.array(T, float).reshape(4, 4) for T in info.get("symmetries_discrete", [])]
        continuous = [
            (np.array(s["axis"], float), np.array(s["offset"], float)) for s in info.get("symmetries_continuous", [])
        ]
        transforms[int(key)] = symmetry_transforms(discrete, continuous, data["max_sym_disc_step"])
    return data, points, transforms


def _pose(case, which):
    return np.array(case[f"R_{which}"], float).reshape(3, 3), np.array(case[f"t_{which}"], float)


def test_reference_holds_every_case_and_metric(reference):
    data, _, _ = reference
    assert len(data["cases"]) == 48
    assert {c["obj_id"] for c in data["cases"]} == {7, 26}


def test_point_diameters_are_the_toolkits(reference):
    data, points, _ = reference
    for obj_id, pts in points.items():
        assert diameter(pts) == pytest.approx(data["diameter"][str(obj_id)], rel=RELATIVE)


def test_symmetry_expansion_has_the_toolkits_size(reference):
    _, _, transforms = reference
    assert len(transforms[7]) == 2  # identity and the half turn
    assert len(transforms[26]) == 315  # identity and 314 rotations of 2π/315 about z
    assert np.allclose(transforms[26][0], np.eye(4))


def _our_error(metric: str, case: dict, pts: np.ndarray, sym: list[np.ndarray], K: np.ndarray) -> float:
    (R_e, t_e), (R_g, t_g) = _pose(case, "est"), _pose(case, "gt")
    if metric == "add":
        return add(R_e, t_e, R_g, t_g, pts)
    if metric == "adi":
        return adi(R_e, t_e, R_g, t_g, pts)
    if metric == "mssd":
        return mssd(R_e, t_e, R_g, t_g, pts, sym)
    if metric == "mspd":
        return mspd(R_e, t_e, R_g, t_g, K, pts, sym)
    if metric == "re_deg":
        return rotation_error_deg(R_e, R_g)
    if metric == "te":
        return translation_error(t_e, t_g)
    return proj(R_e, t_e, R_g, t_g, K, pts)


@pytest.mark.parametrize("metric", ["add", "adi", "mssd", "mspd", "re_deg", "te", "proj"])
def test_every_error_matches_the_bop_toolkit(reference, metric):
    data, points, transforms = reference
    K = np.array(data["K"], float).reshape(3, 3)
    for case in data["cases"]:
        ours = _our_error(metric, case, points[case["obj_id"]], transforms[case["obj_id"]], K)
        assert ours == pytest.approx(case[metric], rel=RELATIVE, abs=1e-9), (metric, case["obj_id"], case[metric], ours)


def test_the_estimate_equal_under_the_half_turn_has_zero_mssd_but_not_zero_add(reference):
    data, points, transforms = reference
    case = next(c for c in data["cases"] if c["obj_id"] == 7 and c["mssd"] < 1e-6)
    (R_e, t_e), (R_g, t_g) = _pose(case, "est"), _pose(case, "gt")
    assert mssd(R_e, t_e, R_g, t_g, points[7], transforms[7]) == pytest.approx(0.0, abs=1e-6)
    assert add(R_e, t_e, R_g, t_g, points[7]) == pytest.approx(case["add"], rel=RELATIVE) and case["add"] > 10
