"""A small facade over bpy (BlenderProc style): the only module of the project that uses bpy.

:class:`Scene` builds one Cycles scene per shard (mesh, materials, camera, world, passes) and
updates it per image: vertex positions and the ``compression`` / ``expansion`` vertex
attributes, the identity's UDIM textures, the variant's blend gains, the camera and the world.
:meth:`Scene.render` returns the passes as numpy arrays.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import shutil
import sys
import tempfile

import bpy  # noqa: I001 - bpy must load before anything that may load pymeshlab
import numpy as np
import OpenImageIO as oiio
from mathutils import Matrix, Vector

from stages.render import blender_styles as styles
from stages.render.blender_nodes import (
    displacement_method,
    math_node,
    smoothstep,
    socket,
    vector_math_node,
)
from stages.render.blender_styles import other_material_style  # noqa: F401
from stages.render.config import SEGMENTATION_CLASSES

#: Colour AOVs that carry the one-hot segmentation (3 classes per AOV, class ``3 a + k`` in
#: channel ``k`` of AOV ``a``), enough for every class of the table.
SEG_AOVS = tuple(f"seg_{chr(ord('a') + a)}" for a in range(-(-len(SEGMENTATION_CLASSES) // 3)))
WEIGHT_AOV = "wrinkle"

#: Cycles GPU backends that ``render.device: GPU`` asks for, in order of preference.
GPU_BACKENDS = ("OPTIX", "CUDA", "HIP")
#: The line logged when ``render.device: GPU`` finds no GPU.
NO_GPU_WARNING = (
    "warning: render.device is GPU but Blender finds no OptiX, CUDA or HIP device; "
    "rendering on the CPU"
)


def _reset():
    bpy.ops.wm.read_factory_settings(use_empty=True)


def pick_gpu(prefs, backends=GPU_BACKENDS):
    """Enable the devices of the first backend that has one; ``(backend, names)`` or None.

    Parameters
    ----------
    prefs : the Cycles add-on preferences
        ``bpy.context.preferences.addons["cycles"].preferences``.
    backends : sequence of str
        Backends to try, in order; one this Blender is built without is skipped.

    Returns
    -------
    (str, list of str) or None
        The backend and the names of its devices, now the only devices in use; None (and
        compute device type ``NONE``) when no backend has a device.
    """
    for backend in backends:
        try:
            prefs.compute_device_type = backend
        except TypeError:  # not built into this Blender
            continue
        found = [d for d in prefs.get_devices_for_type(backend) if d.type == backend]
        if found:
            for d in prefs.devices:
                d.use = d.type == backend
            return backend, [d.name for d in found]
    prefs.compute_device_type = "NONE"
    return None


@contextlib.contextmanager
def _quiet_stdout():
    """Send the process's stdout (file descriptor 1, where Blender's C code prints) to the
    null device for the block; Python's own ``sys.stdout`` is flushed first."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


@dataclasses.dataclass(frozen=True)
class SceneGeometry:
    """The mesh a :class:`Scene` is built on: polygons, UVs and per-face, per-vertex data.

    Attributes
    ----------
    polygons : (indices (L,), offsets (F + 1,)) int
        Polygon corners (vertex indices) in CSR layout.
    corner_uvs : (L, 2) float
        UV of every corner.
    n_vertices : int
    face_materials : (F,) int
        Material slot of every face.
    face_classes : (F,) int
        Segmentation class of every face (:data:`~stages.render.config.SEGMENTATION_CLASSES`;
        a clear film shows the class behind it).
    vertex_attributes : dict of str -> (V,) float, optional
        Static per-vertex float attributes (``eye_angle``).
    """

    polygons: tuple
    corner_uvs: object
    n_vertices: int
    face_materials: object
    face_classes: object
    vertex_attributes: dict | None = None


