"""Path-trace one scene with Blender's Cycles: the second renderer of the transfer sets.

    PYTHON_WITH_BPY scripts/blender_scene.py SCENE.json OUT.png

Run by ``scripts/pathtraced_set.py`` under a Python that has Blender's ``bpy`` 4.5 wheel (it
needs numpy < 2, so it lives in a virtual environment of its own, not cornet's). Imports
nothing of cornet: the geometry (camera, the meshes and their poses, the table's plane) comes
in SCENE.json, and everything a photograph has and cornet's rasteriser has not is drawn here
from the file's ``seed``: physically based plastic and metal, soft shadows from area lights
and an environment, a table top of wood, cloth or laminate, and flat print on it (paper with
text, square markers, keyboard-like key arrays, a screen) that has 2D corners and no 3D ones.

SCENE.json::

    {"seed": int, "width": W, "height": H, "K": [[3], [3], [3]], "samples": int,
     "world_to_camera": [[4]] x 4 (mm; the table is the world's z = 0 plane),
     "objects": [{"mesh": PATH.npz, "pose": [[4]] x 4 (model to camera, mm), "grey": bool}],
     "print_on_table": int, "print_on_parts": bool}

Each mesh file holds ``vertices`` (V, 3) mm, ``faces`` (F, 3) and ``sharp_edges`` (E, 2):
edges shaded sharp, all others smooth.
"""

from __future__ import annotations

import json
import math
import sys

import bpy
import numpy as np
from mathutils import Matrix

MM = 0.001  # Blender works in metres here


def reset(width: int, height: int, samples: int) -> bpy.types.Scene:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.use_adaptive_sampling = True
    scene.cycles.use_denoising = True
    scene.cycles.max_bounces = 4
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGB"
    scene.view_settings.view_transform = "AgX"  # a camera's tone curve, not a linear clip
    return scene


def add_camera(scene, K: np.ndarray, width: int, height: int) -> None:
    """A camera whose image is OpenCV's for K: Blender's world is the OpenCV camera frame."""
    data = bpy.data.cameras.new("camera")
    data.sensor_fit = "HORIZONTAL"
    data.sensor_width = 36.0
    data.lens = K[0, 0] * data.sensor_width / width
    # The principal point as a shift of the image window, in units of the image width.
    data.shift_x = (width / 2 - K[0, 2]) / width
    data.shift_y = (K[1, 2] - height / 2) / width
    scene.render.pixel_aspect_x, scene.render.pixel_aspect_y = 1.0, float(K[0, 0] / K[1, 1])
    data.clip_start, data.clip_end = 0.01, 50.0
    camera = bpy.data.objects.new("camera", data)
    # Blender's camera looks down its -z with y up; OpenCV's down +z with y down.
    camera.matrix_world = Matrix(((1, 0, 0, 0), (0, -1, 0, 0), (0, 0, -1, 0), (0, 0, 0, 1)))
    scene.collection.objects.link(camera)
    scene.camera = camera


def to_blender(matrix_mm: np.ndarray) -> Matrix:
    m = np.array(matrix_mm, float).copy()
    m[:3, 3] *= MM
    return Matrix(m.tolist())


def principled(name: str, colour, roughness: float, metallic: float = 0.0, coat: float = 0.0):
    material = bpy.data.materials.new(name)
    material.use_nodes = True
    bsdf = material.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (*colour, 1.0)
    bsdf.inputs["Roughness"].default_value = roughness
    bsdf.inputs["Metallic"].default_value = metallic
    bsdf.inputs["Coat Weight"].default_value = coat
    return material, bsdf


def part_material(rng: np.random.Generator, grey: bool):
    if grey:  # T-LESS's matt grey plastic, a little bluish or warm
        g = rng.uniform(0.25, 0.65)
        colour = tuple(float(np.clip(g + rng.uniform(-0.03, 0.03), 0, 1)) for _ in range(3))
        return principled("plastic", colour, rng.uniform(0.35, 0.7))
    if rng.random() < 0.35:  # machined or anodised metal
        colour = tuple(float(c) for c in rng.uniform(0.45, 0.9, 3) * (rng.uniform(0.8, 1.0)))
        return principled("metal", colour, rng.uniform(0.15, 0.45), metallic=1.0)
    colour = tuple(float(c) for c in rng.uniform(0.03, 0.9, 3))
    return principled("painted", colour, rng.uniform(0.2, 0.6), coat=float(rng.uniform(0, 0.5)))


