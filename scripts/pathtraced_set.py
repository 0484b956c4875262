"""The transfer sets: scenes drawn by a second, physically based renderer (Blender's Cycles).

    python scripts/pathtraced_set.py --blender-python .venv-bpy/bin/python [--out bench/data/pathtraced]
                                     [--samples 16] [--only clutter,single,printed]

Writes three BOP datasets under OUT, committed to the repository so that every later
measurement uses the same images (``bench/transfer.py`` reads them):

- ``clutter``: 3 to 6 of the unseen objects (T-LESS 7, 8, 20, 26, 29) resting on a table in
  stable poses, 0.3 to 1.5 m away, with corner-free clutter and flat print on the table and
  on some parts: corner labels for the detector's figures, poses for ``cornet eval``;
- ``single``: one unseen object alone on such a table, 0.4 to 1.2 m away: the single-object
  pose figure;
- ``printed``: no 3D corner at all, only flat print (paper with text, square markers,
  key arrays, grids, screens) and corner-free shapes: false detections per image.

The geometry of each image (camera, poses, corner labels) is cornet's own scene sampler and
labeller, a pure function of (``SynthJob``, scene, image) stored in each dataset's
synth_config.json; only the pixels come from Cycles (``scripts/blender_scene.py``), so the
same scenes drawn by cornet's rasteriser (``cornet synth`` with that config) are the paired
set that isolates the renderer. Depth and masks are not kept (size); the models are links to
the bundled ones.

Blender's ``bpy`` 4.5 wheel needs numpy < 2, so it runs in a virtual environment of its own:

    python3.11 -m venv .venv-bpy && .venv-bpy/bin/pip install bpy==4.5.0
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from cornet.assets import NEW_OBJECTS, TLESS_MODELS
from cornet.mesh import CadModel
from cornet.synth.dataset import SceneMaker, SynthJob, copy_models, write_scene
from cornet.synth.scene import SceneSettings, sample_scene

BLENDER_SCENE = Path(__file__).with_name("blender_scene.py")
SHARP_EDGE_DEG = 30.0  # edges between faces further apart than this are shaded sharp
JPEG_QUALITY = 88


def transfer_jobs() -> dict[str, tuple[SynthJob, int, bool]]:
    """Each set's job, how many flat prints lie on its table (at most), and whether parts
    carry printed labels."""
    photo = {"resting": "stable", "float_probability": 0.0, "elevation_deg": (25.0, 80.0)}
    clutter = SceneSettings(
        objects=NEW_OBJECTS, instances=(3, 6), primitives=(0, 2), occlusion="medium",
        distance_mm=(300.0, 1500.0), **photo,
    )  # fmt: skip
    single = SceneSettings(
        objects=NEW_OBJECTS, instances=(1, 1), primitives=(0, 0), occlusion="none",
        distance_mm=(400.0, 1200.0), **photo,
    )  # fmt: skip
    printed = SceneSettings(
        objects=(), instances=(0, 0), primitives=(1, 3), occlusion="low", distance_mm=(300.0, 1200.0),
        label_corners=False, **photo,
    )  # fmt: skip
    return {
        "clutter": (SynthJob(clutter, images=36, seed=5201, images_per_scene=12), 5, True),
        "single": (SynthJob(single, images=30, seed=5202, images_per_scene=10), 3, False),
        "printed": (SynthJob(printed, images=15, seed=5203, images_per_scene=15), 8, False),
    }


def mesh_file(model: CadModel, folder: Path) -> Path:
    """The model as Blender reads it: vertices (mm), faces, and the edges to shade sharp."""
    path = folder / f"{model.name}_{hash(model.vertices.tobytes()) & 0xFFFFFFFF:08x}.npz"
    if not path.exists():
        mesh = model.trimesh
        sharp = mesh.face_adjacency_edges[mesh.face_adjacency_angles > np.radians(SHARP_EDGE_DEG)]
        np.savez(path, vertices=model.vertices, faces=model.faces, sharp_edges=sharp)
    return path


def blender_scene(job: SynthJob, maker: SceneMaker, scene_id: int, im_id: int, prints: int, labels: bool,
                  meshes: Path, samples: int) -> dict:  # fmt: skip
    """The scene file of one image: the same draw as ``SceneMaker.make``'s."""
    rng = np.random.default_rng([job.seed, scene_id, im_id])
    spec = sample_scene(rng, job.settings, maker.models, maker.primitives)
    world_to_camera = spec.world_to_camera.matrix()
    centre = spec.world_to_camera.inverse().apply(np.array([o.pose.t for o in spec.objects]).reshape(-1, 3))
    return {
        "seed": int(np.random.default_rng([job.seed, scene_id, im_id, 1]).integers(2**31)),
        "width": spec.camera.width,
        "height": spec.camera.height,
        "K": spec.camera.K.tolist(),
        "samples": samples,
        "threads": os.cpu_count() or 2,
        "world_to_camera": world_to_camera.tolist(),
        "centre": centre[:, :2].mean(axis=0).tolist() if len(centre) else [0.0, 0.0],
        "objects": [
            {"mesh": str(mesh_file(o.model, meshes)), "pose": o.pose.matrix().tolist(),
             "grey": bool(rng.random() < 0.6)}
            for o in spec.objects
        ],
        "print_on_table": int(np.random.default_rng([job.seed, scene_id, im_id, 2]).integers(1, prints + 1)),
        "print_on_parts": labels,
    }


