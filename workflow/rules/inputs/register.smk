# The register rules' input functions and output lists (included by ../register.smk).


def scan_files(identity, scan):
    """Input files of one scan: the simulated identity folder, or the real scan's files."""
    if IDENTITY[identity]["simulated"]:
        return [layout.scan_folder(identity)]
    folder = os.path.join(IDENTITY[identity]["root"], identity, scan)
    names = sorted(os.listdir(folder)) if os.path.isdir(folder) else []
    wanted = ("scan.", "albedo.", "displacement.", "landmarks.", "edit_mask.")
    return [os.path.join(folder, n) for n in names if n.startswith(wanted)]


def scan_input(wildcards):
    """Input function: the files of the job's scan (:func:`scan_files`)."""
    return scan_files(wildcards.identity, wildcards.expression)


def neutral_registration(wildcards):
    """The identity's registered neutral, for expression scans (the identity is held)."""
    if wildcards.expression == "neutral":
        return []
    return layout.registration(wildcards.identity, "neutral")


def registration_outputs(ext="npz"):
    """Every scan's registered mesh (``ext`` ``json``: its report)."""
    return [
        layout.registration(row["identity"], scan, ext)
        for row in IDENTITY_TABLE
        for scan in ["neutral", *row["expressions"]]
    ]
