"""The package's shape: the layers contract, a light DAG load, and rooms of a readable size.

``make lint`` runs the contract (import-linter, ``[tool.importlinter]`` in pyproject.toml);
these tests show that it passes on the package and fails on a back arrow, and hold the limits
docs/development.md states (module and function size, argument lists, commented lazy imports).
"""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
STAGES = ROOT / "stages"
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")

#: Format readers and the closest-point geometry may be long modules (one format or one
#: search each); every other module stays under this many lines.
MODULE_LINES = 600
LONG_MODULES = {"mesh/ply.py", "mesh/obj.py", "register/geometry.py"}
FUNCTION_LINES = 80
MAX_ARGUMENTS = 9

#: What the Snakefile and the rule files import while the DAG is built.
DAG_MODULES = [
    "stages.layout",
    "stages.closure",
    "stages.config",
    "stages.plan",
    "stages.heal",
    "stages.resources",
    "stages.evaluate.evaluate",
    "stages.evaluate.renders",
]
HEAVY = ["OpenImageIO", "cv2", "scipy", "torch", "numba", "bpy", "pandas", "pymeshlab", "dlib"]


def _modules():
    for path in sorted(STAGES.rglob("*.py")):
        yield path.relative_to(STAGES).as_posix(), path.read_text()


def _functions(tree):
    return [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]


def _lint_imports(root: Path) -> subprocess.CompletedProcess:
    if not LINT_IMPORTS.exists():
        pytest.skip("import-linter is not installed (the dev extra)")
    env = dict(os.environ, PYTHONPATH=os.fspath(root))
    return subprocess.run(
        [os.fspath(LINT_IMPORTS), "--config", os.fspath(root / "pyproject.toml"), "--no-cache"],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
    )


def test_the_layers_contract_holds():
    out = _lint_imports(ROOT)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "0 broken" in out.stdout


def test_the_layers_contract_fails_on_a_back_arrow(tmp_path):
    """A bottom module importing a top one (stages.io -> stages.report) breaks the contract."""
    shutil.copytree(STAGES, tmp_path / "stages", symlinks=True)
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    io = tmp_path / "stages" / "io.py"
    io.write_text(io.read_text() + "\n\ndef _back():\n    import stages.report  # noqa: F401\n")
    out = _lint_imports(tmp_path)
    assert out.returncode != 0
    assert "stages.io is not allowed to import stages.report" in out.stdout, out.stdout


def test_the_dag_load_imports_no_heavy_package():
    code = (
        f"import sys\nfor m in {DAG_MODULES!r}: __import__(m)\n"
        f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"imported at the DAG load: {out.stdout.strip()}"


def test_modules_and_functions_stay_readable():
    too_long, long_functions, long_arguments = [], [], []
    for name, src in _modules():
        if src.count("\n") > MODULE_LINES and name not in LONG_MODULES:
            too_long.append((name, src.count("\n")))
        for f in _functions(ast.parse(src)):
            lines = f.end_lineno - f.lineno + 1
            if lines > FUNCTION_LINES:
                long_functions.append((name, f.name, lines))
            a = f.args
            args = [x.arg for x in a.posonlyargs + a.args + a.kwonlyargs]
            if args and args[0] in ("self", "cls"):
                args = args[1:]
            if len(args) > MAX_ARGUMENTS:
                long_arguments.append((name, f.name, len(args)))
    assert not too_long, too_long
    assert not long_functions, long_functions
    assert not long_arguments, long_arguments


def test_imports_inside_functions_say_why():
    """A function-level import keeps a heavy package out of the DAG load: its line says so."""
    silent = []
    for name, src in _modules():
        lines = src.splitlines()
        for f in _functions(ast.parse(src)):
            for n in ast.walk(f):
                if isinstance(n, (ast.Import, ast.ImportFrom)):
                    said = "#" in lines[n.lineno - 1] or "#" in lines[n.end_lineno - 1]
                    said = said or lines[n.lineno - 2].strip().startswith("#")
                    if not said:
                        silent.append(f"{name}:{n.lineno}")
    assert not silent, silent
