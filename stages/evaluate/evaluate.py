"""Evaluation of landmark models on test sets, with the paper's metrics.

* :func:`plan_test_sets` -- which test sets a config asks for and which of them can run here (the
  held-out render shards of every variant; the menpo photos and the user's 300W-winks / Pexels
  folders through the loaders of ``stages.evaluate.datasets``, imported lazily; a folder of
  real-analog renders, in the render-shard layout). A set that cannot run gets a reason that
  the report prints ("menpo is not installed", "folder ... does not exist").
* :func:`score` -- the metrics of one prediction on one set (:mod:`stages.evaluate.metrics`):
  NME (inter-ocular), FR@10%, AUC@10%, eyelid point-to-polyline error and eye-opening error
  on the closed eyes of blink and wink images (both normalised by the box diagonal).
* :func:`evaluate_model` -- a checkpoint (or the dlib baseline) on every set: one CSV row per
  set and the per-image NMEs (for the CED curves).

Module import needs numpy only; torch is imported when a checkpoint is evaluated.
"""

from __future__ import annotations

import importlib
import importlib.util
import os

import numpy as np

from stages import layout
from stages.errors import InputError
from stages.evaluate import metrics as M
from stages.evaluate.renders import load_shards
from stages.evaluate.samples import LIDS, LandmarkSet
from stages.facemodel.model import resample_polyline
from stages.io import atomic_path

#: Columns of a metrics row (one model on one set).
COLUMNS = (
    "model",
    "set",
    "images",
    "nme",
    "fr10",
    "auc10",
    "eyelid",
    "eyelid_closed",
    "eye_opening",
    "closed_eyes",
)

#: Per-image columns of the long CSV beside the metrics (``set``, ``image`` first).
PER_IMAGE = ("nme", "eyelid", "closed")

#: External (non-render) test sets: name -> (module, function, keyword arguments, needs a path).
EXTERNAL_SETS = {
    "menpo": ("stages.evaluate.datasets", "menpo_set", {}, False),
    # the real-analog renders are written in the render-shard layout (stages.evaluate.analog)
    "real_analog": ("stages.evaluate.renders", "load_shard", {}, True),
    "300w_winks": ("stages.evaluate.datasets", "winks_300w_set", {}, True),
    "pexels_blinks": ("stages.evaluate.datasets", "pexels_set", {"which": "blinks"}, True),
    "pexels_winks": ("stages.evaluate.datasets", "pexels_set", {"which": "winks"}, True),
}


def _function_available(module: str, function: str) -> str | None:
    """None when ``module.function`` can be imported, else the reason it cannot."""
    try:
        if importlib.util.find_spec(module) is None:
            return f"{module} is not merged yet"
        mod = importlib.import_module(module)
    except Exception as exc:  # a loader module that fails to import is a skip, not a crash
        return f"{module} does not import ({type(exc).__name__}: {exc})"
    if not hasattr(mod, function):
        return f"{module}.{function} does not exist yet"
    return None


#: Where the workflow renders the real-analog set (``evaluate.sets.real_analog: demo``).
ANALOG_DIR = layout.ANALOG


def plan_test_sets(
    sets_cfg: dict, variants, test_items, simulated: bool = True
) -> tuple[dict, dict]:
    """The test sets to evaluate and the skipped ones.

    Parameters
    ----------
    sets_cfg : dict
        Config ``evaluate.sets``: ``renders`` (bool), and per external set either a bool
        (menpo) or a folder path (real_analog, 300w_winks, pexels_*), ``null``/false = off;
        ``real_analog: demo`` is :data:`ANALOG_DIR`, which the workflow renders from the
        simulated scan library (rule ``render_analog``).
    variants : list of str
        Render variants (each gives a set ``renders_<variant>``).
    test_items : list of str
        The held-out scatter items (``"3-of-3"``).
    simulated : bool
        Whether the scan library holds simulated identities with expression scans
        (``real_analog: demo`` needs them).

    Returns
    -------
    sets : dict name -> spec
        ``{"kind": "renders", "folders": [...]}`` or ``{"kind": "external", "module",
        "function", "kwargs", "path"}`` (JSON-serialisable, passed to the rule as params).
    skipped : dict name -> reason
    """
    sets, skipped = {}, {}
    if sets_cfg.get("renders", True):
        for v in variants:
            sets[f"renders_{v}"] = {
                "kind": "renders",
                "folders": [layout.render_shard(v, item) for item in test_items],
            }
    for name, (module, function, kwargs, needs_path) in EXTERNAL_SETS.items():
        value = sets_cfg.get(name)
        if not value:
            continue
        path = value if needs_path else None
        if needs_path and not isinstance(value, str):
            skipped[name] = f"evaluate.sets.{name} must be a folder path"
            continue
        rendered = name == "real_analog" and value == "demo"
        if rendered and not simulated:
            skipped[name] = (
                "real_analog: demo needs the simulated scan library (scans.source: demo)"
            )
            continue
        path = ANALOG_DIR if rendered else path
        reason = _function_available(module, function)
        if reason is None and name == "menpo" and importlib.util.find_spec("menpo") is None:
            reason = "menpo is not installed (pip install -e '.[eval]')"
        if reason is None and needs_path and not rendered and not os.path.isdir(path):
            reason = f"folder {path} does not exist"
            if name == "real_analog":
                reason += " (write it with python -m stages.evaluate.analog --out <folder>)"
        if reason:
            skipped[name] = reason
            continue
        sets[name] = {
            "kind": "external",
            "module": module,
            "function": function,
            "kwargs": kwargs,
            "path": path,
        }
    return sets, skipped


