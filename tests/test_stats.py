"""Paired bootstrap intervals and the report's paired tables, against hand-computed cases."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from stages.evaluate.stats import paired_difference
from stages.report.tables import paired_cells, paired_sentence, paired_table, write_tables


def test_constant_difference_has_a_point_interval():
    a = np.array([0.3, 0.5, 0.9, 0.1])
    d = paired_difference(a, a - 0.2)
    assert d["mean"] == pytest.approx(0.2)
    assert d["low"] == pytest.approx(0.2) and d["high"] == pytest.approx(0.2)
    assert d["excludes_zero"] and d["n"] == 4
    same = paired_difference(a, a)
    assert same["mean"] == 0.0 and not same["excludes_zero"]


def test_three_pairs_match_the_exact_bootstrap_distribution():
    """d = (1, 2, 3): the 27 equally likely resamples have means from 1 to 3, and
    P(mean = 1) = P(mean = 3) = 1/27 > 2.5 %, so the 95 % percentile interval is [1, 3]."""
    d = paired_difference([1.0, 2.0, 3.0], [0.0, 0.0, 0.0], n_boot=20000)
    assert d["mean"] == pytest.approx(2.0)
    assert d["low"] == pytest.approx(1.0) and d["high"] == pytest.approx(3.0)
    # at 90 %: the 5th percentile lies in the second-lowest mean, 4/3 (P(mean <= 4/3) = 4/27)
    d90 = paired_difference([1.0, 2.0, 3.0], [0.0, 0.0, 0.0], n_boot=20000, level=0.90)
    assert d90["low"] == pytest.approx(4.0 / 3.0) and d90["high"] == pytest.approx(8.0 / 3.0)


def test_symmetric_noise_includes_zero_and_a_shift_excludes_it():
    rng = np.random.default_rng(1)
    b = rng.uniform(0.02, 0.08, 200)
    noise = rng.normal(0.0, 0.01, 200)
    assert not paired_difference(b + noise - noise.mean(), b)["excludes_zero"]
    shifted = paired_difference(b + noise - noise.mean() - 0.005, b)
    assert shifted["excludes_zero"] and shifted["high"] < 0
    # the interval of a mean of 200 differences with sd 0.01: about +-1.96 * 0.01 / sqrt(200)
    assert shifted["high"] - shifted["low"] == pytest.approx(
        2 * 1.96 * 0.01 / np.sqrt(200), rel=0.15
    )


def test_nan_pairs_are_left_out_and_the_result_is_deterministic():
    a = np.array([1.0, np.nan, 3.0, 5.0])
    b = np.array([0.0, 1.0, np.nan, 4.0])
    d = paired_difference(a, b)
    assert d["n"] == 2 and d["mean"] == pytest.approx(1.0)
    assert paired_difference(a, b) == d
    empty = paired_difference([np.nan], [1.0])
    assert empty["n"] == 0 and np.isnan(empty["mean"]) and not empty["excludes_zero"]
    with pytest.raises(ValueError, match="differ in length"):
        paired_difference([1.0, 2.0], [1.0])


def _per_image(nme, eyelid, closed):
    return pd.DataFrame(
        {"image": np.arange(len(nme)), "nme": nme, "eyelid": eyelid, "closed": closed}
    )


def test_paired_table_and_its_report_outputs(tmp_path):
    rng = np.random.default_rng(0)
    n = 40
    base_nme = rng.uniform(0.03, 0.06, n)
    base_lid = rng.uniform(0.01, 0.02, n)
    closed = (np.arange(n) % 4 == 0).astype(float)
    # full: NME 0.5 points lower on every image; eyelid lower by 0.3 points on closed eyes only
    full = _per_image(base_nme - 0.005, base_lid - 0.003 * closed, closed)
    base = _per_image(base_nme, base_lid, closed)
    table = paired_table({"full": full, "base": base})
    assert list(table.index) == ["full"]
    r = table.loc["full"]
    assert r["NME: difference"] == pytest.approx(-0.5)
    assert r["NME: excludes 0"] and r["NME: images"] == n
    assert r["eyelid error, closed eyes: difference"] == pytest.approx(-0.3)
    assert r["eyelid error, closed eyes: images"] == n // 4
    assert r["eyelid error: difference"] == pytest.approx(-0.3 / 4)
    cells = paired_cells(table)
    assert cells.iloc[0, 0].startswith("-0.50 [-0.50, -0.50] *")
    assert "full's NME is lower than base's" in paired_sentence("s", table)
    rows = pd.DataFrame(
        [
            {"model": m, "set": "s", "images": n, "nme": x["nme"].mean(), "fr10": 0.0,
             "auc10": 0.5, "eyelid": x["eyelid"].mean(), "eyelid_closed": 0.01,
             "eye_opening": 0.02, "closed_eyes": 10}
            for m, x in (("base", base), ("full", full))
        ]
    )  # fmt: skip
    written = write_tables(rows, tmp_path, ["s"], per_image={"s": {"base": base, "full": full}})
    page = (tmp_path / "summary.html").read_text()
    assert str(tmp_path / "summary.html") in written
    assert page.count("<table>") == 2 and "difference to base" in page and "excludes zero" in page
    assert "-0.50 [-0.50, -0.50] *" in (tmp_path / "s.md").read_text()
    assert pd.read_csv(tmp_path / "s_paired.csv", index_col=0).loc["full", "NME: difference"] == (
        pytest.approx(-0.5)
    )
    # no base model: no paired table, and the page still lists the set
    write_tables(rows[rows.model == "full"], tmp_path, ["s"], per_image={"s": {"full": full}})
    assert (tmp_path / "summary.html").read_text().count("<table>") == 1
