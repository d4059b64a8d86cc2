# The wrinkles rules' input functions and output lists (included by ../wrinkles.smk).

import json


def identity_expressions(wildcards):
    """The identity's posed expression scans."""
    return list(IDENTITY[wildcards.identity]["expressions"])


def expression_registrations(wildcards):
    """The registered meshes of the identity's posed expression scans."""
    return [layout.registration(wildcards.identity, e) for e in identity_expressions(wildcards)]


def cleaned_paths(wildcards):
    """``{kind: {expression: {tile: path}}}`` of the identity's cleaned expression textures."""
    return {
        kind: {
            e: {t: layout.texture(wildcards.identity, e, kind, t, clean=True) for t in TILES}
            for e in identity_expressions(wildcards)
        }
        for kind in layout.TEXTURE_KINDS
    }


def cleaned_textures(wildcards):
    """Input function: the files of :func:`cleaned_paths`, by expression, kind and tile."""
    paths = cleaned_paths(wildcards)
    return [
        paths[kind][e][t]
        for e in identity_expressions(wildcards)
        for kind in layout.TEXTURE_KINDS
        for t in TILES
    ]


def graft_source(wildcards):
    """The source identity chosen by the select_graft_source checkpoint."""
    with open(checkpoints.select_graft_source.get(identity=wildcards.identity).output[0]) as fh:
        return json.load(fh)["source"]


def graft_inputs(wildcards):
    """The chosen source's wrinkle maps, manifest and clean neutral (named inputs)."""
    source = graft_source(wildcards)
    return {
        "source_maps": wrinkle_maps(source),
        "source_manifest": layout.wrinkle_file(source, "manifest.json"),
        "source_albedo": clean_neutral_files(source, "albedo"),
        "source_displacement": clean_neutral_files(source, "displacement"),
    }


def wrinkle_outputs():
    """Every identity's wrinkle manifest."""
    return [layout.wrinkle_file(i, "manifest.json") for i in IDENTITIES]


#: The outputs of an identity's wrinkle maps, made (aggregate_wrinkles) or grafted.
WRINKLE_OUTPUTS = {
    "maps": wrinkle_maps(layout.IDENTITY),
    "manifest": layout.wrinkle_file(layout.IDENTITY, "manifest.json"),
    "preview": layout.wrinkle_file(layout.IDENTITY, "preview.png"),
}
