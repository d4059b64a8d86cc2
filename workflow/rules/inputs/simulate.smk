# The simulate rules' input functions and output lists (included by ../simulate.smk).


def identity_index(wildcards):
    """Index of the identity in the identity table (seeds its random draws)."""
    return IDENTITY[wildcards.identity]["index"]


def identity_posed(wildcards):
    """{posed expression: {shape: weight}} of a simulated identity ({} if neutral-only)."""
    return {name: POSED[name] for name in IDENTITY[wildcards.identity]["expressions"]}


def scan_outputs():
    """The scan folders of the simulated identities."""
    return [layout.scan_folder(i) for i in SIMULATED_IDENTITIES]