def add_mesh(path: str, pose, material) -> bpy.types.Object:
    data = np.load(path)
    mesh = bpy.data.meshes.new("part")
    mesh.from_pydata((data["vertices"] * MM).tolist(), [], data["faces"].tolist())
    mesh.update()
    mesh.shade_smooth()
    edges = np.zeros(len(mesh.edges) * 2, np.int64)
    mesh.edges.foreach_get("vertices", edges)
    index = {tuple(sorted(e)): i for i, e in enumerate(edges.reshape(-1, 2).tolist())}
    sharp = np.zeros(len(mesh.edges), bool)
    for a, b in data["sharp_edges"].tolist():
        i = index.get((min(a, b), max(a, b)))
        if i is not None:
            sharp[i] = True
    attribute = mesh.attributes.new("sharp_edge", "BOOLEAN", "EDGE")
    attribute.data.foreach_set("value", sharp.tolist())
    mesh.materials.append(material)
    obj = bpy.data.objects.new("part", mesh)
    obj.matrix_world = to_blender(pose)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def image_texture(name: str, pixels: np.ndarray):
    """A Blender image from an (H, W, 3) float array in [0, 1], row 0 at the top."""
    h, w = pixels.shape[:2]
    image = bpy.data.images.new(name, w, h, alpha=False)
    rgba = np.concatenate([pixels[::-1], np.ones((h, w, 1))], axis=2).astype(np.float32)
    image.pixels.foreach_set(rgba.ravel())
    image.pack()
    return image


def table_material(rng: np.random.Generator):
    """Wood, laminate, cloth or painted metal: Blender's own procedural textures."""
    material = bpy.data.materials.new("table")
    material.use_nodes = True
    nodes, links = material.node_tree.nodes, material.node_tree.links
    bsdf = nodes["Principled BSDF"]
    ramp = nodes.new("ShaderNodeValToRGB")
    base = rng.uniform(0.1, 0.8, 3)
    ramp.color_ramp.elements[0].color = (*(base * rng.uniform(0.5, 0.9)), 1)
    ramp.color_ramp.elements[1].color = (*np.clip(base * rng.uniform(1.0, 1.3), 0, 1), 1)
    kind = rng.integers(4)
    if kind == 0:
        texture = nodes.new("ShaderNodeTexWave")
        texture.inputs["Scale"].default_value = rng.uniform(1, 6)
        texture.inputs["Distortion"].default_value = rng.uniform(2, 12)
    elif kind == 1:
        texture = nodes.new("ShaderNodeTexNoise")
        texture.inputs["Scale"].default_value = rng.uniform(5, 80)
    elif kind == 2:
        texture = nodes.new("ShaderNodeTexVoronoi")
        texture.inputs["Scale"].default_value = rng.uniform(20, 200)
    else:
        texture = nodes.new("ShaderNodeTexMusgrave") if "ShaderNodeTexMusgrave" in dir(bpy.types) else None
        texture = texture or nodes.new("ShaderNodeTexNoise")
        texture.inputs["Scale"].default_value = rng.uniform(2, 20)
    output = "Fac" if "Fac" in texture.outputs else "Distance"
    links.new(texture.outputs[output], ramp.inputs["Fac"])
    links.new(ramp.outputs["Color"], bsdf.inputs["Base Color"])
    bsdf.inputs["Roughness"].default_value = rng.uniform(0.3, 0.9)
    return material


