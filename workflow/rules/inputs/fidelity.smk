# The fidelity rules' input functions and output lists (included by ../fidelity.smk).

from stages.render.config import with_overrides  # noqa: E402

FIDELITY = config["fidelity"]
#: Simulated identities with expression scans: the simulator knows their truth.
FIDELITY_IDENTITIES = [i for i in EXPRESSION_IDENTITIES if IDENTITY[i]["simulated"]]
#: Named framings of the fidelity renders, and every (framing, identity) folder.
FIDELITY_FRAMINGS = list(FIDELITY["framings"])
FIDELITY_FOLDERS = [(f, i) for f in FIDELITY_FRAMINGS for i in FIDELITY_IDENTITIES]


def fidelity_render(framing):
    """The render section of one fidelity framing: its settings over the run's."""
    return with_overrides(config["render"], FIDELITY["framings"][framing])


def fidelity_outputs():
    """The fidelity table and figures, when fidelity renders are made."""
    on = FIDELITY["enabled"] and config["render_shards"]["enabled"] and FIDELITY_IDENTITIES
    if not on:
        return []
    return [layout.FIDELITY_TABLE] + [layout.fidelity_figure(f, i) for f, i in FIDELITY_FOLDERS]


def fidelity_mem(wildcards, attempt):
    """Memory request of one fidelity job: a render job at its framing's resolution."""
    resolution = fidelity_render(wildcards.framing)["resolution"]
    return render_mem(resolution)(wildcards, attempt)
