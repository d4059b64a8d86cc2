"""Check a scan library without running the DAG: one line per problem.

    python -m stages.register.check <library> [--model demo|<face_model.npz>] [--quiet]

Checks the layout (identity folders, a ``neutral/`` scan each, valid and case-distinct
names), every scan folder as the registration reads it (mesh, UVs inside the atlas,
textures and their formats, ``scan.json``, landmarks), and, for scans with landmarks, the
landmarks against the face model's: their order (the rigid-stage landmark residual of the
quality gate, with what fits instead) and a declared unit against their scale. Prints one line
per problem (``path: message``) and a summary; exits 1 when there is a problem, else 0.
"""

from __future__ import annotations

import argparse
import os
import sys

from stages.errors import InputError
from stages.facemodel.demo import build_demo_model
from stages.facemodel.model import load
from stages.library import library_rows

from .gate import _landmark_fit, check_gate
from .landmark_order import diagnose_order
from .phases import bbox_diagonal
from .scan import load_scan


def _model(spec: str):
    if spec == "demo":
        return build_demo_model()
    return load(spec)


def _landmark_problems(model, scan, gate: dict) -> list[InputError]:
    """The rigid-stage landmark check and the declared unit, against the model's landmarks."""
    base = model.template[model.landmarks]
    diag = bbox_diagonal(model.template[model.regions["face"]])
    similarity, residual = _landmark_fit(base, scan.landmarks, diag)
    bound = gate["max_rigid_landmark_residual_percent"]
    path = scan.paths["landmarks"]
    out = []
    if bound is not None and residual > bound:
        found = diagnose_order(base, scan.landmarks, diag, bound)
        out.append(
            InputError(
                f"the landmarks lie {residual:.3g}% of the face diagonal (RMS) from the model's "
                f"after a landmarks-only similarity (above {bound:.3g}%): {found}",
                path,
            )
        )
    elif scan.meta is not None:
        try:
            scan.meta.check_scale(model.meta.get("units"), abs(similarity.scale))
        except InputError as exc:
            out.append(exc)
    return out


def check_library(root, model=None, progress=print) -> list[InputError]:
    """Every problem of the library at ``root`` (see the module docstring), in folder order.

    Parameters
    ----------
    root : path
    model : FaceModel, optional
        The landmarks are checked against its landmarks (skipped without one).
    progress : callable
        Receives one line per scan checked.
    """
    root = os.fspath(root)
    problems: list[InputError] = []
    rows = library_rows(root, problems)
    gate = check_gate(None)
    for row in rows:
        for scan_name in ["neutral", *row["expressions"]]:
            folder = os.path.join(root, row["identity"], scan_name)
            try:
                scan = load_scan(folder, progress=progress)
            except InputError as exc:
                problems.append(exc)
                continue
            if model is not None and scan.landmarks is not None:
                problems += _landmark_problems(model, scan, gate)
            progress(f"checked {folder}")
    return problems


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m stages.register.check",
        description="Check a scan library (layout, files, formats, scan.json, landmarks) "
        "without running the DAG; one line per problem.",
    )
    ap.add_argument("library", help="the library folder: one folder per identity")
    ap.add_argument(
        "--model",
        default="demo",
        help="face model whose landmarks the scans' are checked against: demo (default) or a "
        "face-model file (results/model/face_model.npz)",
    )
    ap.add_argument("--quiet", action="store_true", help="print only the problems")
    args = ap.parse_args(argv)
    try:
        model = _model(args.model)
    except (InputError, OSError, ValueError, KeyError) as exc:
        print(f"error: cannot load the face model {args.model!r}: {exc}", file=sys.stderr)
        return 2
    problems = check_library(
        args.library, model, progress=(lambda *_: None) if args.quiet else print
    )
    for problem in problems:
        print(problem)
    n = len(problems)
    print(f"{n} problem{'s' if n != 1 else ''} in {args.library}" if n else f"{args.library}: OK")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
