# The facemodel rules' input functions and output lists (included by ../facemodel.smk).


def model_inputs():
    """Upstream model files that the face model is built from (none for the demo)."""
    model = config["model"]
    if model["source"] == "ict":
        root = os.path.join(model["path"], "FaceXModel")
        return [
            os.path.join(root, "generic_neutral_mesh.obj"),
            os.path.join(root, "vertex_indices.json"),
        ]
    return []