def dlib_available() -> str | None:
    """None when the dlib baseline can run here, else why not."""
    reason = _function_available("stages.evaluate.baselines", "DlibLandmarks")
    if reason is None and importlib.util.find_spec("dlib") is None:
        reason = "dlib is not installed (pip install -e '.[eval]')"
    return reason


def load_test_set(name: str, spec: dict) -> LandmarkSet:
    """The LandmarkSet of one :func:`plan_test_sets` spec."""
    if spec["kind"] == "renders":
        return load_shards(spec["folders"], name)
    fn = getattr(importlib.import_module(spec["module"]), spec["function"])
    args = [spec["path"]] if spec.get("path") else []
    data = fn(*args, **spec.get("kwargs", {}))
    data.name = name
    return data


# ----------------------------------------------------------------------------- metrics
def score(pred: dict, data: LandmarkSet, closed_aperture: float = 0.01) -> tuple[dict, dict]:
    """Metrics of a prediction on a set.

    Parameters
    ----------
    pred : dict
        ``landmarks`` (N, 68, 2) pixels and ``eyelids`` {lid: (N, P, 2)} (or None: a model
        without eyelid outputs, e.g. dlib, whose eyelids come from its 68 points).
    data : LandmarkSet
    closed_aperture : float
        An eye of a blink or wink image is closed where its true aperture (mean distance of
        the lids resampled at the predicted points) is below this fraction of the box diagonal.

    Returns
    -------
    row : dict
        ``images``, ``nme``, ``fr10``, ``auc10`` (fractions), ``eyelid`` (all images),
        ``eyelid_closed`` (the blink and wink images), ``eye_opening`` (their closed eyes)
        (fractions of the box diagonal; NaN where the set has no eyelids or no closed eye),
        ``closed_eyes`` (count).
    per_image : dict
        :data:`PER_IMAGE` arrays (N,): ``nme``, ``eyelid`` (NaN without eyelids) and
        ``closed`` (1.0 for a blink or wink image, else 0.0): what the paired intervals of the
        report resample.
    """
    lm = np.asarray(pred["landmarks"], dtype=np.float64)
    e = M.nme(lm, data.landmarks)
    row = {
        "images": len(data),
        "nme": float(e.mean()),
        "fr10": M.failure_rate(e, 0.10),
        "auc10": M.auc(e, 0.10),
        "eyelid": float("nan"),
        "eyelid_closed": float("nan"),
        "eye_opening": float("nan"),
        "closed_eyes": 0,
    }
    closed_state = np.isin(data.eye_state, ["blink", "wink"])
    per_image = {
        "nme": e,
        "eyelid": np.full(len(e), np.nan),
        "closed": closed_state.astype(np.float64),
    }
    lids = pred.get("eyelids")
    if data.eyelids is None or lids is None:
        return row, per_image
    diag = M.bbox_diagonal(data.landmarks)
    per_image["eyelid"] = M.eyelid_error(dict(lids), data.eyelids, diag)
    row["eyelid"] = float(per_image["eyelid"].mean())
    if closed_state.any():
        row["eyelid_closed"] = float(per_image["eyelid"][closed_state].mean())
    errs = []
    for side in ("L", "R"):
        up, lo = lids[f"upper_{side}"], lids[f"lower_{side}"]
        p = up.shape[1]
        gu = resample_polyline(data.eyelids[f"upper_{side}"], p)
        gl = resample_polyline(data.eyelids[f"lower_{side}"], p)
        closed = closed_state & (M.eye_aperture(gu, gl) < closed_aperture * diag)
        if closed.any():
            errs.append(M.eye_opening_error(up, lo, gu, gl, diag)[closed])
    if errs:
        all_errs = np.concatenate(errs)
        row["eye_opening"] = float(all_errs.mean())
        row["closed_eyes"] = int(all_errs.size)
    return row, per_image


