"""Renderer throughput on this machine.

    python bench/render.py

Prints frames per second for a T-LESS model at 720×540 (colour, depth, masks), depth and
masks at 640×480, and the per-pose cost of the batched scoring path at 160×120 crops.
"""

from __future__ import annotations

import time
import warnings

import numpy as np

from cornet.assets import tless_model_path
from cornet.geometry import Camera, Pose, axis_angle_to_matrix, look_at
from cornet.mesh import load_mesh, simplify
from cornet.render import RenderObject, get_renderer


def _rate(run, repeats: int) -> float:
    run()  # warm up: compile shaders, upload the mesh
    start = time.perf_counter()
    for _ in range(repeats):
        run()
    return (time.perf_counter() - start) / repeats


def main() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = load_mesh(tless_model_path(8))  # the largest bundled model, 22.8k triangles
    renderer = get_renderer()
    print(f"renderer: {renderer.renderer_name}; model obj_000008, {len(model.faces)} triangles")
    pose = look_at(np.array([250.0, -500.0, 450.0]), np.zeros(3), np.array([0.0, 0.0, 1.0]))
    objects = [RenderObject(model, pose)]
    tless = Camera(np.array([[1075.65, 0, 360], [0, 1073.9, 270], [0, 0, 1]]), 720, 540)
    vga = Camera(np.array([[1075.65, 0, 320], [0, 1073.9, 240], [0, 0, 1]]), 640, 480)

    def report(label: str, seconds: float) -> None:
        print(f"{label:<48} {1 / seconds:7.1f} frames/s {1000 * seconds:7.2f} ms")

    report(
        "720x540 colour+depth+normals+visible masks",
        _rate(lambda: renderer.render(objects, tless), 30),
    )
    report(
        "720x540 the same + full silhouettes",
        _rate(lambda: renderer.render(objects, tless, silhouettes=True), 30),
    )
    report(
        "640x480 depth+mask (geometry pass)",
        _rate(lambda: renderer.render_depth_normals([model], [pose], [vga]), 30),
    )

    rng = np.random.default_rng(0)
    count = 200
    poses = [
        Pose(pose.R @ axis_angle_to_matrix(rng.normal(size=3), 0.1), pose.t + rng.normal(0, 5, 3)) for _ in range(count)
    ]
    cameras = [tless.scale(0.5).crop(100, 75, 160, 120)] * count
    for label, mesh in (
        ("full mesh", model),
        ("simplified, 1.5% of the diameter (as pose scoring)", simplify(model, 0.015 * model.diameter)),
    ):
        batch = _rate(lambda mesh=mesh: renderer.render_depth_normals([mesh] * count, poses, cameras, "f2"), 5)
        print(
            f"batched scoring path, 160x120 crops, {label} ({len(mesh.faces)} triangles):"
            f" {1000 * batch / count:.2f} ms per pose"
        )


if __name__ == "__main__":
    main()
