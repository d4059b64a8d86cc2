"""Cycles node-graph helpers of :mod:`stages.render.blender` (they take bpy objects; no import).

Sockets by identifier, a smoothstep map range, math and vector-math nodes, and the material
displacement method of the ``render.displacement`` config section.
"""

from __future__ import annotations


def displacement_method(displacement: dict) -> str:
    """Cycles' ``Material.displacement_method`` for the ``render.displacement`` section.

    True displacement alone shades every micropolygon with its own flat normal: at a dicing
    rate of a pixel or two the normals pass shows the facets as bands across the skin. With
    ``bump`` (the default) Cycles' "displacement and bump" keeps the displaced geometry and
    shades it with the displacement maps' bump on the smooth normals, so silhouettes, depth
    and the shading normals all follow the maps.
    """
    if displacement["method"] in ("adaptive", "fixed"):
        return "BOTH" if displacement["bump"] else "DISPLACEMENT"
    return "BUMP"


def socket(sockets, identifier: str):
    """The socket of a node with this identifier (names repeat: a Mix node has three "A")."""
    for sock in sockets:
        if sock.identifier == identifier:
            return sock
    raise KeyError(f"no socket {identifier!r}; have {[s.identifier for s in sockets]}")


def smoothstep(nt, value, at: float, width: float):
    """Output socket: 0 below ``at - width / 2``, 1 above ``at + width / 2``, smooth between."""
    node = nt.nodes.new("ShaderNodeMapRange")
    node.interpolation_type = "SMOOTHSTEP"
    node.clamp = True
    nt.links.new(value, socket(node.inputs, "Value"))
    socket(node.inputs, "From Min").default_value = at - width / 2
    socket(node.inputs, "From Max").default_value = at + width / 2
    socket(node.inputs, "To Min").default_value = 0.0
    socket(node.inputs, "To Max").default_value = 1.0
    return socket(node.outputs, "Result")


def math_node(nt, op: str, a, b):
    """Output socket of a new Math node ``op(a, b)`` in node tree ``nt``."""
    n = nt.nodes.new("ShaderNodeMath")
    n.operation = op
    nt.links.new(a, socket(n.inputs, "Value"))
    nt.links.new(b, socket(n.inputs, "Value_001"))
    return socket(n.outputs, "Value")


def vector_math_node(nt, op: str, a, b, scale=None):
    """Output socket of a new Vector Math node ``op(a, b)`` (or ``op(a, scale)``) in ``nt``."""
    n = nt.nodes.new("ShaderNodeVectorMath")
    n.operation = op
    nt.links.new(a, socket(n.inputs, "Vector"))
    if scale is not None:
        nt.links.new(scale, socket(n.inputs, "Scale"))
    else:
        nt.links.new(b, socket(n.inputs, "Vector_001"))
    return socket(n.outputs, "Vector")
