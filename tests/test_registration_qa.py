"""The registration QA table (stages.report.registration) from registration reports."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from stages.errors import InputError
from stages.report.registration import registration_rows, write_registration_qa


def _report(path, passed=True, rigid=1.2, fit=0.4, far=0.01):
    doc = {
        "kind": "neutral" if path.stem == "neutral" else "expression",
        "coverage_face": 0.9,
        "residual_median_percent": 0.004,
        "residual_p95_percent": 0.02,
        "far_percent": 0.5,
        "far_share_face": far,
        "gate": {
            "passed": passed,
            "failed": [] if passed else ["landmark_residual"],
            "metrics": {
                "rigid": {"landmark_rigid_residual_percent": rigid},
                "fit": {"landmark_residual_percent": fit},
            },
        },
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc))
    return path


def test_rows_and_files(tmp_path):
    paths = [
        _report(tmp_path / "ann" / "neutral.json"),
        _report(tmp_path / "ann" / "smile.json", passed=False, rigid=9.0, fit=None, far=0.3),
    ]
    table = registration_rows(paths)
    assert list(table["identity"]) == ["ann", "ann"]
    assert list(table["scan"]) == ["neutral", "smile"]
    assert table.loc[1, "gate"] == "failed: landmark_residual"
    assert table.loc[1, "landmarks rigid %"] == 9.0 and np.isnan(table.loc[1, "landmarks fit %"])
    csv, html = tmp_path / "qa.csv", tmp_path / "qa.html"
    write_registration_qa(paths, csv, html)
    back = pd.read_csv(csv)
    assert back["far share"].tolist() == [0.01, 0.3]
    page = html.read_text()
    assert "2 registrations, 1 flagged by the quality gate" in page and "<table>" in page
    assert "farther than 0.5% of the diagonal" in page


def test_unreadable_report_is_named(tmp_path):
    bad = tmp_path / "ann" / "neutral.json"
    bad.parent.mkdir()
    bad.write_text("{}")
    with pytest.raises(InputError, match="cannot read the registration report") as e:
        registration_rows([bad])
    assert str(e.value).startswith(str(bad))
