# The pool rules' input functions and output lists (included by ../pool.smk).


def registration_reports(identities):
    """``{identity: [its neutral's report, its expression scans' reports...]}``: the quality
    gate's verdicts that decide who enters the graft candidates and the render pool."""
    return {
        i: [layout.registration(i, s, "json") for s in ("neutral", *IDENTITY[i]["expressions"])]
        for i in identities
    }


def report_files(identities):
    """The reports of :func:`registration_reports`, as one list (the rule's input)."""
    return [p for paths in registration_reports(identities).values() for p in paths]


def render_pool_files():
    """Every textured identity's clean neutral and wrinkle maps (the render pool)."""
    files = []
    for identity in IDENTITIES:
        files += clean_neutral_files(identity, "albedo")
        files += clean_neutral_files(identity, "displacement")
        files += wrinkle_maps(identity)
    return sorted(set(files))


def candidate_neutrals(wildcards):
    """Clean neutral albedos of the graft candidates (the identities with wrinkle maps)."""
    return [p for i in EXPRESSION_IDENTITIES for p in clean_neutral_files(i, "albedo")]
