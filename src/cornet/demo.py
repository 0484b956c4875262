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
from cornet.draw import OBJECT_COLORS, draw_contour, draw_corner_dots, faint, label, outline, tag
from cornet.eval.conventions import ad_convention
from cornet.eval.metrics import add, adi, mask_iou
from cornet.io import write_image, write_json
from cornet.mesh import MeshWarning
from cornet.pipeline import Target, run_image
from cornet.synth.dataset import SceneMaker, SynthJob
from cornet.synth.scene import SceneSettings

CORRECT_SHARE = 0.1  # AD{D|I} below this fraction of the diameter is a correct pose


@dataclass(frozen=True)
class ObjectReport:
    obj_id: int
    estimated: bool  # the search returned a pose (right or wrong)
    error: float  # AD{D|I} of the best pose, mm (inf without one)
    metric: str  # "ADD" or "ADI"
    diameter: float
    iou: float
    seconds: float
    inliers: int
    score: float

    @property
    def correct(self) -> bool:
        """AD{D|I} below 10% of the diameter."""
        return self.error < CORRECT_SHARE * self.diameter


def demo_settings(image_scale: float = 1.0) -> SceneSettings:
    return SceneSettings(
        objects=NEW_OBJECTS,
        distractors=(6, 19, 25),
        distractor_instances=(2, 2),
        primitives=(1, 1),
        each_object_once=True,
        # Framed so that the new objects are in view: 4.5 of 5 over seeds 0-19 (the seed's
        # success not looked at), against 1.5 at 0.65-0.75 m with the "low" spread.
        occlusion="medium",
        distance_mm=(900.0, 1000.0),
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

    # T-LESS's convention, as `cornet eval` applies it: every object is scored with ADI.
    convention = ad_convention("bop", "tless")
    reports, poses_json, tags = [], [], []
    # The picture: each object's estimated outline in its own colour, named, with its error;
    # the truth and the detected corners faint beneath.
    canvas = faint(scene.rgb, draw_corner_dots(scene.rgb, result.detections), 0.6)
    truths = [next(o for o in scene.spec.objects if o.obj_id == target.obj_id) for target in targets]
    truth_masks = [outline(target.model, truth.pose, camera) for target, truth in zip(targets, truths, strict=True)]
    drawn = canvas.copy()
    for mask in truth_masks:
        draw_contour(drawn, mask, (255, 255, 255), 2)
    canvas = faint(canvas, drawn, 0.7)
    for k, (target, truth, truth_mask) in enumerate(zip(targets, truths, truth_masks, strict=True)):
        model, color = target.model, OBJECT_COLORS[k % len(OBJECT_COLORS)]
        symmetric = convention.is_symmetric(target.obj_id)
        points = model.sample_points(2000, seed=0)
        hypotheses = result.poses[target.obj_id]
        if hypotheses:
            best = hypotheses[0]
            R, t = best.pose.R, best.pose.t
            error = (adi if symmetric else add)(R, t, truth.pose.R, truth.pose.t, points)
            mask = outline(model, best.pose, camera)
            iou = mask_iou(mask, truth_mask)
            draw_contour(canvas, mask, color, 2)
            share = 100 * error / model.diameter
            tag(canvas, f"{target.obj_id}: {share:.0f}% {'right' if share < 100 * CORRECT_SHARE else 'wrong'}",
                mask, color, tags)  # fmt: skip
            poses_json.append(
                {"obj_id": target.obj_id, "R": R.ravel().round(8).tolist(), "t": t.round(4).tolist(),
                 "score": round(best.score, 4), "inliers": best.inliers}
            )  # fmt: skip
        else:
            best, error, iou = None, float("inf"), 0.0
            tag(canvas, f"{target.obj_id}: no pose", truth_mask, color, tags)
        reports.append(
            ObjectReport(
                target.obj_id, best is not None, error, "ADI" if symmetric else "ADD", model.diameter, iou,
                result.pose_seconds[target.obj_id], best.inliers if best else 0, best.score if best else 0.0,
            )
        )  # fmt: skip
    label(canvas, "colour: cornet's estimate, its AD{D|I} error in % of the diameter   white: truth   "
          "dots: corners", (8, 20))  # fmt: skip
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
    print(f"AD{{D|I}}: {convention.description}; 2000 points sampled over each model's surface")
    print("| object | correct (AD{D|I} < 10% of diameter) | AD{D|I} (mm) | % of diameter | IoU | inliers | score |"
          " seconds |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for r in reports:
        verdict = "yes" if r.correct else "no" if r.estimated else "no (no pose)"
        share = 100 * r.error / r.diameter
        print(f"| {r.obj_id} | {verdict} | {r.metric} {r.error:.1f} | {share:.1f} | {r.iou:.2f} |"
              f" {r.inliers} | {r.score:.2f} | {r.seconds:.2f} |")  # fmt: skip
    correct = sum(r.correct for r in reports)
    print(f"{correct} of {len(reports)} new objects correct (within 10% of their diameter) -> {out}/overlay.png, "
          "poses.json")  # fmt: skip
    return reports