def link_models(out: Path) -> None:
    """models/*.ply as relative links to the bundled models (models_info.json stays a file)."""
    for path in sorted((out / "models").glob("obj_*.ply")):
        target = TLESS_MODELS / path.name
        path.unlink()
        path.symlink_to(os.path.relpath(target, path.parent))


def make_set(name: str, out: Path, blender_python: str, samples: int) -> None:
    job, prints, labels = transfer_jobs()[name]
    root = out / name
    copy_models(root, sorted(set(job.settings.objects)), TLESS_MODELS)
    (root / "synth_config.json").write_text(json.dumps(job.to_json(), indent=1))
    maker = SceneMaker(job, TLESS_MODELS)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for scene_id in range(job.scene_count):
            scene_dir = root / job.split / f"{scene_id:06d}"
            if (scene_dir / "scene_gt.json").exists() and (scene_dir / ".pathtraced").exists():
                continue  # done in an earlier run
            write_scene(maker, root, scene_id)  # labels, and cornet's pixels to be replaced
            for sub in ("depth", "mask", "mask_visib"):
                shutil.rmtree(scene_dir / sub, ignore_errors=True)
            for im_id in range(job.images_in_scene(scene_id)):
                start = time.perf_counter()
                spec = blender_scene(job, maker, scene_id, im_id, prints, labels, tmp, samples)
                (tmp / "scene.json").write_text(json.dumps(spec))
                done = subprocess.run([blender_python, str(BLENDER_SCENE), str(tmp / "scene.json"),
                                       str(tmp / "out.png")], capture_output=True, text=True)  # fmt: skip
                if done.returncode != 0:
                    sys.exit(f"Blender failed on {name} scene {scene_id} image {im_id}:\n{done.stderr[-3000:]}")
                image = cv2.imread(str(tmp / "out.png"))
                _, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
                (scene_dir / "rgb" / f"{im_id:06d}.jpg").write_bytes(jpeg.tobytes())
                print(f"{name} {scene_id}/{im_id}: {time.perf_counter() - start:.1f} s", flush=True)
            (scene_dir / ".pathtraced").write_text("")
    link_models(root)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--blender-python", required=True, help="a Python with the bpy 4.5 wheel")
    parser.add_argument("--out", default="bench/data/pathtraced")
    parser.add_argument("--samples", type=int, default=16,
                        help="Cycles samples per pixel, denoised (the committed sets: 16)")
    parser.add_argument("--only", default="clutter,single,printed")
    args = parser.parse_args()
    for name in args.only.split(","):
        make_set(name, Path(args.out), args.blender_python, args.samples)


if __name__ == "__main__":
    main()