def add_plane(size_mm: tuple[float, float], pose, material, name: str = "plane") -> bpy.types.Object:
    w, h = size_mm[0] * MM / 2, size_mm[1] * MM / 2
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([(-w, -h, 0), (w, -h, 0), (w, h, 0), (-w, h, 0)], [], [(0, 1, 2, 3)])
    mesh.uv_layers.new()
    for loop, uv in zip(mesh.uv_layers[0].data, ((0, 0), (1, 0), (1, 1), (0, 1)), strict=True):
        loop.uv = uv
    mesh.materials.append(material)
    obj = bpy.data.objects.new(name, mesh)
    obj.matrix_world = to_blender(pose)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def textured_material(name: str, pixels: np.ndarray, roughness: float, emission: float = 0.0):
    material = bpy.data.materials.new(name)
    material.use_nodes = True
    nodes, links = material.node_tree.nodes, material.node_tree.links
    bsdf = nodes["Principled BSDF"]
    texture = nodes.new("ShaderNodeTexImage")
    texture.image = image_texture(name, pixels)
    texture.interpolation = "Cubic"
    links.new(texture.outputs["Color"], bsdf.inputs["Base Color"])
    bsdf.inputs["Roughness"].default_value = roughness
    if emission:
        links.new(texture.outputs["Color"], bsdf.inputs["Emission Color"])
        bsdf.inputs["Emission Strength"].default_value = emission
    return material


def marker_pixels(rng: np.random.Generator, cells: int = 6, px: int = 24) -> np.ndarray:
    """A square fiducial: black border, random black and white cells, a white margin."""
    grid = np.zeros((cells + 2, cells + 2))
    grid[1:-1, 1:-1] = rng.random((cells, cells)) < 0.5
    image = np.kron(grid, np.ones((px, px)))
    return np.repeat(np.pad(image, px, constant_values=1.0)[..., None], 3, axis=2)


def keys_pixels(rng: np.random.Generator) -> np.ndarray:
    """A keyboard-like array of pale keys on a dark frame, printed flat."""
    rows, cols, key, gap = int(rng.integers(4, 7)), int(rng.integers(10, 16)), 40, int(rng.integers(5, 12))
    body = rng.uniform(0.02, 0.25)
    face = rng.uniform(0.6, 0.95) if rng.random() < 0.5 else rng.uniform(0.05, 0.2)
    image = np.full((rows * (key + gap) + gap, cols * (key + gap) + gap), body)
    for r in range(rows):
        for c in range(cols):
            y, x = gap + r * (key + gap), gap + c * (key + gap)
            image[y : y + key, x : x + key] = face
            # a glyph: a small bar of the other shade
            image[y + 12 : y + 28, x + 18 : x + 22] = body
    return np.repeat(image[..., None], 3, axis=2)


def grid_pixels(rng: np.random.Generator) -> np.ndarray:
    """A cutting mat, a calendar or a spreadsheet: lines on a sheet."""
    size, step = 512, int(rng.integers(16, 64))
    ground = rng.uniform(0.5, 0.95, 3) if rng.random() < 0.5 else np.array([0.15, 0.35, 0.2])
    image = np.tile(ground, (size, size, 1))
    ink = np.clip(ground - rng.uniform(0.3, 0.6), 0, 1) if ground.mean() > 0.4 else np.array([0.8, 0.8, 0.8])
    image[::step, :] = ink
    image[:, ::step] = ink
    if rng.random() < 0.5:  # checkerboard fills
        yy, xx = np.mgrid[:size, :size] // step
        image[(yy + xx) % 2 == 0] = ink
    return image


def add_text(text: str, pose_mm: np.ndarray, size_mm: float, colour) -> None:
    curve = bpy.data.curves.new("text", "FONT")
    curve.body = text
    curve.size = size_mm * MM
    obj = bpy.data.objects.new("text", curve)
    material, _ = principled("ink", colour, 0.5)
    curve.materials.append(material)
    obj.matrix_world = to_blender(pose_mm)
    bpy.context.scene.collection.objects.link(obj)


