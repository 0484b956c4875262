"""Random scenes: objects on a textured plane, random lights and materials, a T-LESS-like camera.

A scene is a pure function of (settings, seed, scene id, image id): :func:`sample_scene`
draws it from ``numpy.random.default_rng([seed, scene_id, im_id])``, :func:`render_scene`
renders it, so any image can be made again, alone, on any worker.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import trimesh

from cornet.geometry import Camera, Pose, axis_angle_to_matrix, look_at, random_rotation
from cornet.mesh import CadModel, from_trimesh
from cornet.render import Light, Material, Renderer, Rendering, RenderObject, TexturedPlane
from cornet.synth.random_parts import PART_FAMILIES, is_random_part, random_part_id
from cornet.synth.textures import random_texture

# T-LESS Primesense test images: 720×540, fx ≈ 1076, fy ≈ 1074.
TLESS_WIDTH, TLESS_HEIGHT = 720, 540
TLESS_K = np.array([[1075.65, 0.0, 360.0], [0.0, 1073.90, 270.0], [0.0, 0.0, 1.0]])

# How far apart instances are spread (mm) and how much their bounding spheres may overlap.
RESTING = ("any", "stable")
DEPTH_SENSORS = ("perfect", "structured-light")
OCCLUSION_LEVELS = {"none": (300.0, 1.2), "low": (230.0, 0.9), "medium": (170.0, 0.7), "high": (120.0, 0.5)}


@dataclass(frozen=True)
class SceneSettings:
    """What scenes look like. Stored in the dataset's synth_config.json."""

    objects: tuple[int, ...] = (6, 19, 25, 27, 28)
    distractors: tuple[int, ...] = ()  # T-LESS objects placed too, with ground truth, unlabelled corners
    instances: tuple[int, int] = (3, 8)  # labelled instances per image (inclusive range)
    distractor_instances: tuple[int, int] = (0, 3)
    primitives: tuple[int, int] = (0, 3)  # corner-free shapes (cylinders, spheres, tori)
    width: int = TLESS_WIDTH
    height: int = TLESS_HEIGHT
    focal_jitter: float = 0.03
    center_jitter_px: float = 12.0
    distance_mm: tuple[float, float] = (500.0, 1000.0)
    elevation_deg: tuple[float, float] = (15.0, 85.0)
    roll_deg: float = 15.0
    occlusion: str = "medium"
    float_probability: float = 0.3
    grey_probability: float = 0.7
    spacing: float = 20.0
    label_corners: bool = True
    each_object_once: bool = False  # every object of ``objects`` exactly once (test scenes)
    image_scale: float = 1.0  # resize the T-LESS camera (and image) by this factor
    # Procedurally generated parts (cornet.synth.random_parts) labelled beside ``objects``:
    # how many different ones, and the share of the labelled instances they make up.
    random_parts: int = 0
    random_part_share: float = 0.5
    random_part_family: str = "machined"  # one of cornet.synth.random_parts.PART_FAMILIES
    # How parts lie: "any" rotation touching the plane, or "stable": a pose a part can rest in
    # on a table (trimesh's stable poses, drawn by their probability, turned about the vertical).
    resting: str = "any"
    # Photographs' looks (cornet synth --photo): up to this many pieces of flat print
    # (cornet.synth.print_patterns) lie on the table, never labelled; the parts cast shadows
    # on it (cornet.synth.shadows); a camera model (cornet.synth.sensor) records the image.
    print_on_table: int = 0
    shadows: bool = False
    sensor: bool = False
    # The depth written: "perfect" (the rasteriser's) or "structured-light", with the faults of
    # a Primesense-like camera (cornet.synth.depth_sensor); `cornet synth` writes the latter.
    depth_sensor: str = "perfect"

    def __post_init__(self) -> None:
        if self.occlusion not in OCCLUSION_LEVELS:
            raise ValueError(f"occlusion must be one of {', '.join(OCCLUSION_LEVELS)}. Got {self.occlusion!r}")
        if self.depth_sensor not in DEPTH_SENSORS:
            raise ValueError(f"depth_sensor must be one of {', '.join(DEPTH_SENSORS)}. Got {self.depth_sensor!r}")
        if self.resting not in RESTING:
            raise ValueError(f"resting must be one of {', '.join(RESTING)}. Got {self.resting!r}")
        if self.random_parts < 0 or not 0.0 <= self.random_part_share <= 1.0:
            raise ValueError(
                f"random_parts (--random-parts) must be ≥ 0 and random_part_share (--random-part-share) in "
                f"[0, 1]. Got {self.random_parts}, {self.random_part_share}"
            )
        if self.random_part_family not in PART_FAMILIES:
            raise ValueError(
                f"random_part_family (--random-part-family) must be one of {', '.join(PART_FAMILIES)}. "
                f"Got {self.random_part_family!r}"
            )


