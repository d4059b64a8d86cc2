"""The package as a user installs it: a wheel built from the checkout, installed in a fresh
venv, runs the library checker and the dataset export from another folder.

The fresh venv has no copy of the checkout: the schemas and ``resources/`` come from the
wheel's package data (``stages.shipped``). Its third-party packages (numpy, OpenImageIO, ...)
are this environment's, reached through a path file, so nothing is downloaded; the
checkout's own editable install is not (its path file is not read there).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from tests.conftest import ROOT
from tests.test_dataset import renders  # noqa: F401  (the module's shards, rendered once)

pytestmark = pytest.mark.slow

#: What a source tree needs for a wheel: the build config, the package, the files it links.
SOURCE = ["pyproject.toml", "README.md", "LICENSE", "stages", "resources", "workflow/schemas"]


def _run(cmd, cwd, **kw):
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=600, **kw)
    assert proc.returncode == 0, f"{cmd} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """A fresh venv with the wheel installed: its python."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in SOURCE:
        path = ROOT / name
        if path.is_dir():  # symlinks kept: the package's _data links into the tree
            ignore = shutil.ignore_patterns("__pycache__")
            shutil.copytree(path, src / name, symlinks=True, ignore=ignore)
        else:
            shutil.copy2(path, src / name)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input"]
    _run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(tmp / "dist"), str(src)],
         cwd=tmp)  # fmt: skip
    (wheel,) = (tmp / "dist").glob("tension_wrinkles-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "stages/_data/schemas/config.schema.yaml" in names
    assert "stages/_data/schemas/scan.schema.yaml" in names
    assert "stages/_data/resources/eval/pexels_winks.csv" in names

    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=tmp)
    python = venv / "bin" / "python"
    site = Path(_run([python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                     cwd=tmp).stdout.strip())  # fmt: skip
    # this environment's third-party packages, without its editable checkout (a path listed in a
    # .pth file is added to sys.path, but the .pth files inside it are not run)
    (site / "deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    _run([*pip, "install", "--no-deps", "--no-index", "--target", str(site), str(wheel)], cwd=tmp)
    shutil.rmtree(src)  # nothing of the source tree is left to fall back on
    return python


def _python(installed, *args, cwd):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return _run([installed, *args], cwd=cwd, env=env)


def test_installed_package_is_the_wheels(installed, tmp_path):
    out = _python(installed, "-c", "import stages, stages.shipped as s; print(stages.__file__);"
                  "print(s.schema_path('config.schema.yaml'))", cwd=tmp_path).stdout.split()  # fmt: skip
    assert all(str(installed.parents[1]) in line for line in out), out
    assert str(ROOT) not in " ".join(out)


def test_library_checker_runs_from_the_wheel(installed, demo_model, tmp_path):
    from stages.simulate import simulate_identity

    library = tmp_path / "lib"
    simulate_identity(demo_model, "ann", library, seed=0, identity_index=0, expressions={},
                      texture_size=64, progress=lambda *_: None)  # fmt: skip
    shutil.rmtree(library / "ann" / "truth")
    proc = _python(installed, "-m", "stages.register.check", str(library), "--quiet", cwd=tmp_path)
    assert proc.stdout.strip() == f"{library}: OK"
    # a scan.json the scan schema refuses: the schema is the wheel's
    (library / "ann" / "neutral" / "scan.json").write_text('{"units": "furlongs"}')
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    bad = subprocess.run([installed, "-m", "stages.register.check", str(library), "--quiet"],
                         cwd=tmp_path, env=env, capture_output=True, text=True)  # fmt: skip
    assert bad.returncode == 1 and "scan.json" in bad.stdout + bad.stderr


def test_dataset_export_runs_from_the_wheel(installed, renders, tmp_path):  # noqa: F811
    out = tmp_path / "export"
    proc = _python(installed, "-m", "stages.dataset", "export", str(renders), "--out", str(out),
                   cwd=tmp_path)  # fmt: skip
    assert "exported 4 images" in proc.stdout
    assert (out / "annotations.json").is_file() and (out / "000000.png").is_file()
