"""The render pool and the graft candidate listing: who enters them, and one message otherwise."""

from __future__ import annotations

import json

import pytest

from stages.errors import InputError
from stages.pool import gate_flags, read_candidates, read_pool, write_candidates, write_pool

QUIET = {"progress": lambda *_: None}
TILES = [1001, 1002]


def _report(path, passed=True, failed=()):
    path.parent.mkdir(parents=True, exist_ok=True)
    gate = {"passed": passed, "failed": list(failed), "messages": [], "metrics": {}}
    path.write_text(json.dumps({"scan": "x", "gate": gate}))
    return path


@pytest.fixture
def lib(tmp_path):
    """Clean neutrals and wrinkle maps of three identities; bob's neutral flagged by the gate."""
    from stages.layout import MAP_NAMES

    names = ["ann", "bob", "cy"]
    for n in names:
        for t in TILES:
            for kind in ("albedo", "displacement"):
                p = tmp_path / "clean" / n / "neutral" / f"{kind}.{t}.exr"
                p.parent.mkdir(parents=True, exist_ok=True)
                p.write_bytes(b"x" * (len(n) + t))
            for m in MAP_NAMES:
                p = tmp_path / "wrinkles" / n / f"{m}.{t}.exr"
                p.parent.mkdir(parents=True, exist_ok=True)
                p.write_bytes(b"y")
    reports = {
        n: [_report(tmp_path / "registered" / n / "neutral.json", n != "bob",
                    ["scale_ratio", "landmark_residual"] if n == "bob" else [])]
        for n in names
    }  # fmt: skip
    return {"root": tmp_path, "names": names, "reports": reports}


def test_gate_flags_reads_the_verdict(lib, tmp_path):
    assert gate_flags(lib["reports"]) == {"bob": ["neutral: scale_ratio/landmark_residual"]}
    reg = lib["root"] / "registered"
    # one flagged expression scan leaves the identity in; every one flagged leaves it out
    smile = _report(reg / "ann" / "smile.json", False, ["residual"])
    blink = _report(reg / "ann" / "blink.json")
    good = reg / "ann" / "neutral.json"
    assert gate_flags({"ann": [good, smile, blink]}) == {}
    _report(blink, False, ["pose"])
    assert gate_flags({"ann": [good, smile, blink]}) == {"ann": ["every expression scan"]}
    assert gate_flags({"ann": good}) == {}  # a neutral-only identity, one path
    no_gate = tmp_path / "old.json"
    no_gate.write_text(json.dumps({"scan": "x"}))
    assert gate_flags({"old": no_gate}) == {}  # a report without a gate entry passes
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(InputError, match="bad.json"):
        gate_flags({"x": bad})


def test_candidates_leave_out_flagged_identities(lib):
    r = lib["root"]
    out = r / "graft" / "_candidates.json"
    lines = []
    doc = write_candidates(out, lib["names"], r / "clean", TILES, lib["reports"],
                           progress=lines.append)  # fmt: skip
    assert sorted(doc["candidates"]) == ["ann", "cy"]
    assert doc["excluded"] == {"bob": ["neutral: scale_ratio/landmark_residual"]}
    listed = read_candidates(out)
    assert listed == {
        n: {t: str(r / "clean" / n / "neutral" / f"albedo.{t}.exr") for t in TILES}
        for n in ("ann", "cy")
    }
    assert "bob (neutral: scale_ratio/landmark_residual)" in lines[-1]
    # without reports every candidate is listed
    write_candidates(out, lib["names"], r / "clean", TILES, **QUIET)
    assert sorted(read_candidates(out)) == lib["names"]


def test_candidates_errors_name_the_problem(lib):
    r = lib["root"]
    out = r / "graft" / "_candidates.json"
    with pytest.raises(InputError, match="no identity with expression scans passed") as err:
        write_candidates(out, ["bob"], r / "clean", TILES, lib["reports"], **QUIET)
    assert "flagged: bob" in str(err.value) and str(out) in str(err.value)
    (r / "clean" / "cy" / "neutral" / "albedo.1002.exr").unlink()
    with pytest.raises(InputError, match="graft candidate albedo does not exist") as err:
        write_candidates(out, ["ann", "cy"], r / "clean", TILES, **QUIET)
    assert "cy/neutral/albedo.1002.exr" in str(err.value)
    assert not out.exists()
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("[]")
    with pytest.raises(InputError, match="cannot read the graft candidate listing"):
        read_candidates(out)


def test_render_pool_leaves_out_flagged_identities(lib):
    r = lib["root"]
    out = r / "renders" / "texture_pool.json"
    doc = write_pool(out, lib["names"], r / "clean", TILES, r / "wrinkles", lib["reports"],
                     **QUIET)  # fmt: skip
    assert doc["identities"] == ["ann", "cy"] and list(read_pool(out)) == ["ann", "cy"]
    assert doc["excluded"] == {"bob": ["neutral: scale_ratio/landmark_residual"]}
    assert not any("/bob/" in p for p in doc["bytes"])
    with pytest.raises(InputError, match="every identity of the render pool failed") as err:
        write_pool(out, ["bob"], r / "clean", TILES, r / "wrinkles", lib["reports"], **QUIET)
    assert "(bob)" in str(err.value)
    assert read_pool(out)["ann"]  # the earlier listing is left as it was
