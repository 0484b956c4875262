"""Pictures: corners on a model, 3D boxes and contours at poses, detections on images."""

from __future__ import annotations

import cv2
import numpy as np

from cornet.corners import Corners
from cornet.geometry import Camera, Pose, look_at, project
from cornet.mesh import CadModel
from cornet.render import Material, RenderObject, get_renderer

AXIS_COLORS = ((230, 40, 40), (40, 200, 40), (50, 90, 255))  # a1 red, a2 green, a3 blue
CONVEX_COLOR = (255, 210, 0)
CONCAVE_COLOR = (230, 0, 230)
GT_COLOR = (40, 220, 40)
ESTIMATE_COLOR = (40, 110, 255)
# One colour per object in a picture of several (RGB), apart from each other and from grey parts.
OBJECT_COLORS = ((255, 60, 60), (255, 200, 0), (0, 200, 255), (220, 80, 255), (80, 255, 80), (255, 130, 0))
BOX_EDGES = (
    (0, 1),
    (2, 3),
    (4, 5),
    (6, 7),
    (0, 2),
    (1, 3),
    (4, 6),
    (5, 7),
    (0, 4),
    (1, 5),
    (2, 6),
    (3, 7),
)


def _point(xy: np.ndarray) -> tuple[int, int]:
    return round(float(xy[0])), round(float(xy[1]))


def viewing_pose(model: CadModel, camera: Camera, direction: np.ndarray, fill: float = 0.95) -> Pose:
    """A pose showing ``model`` whole, seen from ``direction`` (3,) (model frame)."""
    lo, hi = model.bounding_box
    center = (lo + hi) / 2
    distance = model.diameter * max(camera.fx, camera.fy) / (fill * min(camera.size)) + 0.5 * model.diameter
    direction = np.asarray(direction, float) / np.linalg.norm(direction)
    up = np.array([0.0, 0.0, 1.0]) if abs(direction[2]) < 0.95 else np.array([0.0, 1.0, 0.0])
    return look_at(center + distance * direction, center, up)


