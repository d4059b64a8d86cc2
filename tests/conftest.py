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


def copy_workflow(dest: Path) -> Path:
    """Copy the workflow into ``dest`` (created) so the real snakemake CLI can run there."""
    dest.mkdir(parents=True, exist_ok=True)
    for name in WORKFLOW_FILES:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(src, dest / name)
    return dest


def run_snakemake(workdir: Path, *args, cores: str = "2", check: bool = True, timeout: int = 900):
    """Run the real snakemake CLI in ``workdir``; fail with its output tail when it fails."""
    cmd = [sys.executable, "-m", "snakemake", "--cores", str(cores), *args]
    proc = subprocess.run(cmd, cwd=workdir, capture_output=True, text=True, timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(
            f"{' '.join(cmd)} failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
        )
    return proc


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
