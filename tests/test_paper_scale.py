"""The paper-scale config validates and dry-runs (the DAG builds without reading big files)."""

from __future__ import annotations

import yaml

from tests.conftest import ROOT, copy_workflow, run_snakemake
from tests.test_workflow import planned_jobs


def test_paper_config_validates():
    from snakemake.utils import validate

    from stages.config import check_config, identity_table

    config = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    paper = yaml.safe_load((ROOT / "config" / "paper.yaml").read_text())
    for key, value in paper.items():
        config[key] = {**config.get(key, {}), **value} if isinstance(value, dict) else value
    validate(config, str(ROOT / "workflow" / "schemas" / "config.schema.yaml"), set_default=True)
    check_config(config)
    rows = identity_table(config)
    assert len(rows) == 208 and sum(bool(r["expressions"]) for r in rows) == 52
    assert config["scans"]["texture_size"] == 4096
    shards = config["render_shards"]
    assert shards["count"] * shards["images_per_shard"] == 100_000


def test_production_framing_is_the_papers(demo_model):
    """The fidelity renders' production framing is the production dataset's, face-framed at a
    footprint that resolves the wrinkles (<= 0.4 mm per pixel at the face centre)."""
    from stages.render.config import resolve_config, with_overrides
    from stages.render.sampling import image_geometry, sample_params

    paper = yaml.safe_load((ROOT / "config" / "paper.yaml").read_text())["render"]
    extra = yaml.safe_load((ROOT / "config" / "fidelity-production.yaml").read_text())
    production = extra["fidelity"]["framings"]["production"]
    assert production == {k: paper[k] for k in ("resolution", "framing")}
    assert extra["fidelity"]["framings"]["own"] == {}
    cfg = resolve_config(with_overrides({"samples": 4}, production))
    assert cfg["samples"] == 4 and cfg["framing"]["face_share"] == [0.65, 0.75]
    mm = [image_geometry(demo_model, sample_params(demo_model, ["x"], i, 0, cfg), cfg)
          ["mm_per_pixel"] for i in range(8)]  # fmt: skip
    assert 0.2 < min(mm) and max(mm) <= 0.4, mm


def test_paper_config_dry_run_plans_every_job(tmp_path):
    work = copy_workflow(tmp_path)
    proc = run_snakemake(work, "-n", "all", "--configfile", "config/paper.yaml")
    jobs = planned_jobs(proc.stdout + proc.stderr)
    n_expr = len(
        yaml.safe_load((ROOT / "config" / "paper.yaml").read_text())["scans"]["expressions"]
    )
    assert jobs["simulate_scans"] == 208
    assert jobs["register_scan"] == 208 + 52 * n_expr
    assert jobs["clean_textures"] == 52 * n_expr
    assert jobs["aggregate_wrinkles"] == 52
    assert jobs["select_graft_source"] == 156 and jobs["graft_wrinkles"] == 156
    assert jobs["render_shard"] == 1000 and jobs["list_render_pool"] == 1
    assert not (work / "results").exists()  # a dry run writes nothing
