"""Mixed scan libraries: ``scans.source`` a list of the simulated library and folders.

Identity names are unique across the sources; a neutral-only folder library gets its
wrinkles by grafting from the simulated identities, end to end.
"""

from __future__ import annotations

import json
import shutil

import pytest
import yaml

from stages.config import identity_table
from stages.errors import InputError
from tests.conftest import ROOT, copy_workflow, run_snakemake

QUIET = {"progress": lambda *_: None}


def _config(source, identities=2, expression_identities=1):
    """The default config with these scan sources, validated (defaults filled in)."""
    from snakemake.utils import validate

    cfg = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    cfg["scans"] = {**cfg.get("scans", {}), "source": source, "identities": identities,
                    "expression_identities": expression_identities, "expressions": ["smile"]}  # fmt: skip
    validate(cfg, str(ROOT / "workflow" / "schemas" / "config.schema.yaml"), set_default=True)
    return cfg


def _folder_library(root, names):
    for name in names:
        (root / name / "neutral").mkdir(parents=True)
    return root


def test_identity_table_mixes_sources(tmp_path):
    lab = _folder_library(tmp_path / "lab", ["p01", "p02"])
    (lab / "p02" / "smile").mkdir()
    rows = identity_table(_config(["demo", str(lab)]))
    assert [r["identity"] for r in rows] == ["id000", "id001", "p01", "p02"]
    assert [r["index"] for r in rows] == [0, 1, 2, 3]
    assert [r["simulated"] for r in rows] == [True, True, False, False]
    assert rows[0]["root"] == "results/scans" and rows[2]["root"] == str(lab)
    assert rows[0]["expressions"] == ["smile"] and rows[3]["expressions"] == ["smile"]
    # listed after a folder, the simulated identities keep the simulator's indices
    rows = identity_table(_config([str(lab), "demo"]))
    assert {r["identity"]: r["index"] for r in rows} == {"p01": 2, "p02": 3, "id000": 0,
                                                          "id001": 1}  # fmt: skip
    # two folders
    other = _folder_library(tmp_path / "other", ["q01"])
    rows = identity_table(_config([str(lab), str(other)]))
    assert [(r["identity"], r["root"]) for r in rows] == [
        ("p01", str(lab)), ("p02", str(lab)), ("q01", str(other))]  # fmt: skip


def test_an_identity_in_two_sources_is_one_error(tmp_path):
    lab = _folder_library(tmp_path / "lab", ["id001"])
    with pytest.raises(InputError) as err:
        identity_table(_config(["demo", str(lab)]))
    msg = str(err.value)
    assert msg.startswith(str(lab / "id001")) and "'id001' is in two scan libraries" in msg
    assert "the simulated library" in msg and "unique across scans.source" in msg


@pytest.mark.slow
def test_neutral_only_folder_grafts_from_the_simulated_library(demo_model, tmp_path):
    """A folder of neutral scans only, mixed with one simulated identity with a smile scan:
    ``all`` runs to the renders, the folder's identity grafted from the simulated one."""
    from stages.simulate import simulate_identity

    work = copy_workflow(tmp_path / "work")
    lab = work / "lab"
    simulate_identity(demo_model, "p01", lab, seed=5, identity_index=0, expressions={},
                      texture_size=64, **QUIET)  # fmt: skip
    shutil.rmtree(lab / "p01" / "truth")
    (work / "config" / "mixed.yaml").write_text(
        "scans:\n  source: [demo, lab]\n  identities: 1\n  expression_identities: 1\n"
        "  expressions: [smile]\n  texture_size: 64\n"
        "render_shards:\n  count: 1\n  images_per_shard: 2\n  variants: [base, full]\n"
        "render:\n  resolution: 32\n  samples: 1\n"
        "showcase:\n  enabled: false\nfidelity:\n  enabled: false\nevaluate:\n  enabled: false\n"
    )
    run_snakemake(work, "all", "--configfile", "config/mixed.yaml")
    results = work / "results"
    assert sorted(p.name for p in (results / "scans").iterdir()) == ["id000"]  # one simulated
    selection = json.loads((results / "graft" / "p01.json").read_text())
    assert selection["source"] == "id000"
    assert (
        json.loads((results / "wrinkles" / "p01" / "manifest.json").read_text())["source"]
        == "grafted-from id000"
    )
    pool = json.loads((results / "renders" / "texture_pool.json").read_text())
    assert pool["identities"] == ["id000", "p01"]
    log = (work / "logs" / "register_scan" / "p01" / "neutral.log").read_text()
    assert "lab/p01/neutral" in log