WORDS = (
    "LOT 4471 REV B", "WARNING", "Made in EU", "ISO 9001", "QTY 12 pcs", "SN 0038-221", "FRAGILE",
    "Assembly instructions", "Lorem ipsum dolor sit amet", "Order 2209-A", "24V DC 2.5A", "CE", "PUSH",
    "Meeting notes: 9:30", "TOTAL 38.20", "Batch 7", "Handle with care", "1 2 3 4 5 6 7 8 9 0",
)  # fmt: skip


def on_table(world_to_camera: np.ndarray, x: float, y: float, yaw: float, lift: float = 0.0) -> np.ndarray:
    """Pose (camera frame, mm) of a flat thing lying on the table at (x, y) mm, turned by yaw."""
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, lift], [0, 0, 0, 1]])
    return world_to_camera @ local


def add_print(rng: np.random.Generator, world_to_camera: np.ndarray, centre: np.ndarray, index: int) -> None:
    """One flat printed thing on the table near the scene's middle."""
    x, y = centre + rng.uniform(-450, 450, 2)
    yaw = rng.uniform(0, 2 * math.pi)
    lift = 0.2 + 0.1 * index  # above the table and each other: no z-fighting
    kind = rng.choice(["paper", "marker", "keys", "grid", "screen"])
    if kind == "paper":
        w, h = (210.0, 297.0) if rng.random() < 0.6 else (rng.uniform(60, 150), rng.uniform(40, 100))
        paper = np.full((8, 8, 3), rng.uniform(0.85, 1.0))
        add_plane((w, h), on_table(world_to_camera, x, y, yaw, lift), textured_material("paper", paper, 0.8))
        ink = tuple(float(v) for v in rng.uniform(0.0, 0.2, 3))
        for line in range(int(rng.integers(2, 9))):
            size = rng.uniform(5, 14)
            local_y = h / 2 - 15 - line * size * 1.6
            if local_y < -h / 2 + 10:
                break
            text_pose = on_table(world_to_camera, x, y, yaw, lift + 0.05) @ np.array(
                [[1, 0, 0, -w / 2 + 10], [0, 1, 0, local_y], [0, 0, 1, 0], [0, 0, 0, 1.0]]
            )
            add_text(str(rng.choice(WORDS)), text_pose, size, ink)
        return
    if kind == "marker":
        side = rng.uniform(40, 120)
        pixels, size = marker_pixels(rng), (side, side)
    elif kind == "keys":
        pixels = keys_pixels(rng)
        width = rng.uniform(250, 420)
        size = (width, width * pixels.shape[0] / pixels.shape[1])
    elif kind == "grid":
        side = rng.uniform(150, 400)
        pixels, size = grid_pixels(rng), (side, side)
    else:  # a screen showing text-like rows: emissive, flat
        pixels = np.full((256, 384, 3), rng.uniform(0.05, 0.9))
        for row in range(20, 240, 18):
            pixels[row : row + 8, 20 : int(rng.integers(100, 360))] = rng.uniform(0.0, 1.0)
        width = rng.uniform(200, 350)
        size = (width, width * 2 / 3)
    emission = rng.uniform(1.0, 3.0) if kind == "screen" else 0.0
    material = textured_material(kind, pixels, rng.uniform(0.3, 0.8), emission)
    add_plane(size, on_table(world_to_camera, x, y, yaw, lift), material, kind)


def add_label_on_part(rng: np.random.Generator, part: bpy.types.Object) -> None:
    """A small printed label floating just off one of the part's faces, as stickers sit."""
    mesh = part.data
    areas = np.array([p.area for p in mesh.polygons])
    face = mesh.polygons[int(rng.choice(len(areas), p=areas / areas.sum()))]
    normal, centre = np.array(face.normal), np.array(face.center)
    side = float(min(math.sqrt(areas.sum()) * 0.15, 0.03))
    tangent = np.cross(normal, [0, 0, 1] if abs(normal[2]) < 0.9 else [1, 0, 0])
    tangent /= np.linalg.norm(tangent)
    frame = np.eye(4)
    frame[:3, 0], frame[:3, 1], frame[:3, 2] = tangent, np.cross(normal, tangent), normal
    frame[:3, 3] = centre + normal * 0.0003
    pixels = marker_pixels(rng, cells=4, px=12) if rng.random() < 0.5 else np.full((8, 8, 3), 0.95)
    mesh_plane = bpy.data.meshes.new("label")
    mesh_plane.from_pydata([(-side, -side / 1.5, 0), (side, -side / 1.5, 0), (side, side / 1.5, 0),
                            (-side, side / 1.5, 0)], [], [(0, 1, 2, 3)])  # fmt: skip
    mesh_plane.uv_layers.new()
    mesh_plane.materials.append(textured_material("label", pixels, 0.6))
    label = bpy.data.objects.new("label", mesh_plane)
    label.matrix_world = part.matrix_world @ Matrix(frame.tolist())
    bpy.context.scene.collection.objects.link(label)


