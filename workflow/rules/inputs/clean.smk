# The clean rules' input functions and output lists (included by ../clean.smk).


def neutral_override(kind):
    """Input function: a clean neutral supplied with a real library, if it has one (else none).

    ``<scans>/<identity>/neutral/clean_{albedo,displacement}.<tile>.exr``; both kinds or none.
    """

    def inputs(wildcards):
        row = IDENTITY[wildcards.identity]
        if row["simulated"]:
            return []
        folder = os.path.join(row["root"], wildcards.identity, "neutral")
        files = {
            k: [os.path.join(folder, f"clean_{k}.{tile}.exr") for tile in TILES]
            for k in layout.TEXTURE_KINDS
        }
        if not any(os.path.exists(p) for paths in files.values() for p in paths):
            return []
        return files[kind]  # partly present: the missing ones fail as missing inputs

    return inputs


def cleaned_outputs():
    """The previews of every cleaned expression scan."""
    return [
        layout.clean_file(row["identity"], expr, "preview.png")
        for row in IDENTITY_TABLE
        for expr in row["expressions"]
    ]


COARSE_MASKS = per_tile(layout.coarse_mask(layout.TILE))
