"""Offscreen rendering of CAD models with moderngl on a headless EGL context.

Outputs are numpy arrays in the image's row order (row 0 at the top): shaded RGB, depth
(camera z in mm, 0 where empty), per-object visible masks and full silhouettes, and
camera-frame normals. The projection follows OpenCV's pinhole model exactly, so a model
point projected with :func:`cornet.geometry.project` lands on the pixel that shows it.

One GL context per process, created on first use; each mesh is uploaded once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cornet.errors import CornetError
from cornet.geometry import Camera, Pose
from cornet.mesh import CadModel

NEAR_MM = 10.0
FAR_MM = 20000.0
MAX_LIGHTS = 8
MAX_FRAMEBUFFER = 4096


class RenderError(CornetError, RuntimeError):
    """No usable OpenGL context, or a request the renderer cannot serve."""


@dataclass(frozen=True)
class Light:
    """A light in the camera frame.

    ``position`` is a point (mm) for a point light; for a directional light
    (``directional=True``) it is the direction the light travels.
    """

    position: tuple[float, float, float]
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    intensity: float = 1.0
    directional: bool = False


DEFAULT_LIGHTS = (
    Light((0.0, 0.0, 0.0), intensity=0.7),  # a headlight at the camera
    Light((0.3, 1.0, 1.0), intensity=0.35, directional=True),
)


@dataclass(frozen=True)
class Material:
    """Phong material: albedo RGB in [0, 1], specular strength and exponent."""

    albedo: tuple[float, float, float] = (0.55, 0.55, 0.55)
    specular: float = 0.2
    shininess: float = 20.0


@dataclass(frozen=True)
class RenderObject:
    """One mesh instance to draw."""

    model: CadModel
    pose: Pose
    material: Material = field(default_factory=Material)


@dataclass(frozen=True)
class TexturedPlane:
    """A rectangle of ``size`` (w, h) mm in its own xy-plane, textured with an RGB image.

    ``repeat`` tiles the texture that many times across the width.
    """

    texture: np.ndarray
    pose: Pose
    size: tuple[float, float] = (2000.0, 2000.0)
    repeat: float = 1.0
    specular: float = 0.05


@dataclass(frozen=True)
class Rendering:
    """What :meth:`Renderer.render` returns for an (H, W) camera and N objects.

    Attributes:
        rgb: (H, W, 3) uint8.
        depth: (H, W) float32 mm (camera z), 0 where nothing was drawn.
        normals: (H, W, 3) float32 camera-frame unit normals, 0 where empty.
        instance: (H, W) int32, index of the visible object, -1 for background or plane.
        silhouettes: (N, H, W) bool full (unoccluded) masks, or None if not asked for.
    """

    rgb: np.ndarray
    depth: np.ndarray
    normals: np.ndarray
    instance: np.ndarray
    silhouettes: np.ndarray | None

    def visible_mask(self, index: int) -> np.ndarray:
        return self.instance == index


_VERTEX_SHADER = """
#version 330
uniform mat4 projection;
uniform mat3 rotation;
uniform vec3 translation;
in vec3 in_position;
in vec3 in_normal;
#ifdef TEXTURED
in vec2 in_uv;
out vec2 v_uv;
#endif
out vec3 v_position;
out vec3 v_normal;
void main() {
    vec3 p = rotation * in_position + translation;
    v_position = p;
    v_normal = rotation * in_normal;
#ifdef TEXTURED
    v_uv = in_uv;
#endif
    gl_Position = projection * vec4(p, 1.0);
}
"""

_FRAGMENT_SHADER = """
#version 330
uniform vec3 albedo;
uniform float ambient;
uniform float specular;
uniform float shininess;
uniform float instance_id;
uniform int light_count;
uniform vec4 light_position[8];
uniform vec3 light_color[8];
#ifdef TEXTURED
uniform sampler2D texture0;
in vec2 v_uv;
#endif
in vec3 v_position;
in vec3 v_normal;
layout(location = 0) out vec4 out_color;
layout(location = 1) out vec4 out_geometry;
layout(location = 2) out float out_instance;
void main() {
    vec3 n = normalize(v_normal);
    vec3 view = normalize(-v_position);
    vec3 ns = dot(n, view) < 0.0 ? -n : n;  // two-sided shading for open meshes
#ifdef TEXTURED
    vec3 base = texture(texture0, v_uv).rgb;
#else
    vec3 base = albedo;
#endif
    vec3 color = ambient * base;
    for (int i = 0; i < light_count; ++i) {
        vec3 to_light = light_position[i].w > 0.5
            ? normalize(light_position[i].xyz - v_position)
            : normalize(-light_position[i].xyz);
        float diffuse = max(dot(ns, to_light), 0.0);
        vec3 halfway = normalize(to_light + view);
        float shine = diffuse > 0.0 ? pow(max(dot(ns, halfway), 0.0), shininess) : 0.0;
        color += light_color[i] * (base * diffuse + specular * shine);
    }
    out_color = vec4(clamp(color, 0.0, 1.0), 1.0);
    out_geometry = vec4(n, v_position.z);
    out_instance = instance_id;
}
"""

# The scoring path: depth and normals only, from shared (indexed) vertices; the flat
# normal comes from screen-space derivatives of the position, so it faces the camera.
_GEOMETRY_VERTEX_SHADER = """
#version 330
uniform mat4 projection;
uniform mat3 rotation;
uniform vec3 translation;
in vec3 in_position;
out vec3 v_position;
void main() {
    vec3 p = rotation * in_position + translation;
    v_position = p;
    gl_Position = projection * vec4(p, 1.0);
}
"""

_GEOMETRY_FRAGMENT_SHADER = """
#version 330
in vec3 v_position;
layout(location = 0) out vec4 out_geometry;
void main() {
    vec3 n = normalize(cross(dFdx(v_position), dFdy(v_position)));
    if (dot(n, v_position) > 0.0) n = -n;
    out_geometry = vec4(n, v_position.z);
}
"""


def projection_matrix(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """OpenGL clip matrix (4, 4) of an OpenCV camera, rows top-down in the framebuffer.

    ``x_ndc = 2u / W - 1`` and ``y_ndc = 2v / H - 1`` with (u, v) the OpenCV pixel, so
    framebuffer row r (from the bottom, as glReadPixels returns them) is image row r.
    """
    fx, skew, cx = K[0]
    fy, cy = K[1, 1], K[1, 2]
    n, f = NEAR_MM, FAR_MM
    return np.array(
        [
            [2 * fx / width, 2 * skew / width, 2 * cx / width - 1, 0],
            [0, 2 * fy / height, 2 * cy / height - 1, 0],
            [0, 0, (f + n) / (f - n), -2 * f * n / (f - n)],
            [0, 0, 1, 0],
        ],
        dtype=np.float64,
    )


def _flat_vertices(model: CadModel) -> np.ndarray:
    """(3F, 6) float32 rows [x, y, z, nx, ny, nz]: one copy of each vertex per face."""
    triangles = model.vertices[model.faces]  # (F, 3, 3)
    normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    data = np.concatenate([triangles, np.repeat(normals[:, None], 3, axis=1)], axis=2)
    return data.reshape(-1, 6).astype(np.float32)


@dataclass(eq=False)
class _GpuMesh:
    """A model's buffers on the GL side: flat-shaded copy, and indexed positions."""

    model: CadModel
    buffers: tuple
    shaded: object
    geometry: object
    vertex_count: int
    closed: bool