class Scene:
    """One Cycles scene for a shard.

    Parameters
    ----------
    geometry : SceneGeometry
        The mesh: polygons, corner UVs, face materials and classes, vertex attributes.
    materials : list of (name, kind, style)
        ``kind``: ``"skin"`` (the wrinkle material), ``"other"`` (a flat colour),
        ``"cornea"`` (a sclera that is clear cornea inside the limbus), ``"iris_pupil"``
        (an iris with a pupil inside :data:`~stages.render.blender_styles.PUPIL_DEG`) or
        ``"clear"`` (a tear film: clear and glossy, no segmentation class of its own);
        ``style`` is ``(colour, roughness, part)`` for the non-skin kinds (the class comes from
        ``geometry.face_classes``, so ``part`` is not used here). The eye kinds read
        the ``eye_angle`` vertex attribute (:func:`stages.render.eyes.eye_shading`).
    config : dict
        Resolved render config.
    log : callable, optional
        Receives the GPU in use, or :data:`NO_GPU_WARNING` (``device: GPU`` only).

    Attributes
    ----------
    device : str
        What Cycles renders on: ``"CPU"`` or ``"GPU (<backend>: <device names>)"``.
    """

    def __init__(self, geometry: SceneGeometry, materials, config, log=print):
        _reset()
        self.config = config
        self._log = log
        self.scene = bpy.context.scene
        self._tmp = tempfile.mkdtemp(prefix="render-")
        self._images = {}
        self._setup_render()
        g = geometry
        self.mesh, self.obj = self._build_mesh(
            g.polygons, g.corner_uvs, g.n_vertices, g.face_materials, g.face_classes
        )
        for name, values in (g.vertex_attributes or {}).items():
            values = np.asarray(values, np.float32)
            if values.shape != (int(g.n_vertices),):
                raise ValueError(f"vertex attribute {name!r} has shape {values.shape}")
            self.mesh.attributes.new(name, "FLOAT", "POINT").data.foreach_set("value", values)
        self._gains = {}
        self._tex_nodes = {}
        for name, kind, style in materials:
            if kind == "skin":
                mat = self._skin_material(name)
            elif kind in ("other", "cornea", "iris_pupil", "clear"):
                mat = self._other_material(name, style, kind)
            else:
                raise ValueError(f"unknown material kind {kind!r} of material {name!r}")
            self.mesh.materials.append(mat)
        self._setup_displacement()
        self.camera = self._build_camera()
        self._build_world()

    # ------------------------------------------------------------------ build
    def _setup_render(self):
        cfg, s = self.config, self.scene
        s.render.engine = "CYCLES"
        self.device = self._select_device(cfg.get("device", "CPU"))
        s.cycles.samples = int(cfg["samples"])
        s.cycles.use_adaptive_sampling = False
        s.cycles.use_denoising = bool(cfg["denoise"])
        if cfg["denoise"]:
            s.cycles.denoiser = "OPENIMAGEDENOISE"
            s.cycles.denoising_quality = cfg["denoise_quality"]
        s.cycles.max_bounces = int(cfg["max_bounces"])
        s.cycles.use_animated_seed = False
        s.render.resolution_x, s.render.resolution_y = cfg["resolution"]
        s.render.resolution_percentage = 100
        s.render.film_transparent = False
        if int(cfg["threads"]) > 0:
            s.render.threads_mode = "FIXED"
            s.render.threads = int(cfg["threads"])
        s.render.use_persistent_data = True
        s.view_settings.view_transform = "Standard"
        vl = s.view_layers[0]
        vl.use_pass_combined = True
        vl.use_pass_z = True
        vl.use_pass_normal = True
        for name in (*SEG_AOVS, WEIGHT_AOV):
            aov = vl.aovs.add()
            aov.name = name
            aov.type = "COLOR"
        st = s.render.image_settings
        st.media_type = "MULTI_LAYER_IMAGE"
        st.file_format = "OPEN_EXR_MULTILAYER"
        st.color_depth = "32"
        st.exr_codec = "ZIP"

    def _select_device(self, wanted: str) -> str:
        """Set Cycles' device: the CPU, or for ``GPU`` the first of :data:`GPU_BACKENDS`."""
        s = self.scene
        if wanted == "GPU":
            found = pick_gpu(bpy.context.preferences.addons["cycles"].preferences)
            if found is not None:
                s.cycles.device = "GPU"
                device = f"GPU ({found[0]}: {', '.join(found[1])})"
                self._log(f"rendering on {device}")
                return device
            self._log(NO_GPU_WARNING)
        s.cycles.device = "CPU"
        return "CPU"

    def _build_mesh(self, polygons, corner_uvs, n_vertices, face_materials, face_classes):
        indices, offsets = (np.asarray(a, dtype=np.int32) for a in polygons)
        F = len(offsets) - 1
        mesh = bpy.data.meshes.new("face")
        mesh.vertices.add(int(n_vertices))
        mesh.loops.add(len(indices))
        mesh.loops.foreach_set("vertex_index", indices)
        mesh.polygons.add(F)
        mesh.polygons.foreach_set("loop_start", offsets[:-1])
        mesh.update(calc_edges=True)
        uv = mesh.uv_layers.new(name="UVMap")
        uv.data.foreach_set("uv", np.asarray(corner_uvs, dtype=np.float32).ravel())
        mesh.polygons.foreach_set("material_index", np.asarray(face_materials, dtype=np.int32))
        mesh.shade_smooth()
        for name in ("compression", "expansion"):
            mesh.attributes.new(name, "FLOAT", "POINT")
        seg = mesh.attributes.new("seg_class", "FLOAT", "FACE")
        seg.data.foreach_set("value", np.asarray(face_classes, dtype=np.float32))
        obj = bpy.data.objects.new("face", mesh)
        self.scene.collection.objects.link(obj)
        return mesh, obj

    def _setup_displacement(self):
        d = self.config["displacement"]
        if d["method"] in ("adaptive", "fixed"):
            mod = self.obj.modifiers.new("subdivision", "SUBSURF")
            mod.subdivision_type = str(d["subdivision"]).upper()
            mod.levels = 0  # viewport evaluation (ray casts) sees the base mesh
            mod.render_levels = int(d["levels"])
            if d["method"] == "adaptive":
                mod.use_adaptive_subdivision = True
                mod.adaptive_space = "PIXEL"
                mod.adaptive_pixel_size = float(d["dicing_rate"])

    def _onehot(self, nt, value_socket=None, klass=None):
        """Three colour sockets (or constants) holding the one-hot segmentation of a class."""
        outs = []
        for a, name in enumerate(SEG_AOVS):
            aov = nt.nodes.new("ShaderNodeOutputAOV")
            aov.aov_name = name
            if value_socket is None:
                aov.inputs["Color"].default_value = [
                    float(klass == 3 * a + k) for k in range(3)
                ] + [1.0]
                continue
            comb = nt.nodes.new("ShaderNodeCombineXYZ")
            for k in range(3):
                cmp_ = nt.nodes.new("ShaderNodeMath")
                cmp_.operation = "COMPARE"
                nt.links.new(value_socket, cmp_.inputs[0])
                cmp_.inputs[1].default_value = float(3 * a + k)
                cmp_.inputs[2].default_value = 0.5
                nt.links.new(cmp_.outputs[0], comb.inputs[k])
            nt.links.new(comb.outputs[0], aov.inputs["Color"])
            outs.append(aov)
        return outs

    def _other_material(self, name, style, kind="other"):
        colour, roughness, _ = style
        mat = bpy.data.materials.new(name)
        nt = mat.node_tree
        nodes, links = nt.nodes, nt.links
        bsdf = nodes["Principled BSDF"]
        bsdf.inputs["Base Color"].default_value = (*colour, 1.0)
        bsdf.inputs["Roughness"].default_value = roughness
        if kind in ("cornea", "iris_pupil"):
            angle = nodes.new("ShaderNodeAttribute")
            angle.attribute_type = "GEOMETRY"
            angle.attribute_name = "eye_angle"
            edge = styles.EYE_EDGE_DEG
        if kind == "iris_pupil":
            # base colour: pupil inside PUPIL_DEG, the iris outside (soft edge)
            inside = smoothstep(nt, angle.outputs["Fac"], styles.PUPIL_DEG, edge)
            mix = nodes.new("ShaderNodeMix")
            mix.data_type = "RGBA"
            links.new(inside, socket(mix.inputs, "Factor_Float"))
            socket(mix.inputs, "A_Color").default_value = (*styles.pupil_style()[0], 1.0)
            socket(mix.inputs, "B_Color").default_value = (*colour, 1.0)
            links.new(socket(mix.outputs, "Result_Color"), bsdf.inputs["Base Color"])
        elif kind in ("cornea", "clear"):
            # clear film: transparent with a Fresnel-weighted gloss; a cornea is that inside
            # the limbus and the sclera outside it (soft edge)
            clear = nodes.new("ShaderNodeBsdfTransparent")
            gloss = nodes.new("ShaderNodeBsdfGlossy")
            gloss.inputs["Roughness"].default_value = styles.CORNEA_ROUGHNESS
            fresnel = nodes.new("ShaderNodeFresnel")
            fresnel.inputs["IOR"].default_value = styles.CORNEA_IOR
            film = nodes.new("ShaderNodeMixShader")
            links.new(fresnel.outputs["Fac"], socket(film.inputs, "Fac"))
            links.new(clear.outputs["BSDF"], socket(film.inputs, "Shader"))
            links.new(gloss.outputs["BSDF"], socket(film.inputs, "Shader_001"))
            surface = film.outputs["Shader"]
            if kind == "cornea":
                outside = smoothstep(nt, angle.outputs["Fac"], styles.LIMBUS_DEG, edge)
                mix = nodes.new("ShaderNodeMixShader")
                links.new(outside, socket(mix.inputs, "Fac"))
                links.new(surface, socket(mix.inputs, "Shader"))
                links.new(bsdf.outputs["BSDF"], socket(mix.inputs, "Shader_001"))
                surface = mix.outputs["Shader"]
            links.new(surface, nodes["Material Output"].inputs["Surface"])
        if kind == "clear":  # the surface behind gives the pixel's class
            self._onehot(nt, klass=-1)
        else:  # the face's class: one material may cover both eyes
            cls = nodes.new("ShaderNodeAttribute")
            cls.attribute_type = "GEOMETRY"
            cls.attribute_name = "seg_class"
            self._onehot(nt, value_socket=cls.outputs["Fac"])
        w = nodes.new("ShaderNodeOutputAOV")
        w.aov_name = WEIGHT_AOV
        w.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
        return mat

    def _skin_material(self, name):
        if "skin" in self._tex_nodes:  # every skin material shares one node tree
            return self._skin
        mat = bpy.data.materials.new(name)
        d = self.config["displacement"]["method"]
        mat.displacement_method = displacement_method(self.config["displacement"])
        nt = mat.node_tree
        nodes, links = nt.nodes, nt.links
        bsdf = nodes["Principled BSDF"]
        out = nodes["Material Output"]
        bsdf.inputs["Roughness"].default_value = float(self.config["skin"]["roughness"])
        bsdf.inputs["Specular IOR Level"].default_value = float(self.config["skin"]["specular"])
        tex = {}
        for kind in ("neutral", "compressed", "expanded"):
            for channel in ("albedo", "displacement"):
                node = nodes.new("ShaderNodeTexImage")
                node.interpolation = "Linear"
                node.extension = "EXTEND"
                tex[f"{kind}_{channel}"] = node
        attrs = {}
        for a in ("compression", "expansion", "seg_class"):
            node = nodes.new("ShaderNodeAttribute")
            node.attribute_type = "GEOMETRY"
            node.attribute_name = a
            attrs[a] = node.outputs["Fac"]
        gains = {}
        for channel in ("albedo", "displacement"):
            g = nodes.new("ShaderNodeValue")
            g.outputs[0].default_value = 1.0
            gains[channel] = g.outputs[0]
            self._gains[channel] = g

        def math(op, a, b):
            return math_node(nt, op, a, b)

        def vmath(op, a, b, scale=None):
            return vector_math_node(nt, op, a, b, scale)

        blended = {}
        for channel in ("albedo", "displacement"):
            c = math("MULTIPLY", attrs["compression"], gains[channel])
            x = math("MULTIPLY", attrs["expansion"], gains[channel])
            n = tex[f"neutral_{channel}"].outputs["Color"]
            dc = vmath("SUBTRACT", tex[f"compressed_{channel}"].outputs["Color"], n)
            dx = vmath("SUBTRACT", tex[f"expanded_{channel}"].outputs["Color"], n)
            # tex = neutral + c (compressed - neutral) + x (expanded - neutral)
            blended[channel] = vmath(
                "ADD", vmath("ADD", n, vmath("SCALE", dc, None, c)), vmath("SCALE", dx, None, x)
            )
        links.new(blended["albedo"], bsdf.inputs["Base Color"])
        if d != "none":
            sep = nodes.new("ShaderNodeSeparateXYZ")
            links.new(blended["displacement"], sep.inputs[0])
            disp = nodes.new("ShaderNodeDisplacement")
            disp.space = "OBJECT"
            disp.inputs["Midlevel"].default_value = 0.0
            disp.inputs["Scale"].default_value = float(self.config["displacement"]["scale"])
            links.new(sep.outputs["X"], disp.inputs["Height"])
            links.new(disp.outputs["Displacement"], out.inputs["Displacement"])
        self._onehot(nt, value_socket=attrs["seg_class"])
        comb = nodes.new("ShaderNodeCombineXYZ")
        links.new(attrs["compression"], comb.inputs[0])
        links.new(attrs["expansion"], comb.inputs[1])
        w = nodes.new("ShaderNodeOutputAOV")
        w.aov_name = WEIGHT_AOV
        links.new(comb.outputs[0], w.inputs["Color"])
        self._tex_nodes = tex
        self._tex_nodes["skin"] = None
        self._skin = mat
        return mat

    def _build_camera(self):
        cam = bpy.data.cameras.new("camera")
        cam.sensor_fit = "HORIZONTAL"
        cam.sensor_width = float(self.config["camera"]["sensor_width"])
        cam.clip_start = 1.0
        cam.clip_end = 10000.0
        obj = bpy.data.objects.new("camera", cam)
        self.scene.collection.objects.link(obj)
        self.scene.camera = obj
        return obj

    def _build_world(self):
        world = bpy.data.worlds.new("world")
        self.scene.world = world
        nt = world.node_tree
        bg = nt.nodes["Background"]
        coord = nt.nodes.new("ShaderNodeTexCoord")
        mapping = nt.nodes.new("ShaderNodeMapping")
        env = nt.nodes.new("ShaderNodeTexEnvironment")
        nt.links.new(coord.outputs["Generated"], mapping.inputs["Vector"])
        nt.links.new(mapping.outputs["Vector"], env.inputs["Vector"])
        nt.links.new(env.outputs["Color"], bg.inputs["Color"])
        self._env, self._mapping, self._bg = env, mapping, bg
        res = int(self.config["lighting"]["world_map_resolution"])
        if (
            res > 0
        ):  # a fixed, small importance map: rebuilt per image, so its size is per-image cost
            world.cycles.sampling_method = "MANUAL"
            world.cycles.sample_map_resolution = res

    # ------------------------------------------------------------------ update
    def _image(self, path, non_color: bool):
        key = (os.path.abspath(path), non_color)
        if key not in self._images:
            img = bpy.data.images.load(path, check_existing=False)
            if ".1001." in os.path.basename(path) or "<UDIM>" in path:
                img.source = "TILED"
            img.colorspace_settings.is_data = non_color
            if non_color:
                img.colorspace_settings.name = "Non-Color"
            self._images[key] = img
        return self._images[key]

    def release_images(self, keep=()):
        """Free loaded texture images except the paths in ``keep`` (keeps memory flat)."""
        keep = {os.path.abspath(p) for p in keep}
        for key in list(self._images):
            if key[0] not in keep:
                bpy.data.images.remove(self._images.pop(key))

    def set_textures(self, udim_paths: dict):
        """Point the skin material at an identity's maps: ``kind -> <name>.1001.exr`` paths."""
        for kind, node in self._tex_nodes.items():
            if node is not None:
                node.image = self._image(udim_paths[kind], kind.endswith("displacement"))

    def set_variant(self, albedo_gain: float, displacement_gain: float):
        self._gains["albedo"].outputs[0].default_value = float(albedo_gain)
        self._gains["displacement"].outputs[0].default_value = float(displacement_gain)

    def set_mesh(self, vertices, compression, expansion):
        """World-space vertices (V, 3) and per-vertex weights (V,)."""
        self.mesh.vertices.foreach_set("co", np.asarray(vertices, np.float32).ravel())
        self.mesh.attributes["compression"].data.foreach_set(
            "value", np.asarray(compression, np.float32)
        )
        self.mesh.attributes["expansion"].data.foreach_set(
            "value", np.asarray(expansion, np.float32)
        )
        self.mesh.update()

    def set_camera(self, matrix_world, focal_length: float):
        self.camera.matrix_world = Matrix(np.asarray(matrix_world).tolist())
        self.camera.data.lens = float(focal_length)

    def set_world(self, hdri_path: str, rotation_deg: float, strength: float):
        if self._env.image is None or self._env.image.filepath != hdri_path:
            old = self._env.image
            self._env.image = bpy.data.images.load(hdri_path, check_existing=True)
            if old is not None and old is not self._env.image and old.users == 0:
                bpy.data.images.remove(old)
        self._mapping.inputs["Rotation"].default_value = (0.0, 0.0, np.radians(rotation_deg))
        self._bg.inputs["Strength"].default_value = float(strength)

    def set_seed(self, seed: int):
        self.scene.cycles.seed = int(seed)

    # ------------------------------------------------------------------ queries
    def visible(self, points_world, camera_position, tol: float = 0.1) -> np.ndarray:
        """(N,) bool: no surface lies between the camera and each point (ray casts)."""
        bpy.context.view_layer.update()
        dg = bpy.context.evaluated_depsgraph_get()
        origin = Vector(np.asarray(camera_position, float).tolist())
        pts = np.asarray(points_world, float)
        d = pts - np.asarray(camera_position, float)
        dist = np.linalg.norm(d, axis=1)
        out = np.zeros(len(pts), bool)
        for i in range(len(pts)):  # one ray per landmark/eyelid point
            hit, loc, *_ = self.scene.ray_cast(dg, origin, Vector((d[i] / dist[i]).tolist()))
            out[i] = (not hit) or (loc - origin).length >= dist[i] - tol
        return out

    def render(self) -> dict:
        """Render the current state; returns ``{'rgb', 'depth', 'normal', 'seg', 'weights'}``.

        ``rgb`` (H, W, 3) linear, ``depth`` (H, W) Cycles Z, ``normal`` (H, W, 3) world space,
        ``seg`` (H, W, 3 * len(SEG_AOVS)) one-hot class coverage (channel = class id), ``weights`` (H, W, 2) compression and
        expansion. Row 0 is the top of the image.
        """
        path = os.path.join(self._tmp, "frame.exr")
        self.scene.render.filepath = path
        with _quiet_stdout():  # Blender prints a "Saved: ..." line per frame on stdout
            bpy.ops.render.render(write_still=True)
        inp = oiio.ImageInput.open(path)
        if inp is None:
            raise RuntimeError(f"Blender wrote no readable render: {oiio.geterror()}")
        channels = {}  # Blender 5 writes multi-part EXR: one part (subimage) per pass
        sub = 0
        while inp.seek_subimage(sub, 0):
            spec = inp.spec()
            data = np.asarray(inp.read_image(sub, 0, 0, spec.nchannels, "float"), np.float32)
            data = data.reshape(spec.height, spec.width, spec.nchannels)
            for k, name in enumerate(spec.channelnames):
                channels[tuple(name.split(".")[-2:])] = data[..., k]
            sub += 1
        inp.close()

        def pick(layer, chans):
            missing = [c for c in chans if (layer, c) not in channels]
            if missing:
                raise RuntimeError(f"render pass {layer}.{missing} missing; have {list(channels)}")
            return np.stack([channels[(layer, c)] for c in chans], axis=-1)

        return {
            "rgb": pick("Combined", "RGB"),
            "depth": pick("Depth", "Z")[..., 0],
            "normal": pick("Normal", "XYZ"),
            "seg": np.concatenate([pick(a, "RGB") for a in SEG_AOVS], axis=-1),
            "weights": pick(WEIGHT_AOV, "RG"),
        }

    def close(self):
        shutil.rmtree(self._tmp, ignore_errors=True)
