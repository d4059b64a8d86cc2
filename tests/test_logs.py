"""Stage logs: every progress line in the job's log, only warnings and errors on stderr."""

from __future__ import annotations

import pytest

from stages.errors import InputError
from stages.logs import Progress, is_notice, stage_run


def test_notices_are_warnings_and_errors():
    assert is_notice("error: scan.obj: file does not exist")
    assert is_notice("warning: quality gate: residual")
    assert is_notice("render shard 1-of-2: warning: no GPU; rendering on the CPU")
    assert not is_notice("render shard 1-of-2: image 3/4 base 0.8 s (ETA 0:00:02)")


def test_progress_goes_to_the_log_and_only_notices_to_stderr(tmp_path, capsys):
    log = tmp_path / "logs" / "job.log"
    with stage_run(log) as progress:
        progress("tile 1001: 2.0% from the clean neutral")
        progress("warning: 3 texels were not covered")
    text = log.read_text()
    assert "tile 1001" in text and "warning: 3 texels" in text
    err = capsys.readouterr().err
    assert "warning: 3 texels" in err and "tile 1001" not in err
    with pytest.raises(SystemExit) as exc:
        with stage_run(log) as progress:
            raise InputError("bad input", tmp_path / "scan.obj")
    assert exc.value.code == 1
    assert "scan.obj" in capsys.readouterr().err and "error:" in log.read_text()
    Progress(None)("no log file: every line on stderr")
    assert "every line" in capsys.readouterr().err