def corners_picture(
    model: CadModel,
    corners: Corners,
    axis_length: float,
    size: tuple[int, int] = (640, 480),
    directions: tuple[tuple[float, float, float], ...] = ((1, -1.2, 0.9), (-1, 1.2, -0.9)),
) -> np.ndarray:
    """Views of ``model`` with each corner's apex (yellow convex, magenta concave) and axes
    a1, a2, a3 (red, green, blue, ``axis_length`` mm long); hidden corners drawn thin.

    Returns:
        (H, W · views, 3) uint8 RGB.
    """
    width, height = size
    f = 1.2 * width
    camera = Camera(np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]]), width, height)
    renderer = get_renderer()
    views = []
    for direction in directions:
        pose = viewing_pose(model, camera, np.array(direction))
        out = renderer.render(
            [RenderObject(model, pose, Material((0.75, 0.75, 0.78), 0.15, 30))],
            camera,
            background=(1.0, 1.0, 1.0),
        )
        image = out.rgb.copy()
        apex_cam = pose.apply(corners.apex)
        apex_px = project(corners.apex, pose, camera)
        ends = corners.apex[:, None, :] + axis_length * corners.axes
        ends_px = project(ends, pose, camera)
        for i in range(len(corners)):
            u, v = np.round(apex_px[i]).astype(int)
            inside = 0 <= u < width and 0 <= v < height
            rendered = out.depth[v, u] if inside else 0.0
            visible = inside and rendered > 0 and apex_cam[i, 2] <= rendered + 0.01 * model.diameter
            thickness = 2 if visible else 1
            for k in range(3):
                color = AXIS_COLORS[k] if visible else tuple(int(c * 0.4 + 150) for c in AXIS_COLORS[k])
                cv2.line(image, _point(apex_px[i]), _point(ends_px[i, k]), color, thickness, cv2.LINE_AA)
            dot = CONVEX_COLOR if corners.convex[i] else CONCAVE_COLOR
            cv2.circle(image, _point(apex_px[i]), 4 if visible else 2, dot, -1, cv2.LINE_AA)
        views.append(image)
    sheet = np.concatenate(views, axis=1)
    label = (
        f"{model.name}: {len(corners)} corners ({int(corners.convex.sum())} convex yellow, "
        f"{int((~corners.convex).sum())} concave magenta); axes a1 a2 a3 = red green blue"
    )
    cv2.putText(sheet, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return sheet


def draw_box(image: np.ndarray, model: CadModel, pose: Pose, camera: Camera, color, thickness: int = 2):
    """Draw the model's 3D bounding box at ``pose`` on ``image`` (in place)."""
    corners = model.bbox_corners()
    if np.any(pose.apply(corners)[:, 2] <= 1.0):
        return image
    pts = project(corners, pose, camera)
    for a, b in BOX_EDGES:
        cv2.line(image, _point(pts[a]), _point(pts[b]), color, thickness, cv2.LINE_AA)
    return image


def draw_contour(image: np.ndarray, mask: np.ndarray, color, thickness: int = 1):
    """Draw the outline of a boolean mask on ``image`` (in place)."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(image, contours, -1, color, thickness, cv2.LINE_AA)
    return image


def draw_control_points(image: np.ndarray, points: np.ndarray, box: np.ndarray | None = None, thickness: int = 1):
    """Draw one corner's 7 control points (7, 2): apex dot, axes ±a_k in red/green/blue."""
    apex = _point(points[0])
    for k in range(3):
        cv2.line(image, apex, _point(points[1 + k]), AXIS_COLORS[k], thickness + 1, cv2.LINE_AA)
        cv2.line(
            image,
            apex,
            _point(points[4 + k]),
            tuple(c // 2 for c in AXIS_COLORS[k]),
            thickness,
            cv2.LINE_AA,
        )
    cv2.circle(image, apex, 3, CONVEX_COLOR, -1, cv2.LINE_AA)
    if box is not None:
        cv2.rectangle(image, _point(box[:2]), _point(box[2:]), (255, 255, 255), 1)
    return image


def draw_detections(image: np.ndarray, detections, max_count: int = 200) -> np.ndarray:
    """A copy of ``image`` with detected corners: control points and score-tinted boxes."""
    canvas = image.copy()
    for i in range(min(len(detections), max_count)):
        draw_control_points(canvas, detections.points[i])
        x0, y0, x1, y1 = detections.boxes[i]
        shade = int(80 + 175 * float(detections.scores[i]))
        cv2.rectangle(canvas, _point((x0, y0)), _point((x1, y1)), (shade, shade, shade), 1)
    return canvas


def faint(image: np.ndarray, drawn: np.ndarray, opacity: float) -> np.ndarray:
    """``image`` (H, W, 3) with what ``drawn`` (a copy of it, drawn on) changed, at ``opacity``
    in [0, 1]: context that must not hide the answer."""
    changed = np.any(drawn != image, axis=2, keepdims=True)
    mixed = image.astype(np.float32) * (1 - opacity) + drawn.astype(np.float32) * opacity
    return np.where(changed, mixed.round().astype(np.uint8), image)


def draw_corner_dots(image: np.ndarray, detections, radius: int = 2) -> np.ndarray:
    """A copy of ``image`` with each detected corner's apex as a dot, its shade its score."""
    canvas = image.copy()
    for i in range(len(detections)):
        shade = int(120 + 135 * float(detections.scores[i]))
        cv2.circle(canvas, _point(detections.points[i, 0]), radius, (shade, shade, 0), -1, cv2.LINE_AA)
    return canvas


def outline(model: CadModel, pose: Pose, camera: Camera) -> np.ndarray:
    """The model's silhouette at ``pose``: (H, W) bool."""
    depth, _ = get_renderer().render_depth_normals([model], [pose], [camera])
    return depth[0] > 0


def tag(image: np.ndarray, text: str, mask: np.ndarray, color, taken: list | None = None) -> np.ndarray:
    """``text`` on a dark box above the silhouette ``mask`` (H, W), kept inside the image, a
    swatch of ``color`` before it (in place). ``taken``: the boxes (x0, y0, x1, y1) of tags
    drawn before, which this one moves down past; its own is appended."""
    ys, xs = np.nonzero(mask)
    if not len(xs):
        return image
    (width, height), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
    x = int(np.clip(xs.mean() - width / 2, 14, image.shape[1] - width - 4))
    y = int(np.clip(ys.min() - 8, height + 4, image.shape[0] - 4))
    taken = [] if taken is None else taken
    while any(x - 13 < b[2] and b[0] < x + width + 3 and y - height - 3 < b[3] and b[1] < y + 4 for b in taken):
        y += height + 8
    if y > image.shape[0] - 4:
        return image  # no room left
    taken.append((x - 13, y - height - 3, x + width + 3, y + 4))
    label(image, text, (x, y))
    cv2.rectangle(image, (x - 13, y - height - 3), (x - 4, y + 2), color, cv2.FILLED)
    return image


def draw_estimates(
    image: np.ndarray, model: CadModel, camera: Camera, poses: list, detections=None, others: bool = False
) -> np.ndarray:
    """``cornet estimate --overlay``: a copy of ``image`` with the best of ``poses`` (each with
    ``.pose``, ``.score``, ``.confidence``, ``.inliers``) outlined and boxed in
    ``ESTIMATE_COLOR``, its score and confidence written at the top; the detected corners as
    faint dots; with ``others``, the other poses faint."""
    canvas = image if detections is None else faint(image, draw_corner_dots(image, detections), 0.6)
    if others and len(poses) > 1:
        drawn = canvas.copy()
        for hypothesis in poses[1:]:
            draw_contour(drawn, outline(model, hypothesis.pose, camera), (255, 255, 255), 1)
        canvas = faint(canvas, drawn, 0.45)
    else:
        canvas = canvas.copy()
    if not poses:
        return label(canvas, "no pose found", (8, 20))
    best = poses[0]
    mask = outline(model, best.pose, camera)
    draw_box(canvas, model, best.pose, camera, ESTIMATE_COLOR, 1)
    draw_contour(canvas, mask, ESTIMATE_COLOR, 2)
    text = f"best of {len(poses)}: score {best.score:.2f}, confidence {best.confidence:.2f}, {best.inliers} corners"
    label(canvas, text, (20, 20))
    (_, height), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
    cv2.rectangle(canvas, (7, 20 - height - 3), (16, 22), ESTIMATE_COLOR, cv2.FILLED)  # the colour it is drawn in
    return canvas


def draw_pose(
    image: np.ndarray, model: CadModel, pose: Pose, camera: Camera, color, contour: bool = True
) -> np.ndarray:
    """Draw a pose on ``image`` (in place): the model's 3D bounding box and its outline."""
    if contour:
        draw_contour(image, outline(model, pose, camera), color, 1)
    return draw_box(image, model, pose, camera, color, 2)


def label(image: np.ndarray, text: str, origin: tuple[int, int], color=(255, 255, 255)) -> np.ndarray:
    """Text on a dark box, readable on any background (in place). A thick dark copy of the
    text beneath it, as an outline, is drawn with wider glyph advances by this OpenCV and runs
    off the text by up to 20 px over a line."""
    (width, height), baseline = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
    x, y = origin
    cv2.rectangle(image, (x - 3, y - height - 3), (x + width + 3, y + baseline + 1), (0, 0, 0), cv2.FILLED)
    cv2.putText(image, text, origin, cv2.FONT_HERSHEY_SIMPLEX, 0.5, color, 1, cv2.LINE_AA)
    return image