class Renderer:
    """Renders meshes at poses. Use :func:`get_renderer` for the per-process instance."""

    def __init__(self) -> None:
        _load_triton_first()
        try:
            import moderngl

            self._ctx = moderngl.create_context(standalone=True, backend="egl")
        except Exception as error:  # no EGL device, no libEGL, driver refusal
            raise RenderError(
                f"cannot create a headless OpenGL 3.3 context through EGL ({error}). cornet "
                f"renders with Mesa's llvmpipe or a GPU driver; install libegl1 / mesa"
            ) from error
        ctx = self._ctx
        self._mesh_program = ctx.program(vertex_shader=_VERTEX_SHADER, fragment_shader=_FRAGMENT_SHADER)
        textured = "#version 330\n#define TEXTURED\n"
        self._plane_program = ctx.program(
            vertex_shader=_VERTEX_SHADER.replace("#version 330\n", textured, 1),
            fragment_shader=_FRAGMENT_SHADER.replace("#version 330\n", textured, 1),
        )
        self._geometry_program = ctx.program(
            vertex_shader=_GEOMETRY_VERTEX_SHADER, fragment_shader=_GEOMETRY_FRAGMENT_SHADER
        )
        self._meshes: dict[int, _GpuMesh] = {}
        self._framebuffers: dict[tuple[str, int, int], object] = {}
        self._tiles: dict[str, object] = {}

    @property
    def renderer_name(self) -> str:
        return str(self._ctx.info["GL_RENDERER"])

    # -- resources -------------------------------------------------------------------------
    def _mesh(self, model: CadModel) -> _GpuMesh:
        cached = self._meshes.get(id(model))
        if cached is None or cached.model is not model:
            ctx = self._ctx
            flat = ctx.buffer(_flat_vertices(model).tobytes())
            positions = ctx.buffer(model.vertices.astype("f4").tobytes())
            indices = ctx.buffer(model.faces.astype("i4").tobytes())
            cached = _GpuMesh(
                model=model,
                buffers=(flat, positions, indices),
                shaded=ctx.vertex_array(self._mesh_program, [(flat, "3f 3f", "in_position", "in_normal")]),
                geometry=ctx.vertex_array(
                    self._geometry_program, [(positions, "3f", "in_position")], index_buffer=indices
                ),
                vertex_count=3 * len(model.faces),
                # Back faces of a closed mesh are never seen: culling them halves the raster work.
                closed=bool(model.trimesh.is_watertight and model.trimesh.is_winding_consistent),
            )
            self._meshes[id(model)] = cached
        return cached

    def forget(self, model: CadModel) -> None:
        """Release the GPU buffers of ``model``."""
        cached = self._meshes.pop(id(model), None)
        if cached:
            for resource in (*cached.buffers, cached.shaded, cached.geometry):
                resource.release()

    def _new_framebuffer(self, kind: str, width: int, height: int):
        ctx = self._ctx
        if kind == "scene":
            attachments = [
                ctx.renderbuffer((width, height), 4),
                ctx.renderbuffer((width, height), 4, dtype="f4"),
                ctx.renderbuffer((width, height), 1, dtype="f4"),
            ]
        else:  # "geometry", "tiles" (f4) and "tiles_f2": normal and camera z
            attachments = [ctx.renderbuffer((width, height), 4, dtype="f2" if kind.endswith("f2") else "f4")]
        return ctx.framebuffer(color_attachments=attachments, depth_attachment=ctx.depth_renderbuffer((width, height)))

    def _framebuffer(self, kind: str, width: int, height: int):
        key = (kind, width, height)
        fbo = self._framebuffers.get(key)
        if fbo is None:
            fbo = self._new_framebuffer(kind, width, height)
            if len(self._framebuffers) > 8:  # keep memory bounded across many image sizes
                for old in self._framebuffers.values():
                    old.release()
                self._framebuffers.clear()
            self._framebuffers[key] = fbo
        return fbo

    def _tile_framebuffer(self, kind: str, width: int, height: int):
        """A framebuffer for tiles of ``kind`` at least ``width`` × ``height``: the last one
        of that kind if it is large enough, else one as large as both (tile counts change
        from call to call, and each new framebuffer cost more than its drawing)."""
        fbo = self._tiles.get(kind)
        if fbo is None or fbo.width < width or fbo.height < height:
            if fbo is not None:
                width, height = max(width, fbo.width), max(height, fbo.height)
                attachments = (*fbo.color_attachments, fbo.depth_attachment)
                fbo.release()
                for attachment in attachments:
                    attachment.release()
            fbo = self._tiles[kind] = self._new_framebuffer(kind, width, height)
        return fbo

    # -- drawing ---------------------------------------------------------------------------
    @staticmethod
    def _set_pose(program, pose: Pose, projection: np.ndarray) -> None:
        program["projection"].write(projection.T.astype("f4").tobytes())
        program["rotation"].write(pose.R.T.astype("f4").tobytes())
        program["translation"].write(pose.t.astype("f4").tobytes())

    def _set_lights(self, program, lights, ambient: float) -> None:
        lights = list(lights)[:MAX_LIGHTS]
        positions = np.zeros((MAX_LIGHTS, 4), "f4")
        colors = np.zeros((MAX_LIGHTS, 3), "f4")
        for i, light in enumerate(lights):
            positions[i, :3] = light.position
            positions[i, 3] = 0.0 if light.directional else 1.0
            colors[i] = np.asarray(light.color) * light.intensity
        program["light_count"].value = len(lights)
        program["light_position"].write(positions.tobytes())
        program["light_color"].write(colors.tobytes())
        program["ambient"].value = float(ambient)

    def render(
        self,
        objects: list[RenderObject],
        camera: Camera,
        lights: tuple[Light, ...] | list[Light] = DEFAULT_LIGHTS,
        ambient: float = 0.25,
        plane: TexturedPlane | None = None,
        background: tuple[float, float, float] = (0.0, 0.0, 0.0),
        silhouettes: bool = False,
        decals: tuple[TexturedPlane, ...] | list[TexturedPlane] = (),
    ) -> Rendering:
        """Render ``objects`` (and an optional textured ``plane``, and flat ``decals`` lying on it,
        drawn after it in their order) seen by ``camera``."""
        import moderngl

        width, height = camera.width, camera.height
        if width > MAX_FRAMEBUFFER or height > MAX_FRAMEBUFFER:
            raise RenderError(f"image size {width}x{height} exceeds {MAX_FRAMEBUFFER} pixels")
        ctx = self._ctx
        fbo = self._framebuffer("scene", width, height)
        fbo.use()
        ctx.viewport = (0, 0, width, height)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.CULL_FACE)
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)  # depth, normals and instance start at 0
        projection = projection_matrix(camera.K, width, height)

        program = self._mesh_program
        self._set_lights(program, lights, ambient)
        ctx.front_face = "cw"  # the y-down projection mirrors the winding
        for index, obj in enumerate(objects):
            mesh = self._mesh(obj.model)
            _set_culling(ctx, mesh.closed)
            self._set_pose(program, obj.pose, projection)
            program["albedo"].value = tuple(float(c) for c in obj.material.albedo)
            program["specular"].value = float(obj.material.specular)
            program["shininess"].value = float(obj.material.shininess)
            program["instance_id"].value = float(index + 1)
            mesh.shaded.render(moderngl.TRIANGLES, vertices=mesh.vertex_count)
        ctx.disable(moderngl.CULL_FACE)
        if plane is not None:
            self._draw_plane(plane, projection, lights, ambient)
        for decal in decals:
            self._draw_plane(decal, projection, lights, ambient, tiled=False)

        rgb = np.frombuffer(fbo.read(components=3, attachment=0), np.uint8)
        geometry = np.frombuffer(fbo.read(components=4, attachment=1, dtype="f4"), np.float32)
        instance = np.frombuffer(fbo.read(components=1, attachment=2, dtype="f4"), np.float32)
        geometry = geometry.reshape(height, width, 4)
        rgb = rgb.reshape(height, width, 3).copy()
        if any(background):
            rgb[geometry[..., 3] == 0] = np.round(np.asarray(background) * 255).astype(np.uint8)
        masks = self._silhouettes(objects, camera) if silhouettes else None
        return Rendering(
            rgb=rgb,
            depth=geometry[..., 3].copy(),
            normals=geometry[..., :3].copy(),
            instance=np.rint(instance.reshape(height, width)).astype(np.int32) - 1,
            silhouettes=masks,
        )

    def _draw_plane(self, plane: TexturedPlane, projection, lights, ambient, tiled: bool = True) -> None:
        import moderngl

        texture_image = np.ascontiguousarray(plane.texture, dtype=np.uint8)
        if texture_image.ndim != 3 or texture_image.shape[2] != 3:
            raise RenderError(f"plane texture must be (H, W, 3) uint8. Got {texture_image.shape}")
        h, w = texture_image.shape[:2]
        half_w, half_h = plane.size[0] / 2, plane.size[1] / 2
        reps_u = plane.repeat
        reps_v = plane.repeat * plane.size[1] / plane.size[0] * w / h
        quad = np.array(
            [
                [-half_w, -half_h, 0, 0, 0, 1, 0, 0],
                [half_w, -half_h, 0, 0, 0, 1, reps_u, 0],
                [half_w, half_h, 0, 0, 0, 1, reps_u, reps_v],
                [-half_w, -half_h, 0, 0, 0, 1, 0, 0],
                [half_w, half_h, 0, 0, 0, 1, reps_u, reps_v],
                [-half_w, half_h, 0, 0, 0, 1, 0, reps_v],
            ],
            dtype="f4",
        )
        ctx = self._ctx
        texture = ctx.texture((w, h), 3, texture_image.tobytes())
        texture.repeat_x = texture.repeat_y = tiled
        texture.build_mipmaps()
        texture.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
        vbo = ctx.buffer(quad.tobytes())
        program = self._plane_program
        vao = ctx.vertex_array(program, [(vbo, "3f 3f 2f", "in_position", "in_normal", "in_uv")])
        try:
            self._set_lights(program, lights, ambient)
            self._set_pose(program, plane.pose, projection)
            program["specular"].value = float(plane.specular)
            program["shininess"].value = 10.0
            program["instance_id"].value = 0.0
            texture.use(0)
            program["texture0"].value = 0
            vao.render(moderngl.TRIANGLES)
        finally:
            vao.release()
            vbo.release()
            texture.release()

    def _silhouettes(self, objects: list[RenderObject], camera: Camera) -> np.ndarray:
        """Each object's full mask, drawn alone and only inside its projected bounding box."""
        import moderngl

        width, height = camera.width, camera.height
        masks = np.zeros((len(objects), height, width), bool)
        ctx = self._ctx
        fbo = self._framebuffer("geometry", width, height)
        fbo.use()
        ctx.viewport = (0, 0, width, height)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.front_face = "cw"
        program = self._geometry_program
        projection = projection_matrix(camera.K, width, height)
        try:
            for index, obj in enumerate(objects):
                rect = _screen_rect(obj.model, obj.pose, camera)
                if rect is None:
                    continue
                x, y, w, h = rect
                ctx.scissor = rect
                fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0, viewport=rect)
                mesh = self._mesh(obj.model)
                _set_culling(ctx, mesh.closed)
                self._set_pose(program, obj.pose, projection)
                mesh.geometry.render(moderngl.TRIANGLES, vertices=mesh.vertex_count)
                data = np.frombuffer(fbo.read(viewport=rect, components=4, dtype="f4"), np.float32)
                masks[index, y : y + h, x : x + w] = data.reshape(h, w, 4)[..., 3] > 0
        finally:
            ctx.scissor = None
            ctx.disable(moderngl.CULL_FACE)
        return masks

    def render_depth_normals(
        self, models: list[CadModel], poses: list[Pose], cameras: list[Camera], precision: str = "f4"
    ) -> tuple[np.ndarray, np.ndarray]:
        """Render each (model, pose, camera) alone, tiled in one framebuffer: the fast path
        for scoring many pose hypotheses.

        All cameras must share one size (h, w), typically crops around each hypothesis.
        ``precision`` "f2" stores half floats (depth to about 0.05% of its value): half the
        bytes to read back, enough for silhouettes and edges.

        Returns:
            depth (N, h, w) float32 mm (0 where empty) and normals (N, h, w, 3) float32, views
            of one (N, h, w, 4) array.
        """
        read = self.render_depth_normal_tiles(models, poses, cameras, precision)
        width, height = (cameras[0].width, cameras[0].height) if cameras else (1, 1)
        tiles = np.empty((len(read), height, width, 4), np.float32)
        for k, tile in enumerate(read):
            tiles[k] = tile
        return tiles[..., 3], tiles[..., :3]

    def render_depth_normal_tiles(
        self, models: list[CadModel], poses: list[Pose], cameras: list[Camera], precision: str = "f4"
    ) -> list[np.ndarray]:
        """:meth:`render_depth_normals`, each rendering left where it was read: (h, w, 4) views
        (normal, depth) of the framebuffer's pixels, float32 or float16 (``precision``), for
        callers that copy them a tile at a time (in several threads: a copy of many tiles in
        one thread cost as much as their drawing)."""
        import moderngl

        count = len(poses)
        if not (len(models) == len(cameras) == count):
            raise ValueError("models, poses and cameras must have the same length")
        if precision not in ("f4", "f2"):
            raise ValueError(f"precision must be 'f4' or 'f2'. Got {precision!r}")
        if count == 0:
            return []
        width, height = cameras[0].width, cameras[0].height
        if any(c.width != width or c.height != height for c in cameras):
            raise ValueError("render_depth_normals needs cameras of one size")
        columns = max(1, min(count, MAX_FRAMEBUFFER // width))
        rows_per_pass = max(1, MAX_FRAMEBUFFER // height)
        per_pass = columns * rows_per_pass
        tiles: list[np.ndarray] = []
        ctx = self._ctx
        program = self._geometry_program
        for start in range(0, count, per_pass):
            n = min(per_pass, count - start)
            rows = math.ceil(n / columns)
            used = (0, 0, columns * width, rows * height)
            fbo = self._tile_framebuffer("tiles" if precision == "f4" else "tiles_f2", used[2], used[3])
            fbo.use()
            ctx.enable(moderngl.DEPTH_TEST)
            ctx.disable(moderngl.CULL_FACE)
            fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0, viewport=used)
            ctx.front_face = "cw"
            for k in range(n):
                i = start + k
                mesh = self._mesh(models[i])
                _set_culling(ctx, mesh.closed)
                ctx.viewport = ((k % columns) * width, (k // columns) * height, width, height)
                self._set_pose(program, poses[i], projection_matrix(cameras[i].K, width, height))
                mesh.geometry.render(moderngl.TRIANGLES, vertices=mesh.vertex_count)
            ctx.disable(moderngl.CULL_FACE)
            data = np.frombuffer(
                fbo.read(viewport=used, components=4, dtype=precision), np.float32 if precision == "f4" else np.float16
            )
            grid = data.reshape(rows, height, columns, width, 4)
            tiles += [grid[k // columns, :, k % columns] for k in range(n)]
        return tiles


def _load_triton_first() -> None:
    """Load triton's LLVM before Mesa's: llvmpipe's LLVM and triton's clash, and the process
    crashes when triton (imported by torch's compiler stack) loads after an EGL context."""
    import importlib.util

    try:
        if importlib.util.find_spec("triton") is not None:
            importlib.import_module("triton._C.libtriton")
    except Exception:  # a broken triton only matters to torch.compile, never used here
        pass


def _screen_rect(model: CadModel, pose: Pose, camera: Camera) -> tuple[int, int, int, int] | None:
    """(x, y, w, h) of the pixels the model's bounding box can cover, None if none."""
    corners = pose.apply(model.bbox_corners())
    if np.all(corners[:, 2] <= NEAR_MM):
        return None
    if np.any(corners[:, 2] <= NEAR_MM):
        return 0, 0, camera.width, camera.height
    uv = corners[:, :2] / corners[:, 2:] * [camera.fx, camera.fy] + [camera.cx, camera.cy]
    uv[:, 0] += camera.K[0, 1] * corners[:, 1] / corners[:, 2]
    x0, y0 = np.floor(uv.min(axis=0)).astype(int) - 1
    x1, y1 = np.ceil(uv.max(axis=0)).astype(int) + 1
    x0, y0 = max(x0, 0), max(y0, 0)
    x1, y1 = min(x1, camera.width), min(y1, camera.height)
    if x1 <= x0 or y1 <= y0:
        return None
    return int(x0), int(y0), int(x1 - x0), int(y1 - y0)


def _set_culling(ctx, enabled: bool) -> None:
    import moderngl

    if enabled:
        ctx.enable(moderngl.CULL_FACE)
    else:
        ctx.disable(moderngl.CULL_FACE)


_RENDERER: Renderer | None = None


def get_renderer() -> Renderer:
    """The renderer of this process (created on first call)."""
    global _RENDERER
    if _RENDERER is None:
        _RENDERER = Renderer()
    return _RENDERER


def egl_available() -> tuple[bool, str]:
    """(True, renderer name) when a headless GL context can be made, else (False, reason)."""
    try:
        return True, get_renderer().renderer_name
    except RenderError as error:
        return False, str(error)
