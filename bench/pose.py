"""Pose estimation cost on this CPU: 30 CAD corners × 40 detections, split by stage.

    python bench/pose.py [--fast] [--no-mirrored-search] [--no-stop-when-clear]

The model is T-LESS object 26 (24 corners) with corners duplicated to reach 30 (a harder
search: more look-alike corners); detections are 20 true projections (0.5 px noise, random
orderings) and 20 outliers. Also reports a real model with its own corners (obj 7, 125).
``--fast`` times ``PoseSettings.fast()``; ``--no-mirrored-search`` the cyclic search alone;
``--no-stop-when-clear`` every search, even where the cheap first one's pose is clear.
"""

from __future__ import annotations

import argparse
import warnings
from dataclasses import replace

import numpy as np

from cornet.assets import tless_model_path
from cornet.corners import PERMUTATIONS, Corners, extract_corners
from cornet.geometry import Camera, Pose, axis_angle_to_matrix, project
from cornet.mesh import load_mesh
from cornet.pose import PoseSettings, StageTimes, estimate_poses
from cornet.render import RenderObject, get_renderer

K = np.array([[1075.65, 0.0, 360.0], [0.0, 1073.9, 270.0], [0.0, 0.0, 1.0]])
CAMERA = Camera(K, 720, 540)
STAGES = ("pnp", "inliers", "refinement", "scoring", "image_refinement", "depth_restart")  # StageTimes' fields


def _case(model, corners: Corners, rng, true_count: int, outliers: int):
    pose = Pose(axis_angle_to_matrix(rng.normal(size=3), rng.uniform(0.5, 2.5)), np.array([0.0, 0.0, 750.0]))
    image = get_renderer().render([RenderObject(model, pose)], CAMERA).rgb
    apex_cam = pose.apply(corners.apex)
    facing = np.flatnonzero(np.sum((corners.outward @ pose.R.T) * -apex_cam, axis=1) > 0)
    chosen = rng.choice(facing, size=true_count, replace=len(facing) < true_count)
    true = project(corners.control_points(20.0)[chosen], pose, CAMERA) + rng.normal(0, 0.5, (true_count, 7, 2))
    true = np.stack([d[PERMUTATIONS[rng.integers(3)]] for d in true])
    fake = rng.uniform([40, 40], [680, 500], (outliers, 1, 2)) + rng.normal(0, 25, (outliers, 7, 2))
    return image, np.concatenate([true, fake])


def run(label: str, model, corners: Corners, settings: PoseSettings, repeats: int = 5) -> None:
    rng = np.random.default_rng(0)
    total = StageTimes()
    seconds, searches = [], []
    for _ in range(repeats):
        image, detections = _case(model, corners, rng, 20, 20)
        times = StageTimes()
        estimate_poses(model, corners, detections, image, CAMERA, settings, times)
        total.add(times)
        seconds.append(times.total)
        searches.append(times.searches)
    parts = {k: getattr(total, k) / repeats for k in STAGES}
    print(
        f"{label}: {sum(parts.values()):.3f} s per object per image = "
        + " + ".join(f"{k} {v:.3f}" for k, v in parts.items())
    )
    print(f"    median {np.median(seconds):.2f} s, p90 {np.percentile(seconds, 90):.2f} s; searches run {searches}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--fast", action="store_true", help="PoseSettings.fast(): the smaller budgets")
    parser.add_argument(
        "--mirrored-search", action=argparse.BooleanOptionalAction,
        help="PoseSettings.mirrored_search (default: the search's, or off with --fast)",
    )  # fmt: skip
    parser.add_argument(
        "--stop-when-clear", action=argparse.BooleanOptionalAction,
        help="PoseSettings.stop_when_clear (default: the search's, or off with --fast)",
    )  # fmt: skip
    args = parser.parse_args()
    settings = PoseSettings().fast() if args.fast else PoseSettings()
    if args.mirrored_search is not None:
        settings = replace(settings, mirrored_search=args.mirrored_search)
    if args.stop_when_clear is not None:
        settings = replace(settings, stop_when_clear=args.stop_when_clear)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        obj26, obj7 = load_mesh(tless_model_path(26)), load_mesh(tless_model_path(7))
    corners26 = extract_corners(obj26)
    extra = np.arange(30) % len(corners26)
    thirty = corners26.subset(extra)
    get_renderer().render([], CAMERA)  # the GL context's start-up is not part of the cost
    clear = ", stops when clear" if settings.stop_when_clear else ""
    print(f"mirrored search: {'on' if settings.mirrored_search else 'off'}{', fast' if args.fast else ''}{clear}")
    run(f"30 CAD corners x 40 detections (obj 26, {len(corners26)} corners + repeats)", obj26, thirty, settings)
    run("125 CAD corners x 40 detections (obj 7)", obj7, extract_corners(obj7), settings)


if __name__ == "__main__":
    main()
