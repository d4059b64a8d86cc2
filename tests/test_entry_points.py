"""Every ``python -m stages...`` entry point answers ``--help`` with its usage and exit 0."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

from tests.conftest import ROOT

_MAIN = re.compile(r"^if __name__ == [\"']__main__[\"']:", re.MULTILINE)


def entry_points() -> list[str]:
    """Modules of ``stages/`` that run as ``python -m`` (an ``if __name__ == "__main__"``)."""
    out = []
    for path in sorted((ROOT / "stages").rglob("*.py")):
        if _MAIN.search(path.read_text(encoding="utf-8")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            out.append(".".join(parts[:-1] if parts[-1] == "__main__" else parts))
    return out


def test_entry_points_are_found():
    found = entry_points()
    assert "stages.dataset" in found and "stages.evaluate.baselines" in found


@pytest.mark.parametrize("module", entry_points())
def test_help_prints_usage_and_runs_nothing(module, tmp_path):
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([os.fspath(ROOT), os.environ.get("PYTHONPATH", "")])
    )
    proc = subprocess.run(
        [sys.executable, "-m", module, "--help"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "usage" in proc.stdout.lower()
    assert f"python -m {module}" in proc.stdout  # the usage line names the command
    assert not list(tmp_path.iterdir())  # nothing written where it ran
