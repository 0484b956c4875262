"""The BOP dataset format: reading datasets as published, and writing new ones.

Layout (https://github.com/thodan/bop_toolkit/blob/master/docs/bop_datasets_format.md)::

    DATASET/models[_cad|_eval]/models_info.json, obj_XXXXXX.ply
    DATASET/SPLIT/SCENE/rgb/IMAGE.png|jpg, depth/IMAGE.png, mask/IMAGE_GT.png,
                        mask_visib/IMAGE_GT.png, scene_camera.json, scene_gt.json,
                        scene_gt_info.json
    DATASET/test_targets_bop19.json (optional)

Names follow the files: cam_K, depth_scale, cam_R_m2c, cam_t_m2c (mm), obj_id, visib_fract,
bbox_obj and bbox_visib as [x, y, width, height].
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cornet.geometry import Camera, Pose, nearest_rotation
from cornet.io import InputError, read_image, read_json, write_image, write_json
from cornet.mesh import CadModel, ModelInfo, load_mesh, read_vertices

MODEL_FOLDERS = ("models", "models_cad", "models_eval")


# -- models -------------------------------------------------------------------------------
def model_info_to_bop(info: ModelInfo) -> dict:
    entry = {
        "diameter": float(info.diameter),
        "min_x": float(info.min_xyz[0]),
        "min_y": float(info.min_xyz[1]),
        "min_z": float(info.min_xyz[2]),
        "size_x": float(info.size_xyz[0]),
        "size_y": float(info.size_xyz[1]),
        "size_z": float(info.size_xyz[2]),
    }
    if info.symmetries_discrete:
        entry["symmetries_discrete"] = [np.asarray(T).ravel().tolist() for T in info.symmetries_discrete]
    if info.symmetries_continuous:
        entry["symmetries_continuous"] = [
            {"axis": np.asarray(a).tolist(), "offset": np.asarray(o).tolist()} for a, o in info.symmetries_continuous
        ]
    return entry


def model_info_from_bop(entry: dict, where: str) -> ModelInfo:
    try:
        return ModelInfo(
            diameter=float(entry["diameter"]),
            min_xyz=np.array([entry["min_x"], entry["min_y"], entry["min_z"]], float),
            size_xyz=np.array([entry["size_x"], entry["size_y"], entry["size_z"]], float),
            symmetries_discrete=[np.array(T, float).reshape(4, 4) for T in entry.get("symmetries_discrete", [])],
            symmetries_continuous=[
                (np.array(s["axis"], float), np.array(s["offset"], float))
                for s in entry.get("symmetries_continuous", [])
            ],
        )
    except (KeyError, TypeError, ValueError) as error:
        raise InputError(f"{where}: malformed model entry ({error})") from None


def write_models_info(path: str | Path, infos: dict[int, ModelInfo]) -> Path:
    return write_json(path, {str(k): model_info_to_bop(v) for k, v in sorted(infos.items())})


def read_models_info(path: str | Path) -> dict[int, ModelInfo]:
    data = read_json(path, "models_info.json")
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected an object keyed by obj_id")
    return {int(k): model_info_from_bop(v, f"{path} [{k}]") for k, v in data.items()}


# -- per-image records -------------------------------------------------------------------
@dataclass(frozen=True)
class GroundTruth:
    """One annotated object instance of an image."""

    obj_id: int
    pose: Pose
    bbox_obj: np.ndarray | None = None  # [x, y, w, h]
    bbox_visib: np.ndarray | None = None
    visib_fract: float | None = None
    px_count_visib: int | None = None


@dataclass(frozen=True)
class ImageRecord:
    """One image of a BOP scene: where its files are and what is annotated."""

    scene_id: int
    im_id: int
    camera: Camera
    depth_scale: float
    rgb_path: Path
    depth_path: Path | None
    scene_dir: Path
    gts: tuple[GroundTruth, ...]

    def rgb(self) -> np.ndarray:
        image = read_image(self.rgb_path)
        self.camera.check_image(image, str(self.rgb_path))
        return image

    def depth(self) -> np.ndarray | None:
        """Depth in mm (float32), or None when the dataset has no depth."""
        if self.depth_path is None or not self.depth_path.exists():
            return None
        raw = read_image(self.depth_path, unchanged=True)
        return raw.astype(np.float32) * np.float32(self.depth_scale)

    def mask_visib(self, gt_index: int) -> np.ndarray | None:
        path = self.scene_dir / "mask_visib" / f"{self.im_id:06d}_{gt_index:06d}.png"
        if not path.exists():
            return None
        return read_image(path, unchanged=True) > 0


def pose_from_bop(entry: dict, where: str) -> Pose:
    try:
        R = np.array(entry["cam_R_m2c"], float).reshape(3, 3)
        t = np.array(entry["cam_t_m2c"], float).reshape(3)
    except (KeyError, ValueError) as error:
        raise InputError(f"{where}: malformed pose ({error})") from None
    # Stored rotations carry a few digits only; re-orthonormalise them.
    return Pose(nearest_rotation(R), t)


def pose_to_bop(pose: Pose) -> dict:
    return {"cam_R_m2c": pose.R.ravel().tolist(), "cam_t_m2c": pose.t.tolist()}


def camera_from_bop(entry: dict, width: int, height: int, where: str) -> tuple[Camera, float]:
    try:
        K = np.array(entry["cam_K"], float).reshape(3, 3)
    except (KeyError, ValueError) as error:
        raise InputError(f"{where}: malformed camera ({error})") from None
    return Camera(K, width, height), float(entry.get("depth_scale", 1.0))


def read_camera_file(path: str | Path, width: int, height: int) -> Camera:
    """A user's camera JSON for an image of ``width`` × ``height``.

    Accepted forms: ``{"cam_K": [9 numbers, row-major]}`` (BOP), ``{"K": [[3], [3], [3]]}``
    or ``{"fx", "fy", "cx", "cy"}``; optional ``"width"`` and ``"height"`` must match the image.
    """
    data = read_json(path, "camera file")
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object with cam_K, K or fx/fy/cx/cy")
    try:
        if "cam_K" in data:
            K = np.array(data["cam_K"], float).reshape(3, 3)
        elif "K" in data:
            K = np.array(data["K"], float).reshape(3, 3)
        else:
            K = np.array([[data["fx"], 0, data["cx"]], [0, data["fy"], data["cy"]], [0, 0, 1]], float)
    except (KeyError, ValueError, TypeError) as error:
        raise InputError(f"{path}: cannot read the intrinsics ({error}); give cam_K, K or fx/fy/cx/cy") from None
    for key, actual in (("width", width), ("height", height)):
        if key in data and int(data[key]) != actual:
            raise InputError(f"{path}: the camera is for {key} {data[key]}, the image has {actual}")
    if not (0 < K[0, 2] < width and 0 < K[1, 2] < height):
        raise InputError(
            f"{path}: principal point ({K[0, 2]:g}, {K[1, 2]:g}) lies outside the {width}x{height} image: "
            f"these intrinsics do not fit this image"
        )
    return Camera(K, width, height)


def read_depth_scale(path: str | Path) -> float:
    """The ``depth_scale`` (mm per depth unit) of a user's camera JSON; 1.0 where it has none."""
    data = read_json(path, "camera file")
    value = data.get("depth_scale", 1.0) if isinstance(data, dict) else 1.0
    try:
        return float(value)
    except (TypeError, ValueError):
        raise InputError(f"{path}: depth_scale must be a number of mm per depth unit, got {value!r}") from None