@dataclass(frozen=True)
class PlacedObject:
    """An instance in a sampled scene: ``obj_id`` 0 for a primitive (no ground truth)."""

    obj_id: int
    model: CadModel
    pose: Pose  # model to camera
    material: Material
    labelled: bool  # its corners are labelled


@dataclass(frozen=True)
class SceneSpec:
    camera: Camera
    objects: list[PlacedObject]
    plane: TexturedPlane
    lights: list[Light]
    ambient: float
    world_to_camera: Pose = field(default_factory=Pose.identity)
    decals: tuple[TexturedPlane, ...] = ()  # flat print lying on the plane


def primitive_library() -> list[CadModel]:
    """Corner-free distractor shapes: curved surfaces and rims, no three-plane corners."""
    shapes = [
        trimesh.creation.cylinder(radius=25, height=70, sections=64),
        trimesh.creation.cylinder(radius=45, height=25, sections=64),
        trimesh.creation.icosphere(subdivisions=3, radius=35),
        trimesh.creation.capsule(height=60, radius=18, count=[32, 32]),
        trimesh.creation.torus(major_radius=35, minor_radius=10, major_sections=48, minor_sections=24),
        trimesh.creation.cone(radius=30, height=60, sections=64),
    ]
    return [from_trimesh(mesh, f"primitive_{i}") for i, mesh in enumerate(shapes)]


def sample_camera(rng: np.random.Generator, settings: SceneSettings) -> Camera:
    K = TLESS_K.copy()
    K[0, 0] *= 1 + rng.uniform(-settings.focal_jitter, settings.focal_jitter)
    K[1, 1] = K[0, 0] * (TLESS_K[1, 1] / TLESS_K[0, 0]) * (1 + rng.uniform(-0.003, 0.003))
    K[0, 2] = settings.width / 2 + rng.uniform(-settings.center_jitter_px, settings.center_jitter_px)
    K[1, 2] = settings.height / 2 + rng.uniform(-settings.center_jitter_px, settings.center_jitter_px)
    camera = Camera(K, settings.width, settings.height)
    return camera if settings.image_scale == 1.0 else camera.scale(settings.image_scale)


def _material(rng: np.random.Generator, settings: SceneSettings) -> Material:
    if rng.random() < settings.grey_probability:  # T-LESS's grey plastic
        grey = rng.uniform(0.35, 0.8)
        albedo = np.clip(grey + rng.uniform(-0.04, 0.04, 3), 0, 1)
    else:
        albedo = rng.uniform(0.1, 0.95, 3)
    return Material(tuple(float(a) for a in albedo), float(rng.uniform(0.0, 0.5)), float(rng.uniform(5, 60)))


def _rest_on_plane(model: CadModel, R: np.ndarray, xy: np.ndarray, lift: float) -> np.ndarray:
    """Translation putting ``model`` rotated by R with its centre above ``xy``, lowest point at z = lift."""
    lo, hi = model.bounding_box
    rotated = (model.vertices - (lo + hi) / 2) @ R.T
    return np.array([xy[0], xy[1], lift - rotated[:, 2].min()]) - R @ ((lo + hi) / 2)


_STABLE_POSES: dict[tuple[str, int], tuple[np.ndarray, np.ndarray]] = {}


def stable_rotations(model: CadModel) -> tuple[np.ndarray, np.ndarray]:
    """Rotations (K, 3, 3) in which ``model`` rests on a table (its lowest face down, its centre
    of mass above its support) and their probabilities (K,), most likely first."""
    key = (model.name, hash(model.vertices.tobytes()))
    if key not in _STABLE_POSES:
        transforms, probabilities = trimesh.poses.compute_stable_poses(model.trimesh, n_samples=1)
        if len(transforms) == 0:  # degenerate hull: any orientation
            transforms, probabilities = np.eye(4)[None], np.ones(1)
        _STABLE_POSES[key] = (transforms[:, :3, :3].copy(), probabilities / probabilities.sum())
    return _STABLE_POSES[key]


