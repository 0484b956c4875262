"""The basin of the refinement against the image: from how far off does it come back?

    python bench/image_refine_basin.py [--scenes 4] [--passes 2] [--out docs/images/image_refine_basin.png]

For each of the T-LESS objects 7, 8, 20, 26, 29, ``--scenes`` rendered scenes of the object
alone on a textured plane, 0.6–0.8 m away. Each true pose is turned by a rotation error
(random axis) and shifted by a translation error (random direction, % of the diameter),
then refined against the image (``cornet.pose.image_refine.refine_to_image``, the full model
and the image's colours, as the pose search refines; ``--passes`` passes of its rounds, the
search's by default; the pose where the last pass ended). Success = the refined pose within 10%
of the diameter (ADD up to the symmetries found from the geometry); the start counts as a
success only when it already was. Prints the table and draws it.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

from cornet.parallel import spawn_pool

OBJECTS = (7, 8, 20, 26, 29)
ROTATIONS = (0.0, 5.0, 10.0, 15.0, 20.0, 30.0)  # degrees
TRANSLATIONS = (0.0, 5.0, 10.0, 15.0, 20.0)  # % of the diameter

_STATE: dict = {}


def _init() -> None:
    from cornet.assets import TLESS_MODELS
    from cornet.mesh import MeshWarning
    from cornet.symmetry import find_symmetries
    from cornet.synth.dataset import SceneMaker, SynthJob
    from cornet.synth.scene import SceneSettings

    warnings.simplefilter("ignore", MeshWarning)
    for obj_id in OBJECTS:
        settings = SceneSettings(
            objects=(obj_id,), instances=(1, 1), primitives=(0, 0), occlusion="none",
            distance_mm=(600.0, 800.0), elevation_deg=(30.0, 60.0), label_corners=False,
        )  # fmt: skip
        maker = SceneMaker(SynthJob(settings, images=1, seed=7), TLESS_MODELS)
        model = maker.models[obj_id]
        _STATE[obj_id] = (maker, model.sample_points(1000, seed=0), find_symmetries(model).discrete)


def _run(task: tuple[int, int, int]) -> np.ndarray:
    """(rotations, translations, 2): errors (× diameter) before and after, one scene
    (object, scene index, passes of the refinement's rounds)."""
    from cornet.eval.metrics import add_symmetric
    from cornet.geometry import Pose, axis_angle_to_matrix
    from cornet.pose.image_refine import ImageRefineSettings, refine_to_image
    from cornet.pose.score import image_gradients

    obj_id, scene_index, passes = task
    settings = ImageRefineSettings(passes=passes)
    maker, points, symmetries = _STATE[obj_id]
    scene = maker.make(0, scene_index)
    model, truth, camera = maker.models[obj_id], scene.spec.objects[0].pose, scene.spec.camera
    gradient = image_gradients(scene.rgb)
    rng = np.random.default_rng([obj_id, scene_index])
    out = np.zeros((len(ROTATIONS), len(TRANSLATIONS), 2))
    for i, degrees in enumerate(ROTATIONS):
        for j, share in enumerate(TRANSLATIONS):
            direction = rng.normal(size=3)
            direction /= np.linalg.norm(direction)
            R = axis_angle_to_matrix(rng.normal(size=3), np.radians(degrees)) @ truth.R
            start = Pose(R, truth.t + share / 100 * model.diameter * direction)
            refined = refine_to_image(model, start, gradient, camera, settings, image=scene.rgb)
            for k, pose in enumerate((start, refined)):
                out[i, j, k] = add_symmetric(pose.R, pose.t, truth.R, truth.t, points, symmetries) / model.diameter
    return out


def draw(success: np.ndarray, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cornet.io import write_bytes

    figure, axis = plt.subplots(figsize=(6.4, 4.2))
    image = axis.imshow(100 * success, cmap="viridis", vmin=0, vmax=100, origin="lower", aspect="auto")
    for i in range(len(ROTATIONS)):
        for j in range(len(TRANSLATIONS)):
            value = 100 * success[i, j]
            axis.text(j, i, f"{value:.0f}", ha="center", va="center", color="white" if value < 60 else "black")
    axis.set_xticks(range(len(TRANSLATIONS)), [f"{t:g}" for t in TRANSLATIONS])
    axis.set_yticks(range(len(ROTATIONS)), [f"{r:g}" for r in ROTATIONS])
    axis.set_xlabel("initial translation error [% of diameter]")
    axis.set_ylabel("initial rotation error [°]")
    axis.set_title("refinement against the image: % within 10% of the diameter after")
    figure.colorbar(image, ax=axis, label="%")
    figure.tight_layout()
    import io

    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100)
    plt.close(figure)
    write_bytes(path, buffer.getvalue())


def main() -> None:
    from cornet.pose.image_refine import ImageRefineSettings

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=4, help="scenes per object (default: %(default)s)")
    parser.add_argument("--workers", type=int, default=2, help="processes (default: %(default)s)")
    parser.add_argument("--passes", type=int, default=ImageRefineSettings().passes,
                        help="passes of the refinement's rounds (default: the search's, %(default)s)")  # fmt: skip
    parser.add_argument("--out", default="docs/images/image_refine_basin.png", help="figure (default: %(default)s)")
    args = parser.parse_args()
    if args.passes < 1 or args.scenes < 1:
        parser.error(f"--passes and --scenes must be 1 or more, got {args.passes} and {args.scenes}")
    tasks = [(obj_id, s, args.passes) for obj_id in OBJECTS for s in range(args.scenes)]
    with spawn_pool(args.workers, _init) as pool:
        errors = np.stack(pool.map(_run, tasks))  # (tasks, R, T, 2)
    before = (errors[..., 0] < 0.1).mean(axis=0)
    after = (errors[..., 1] < 0.1).mean(axis=0)
    print(f"within 10% of the diameter after refinement ({args.passes} passes; before), "
          "rows: rotation error, columns: translation error")  # fmt: skip
    print("| rotation \\\\ translation | " + " | ".join(f"{t:g}%" for t in TRANSLATIONS) + " |")
    print("|---|" + "---|" * len(TRANSLATIONS))
    for i, degrees in enumerate(ROTATIONS):
        cells = [f"{100 * after[i, j]:.0f}% ({100 * before[i, j]:.0f}%)" for j in range(len(TRANSLATIONS))]
        print(f"| {degrees:g}° | " + " | ".join(cells) + " |")
    median = np.median(errors[..., 1], axis=0)
    i15, j10 = ROTATIONS.index(15.0), TRANSLATIONS.index(10.0)
    print(f"at 15° and 10%: {100 * after[i15, j10]:.0f}% within 10%, median error {100 * median[i15, j10]:.1f}% "
          f"of the diameter ({len(tasks)} scenes)")  # fmt: skip
    draw(after, args.out)
    print(f"figure -> {args.out}")


if __name__ == "__main__":
    main()
