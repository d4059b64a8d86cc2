"""Render configuration: defaults, validation and the Blender HDRI library.

Every key of the ``render`` config section is listed in :data:`DEFAULTS`; an unknown key (a
typo) or an out-of-range value raises one :class:`~stages.errors.InputError` naming it, before
Blender renders anything.
"""

from __future__ import annotations

import copy
import glob
import importlib.util
import os

from stages.errors import InputError
from stages.schema import defaults

#: Render variants of the paper's ablation: which wrinkle maps the blend uses.
#: value: (albedo wrinkles on, displacement wrinkles on)
VARIANTS = {
    "base": (0.0, 0.0),
    "albedo_only": (1.0, 0.0),
    "displacement_only": (0.0, 1.0),
    "full": (1.0, 1.0),
}

#: Segmentation classes written to ``*_seg.png`` (one uint8 class id per pixel): id -> name.
#: The one table of class ids: the renderer assigns them from it, every shard manifest lists it
#: (``"classes"``) and readers look ids up by name (:data:`SEGMENTATION_IDS`).
#:
#: ``left_*`` and ``right_*`` are the **subject's** left and right, as in the model's ``_L`` /
#: ``_R`` names and the iBUG landmarks (the subject's right eye is landmarks 36-41, the left
#: 42-47): in a frontal render the subject's left eye and brow are on the image's right. Eyes are
#: the eyeballs (sclera, iris, pupil); the lids are skin, the lashes ``hair/other``. The face
#: models have no ear region (the demo head has no ears; ICT-FaceKit's lie in its head-and-neck
#: part), so there are no ear classes: ears are ``hair/other``, like the rest of the head
#: outside the face and neck.
SEGMENTATION_CLASSES = {
    0: "background",
    1: "skin",
    2: "left_brow",
    3: "right_brow",
    4: "left_eye",
    5: "right_eye",
    6: "lips",
    7: "mouth interior",
    8: "neck",
    9: "hair/other",
}

#: Class name -> id (:data:`SEGMENTATION_CLASSES` inverted).
SEGMENTATION_IDS = {name: k for k, name in SEGMENTATION_CLASSES.items()}

#: Parts with a class per side: part -> (the subject's left class, the subject's right class).
SIDED_CLASSES = {"brow": ("left_brow", "right_brow"), "eye": ("left_eye", "right_eye")}

#: Camera framings of ``render.framing.mode``: the whole head, or the face box filling a share of
#: the frame width (:func:`stages.render.sampling.image_camera`).
FRAMINGS = ("head", "face")

#: Mappings of the render config that a value replaces whole, not key by key (the tension
#: settings are one set).
REPLACED_WHOLE = ("tension",)

#: Compute devices of ``render.device``.
DEVICES = ("CPU", "GPU")

#: Texture kinds of a textured identity: ``identity_textures[name][kind][tile] -> path``.
TEXTURE_KINDS = (
    "neutral_albedo",
    "neutral_displacement",
    "compressed_albedo",
    "compressed_displacement",
    "expanded_albedo",
    "expanded_displacement",
)

#: Every key of the ``render`` config section with its default; the config schema is their one
#: source (``workflow/schemas/config.schema.yaml`` describes each key).
DEFAULTS = defaults("render")