def add_lights(rng: np.random.Generator, scene, world_to_camera: np.ndarray, centre: np.ndarray) -> None:
    """Area lights above the table (soft shadows), and an environment's light from all around."""
    world = bpy.data.worlds.new("world")
    world.use_nodes = True
    background = world.node_tree.nodes["Background"]
    tint = np.clip(1 + rng.uniform(-0.12, 0.12, 3), 0, None)
    background.inputs["Color"].default_value = (*(tint * rng.uniform(0.3, 0.8)), 1)
    background.inputs["Strength"].default_value = rng.uniform(0.05, 0.35)
    scene.world = world
    for k in range(int(rng.integers(1, 4))):
        data = bpy.data.lights.new(f"area{k}", "AREA")
        data.size = rng.uniform(0.2, 1.5)
        data.energy = rng.uniform(5, 50)
        temperature = np.clip(1 + rng.uniform(-0.15, 0.15, 3), 0, None)
        data.color = tuple(float(c) for c in temperature / temperature.max())
        light = bpy.data.objects.new(f"area{k}", data)
        above = np.array([*(centre + rng.uniform(-1200, 1200, 2)), rng.uniform(700, 2200), 1.0])
        position = (world_to_camera @ above)[:3] * MM
        target = (world_to_camera @ np.array([*centre, 0.0, 1.0]))[:3] * MM
        forward = target - position
        forward /= np.linalg.norm(forward)
        # An area light shines down its -z: build the frame from that.
        z = -forward
        x = np.cross([0.0, 1.0, 0.0], z)
        x = x / np.linalg.norm(x) if np.linalg.norm(x) > 1e-6 else np.array([1.0, 0, 0])
        y = np.cross(z, x)
        matrix = np.eye(4)
        matrix[:3, 0], matrix[:3, 1], matrix[:3, 2], matrix[:3, 3] = x, y, z, position
        light.matrix_world = Matrix(matrix.tolist())
        scene.collection.objects.link(light)


def main(scene_path: str, out_path: str) -> None:
    with open(scene_path) as f:
        spec = json.load(f)
    rng = np.random.default_rng(spec["seed"])
    width, height = spec["width"], spec["height"]
    scene = reset(width, height, spec.get("samples", 48))
    scene.render.threads_mode = "FIXED"
    scene.render.threads = spec.get("threads", 2)
    add_camera(scene, np.array(spec["K"], float), width, height)
    world_to_camera = np.array(spec["world_to_camera"], float)
    add_plane((6000.0, 6000.0), world_to_camera, table_material(rng), "table")
    centre = np.array(spec.get("centre", [0.0, 0.0]), float)
    for index in range(spec.get("print_on_table", 0)):
        add_print(rng, world_to_camera, centre, index)
    for placed in spec["objects"]:
        material, _ = part_material(rng, placed.get("grey", True))
        part = add_mesh(placed["mesh"], placed["pose"], material)
        if spec.get("print_on_parts") and rng.random() < 0.4:
            add_label_on_part(rng, part)
    add_lights(rng, scene, world_to_camera, centre)
    scene.render.filepath = out_path
    bpy.ops.render.render(write_still=True)


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: blender_scene.py SCENE.json OUT.png")
    main(sys.argv[1], sys.argv[2])