# -- reader -------------------------------------------------------------------------------
class BopDataset:
    """A BOP dataset on disk, read lazily.

    Args:
        root: the dataset folder (holding models*/ and the split folders).
        split: e.g. ``test_primesense``, ``test``, ``train_synth``.
        models_dir: the models folder; default: the first of models, models_cad, models_eval
            that holds a models_info.json or .ply files.
    """

    def __init__(self, root: str | Path, split: str = "test", models_dir: str | Path | None = None):
        self.root = Path(root)
        if not self.root.is_dir():
            raise InputError(f"{self.root}: no such dataset folder")
        self.split = split
        self.split_dir = self.root / split
        if not self.split_dir.is_dir():
            found = sorted(p.name for p in self.root.iterdir() if p.is_dir() and not p.name.startswith("models"))
            raise InputError(
                f"{self.root}: no split folder {split!r} (a BOP dataset holds split folders such "
                f"as test_primesense/ or train_synth/; found: {', '.join(found) or 'none'})"
            )
        self.models_dir = Path(models_dir) if models_dir else self._find_models_dir()
        self._models: dict[int, CadModel] = {}

    def _find_models_dir(self) -> Path:
        for name in MODEL_FOLDERS:
            folder = self.root / name
            if (folder / "models_info.json").exists() or any(folder.glob("obj_*.ply")):
                return folder
        raise InputError(
            f"{self.root}: no models folder ({', '.join(MODEL_FOLDERS)}) with models_info.json or obj_XXXXXX.ply files"
        )

    @functools.cached_property
    def models_info(self) -> dict[int, ModelInfo]:
        path = self.models_dir / "models_info.json"
        if path.exists():
            return read_models_info(path)
        return {obj_id: self.model(obj_id).info() for obj_id in self.object_ids}

    @functools.cached_property
    def object_ids(self) -> list[int]:
        ids = {
            int(m.group(1)) for p in self.models_dir.glob("obj_*.ply") if (m := re.match(r"obj_(\d+)\.ply$", p.name))
        }
        return sorted(ids)

    def model_path(self, obj_id: int, folder: Path | None = None) -> Path:
        folder = folder or self.models_dir
        for name in (f"obj_{obj_id:06d}.ply", f"obj_{obj_id:02d}.ply"):
            path = folder / name
            if path.exists():
                return path
        raise InputError(f"{folder}: no model file for object {obj_id} (obj_{obj_id:06d}.ply)")

    @functools.cached_property
    def eval_models_dir(self) -> Path:
        """Where BOP's evaluation takes its models from: models_eval/ when the dataset has it
        (evenly resampled meshes), else the models folder."""
        folder = self.root / "models_eval"
        return folder if any(folder.glob("obj_*.ply")) else self.models_dir

    def eval_vertices(self, obj_id: int) -> np.ndarray:
        """(V, 3) vertices of the evaluation model as stored: BOP's points for ADD, ADI, MSSD, MSPD."""
        return read_vertices(self.model_path(obj_id, self.eval_models_dir))

    @functools.cached_property
    def eval_models_info(self) -> dict[int, ModelInfo]:
        """The evaluation models' models_info.json, else the models folder's."""
        path = self.eval_models_dir / "models_info.json"
        return read_models_info(path) if path.exists() else self.models_info

    def eval_diameter(self, obj_id: int) -> float:
        """The evaluation models' diameter: their models_info.json's, else the model's own."""
        infos = self.eval_models_info
        return infos[obj_id].diameter if obj_id in infos else self.model(obj_id).diameter

    def model(self, obj_id: int) -> CadModel:
        if obj_id not in self._models:
            self._models[obj_id] = load_mesh(self.model_path(obj_id), name=f"obj_{obj_id:06d}")
        return self._models[obj_id]

    @functools.cached_property
    def scene_ids(self) -> list[int]:
        return sorted(int(p.name) for p in self.split_dir.iterdir() if p.is_dir() and p.name.isdigit())

    def scene_dir(self, scene_id: int) -> Path:
        return self.split_dir / f"{scene_id:06d}"

    @functools.lru_cache(maxsize=64)  # noqa: B019 - one dataset object lives for one run
    def images(self, scene_id: int) -> tuple[ImageRecord, ...]:
        """All annotated images of a scene, in im_id order."""
        folder = self.scene_dir(scene_id)
        if not folder.is_dir():
            raise InputError(f"{folder}: no such scene folder")
        for name in ("scene_camera.json", "scene_gt.json"):
            if not (folder / name).exists():
                raise InputError(f"{folder}: missing {name}; not a BOP scene folder")
        cameras = read_json(folder / "scene_camera.json")
        gts = read_json(folder / "scene_gt.json")
        info_path = folder / "scene_gt_info.json"
        infos = read_json(info_path) if info_path.exists() else {}
        records = []
        size = None
        for key in sorted(cameras, key=int):
            im_id = int(key)
            rgb_path = _first_existing(folder / "rgb", f"{im_id:06d}", (".png", ".jpg", ".tif"))
            if rgb_path is None:
                gray = _first_existing(folder / "gray", f"{im_id:06d}", (".png", ".jpg", ".tif"))
                if gray is None:
                    raise InputError(f"{folder}: image {im_id} has no file in rgb/ (or gray/)")
                rgb_path = gray
            if size is None:  # all images of a scene share one size in BOP
                size = _image_size(rgb_path)
            camera, depth_scale = camera_from_bop(
                cameras[key], size[0], size[1], f"{folder / 'scene_camera.json'} [{key}]"
            )
            depth_path = folder / "depth" / f"{im_id:06d}.png"
            gt_list = []
            for index, entry in enumerate(gts.get(key, [])):
                where = f"{folder / 'scene_gt.json'} [{key}][{index}]"
                info = infos.get(key, [])
                info = info[index] if index < len(info) else {}
                gt_list.append(
                    GroundTruth(
                        obj_id=int(entry["obj_id"]),
                        pose=pose_from_bop(entry, where),
                        bbox_obj=np.array(info["bbox_obj"], float) if "bbox_obj" in info else None,
                        bbox_visib=np.array(info["bbox_visib"], float) if "bbox_visib" in info else None,
                        visib_fract=float(info["visib_fract"]) if "visib_fract" in info else None,
                        px_count_visib=int(info["px_count_visib"]) if "px_count_visib" in info else None,
                    )
                )
            records.append(
                ImageRecord(
                    scene_id=scene_id,
                    im_id=im_id,
                    camera=camera,
                    depth_scale=depth_scale,
                    rgb_path=rgb_path,
                    depth_path=depth_path if depth_path.exists() else None,
                    scene_dir=folder,
                    gts=tuple(gt_list),
                )
            )
        return tuple(records)

    def image(self, scene_id: int, im_id: int) -> ImageRecord:
        for record in self.images(scene_id):
            if record.im_id == im_id:
                return record
        raise InputError(f"{self.scene_dir(scene_id)}: no image {im_id}")

    def targets(self) -> list[tuple[int, int, int, int]] | None:
        """(scene_id, im_id, obj_id, inst_count) from test_targets_bop19.json, if present."""
        path = self.root / "test_targets_bop19.json"
        if not path.exists():
            return None
        data = read_json(path)
        return [(int(t["scene_id"]), int(t["im_id"]), int(t["obj_id"]), int(t["inst_count"])) for t in data]