def _placed_rotation(rng: np.random.Generator, obj_id: int, model: CadModel, settings: SceneSettings) -> np.ndarray:
    """A random part as its family places it (a moulded one opening up); anything else at any
    orientation, or in one of its stable poses on the table."""
    if is_random_part(obj_id):
        return PART_FAMILIES[settings.random_part_family].placed_rotation(rng)
    if settings.resting == "stable":
        rotations, probabilities = stable_rotations(model)
        yaw = axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), rng.uniform(0, 2 * math.pi))
        return yaw @ rotations[int(rng.choice(len(rotations), p=probabilities))]
    return random_rotation(rng)


def _labelled_id(rng: np.random.Generator, settings: SceneSettings) -> int:
    if settings.random_parts and rng.random() < settings.random_part_share:
        return random_part_id(int(rng.integers(settings.random_parts)))
    return int(rng.choice(settings.objects))  # the only draw without random parts: datasets stay as they were


def sample_scene(
    rng: np.random.Generator,
    settings: SceneSettings,
    models: dict[int, CadModel],
    primitives: list[CadModel],
) -> SceneSpec:
    """Draw a random scene: instances on a plane (world z = 0), lights, a camera."""
    spread, overlap = OCCLUSION_LEVELS[settings.occlusion]
    wanted: list[tuple[int, CadModel, bool]] = []
    if settings.each_object_once:
        chosen = list(settings.objects)
    else:
        count = int(rng.integers(settings.instances[0], settings.instances[1] + 1))
        chosen = [_labelled_id(rng, settings) for _ in range(count)]
    for obj_id in chosen:
        wanted.append((obj_id, models[obj_id], True))
    if settings.distractors:
        for _ in range(int(rng.integers(settings.distractor_instances[0], settings.distractor_instances[1] + 1))):
            obj_id = int(rng.choice(settings.distractors))
            wanted.append((obj_id, models[obj_id], False))
    for _ in range(int(rng.integers(settings.primitives[0], settings.primitives[1] + 1))):
        wanted.append((0, primitives[int(rng.integers(len(primitives)))], False))

    placed_world: list[tuple[int, CadModel, bool, np.ndarray, np.ndarray]] = []
    centres: list[tuple[np.ndarray, float]] = []
    for obj_id, model, labelled in wanted:
        radius = model.diameter / 2
        for _attempt in range(30):
            xy = rng.uniform(-spread, spread, 2)
            if all(np.linalg.norm(xy - c) > overlap * (radius + r) for c, r in centres):
                break
        R = _placed_rotation(rng, obj_id, model, settings)
        floats = settings.resting == "any" and rng.random() < settings.float_probability
        lift = rng.uniform(5, 80) if floats else 0.0
        lift += _print_thickness(settings.print_on_table)  # parts stand on the print, not in it
        t = _rest_on_plane(model, R, xy, lift)
        centres.append((xy, radius))
        placed_world.append((obj_id, model, labelled, R, t))

    camera = sample_camera(rng, settings)
    azimuth = rng.uniform(0, 2 * math.pi)
    elevation = math.radians(rng.uniform(*settings.elevation_deg))
    distance = rng.uniform(*settings.distance_mm)
    # The camera looks at the middle of the scene's objects, give or take.
    middle = np.mean([xy for xy, _ in centres], axis=0) if centres else np.zeros(2)
    target = np.array([*(middle + rng.uniform(-0.2 * spread, 0.2 * spread, 2)), rng.uniform(0, 40)])
    eye = target + distance * np.array(
        [
            math.cos(elevation) * math.cos(azimuth),
            math.cos(elevation) * math.sin(azimuth),
            math.sin(elevation),
        ]
    )
    world_to_camera = look_at(eye, target, np.array([0.0, 0.0, 1.0]))
    roll = axis_angle_to_matrix(
        np.array([0.0, 0.0, 1.0]), math.radians(rng.uniform(-settings.roll_deg, settings.roll_deg))
    )
    world_to_camera = Pose(roll @ world_to_camera.R, roll @ world_to_camera.t)

    objects = [
        PlacedObject(obj_id, model, world_to_camera.compose(Pose(R, t)), _material(rng, settings), labelled)
        for obj_id, model, labelled, R, t in placed_world
    ]
    plane = TexturedPlane(
        texture=random_texture(rng, 256),
        pose=world_to_camera.compose(Pose(axis_angle_to_matrix([0, 0, 1.0], rng.uniform(0, 2 * math.pi)), np.zeros(3))),
        size=(4000.0, 4000.0),
        repeat=float(rng.uniform(1.0, 8.0)),
        specular=float(rng.uniform(0.0, 0.3)),
    )
    lights = []
    for _ in range(int(rng.integers(1, 4))):
        position_world = np.array([*rng.uniform(-1500, 1500, 2), rng.uniform(300, 2500)])
        tint = np.clip(1.0 + rng.uniform(-0.15, 0.15, 3), 0, None)
        lights.append(
            Light(
                tuple(float(x) for x in world_to_camera.apply(position_world)),
                tuple(float(x) for x in tint),
                float(rng.uniform(0.3, 0.9)),
            )
        )
    ambient = float(rng.uniform(0.1, 0.45))
    decals = _print_on_table(rng, settings.print_on_table, world_to_camera, middle, spread)
    return SceneSpec(camera, objects, plane, lights, ambient, world_to_camera, decals)


