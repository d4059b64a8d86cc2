# The fidelity rules' input functions and output lists (included by ../fidelity.smk).


FIDELITY = config["fidelity"]
#: Simulated identities with expression scans: the simulator knows their truth.
FIDELITY_IDENTITIES = [i for i in EXPRESSION_IDENTITIES if IDENTITY[i]["simulated"]]


def fidelity_outputs():
    """The fidelity table and figures, when fidelity renders are made."""
    on = FIDELITY["enabled"] and config["render_shards"]["enabled"] and FIDELITY_IDENTITIES
    if not on:
        return []
    return [layout.FIDELITY_TABLE] + [layout.fidelity_figure(i) for i in FIDELITY_IDENTITIES]
