"""The built-in example: a synthetic scene of T-LESS parts never seen in training, among
training parts and clutter, made on the spot; corners detected by the shipped detector;
poses estimated for each new object and compared with the truth.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from pathlib import Path

from cornet.assets import NEW_OBJECTS, TLESS_MODELS
from cornet.detector.infer import Detector
from cornet.draw import ESTIMATE_COLOR, GT_COLOR, draw_detections, draw_pose, label
from cornet.eval.metrics import add, adi, mask_iou
from cornet.io import write_image, write_json
from cornet.mesh import MeshWarning
from cornet.pipeline import Target, run_image
from cornet.render import get_renderer
from cornet.symmetry import find_symmetries
from cornet.synth.dataset import SceneMaker, SynthJob
from cornet.synth.scene import SceneSettings


@dataclass(frozen=True)
class ObjectReport:
    obj_id: int
    found: bool
    error: float  # AD{D|I}, mm
    metric: str  # "ADD" or "ADI"
    diameter: float
    iou: float
    seconds: float
    inliers: int
    score: float


def demo_settings(image_scale: float = 1.0) -> SceneSettings:
    return SceneSettings(
        objects=NEW_OBJECTS,
        distractors=(6, 19, 25),
        distractor_instances=(2, 2),
        primitives=(1, 1),
        each_object_once=True,
        occlusion="low",
        distance_mm=(650.0, 750.0),
        elevation_deg=(40.0, 60.0),
        label_corners=False,
        image_scale=image_scale,
    )


def run_demo(
    out: str | Path, seed: int = 3, image_scale: float = 1.0, checkpoint: str | None = None
) -> list[ObjectReport]:
    """Make the scene, run the pipeline, write scene.png, overlay.png, poses.json; return a
    report per new object."""
    out = Path(out)
    start = time.perf_counter()
    job = SynthJob(demo_settings(image_scale), images=1, seed=seed, split="demo")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeshWarning)  # bundled obj 7 has 8 non-manifold edges
        maker = SceneMaker(job, TLESS_MODELS)
    scene = maker.make(0, 0)
    camera = scene.spec.camera
    made = time.perf_counter() - start
    detector = Detector(checkpoint)
    targets = [Target(i, maker.models[i], maker.corners[i]) for i in NEW_OBJECTS]
    result = run_image(scene.rgb, camera, targets, detector)

    reports, poses_json = [], []
    canvas = draw_detections(scene.rgb, result.detections)
    for target in targets:
        model = target.model
        truth = next(o for o in scene.spec.objects if o.obj_id == target.obj_id)
        draw_pose(canvas, model, truth.pose, camera, GT_COLOR)
        symmetries = find_symmetries(model)
        symmetric = bool(symmetries.discrete or symmetries.continuous)
        points = model.sample_points(2000, seed=0)
        hypotheses = result.poses[target.obj_id]
        if hypotheses:
            best = hypotheses[0]
            R, t = best.pose.R, best.pose.t
            error = (adi if symmetric else add)(R, t, truth.pose.R, truth.pose.t, points)
            depth, _ = get_renderer().render_depth_normals([model, model], [best.pose, truth.pose], [camera] * 2)
            iou = mask_iou(depth[0] > 0, depth[1] > 0)
            draw_pose(canvas, model, best.pose, camera, ESTIMATE_COLOR)
            poses_json.append(
                {"obj_id": target.obj_id, "R": R.ravel().round(8).tolist(), "t": t.round(4).tolist(),
                 "score": round(best.score, 4), "inliers": best.inliers}
            )  # fmt: skip
        else:
            best, error, iou = None, float("inf"), 0.0
        reports.append(
            ObjectReport(
                target.obj_id, best is not None, error, "ADI" if symmetric else "ADD", model.diameter, iou,
                result.pose_seconds[target.obj_id], best.inliers if best else 0, best.score if best else 0.0,
            )
        )  # fmt: skip
    label(canvas, "green: ground truth   blue: cornet's estimate   lines: detected corners", (8, 20))
    write_image(out / "scene.png", scene.rgb)
    write_image(out / "overlay.png", canvas)
    write_json(
        out / "poses.json",
        {
            "camera": {"cam_K": camera.K.ravel().tolist(), "width": camera.width, "height": camera.height},
            "seconds": {"scene": round(made, 3), "detection": round(result.detection_seconds, 3),
                        "poses": {str(k): round(v, 3) for k, v in result.pose_seconds.items()}},
            "poses": poses_json,
        },
    )  # fmt: skip
    print(f"scene made in {made:.1f} s; {len(result.detections)} corners detected in {result.detection_seconds:.2f} s")
    print("| object | found | AD{D|I} (mm) | % of diameter | IoU | inliers | score | seconds |")
    print("|---|---|---|---|---|---|---|---|")
    for r in reports:
        share = 100 * r.error / r.diameter if r.found else float("inf")
        print(f"| {r.obj_id} | {'yes' if r.found else 'no'} | {r.metric} {r.error:.1f} | {share:.1f} | {r.iou:.2f} |"
              f" {r.inliers} | {r.score:.2f} | {r.seconds:.2f} |")  # fmt: skip
    correct = sum(r.found and r.error < 0.1 * r.diameter for r in reports)
    print(f"{correct} of {len(reports)} new objects within 10% of their diameter -> {out}/overlay.png, poses.json")
    return reports
