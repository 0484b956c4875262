"""Shadows the parts cast on the table, and the darkening where they touch it.

cornet's rasteriser shades each surface by its lights alone; in a photograph a part on a desk
casts a shadow, whose outline has corners of its own (2D, on the table) next to the part's
real ones. Planar projected shadows give that for the surface that matters, the table: each
part's triangles are projected from each point light onto the table plane, drawn as a mask,
softened, and the light's share of the table's brightness taken away there. Parts shadowing
each other are left out.
"""

from __future__ import annotations

import cv2
import numpy as np

from cornet.geometry import Camera, Pose, project_points


def project_to_table(points_world: np.ndarray, light_world: np.ndarray) -> np.ndarray:
    """(N, 3) points -> (N, 3) where the ray from the point light (3,) through each meets the
    table z = 0; points at or above the light's height go to NaN.

    p' = L + (p - L) · L_z / (L_z - p_z)
    """
    height = light_world[2] - points_world[:, 2]
    factor = np.where(height > 1e-6, light_world[2] / np.maximum(height, 1e-6), np.nan)
    return light_world + (points_world - light_world) * factor[:, None]


def shadow_mask(
    vertices_world: list[np.ndarray], faces: list[np.ndarray], light_world: np.ndarray,
    world_to_camera: Pose, camera: Camera,
) -> np.ndarray:  # fmt: skip
    """(H, W) float32 in {0, 1}: where the table lies in the shadow of one point light, every
    part's triangles (V_i, 3), (F_i, 3) projected onto it and into the image."""
    mask = np.zeros((camera.height, camera.width), np.uint8)
    for vertices, triangles in zip(vertices_world, faces, strict=True):
        on_table = project_to_table(vertices, light_world)
        cam = world_to_camera.apply(np.nan_to_num(on_table))
        valid = np.isfinite(on_table).all(axis=1) & (cam[:, 2] > 1.0)
        pixels = project_points(np.where(valid[:, None], cam, 1.0), camera.K)
        keep = valid[triangles].all(axis=1)
        polygons = np.round(pixels[triangles[keep]] * 4).astype(np.int32)  # 2 fractional bits
        # Triangles far outside the image would overflow cv2's fixed point: clip them away.
        inside = (np.abs(polygons) < 4 * 8 * max(camera.width, camera.height)).all(axis=(1, 2))
        if inside.any():
            cv2.fillPoly(mask, list(polygons[inside]), 1, lineType=cv2.LINE_8, shift=2)
    return mask.astype(np.float32)


def cast_shadows(
    rgb: np.ndarray, table: np.ndarray, parts: list[tuple[np.ndarray, np.ndarray, Pose]],
    lights: list[tuple[np.ndarray, float]], ambient: float, world_to_camera: Pose, camera: Camera,
    rng: np.random.Generator,
) -> np.ndarray:  # fmt: skip
    """``rgb`` (H, W, 3) uint8 with the parts' shadows on the ``table`` pixels (H, W) bool.

    Args:
        parts: (vertices (V, 3) model mm, faces (F, 3), model-to-world pose) of each part.
        lights: (position (3,) world mm, intensity) of each point light.
        ambient: the ambient term of the rendering; the light's share of the table's
            brightness is intensity / (ambient + sum of intensities), roughly its diffuse part.
    """
    vertices = [pose.apply(v) for v, _, pose in parts]
    faces = [f for _, f, _ in parts]
    total = ambient + sum(i for _, i in lights)
    darkening = np.zeros(rgb.shape[:2], np.float32)
    for position, intensity in lights:
        mask = shadow_mask(vertices, faces, np.asarray(position, float), world_to_camera, camera)
        softness = float(rng.uniform(1.0, 6.0))  # a larger lamp, a softer edge
        mask = cv2.GaussianBlur(mask, (0, 0), softness)
        darkening += mask * (intensity / total)
    # Contact: the table darkens next to each part's footprint (ambient occlusion, roughly).
    footprint = np.zeros(rgb.shape[:2], np.float32)
    for v in vertices:
        low = v[:, 2] < 2.0
        if low.any():
            pixels = project_points(world_to_camera.apply(v[low]), camera.K)
            inside = (pixels >= 0).all(axis=1) & (pixels[:, 0] < camera.width) & (pixels[:, 1] < camera.height)
            footprint[pixels[inside, 1].astype(int), pixels[inside, 0].astype(int)] = 1.0
    footprint = cv2.GaussianBlur(cv2.dilate(footprint, np.ones((5, 5), np.uint8)), (0, 0), 4.0)
    darkening = np.clip(darkening + 0.35 * np.clip(footprint * 3, 0, 1), 0, 0.85) * table
    return np.clip(rgb * (1 - darkening[..., None]), 0, 255).astype(np.uint8)
