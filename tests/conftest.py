"""Shared fixtures: the repository root, the ICT-FaceKit folder, built face models."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


#: What a workflow copy needs: the DAG, the stage code, configs, resources, the conda env file.
WORKFLOW_FILES = ["Snakefile", "workflow", "stages", "config", "resources", "environment.yml"]


def copy_workflow(dest: Path, root: Path = ROOT) -> Path:
    """Copy the workflow (of the checkout ``root``, this one by default) into ``dest``
    (created) so the real snakemake CLI can run there."""
    dest.mkdir(parents=True, exist_ok=True)
    for name in WORKFLOW_FILES:
        src = root / name
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(src, dest / name)
    return dest


def run_snakemake(
    workdir: Path, *args, cores: str = "2", check: bool = True, timeout: int = 900, env=None
):
    """Run the real snakemake CLI in ``workdir``; fail with its output tail when it fails.

    ``env``: variables set for the run (over this process's environment).
    """
    cmd = [sys.executable, "-m", "snakemake", "--cores", str(cores), *args]
    env = None if env is None else {**os.environ, **env}
    proc = subprocess.run(
        cmd, cwd=workdir, capture_output=True, text=True, timeout=timeout, env=env
    )
    if check and proc.returncode != 0:
        raise AssertionError(
            f"{' '.join(cmd)} failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
        )
    return proc


#: A tiny demo run (2 identities, 1 with a posed expression, 64 px textures, 2 render shards of
#: 2 images at 32 px): the workflow copy that tests/test_faults.py and tests/test_heal.py share.
TINY_CONFIG = """\
atlas:
  preview_size: 128
model:
  expressions: [mouthSmile_L, mouthSmile_R, cheekSquint_L, cheekSquint_R, eyeSquint_L,
                eyeSquint_R, eyeBlink_L, eyeBlink_R]
scans:
  identities: 2
  expression_identities: 1
  expressions: [smile]
  texture_size: 64
render_shards:
  count: 2
  images_per_shard: 2
  variants: [base, full]
render:
  resolution: 32
  samples: 1
showcase:
  enabled: false  # its own tests render it (tests/test_render.py)
fidelity:
  enabled: false  # its own tests render it (tests/test_fidelity.py, tests/test_pipeline_truth.py)
evaluate:
  enabled: false  # these tests plan the pipeline's jobs; the evaluation has its own tests
"""
#: The command-line arguments that select :data:`TINY_CONFIG` in a :func:`tiny_workflow` copy.
TINY = ("--configfile", "config/tiny.yaml")


@pytest.fixture(scope="session")
def tiny_workflow(tmp_path_factory) -> Path:
    """A workflow copy of :data:`TINY_CONFIG`, built up to (not including) the wrinkle maps.

    Shared by the test modules that run the DAG on it; each of their tests leaves it either
    so or fully built (``all``), and starts by bringing it to the state it needs.
    """
    work = copy_workflow(tmp_path_factory.mktemp("tiny"))
    (work / "config" / "tiny.yaml").write_text(TINY_CONFIG)
    run_snakemake(work, "all", *TINY, "--omit-from", "aggregate_wrinkles")
    return work


def ict_root() -> Path:
    """ICT-FaceKit folder: $ICT_FACEKIT, else ../shared/ict-facekit beside the repository."""
    return Path(os.environ.get("ICT_FACEKIT", ROOT.parent / "shared" / "ict-facekit"))


@pytest.fixture(scope="session")
def ict_path() -> Path:
    path = ict_root()
    if not (path / "FaceXModel" / "generic_neutral_mesh.obj").exists():
        if os.environ.get("REQUIRE_ICT") == "1":
            pytest.fail(f"ICT-FaceKit model missing at {path} and REQUIRE_ICT=1")
        pytest.skip(f"ICT-FaceKit model not found at {path} (set ICT_FACEKIT)")
    return path


@pytest.fixture(scope="session")
def ict_model(ict_path):
    from stages.facemodel.ict import load_ict

    return load_ict(ict_path, progress=lambda *_: None)


@pytest.fixture(scope="session")
def demo_model():
    from stages.facemodel.demo import build_demo_model

    return build_demo_model()


def bpy_neutral_mesh(model, name: str):
    """A bpy mesh of ``model``'s neutral (its polygons, float32 coordinates as Blender keeps
    them, edges computed by Blender): the add-on parity test and the tension benchmark."""
    import bpy
    import numpy as np

    idx = np.asarray(model.faces.indices, dtype=np.int32)
    off = np.asarray(model.faces.offsets, dtype=np.int32)
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(model.n_vertices)
    mesh.vertices.foreach_set("co", model.template.astype(np.float32).ravel())
    mesh.loops.add(len(idx))
    mesh.loops.foreach_set("vertex_index", idx)
    mesh.polygons.add(len(off) - 1)
    mesh.polygons.foreach_set("loop_start", off[:-1])
    mesh.update(calc_edges=True)
    return mesh


# --- The fast tier: tests that run a DAG are marked ``dag`` automatically -------------------

#: Names whose call runs the real Snakemake CLI.
_SNAKEMAKE_CALLS = ("run_snakemake",)
_runs_dag_cache: dict = {}


def _runs_dag(func, depth: int = 0) -> bool:
    """Whether ``func`` runs Snakemake: it calls :func:`run_snakemake` (or runs ``snakemake``
    in a subprocess), directly or through a helper function of the tests."""
    import ast
    import inspect
    import textwrap

    func = inspect.unwrap(func)
    key = getattr(func, "__code__", func)
    if key in _runs_dag_cache:
        return _runs_dag_cache[key]
    _runs_dag_cache[key] = False  # recursion guard
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(func)))
    except (OSError, TypeError, SyntaxError):
        return False
    found = False
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and node.value == "snakemake":
            found = True  # ``python -m snakemake`` or the ``snakemake`` executable
        elif isinstance(node, ast.Name) and node.id in _SNAKEMAKE_CALLS:
            found = True
        elif isinstance(node, ast.Name) and depth < 4 and node.id != func.__name__:
            helper = getattr(func, "__globals__", {}).get(node.id)
            if inspect.isfunction(helper) and helper.__module__.startswith("tests"):
                found = _runs_dag(helper, depth + 1)
        if found:
            break
    _runs_dag_cache[key] = found
    return found


#: The test files that take longest (on 2 cores), longest first: those that run Snakemake DAGs
#: (a job each of their tests, or a whole small pipeline), then the longest of the fast tier.
LONG_FILES_FIRST = [
    "test_evaluate_workflow.py",
    "test_config_errors.py",
    "test_workflow.py",
    "test_faults.py",
    "test_pipeline_truth.py",
    "test_heal.py",
    "test_real_library.py",
    "test_mixed_library.py",
    "test_bad_neutrals_run.py",
    "test_slurm.py",
    "test_paper_scale.py",
    "test_register_gate.py",
    "test_register.py",
    "test_simulate.py",
    "test_render.py",
    "test_fidelity.py",
    "test_addon_parity.py",
    "test_scan_metadata.py",
    "test_bad_input.py",
    "test_graft.py",
    "test_mesh_pymeshlab.py",
    "test_clean.py",
    "test_wrinkles.py",
    "test_entry_points.py",
]


def pytest_collection_modifyitems(config, items):
    """Mark ``dag`` every test that runs a Snakemake DAG, itself or through a fixture, so that
    ``make test-fast`` (``-m "not dag and not slow"``) leaves them out."""
    for item in items:
        funcs = [getattr(item, "function", None)]
        info = getattr(item, "_fixtureinfo", None)
        if info is not None:
            for name in info.names_closure:
                funcs += [d.func for d in info.name2fixturedefs.get(name, ())]
        if any(f is not None and _runs_dag(f) for f in funcs):
            item.add_marker(pytest.mark.dag)
    # Two workers take whole files in this order: the longest files first, so that both
    # finish together instead of one waiting on a long file handed out last.
    rank = {name: i for i, name in enumerate(LONG_FILES_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))