def hdri_folder() -> str:
    """Folder of Blender's CC0 world HDRIs inside the bpy module."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise InputError("the bpy module is not installed; cannot find Blender's HDRIs")
    base = list(spec.submodule_search_locations)[0]
    hits = sorted(glob.glob(os.path.join(base, "*", "datafiles", "studiolights", "world")))
    if not hits:
        raise InputError("no studiolights/world folder inside the bpy module", base)
    return hits[-1]


def available_hdris() -> dict:
    """Name (file stem) -> path of every HDRI Blender ships (``city``, ``forest``, ...)."""
    folder = hdri_folder()
    return {
        os.path.splitext(os.path.basename(p))[0]: p
        for p in sorted(glob.glob(os.path.join(folder, "*.exr")))
    }


def _merge(defaults: dict, values: dict, where: str) -> dict:
    out = copy.deepcopy(defaults)
    for key, value in (values or {}).items():
        if key not in defaults:
            raise InputError(f"unknown render config key {where}{key!r}; known: {sorted(defaults)}")
        if isinstance(defaults[key], dict) and key not in REPLACED_WHOLE:
            if not isinstance(value, dict):
                raise InputError(f"render config {where}{key} must be a mapping, got {value!r}")
            out[key] = _merge(defaults[key], value, f"{where}{key}.")
        else:
            out[key] = value
    return out


def _range(cfg: dict, key: str, where: str, low=None) -> None:
    value = cfg[key]
    if not (isinstance(value, (list, tuple)) and len(value) == 2):
        raise InputError(f"render config {where}{key} must be [min, max], got {value!r}")
    a, b = (float(v) for v in value)
    if a > b or (low is not None and a < low):
        raise InputError(f"render config {where}{key} = {value!r} is not a valid range")
    cfg[key] = [a, b]


def resolve_config(config: dict | None) -> dict:
    """Defaults merged with ``config``, validated.

    Returns
    -------
    dict
        Full config; ``resolution`` becomes ``[width, height]`` and ``lighting.hdris`` the
        list of HDRI names in use.

    Raises
    ------
    InputError
        Unknown key, resolution <= 0, samples <= 0, a bad range, an unknown HDRI name, an
        unknown displacement method or a device other than CPU and GPU.
    """
    cfg = _merge(DEFAULTS, config or {}, "")
    res = cfg["resolution"]
    res = [res, res] if isinstance(res, (int, float)) else list(res)
    if len(res) != 2 or any(int(r) != r or int(r) <= 0 for r in res):
        raise InputError(f"render config resolution must be positive, got {cfg['resolution']!r}")
    cfg["resolution"] = [int(r) for r in res]
    if int(cfg["samples"]) <= 0:
        raise InputError(f"render config samples must be positive, got {cfg['samples']!r}")
    if int(cfg["threads"]) < 0:
        raise InputError(f"render config threads must be >= 0, got {cfg['threads']!r}")
    method = cfg["displacement"]["method"]
    if method not in ("adaptive", "fixed", "bump", "none"):
        raise InputError(
            f"render config displacement.method {method!r} is not adaptive, fixed, bump or none"
        )
    if cfg["displacement"]["subdivision"] not in ("simple", "catmull_clark"):
        raise InputError(
            "render config displacement.subdivision must be simple or catmull_clark, got "
            f"{cfg['displacement']['subdivision']!r}"
        )
    if str(cfg["denoise_quality"]).upper() not in ("HIGH", "BALANCED", "FAST"):
        raise InputError(
            f"render config denoise_quality must be HIGH, BALANCED or FAST, got "
            f"{cfg['denoise_quality']!r}"
        )
    cfg["denoise_quality"] = str(cfg["denoise_quality"]).upper()
    if cfg["device"] not in DEVICES:
        raise InputError(f"render config device must be CPU or GPU, got {cfg['device']!r}")
    wmr = cfg["lighting"]["world_map_resolution"]
    if isinstance(wmr, bool) or int(wmr) != wmr or int(wmr) < 0:
        raise InputError(
            f"render config lighting.world_map_resolution must be an integer >= 0, got {wmr!r}"
        )
    if float(cfg["displacement"]["dicing_rate"]) <= 0:
        raise InputError("render config displacement.dicing_rate must be positive")
    for key in ("distance", "focal_length"):
        _range(cfg["camera"], key, "camera.", low=1e-6)
    for key in ("yaw", "pitch"):
        _range(cfg["camera"], key, "camera.")
    for key in ("yaw", "pitch", "roll"):
        _range(cfg["head_pose"], key, "head_pose.")
    _range(cfg["expression"], "weight", "expression.", low=0.0)
    _range(cfg["lighting"], "strength", "lighting.", low=0.0)
    _range(cfg["lighting"], "rotation", "lighting.")
    if cfg["framing"]["mode"] not in FRAMINGS:
        raise InputError(
            f"render config framing.mode must be head or face, got {cfg['framing']['mode']!r}"
        )
    _range(cfg["framing"], "face_share", "framing.", low=1e-6)
    shares = [float(cfg["expression"][k]) for k in ("blink_share", "wink_share", "squint_share")]
    shares.append(float(cfg["expression"]["neutral_share"]))
    if min(shares) < 0 or sum(shares) > 1:
        raise InputError(f"render config expression shares must be >= 0 and sum <= 1: {shares}")
    known = available_hdris()
    hdris = cfg["lighting"]["hdris"]
    hdris = list(known) if not hdris else [str(h) for h in hdris]
    unknown = [h for h in hdris if h not in known]
    if unknown:
        raise InputError(
            f"unknown HDRI {unknown[0]!r} in render config lighting.hdris; Blender ships: "
            + ", ".join(known)
        )
    cfg["lighting"]["hdris"] = hdris
    return cfg


def with_overrides(config: dict, overrides: dict | None) -> dict:
    """``config`` (a ``render`` mapping) with the nested mapping ``overrides`` laid over it.

    Mappings merge key by key (``{"framing": {"mode": "face"}}`` keeps the other framing
    keys) as :func:`resolve_config` merges them (:data:`REPLACED_WHOLE` replace), every other
    value replaces; neither input changes.
    """
    out = copy.deepcopy(dict(config or {}))
    for key, value in (overrides or {}).items():
        if isinstance(value, dict) and isinstance(out.get(key), dict) and key not in REPLACED_WHOLE:
            out[key] = with_overrides(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def check_variants(variants) -> list:
    """Variant names in order; an unknown name raises :class:`InputError`."""
    variants = [variants] if isinstance(variants, str) else list(variants)
    if not variants:
        raise InputError("no render variants given; known: " + ", ".join(VARIANTS))
    for v in variants:
        if v not in VARIANTS:
            raise InputError(f"unknown render variant {v!r}; known: " + ", ".join(VARIANTS))
    return variants
