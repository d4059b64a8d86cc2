"""The base colour image a glTF or GLB file embeds.

pymeshlab reads a glTF file's geometry and texture coordinates and names its textures, but an
image stored inside the file (a GLB binary chunk, or a base64 ``data:`` URI) does not reach
its Python API as an image. Reading it needs only the container's JSON: the first material's
``pbrMetallicRoughness.baseColorTexture`` -> ``textures[i].source`` -> ``images[j]``, whose
bytes are a ``bufferView`` of the binary chunk or a ``data:`` URI (glTF 2.0 specification,
sections 3.8 and 4.4). No glTF package of the pipeline's set reads this, so it is done here.
An image the file names by a plain URI is a file beside it, which the scan reader finds.
"""

from __future__ import annotations

import base64
import json
import os
import struct

from stages.errors import InputError

__all__ = ["embedded_base_colour"]

#: Image MIME types glTF allows, and the extension the image is read with.
MIME_EXTENSIONS = {"image/png": ".png", "image/jpeg": ".jpg"}

_GLB_MAGIC = b"glTF"
_JSON_CHUNK = 0x4E4F534A
_BIN_CHUNK = 0x004E4942


def _read_container(path: str) -> tuple[dict, bytes | None]:
    """The glTF JSON document and the GLB binary chunk (None for a .gltf file)."""
    with open(path, "rb") as fh:
        data = fh.read()
    if data[:4] != _GLB_MAGIC:
        try:
            return json.loads(data.decode("utf-8")), None
        except (UnicodeDecodeError, ValueError) as exc:
            raise InputError(f"not a glTF file ({exc})", path) from None
    doc, binary, offset = None, None, 12
    while offset + 8 <= len(data):
        length, kind = struct.unpack_from("<II", data, offset)
        chunk = data[offset + 8 : offset + 8 + length]
        if len(chunk) != length:
            raise InputError("GLB file ends inside a chunk", path)
        if kind == _JSON_CHUNK and doc is None:
            try:
                doc = json.loads(chunk.decode("utf-8"))
            except (UnicodeDecodeError, ValueError) as exc:
                raise InputError(f"GLB JSON chunk is not JSON ({exc})", path) from None
        elif kind == _BIN_CHUNK and binary is None:
            binary = chunk
        offset += 8 + length
    if doc is None:
        raise InputError("GLB file has no JSON chunk", path)
    return doc, binary


def _image_index(doc: dict) -> int | None:
    for material in doc.get("materials", []):
        tex = (material.get("pbrMetallicRoughness") or {}).get("baseColorTexture")
        if tex is not None:
            return doc["textures"][tex["index"]]["source"]
    return None


def embedded_base_colour(path) -> tuple[bytes, str] | None:
    """``(image bytes, extension)`` of the base colour image a glTF/GLB file embeds.

    None when the file's materials have no base colour texture, or its image is a file of its
    own (a plain URI).

    Raises
    ------
    InputError
        A malformed container or an embedded image of another type than PNG or JPEG (named).
    """
    path = os.fspath(path)
    doc, binary = _read_container(path)
    try:
        index = _image_index(doc)
        if index is None:
            return None
        image = doc["images"][index]
        uri = image.get("uri")
        if uri is not None and not uri.startswith("data:"):
            return None
        if uri is not None:
            header, _, payload = uri.partition(",")
            mime = header[len("data:") :].split(";")[0]
            data = base64.b64decode(payload)
        else:
            view = doc["bufferViews"][image["bufferView"]]
            if binary is None or view.get("buffer", 0) != 0:
                raise InputError("the base colour image lies in an external buffer", path)
            start = int(view.get("byteOffset", 0))
            data = binary[start : start + int(view["byteLength"])]
            mime = image.get("mimeType", "")
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise InputError(f"malformed glTF material or image entry ({exc!r})", path) from None
    if mime not in MIME_EXTENSIONS:
        raise InputError(f"embedded base colour image of type {mime!r} (PNG or JPEG)", path)
    return data, MIME_EXTENSIONS[mime]
