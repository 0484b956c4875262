"""Which part of the detector's error loses the pose: its detections, part-corrected by the truth.

    python bench/detection_oracle.py [--scenes 8] [--workers 2] [--checkpoint PT]

The scenes of bench/single_object.py (each unseen T-LESS object alone on a textured plane).
The shipped detector runs once per scene; a detection is *true* when its apex lies within
8 px of a labelled positive's (one detection per positive, nearest first), *false*
otherwise. The pose search then runs on these variants of the same detections:

- as detected;
- true only: the false detections removed;
- true apex: true only, each moved so its apex is the labelled one (its arms kept);
- true arms: true only, each given the labelled arms about its own apex;
- exact: true only, each replaced by its label (in the cyclic order nearest the detection);
- exact among false: the true ones replaced by their labels, the false ones kept.

Prints the share found (best-ranked pose within 10% of the diameter, ADD up to the
symmetries) per object and variant, then what the false detections are (``FALSE_KINDS``,
the first that holds): a second detection of a labelled positive; near a corner in view,
facing and unoccluded but too little of it visible to be labelled, another object
covering it (``near a faint corner``); near a hidden corner (occluded or turned away);
elsewhere on the object's visible silhouette; off it. "Near" is within 8 px of the apex,
as for the true ones.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

from cornet.parallel import spawn_pool

OBJECTS = (7, 8, 20, 26, 29)
APEX_RADIUS_PX = 8.0
VARIANTS = ("as detected", "true only", "true apex", "true arms", "exact", "exact among false")
FALSE_KINDS = ("duplicate", "near a faint corner", "near a hidden corner", "on the object", "off the object")

_STATE: dict = {}


def _init(checkpoint: str | None) -> None:
    import torch

    from cornet.detector.infer import Detector
    from cornet.mesh import MeshWarning

    warnings.simplefilter("ignore", MeshWarning)
    torch.set_num_threads(1)
    _STATE["detector"] = Detector(checkpoint, score_threshold=0.3)


def match_to_labels(detected: np.ndarray, labelled: np.ndarray) -> np.ndarray:
    """(D,) index of the labelled corner (N, 7, 2) each detection (D, 7, 2) is true for, or -1."""
    label_of = np.full(len(detected), -1)
    for i, truth in enumerate(labelled):
        if len(detected) == 0:
            break
        distance = np.linalg.norm(detected[:, 0] - truth[0], axis=1)
        distance[label_of >= 0] = np.inf
        nearest = int(np.argmin(distance))
        if distance[nearest] < APEX_RADIUS_PX:
            label_of[nearest] = i
    return label_of


def false_kinds(detected: np.ndarray, labels, label_of: np.ndarray, silhouette: np.ndarray) -> np.ndarray:
    """(D,) index into ``FALSE_KINDS`` of each detection (D, 7, 2), -1 for the true ones, given
    the instance's ``CornerLabels``, ``match_to_labels`` against its positives, and its
    visible silhouette (H, W) bool."""
    apex = detected[:, 0]

    def near(points: np.ndarray) -> np.ndarray:
        if len(points) == 0 or len(apex) == 0:
            return np.zeros(len(apex), bool)
        return np.linalg.norm(apex[:, None] - points[None, :, 0], axis=2).min(axis=1) < APEX_RADIUS_PX

    faint = ~labels.positive & labels.facing & ~labels.occluded
    hidden = ~labels.positive & ~faint
    column = np.clip(np.round(apex[:, 0]).astype(int), 0, silhouette.shape[1] - 1)
    row = np.clip(np.round(apex[:, 1]).astype(int), 0, silhouette.shape[0] - 1)
    kinds = [near(labels.points[labels.positive]), near(labels.points[faint]), near(labels.points[hidden]),
             silhouette[row, column], np.ones(len(apex), bool)]  # fmt: skip
    kind = np.argmax(np.stack(kinds), axis=0) if len(apex) else np.zeros(0, int)
    return np.where(label_of >= 0, -1, kind)


def variants(detected: np.ndarray, labelled: np.ndarray, label_of: np.ndarray) -> dict[str, np.ndarray]:
    """The detections (D, 7, 2) of each variant, given the scene's labelled positives (N, 7, 2)
    and the label each detection is true for (``match_to_labels``)."""
    from cornet.corners import PERMUTATIONS

    true = np.flatnonzero(label_of >= 0)

    def label_near(d: int) -> np.ndarray:
        options = labelled[label_of[d]][np.stack(PERMUTATIONS)]  # (3, 7, 2)
        return options[np.argmin(np.linalg.norm(options - detected[d], axis=2).sum(axis=1))]

    exact = np.array([label_near(d) for d in true]).reshape(-1, 7, 2)
    found = detected[true]
    among_false = detected.copy()
    among_false[true] = exact
    return {
        "as detected": detected,
        "true only": found,
        "true apex": found - found[:, :1] + exact[:, :1],
        "true arms": exact - exact[:, :1] + found[:, :1],
        "exact": exact,
        "exact among false": among_false,
    }


def _run(task: tuple[int, int]) -> tuple[int, dict[str, bool], int, int, np.ndarray, np.ndarray]:
    from cornet.assets import TLESS_MODELS
    from cornet.detector.infer import Detections
    from cornet.eval.metrics import add_symmetric
    from cornet.pipeline import Target, run_image
    from cornet.pose import PoseSettings
    from cornet.symmetry import find_symmetries
    from cornet.synth.dataset import SceneMaker, SynthJob
    from cornet.synth.protocol import single_object_settings

    obj_id, seed = task
    detector = _STATE["detector"]
    maker = SceneMaker(SynthJob(single_object_settings(obj_id, label_corners=True), images=1, seed=seed), TLESS_MODELS)
    scene = maker.make(0, 0)
    model, truth, labels = maker.models[obj_id], scene.spec.objects[0].pose, scene.labels[0]
    target = Target(obj_id, model, maker.corners[obj_id])
    points, symmetries = model.sample_points(1000, seed=0), find_symmetries(model).discrete
    detected_corners = detector.detect(scene.rgb)
    detected = detected_corners.points
    positives = labels.points[labels.positive]
    settings = PoseSettings.for_detector(detector)
    label_of = match_to_labels(detected, positives)
    kinds = false_kinds(detected, labels, label_of, scene.masks_visib[0] > 0)
    found = {}
    for name, chosen in variants(detected, positives, label_of).items():
        detections = Detections(np.zeros((len(chosen), 4)), np.ones(len(chosen)), chosen)
        result = run_image(scene.rgb, scene.spec.camera, [target], detections=detections, settings=settings)
        best = result.poses[obj_id][:1]
        found[name] = bool(best) and (
            add_symmetric(best[0].pose.R, best[0].pose.t, truth.R, truth.t, points, symmetries) < 0.1 * model.diameter
        )
    return obj_id, found, int((label_of >= 0).sum()), len(detected), kinds, detected_corners.scores


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=8, help="scenes per object (default: %(default)s)")
    parser.add_argument("--workers", type=int, default=2, help="processes (default: %(default)s)")
    parser.add_argument("--checkpoint", help="detector checkpoint (default: the shipped one)")
    args = parser.parse_args()
    tasks = [(obj_id, seed) for obj_id in OBJECTS for seed in range(args.scenes)]
    with spawn_pool(args.workers, _init, (args.checkpoint,)) as pool:
        rows = list(pool.imap(_run, tasks))
    print("| variant | " + " | ".join(f"T-LESS {o}" for o in OBJECTS) + " | all |")
    print("|---|" + "---|" * (len(OBJECTS) + 1))
    for name in VARIANTS:
        cells = [np.mean([row[1][name] for row in rows if row[0] == obj_id]) for obj_id in OBJECTS]
        overall = np.mean([row[1][name] for row in rows])
        print(f"| {name} | " + " | ".join(f"{c:.0%}" for c in cells) + f" | {overall:.0%} |")
    true, total = sum(r[2] for r in rows), sum(r[3] for r in rows)
    print(f"{total} detections, {true} true ({true / max(total, 1):.0%}), over {len(rows)} scenes")
    kinds, scores = np.concatenate([r[4] for r in rows]), np.concatenate([r[5] for r in rows])
    print("\n| detections | count | score quartiles |\n|---|---|---|")
    for k, name in [(-1, "true"), *enumerate(FALSE_KINDS)]:
        chosen = scores[kinds == k]
        quartiles = " / ".join(f"{q:.2f}" for q in np.percentile(chosen, [25, 50, 75])) if len(chosen) else "-"
        print(f"| {name} | {len(chosen)} | {quartiles} |")


if __name__ == "__main__":
    main()