def _first_existing(folder: Path, stem: str, extensions: tuple[str, ...]) -> Path | None:
    for extension in extensions:
        path = folder / f"{stem}{extension}"
        if path.exists():
            return path
    return None


def _image_size(path: Path) -> tuple[int, int]:
    from PIL import Image

    try:
        with Image.open(path) as image:
            return image.size
    except Exception as error:  # PIL raises several types for broken files
        raise InputError(f"{path}: cannot read the image ({error})") from None


# -- writer -------------------------------------------------------------------------------
@dataclass
class ImageAnnotation:
    """What one rendered image contributes to its scene's JSON files."""

    im_id: int
    camera: Camera
    depth_scale: float
    gts: list[dict]  # cam_R_m2c, cam_t_m2c, obj_id
    gt_infos: list[dict]  # bbox_obj, bbox_visib, px_count_*, visib_fract


def bbox_of_mask(mask: np.ndarray) -> list[int]:
    """[x, y, w, h] of a boolean mask; [-1, -1, 0, 0] when empty (as BOP writes it)."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return [-1, -1, 0, 0]
    return [
        int(xs.min()),
        int(ys.min()),
        int(xs.max() - xs.min() + 1),
        int(ys.max() - ys.min() + 1),
    ]


def write_scene_image(
    scene_dir: Path,
    im_id: int,
    rgb: np.ndarray,
    depth_mm: np.ndarray | None,
    masks: np.ndarray,
    masks_visib: np.ndarray,
    depth_scale: float = 0.1,
    rgb_extension: str = ".jpg",
) -> None:
    """Write the files of one image (rgb, depth, per-instance masks), each atomically."""
    write_image(scene_dir / "rgb" / f"{im_id:06d}{rgb_extension}", rgb)
    if depth_mm is not None:
        raw = np.clip(np.round(depth_mm / depth_scale), 0, 65535).astype(np.uint16)
        write_image(scene_dir / "depth" / f"{im_id:06d}.png", raw)
    for k in range(len(masks)):
        write_image(scene_dir / "mask" / f"{im_id:06d}_{k:06d}.png", masks[k].astype(np.uint8) * 255)
        write_image(
            scene_dir / "mask_visib" / f"{im_id:06d}_{k:06d}.png",
            masks_visib[k].astype(np.uint8) * 255,
        )


def write_scene_json(scene_dir: Path, annotations: list[ImageAnnotation]) -> None:
    """Write scene_camera.json, scene_gt.json and scene_gt_info.json (scene_gt.json last)."""
    cameras = {str(a.im_id): {"cam_K": a.camera.K.ravel().tolist(), "depth_scale": a.depth_scale} for a in annotations}
    write_json(scene_dir / "scene_camera.json", cameras)
    write_json(scene_dir / "scene_gt_info.json", {str(a.im_id): a.gt_infos for a in annotations})
    write_json(scene_dir / "scene_gt.json", {str(a.im_id): a.gts for a in annotations})
