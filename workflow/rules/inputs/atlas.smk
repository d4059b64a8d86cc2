# The atlas rules' input functions and output lists (included by ../atlas.smk).


def atlas_outputs():
    """The atlas previews of every model expression."""
    return [layout.atlas(e, "preview.png") for e in ATLAS_EXPRESSIONS]
