"""CorNet's T-LESS protocol on rendered test scenes.

One synthetic scene per T-LESS test scene of the paper's Table 1, numbered as in T-LESS
(02, 03, 04, 06, 08, 10, 11, 12, 13, 14, 15), each holding its target objects (never seen in
training: 7, 8, 20, 26, 29) among the training objects, corner-free clutter and a textured
plane, at increasing occlusion. Written as a BOP dataset with split ``test_primesense``, so
``cornet eval`` runs on it exactly as on a real T-LESS download.
"""

from __future__ import annotations

from pathlib import Path

from cornet.assets import TRAINING_OBJECTS
from cornet.parallel import spawn_pool
from cornet.synth.dataset import SceneMaker, SynthJob, copy_models, scene_complete, write_scene
from cornet.synth.scene import SceneSettings

# Target objects of each T-LESS test scene used by the paper (Table 1).
SCENE_TARGETS: dict[int, tuple[int, ...]] = {
    2: (7,), 3: (8,), 4: (26, 8), 6: (7,), 8: (20,), 10: (20,), 11: (8,), 12: (7,), 13: (20,), 14: (20,), 15: (29,),
}  # fmt: skip
SPLIT = "test_primesense"


def scene_settings(scene_id: int) -> SceneSettings:
    """Scenes get more crowded with their T-LESS number, as T-LESS's do."""
    occlusion = "low" if scene_id <= 4 else "medium" if scene_id <= 11 else "high"
    return SceneSettings(
        objects=SCENE_TARGETS[scene_id],
        distractors=TRAINING_OBJECTS,
        distractor_instances=(2, 4) if scene_id <= 8 else (3, 6),
        primitives=(0, 2),
        each_object_once=True,
        occlusion=occlusion,
        distance_mm=(600.0, 900.0),
        elevation_deg=(20.0, 75.0),
        label_corners=False,
        depth_sensor="structured-light",
    )


def single_object_settings(obj_id: int, label_corners: bool = False) -> SceneSettings:
    """One instance of ``obj_id`` alone on a textured plane, no clutter, no occlusion: the
    easiest case for the pipeline (its test and ``bench/single_object.py``)."""
    return SceneSettings(
        objects=(obj_id,), instances=(1, 1), primitives=(0, 0), occlusion="none",
        distance_mm=(600.0, 700.0), elevation_deg=(35.0, 55.0), label_corners=label_corners,
        depth_sensor="structured-light",
    )  # fmt: skip


def scene_job(scene_id: int, images: int, seed: int) -> SynthJob:
    return SynthJob(scene_settings(scene_id), images=images, seed=seed, images_per_scene=images, split=SPLIT)


def _make_scene(task: tuple[Path, Path, int, int, int]) -> int:
    import warnings

    out, models_dir, scene_id, images, seed = task
    warnings.simplefilter("ignore")
    maker = SceneMaker(scene_job(scene_id, images, seed), models_dir)
    return write_scene(maker, out, scene_id, count=images)


def make_protocol_dataset(
    out: str | Path, models_dir: Path, images: int = 20, seed: int = 2019, workers: int = 2
) -> None:
    """Write (or complete) the test scenes under ``out``."""
    out = Path(out)
    copy_models(out, sorted(set(TRAINING_OBJECTS) | {o for t in SCENE_TARGETS.values() for o in t}), models_dir)
    pending = [s for s in SCENE_TARGETS if not scene_complete(out, scene_job(s, images, seed), s)]
    tasks = [(out, models_dir, s, images, seed) for s in pending]
    if workers <= 1:
        for task in tasks:
            _make_scene(task)
        return
    with spawn_pool(workers) as pool:  # a stopped run stops its render workers too
        for _ in pool.imap_unordered(_make_scene, tasks):
            pass
