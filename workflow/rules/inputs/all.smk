# What `rule all` asks for (included by the Snakefile, after every stage's rules).


def all_outputs():
    """Every product of the configured run, and the outputs healed when the workflow loaded."""
    return [
        *healed_outputs(),
        layout.MODEL,
        layout.ATLAS_STATS,
        *atlas_outputs(),
        *scan_outputs(),
        *registration_outputs(),
        layout.evaluation("registration.csv"),
        *cleaned_outputs(),
        *(wrinkle_outputs() if EXPRESSION_IDENTITIES else []),
        *render_outputs(),
        *fidelity_outputs(),
        *evaluation_outputs(),
    ]