def evaluate_model(
    model_name: str,
    checkpoint,
    sets: dict,
    arch: dict | None = None,
    closed_aperture: float = 0.01,
    threads: int = 2,
    progress=print,
) -> tuple[list[dict], dict]:
    """One model (a checkpoint, or ``checkpoint=None`` with ``model_name == "dlib"``) on sets.

    Returns
    -------
    rows : list of dict (:data:`COLUMNS`)
    errors : dict set name -> per-image arrays (:data:`PER_IMAGE`)
    """
    if checkpoint is not None:
        import torch  # heavy: only when a checkpoint is evaluated (the eval extra)

        from stages.evaluate.model import load_checkpoint  # imports torch
        from stages.evaluate.predict import predict  # imports torch

        torch.set_num_threads(int(threads))
        net, _ = load_checkpoint(os.fspath(checkpoint), expect_arch=arch)

        def run(data):
            return predict(net, data)

    elif model_name == "dlib":
        from stages.evaluate.baselines import DlibLandmarks  # imports cv2 (and dlib)
        from stages.evaluate.datasets import eyelids_from_ibug68  # imports cv2

        dlib_model = DlibLandmarks()
        points = int((arch or {}).get("eyelid_points", 7))

        def run(data):
            out = dlib_model.predict(data)  # (N, 68, 2)
            # its lids are the 68-point eye contours, resampled like the CNN's eyelid outputs
            lids = {k: resample_polyline(v, points) for k, v in eyelids_from_ibug68(out).items()}
            return {"landmarks": out, "eyelids": lids}

    else:
        raise InputError(f"model {model_name!r} has no checkpoint")
    rows, errors = [], {}
    for name, spec in sets.items():
        data = load_test_set(name, spec)
        if len(data) == 0:
            progress(f"{model_name} on {name}: empty set, skipped")
            continue
        row, e = score(run(data), data, closed_aperture)
        rows.append({"model": model_name, "set": name, **row})
        errors[name] = e
        progress(
            f"{model_name} on {name} ({len(data)} images): NME {100 * row['nme']:.2f}%, "
            f"FR@10 {100 * row['fr10']:.1f}%, eyelid {100 * row['eyelid']:.2f}%, "
            f"eye opening {100 * row['eye_opening']:.2f}% ({row['closed_eyes']} closed eyes)"
        )
    return rows, errors


def write_results(rows: list[dict], errors: dict, csv_path, nme_path) -> None:
    """Metric rows as CSV and the per-image values as a long CSV (atomically).

    The long CSV has the columns ``set,image`` and :data:`PER_IMAGE` (``nme``, ``eyelid``,
    ``closed``), one row per test image.

    Text, not npz: numpy's zip members carry the write time, so npz files of the same numbers
    differ byte for byte between runs.
    """
    import pandas as pd  # heavy: only when results are written (not at the DAG load)

    table = pd.DataFrame(rows, columns=list(COLUMNS))
    with atomic_path(csv_path) as tmp:
        table.to_csv(tmp, index=False)
    sizes = [len(v["nme"]) for v in errors.values()]
    per_image = pd.DataFrame(
        {
            "set": np.repeat(list(errors), sizes),
            "image": np.concatenate([np.arange(n) for n in sizes] or [[]]),
            **{
                k: np.concatenate([np.asarray(v[k], float) for v in errors.values()] or [[]])
                for k in PER_IMAGE
            },
        }
    )
    with atomic_path(nme_path) as tmp:
        per_image.to_csv(tmp, index=False, float_format="%.8g")


__all__ = [
    "ANALOG_DIR",
    "COLUMNS",
    "EXTERNAL_SETS",
    "LIDS",
    "dlib_available",
    "evaluate_model",
    "load_test_set",
    "score",
    "plan_test_sets",
    "write_results",
]