def photo_settings(settings: SceneSettings) -> SceneSettings:
    """``settings`` made to look like photographs (cornet synth --photo): parts resting in
    stable poses, print on the table, shadows, a camera model, 0.3–1.5 m away."""
    from dataclasses import replace

    return replace(
        settings, resting="stable", float_probability=0.0, distance_mm=(300.0, 1500.0), print_on_table=6,
        shadows=True, sensor=True,
    )  # fmt: skip


def _print_thickness(most: int) -> float:
    """Height (mm) of the top of a pile of ``most`` pieces of print; 0 without print."""
    return 0.3 + 0.1 * most if most > 0 else 0.0


def _print_on_table(
    rng: np.random.Generator, most: int, world_to_camera: Pose, middle: np.ndarray, spread: float
) -> tuple[TexturedPlane, ...]:
    """Up to ``most`` pieces of print lying on the table around the scene's middle, each a
    little above the last (no depth fighting)."""
    if most <= 0:
        return ()
    from cornet.synth.print_patterns import random_print

    decals = []
    for k in range(int(rng.integers(1, most + 1))):
        image, size = random_print(rng)
        xy = middle + rng.uniform(-1.6 * spread, 1.6 * spread, 2)
        yaw = axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), rng.uniform(0, 2 * math.pi))
        lying = Pose(yaw, np.array([xy[0], xy[1], _print_thickness(k + 1) - 0.1]))
        # Texture rows go up the plane's v axis: flip so the print reads the right way up.
        decals.append(TexturedPlane(np.ascontiguousarray(image[::-1]), world_to_camera.compose(lying), size,
                                    repeat=1.0, specular=float(rng.uniform(0.0, 0.3))))  # fmt: skip
    return tuple(decals)


def render_scene(spec: SceneSpec, renderer: Renderer) -> Rendering:
    """Render a sampled scene with full silhouettes of every instance."""
    objects = [RenderObject(o.model, o.pose, o.material) for o in spec.objects]
    return renderer.render(
        objects, spec.camera, spec.lights, spec.ambient, plane=spec.plane, silhouettes=True, decals=spec.decals
    )


def photo_finish(spec: SceneSpec, out: Rendering, settings: SceneSettings, rng: np.random.Generator) -> np.ndarray:
    """The rendering's RGB with what ``settings`` ask of photographs after rendering: shadows
    on the table, then the camera model."""
    rgb = out.rgb
    if settings.shadows:
        from cornet.synth.shadows import cast_shadows

        to_world = spec.world_to_camera.inverse()
        parts = [(o.model.vertices, o.model.faces, to_world.compose(o.pose)) for o in spec.objects]
        lights = [(to_world.apply(np.array(light.position)), light.intensity) for light in spec.lights
                  if not light.directional]  # fmt: skip
        table = (out.instance < 0) & (out.depth > 0)
        rgb = cast_shadows(rgb, table, parts, lights, spec.ambient, spec.world_to_camera, spec.camera, rng)
    if settings.sensor:
        from cornet.synth.sensor import apply_sensor

        rgb = apply_sensor(rgb, rng)
    return rgb
