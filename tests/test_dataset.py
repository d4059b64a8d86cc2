"""Render shards as training data: the torch Dataset and the FaceSynthetics / COCO exporter."""

from __future__ import annotations

import json
import os
import shutil
import sys
import tomllib

import numpy as np
import pytest

import stages.render as R
from stages.dataset import export as E
from stages.dataset import shards as S
from stages.errors import InputError
from stages.imageio import read_image, write_image
from tests.conftest import ROOT
from tests.test_render import TINY, make_textures


def require_torch():
    """torch (the ``eval`` extra); skip without it unless REQUIRE_EVAL=1 (then fail)."""
    try:
        return pytest.importorskip("torch")
    except pytest.skip.Exception:
        if os.environ.get("REQUIRE_EVAL") == "1":
            pytest.fail("torch is not installed and REQUIRE_EVAL=1 (pip install -e '.[eval]')")
        raise


@pytest.fixture(scope="module")
def renders(demo_model, tmp_path_factory):
    """``renders/{base,full}/0-of-1/``: two 64 px images, one a blink."""
    tmp = tmp_path_factory.mktemp("dataset")
    tex = make_textures(tmp / "tex", demo_model.skin_tiles)
    cfg = dict(TINY, resolution=64, expression={"blink_share": 0.5, "neutral_share": 0.0})
    R.render_shard(
        None,
        {"id000": tex},
        tmp / "renders",
        shard=0,
        n_shards=1,
        images_per_shard=2,
        variants=["base", "full"],
        seed=3,
        config=cfg,
        model=demo_model,
        shard_name="0-of-1",
        progress=lambda s: None,
    )
    return tmp / "renders"


def _truth(folder, stem):
    with open(folder / f"{stem}_landmarks.json", encoding="utf-8") as fh:
        return json.load(fh)


def _seg(path):
    return np.rint(read_image(path)[..., 0] * 255).astype(np.int64)


def _manifest_classes(folder):
    with open(folder / "manifest.json", encoding="utf-8") as fh:
        return {int(k): v for k, v in json.load(fh)["classes"].items()}


# ----------------------------------------------------------------------------- finding shards
def test_find_shards_by_folder_and_variant(renders):
    both = S.find_shards(renders)
    assert [s.variant for s in both] == ["base", "full"]
    assert [s.folder for s in S.find_shards(renders, variant="full")] == [renders / "full/0-of-1"]
    assert len(S.find_shards(renders / "base")) == 1
    shard = S.find_shards([renders / "full/0-of-1", renders / "full"])  # named twice: once
    assert len(shard) == 1 and len(shard[0]) == 2
    with pytest.raises(InputError, match="not 'base'"):
        S.find_shards(renders / "full/0-of-1", variant="base")
    with pytest.raises(InputError, match="no render shard of variant 'nope'"):
        S.find_shards(renders, variant="nope")
    with pytest.raises(InputError, match="no render shard"):
        S.find_shards(renders.parent / "tex")


def test_class_tables_join_by_name(renders, tmp_path):
    """A shard whose table numbers the classes otherwise is mapped onto the first one's ids."""
    src = renders / "full/0-of-1"
    other = tmp_path / "other"
    shutil.copytree(src, other)
    classes = _manifest_classes(src)
    # two ids swapped, a third moved past the end and its id given to a class of its own
    ids = sorted(classes)
    a, b, c, top = ids[1], ids[-1], ids[2], max(ids)
    move = {a: b, b: a, c: top + 1}
    manifest = json.loads((other / "manifest.json").read_text())
    manifest["classes"] = {str(move.get(k, k)): n for k, n in classes.items()}
    manifest["classes"][str(c)] = "extra"
    (other / "manifest.json").write_text(json.dumps(manifest))
    lut = np.arange(256)
    lut[list(move)] = list(move.values())
    for row in S.read_shard(other).rows:
        p = other / row["image"].replace(".png", "_seg.png")
        write_image(p, lut[_seg(p)] / 255.0)
    shards = S.find_shards([src, other])
    table, luts = S.class_table(shards)
    assert {k: table[k] for k in classes} == classes
    assert table[top + 1] == "extra"  # its id was taken: the next free one
    for k in range(2):
        a = S.read_sample(shards[0], k, luts[0])["segmentation"]
        b = S.read_sample(shards[1], k, luts[1])["segmentation"]
        assert np.array_equal(a, b) and np.array_equal(a, _seg(shards[0].path(k, "segmentation")))


def test_bad_class_tables(renders, tmp_path):
    shard = tmp_path / "s"
    shutil.copytree(renders / "base/0-of-1", shard)
    manifest = json.loads((shard / "manifest.json").read_text())
    (shard / "manifest.json").write_text(json.dumps({**manifest, "classes": None}))
    with pytest.raises(InputError, match='no "classes" table'):
        S.read_shard(shard)
    small = {k: v for k, v in manifest["classes"].items() if k in ("0", "1")}
    (shard / "manifest.json").write_text(json.dumps({**manifest, "classes": small}))
    with pytest.raises(InputError, match=r"_seg.png: segmentation ids \[.*\] are not in"):
        S.read_sample(S.read_shard(shard), 0)


# ----------------------------------------------------------------------------- torch dataset
def test_dataset_items(renders):
    torch = require_torch()
    from stages.dataset import RenderShardDataset

    folder = renders / "full/0-of-1"
    ds = RenderShardDataset([renders], variant="full")
    assert len(ds) == 2 and ds.classes == _manifest_classes(folder)
    for i in range(len(ds)):
        item = ds[i]
        stem = f"{i:06d}"
        truth = _truth(folder, stem)
        image = item["image"].numpy()
        assert image.shape == (3, 64, 64) and image.dtype == np.float32
        assert 0.0 <= image.min() and image.max() <= 1.0
        assert np.allclose(image.transpose(1, 2, 0), read_image(folder / f"{stem}.png"))
        assert item["landmarks"].shape == (68, 2)
        assert np.allclose(item["landmarks"].numpy(), truth["landmarks"], atol=1e-4)
        assert item["visibility"].dtype == torch.bool
        assert item["visibility"].numpy().tolist() == truth["landmarks_visible"]
        assert sorted(item["eyelids"]) == sorted(truth["eyelids"])
        for lid, pts in item["eyelids"].items():
            assert np.allclose(pts.numpy(), truth["eyelids"][lid]["points"], atol=1e-4)
        seg = item["segmentation"].numpy()
        assert (
            seg.shape == (64, 64)
            and seg.dtype == np.int64
            and set(np.unique(seg)) <= set(ds.classes)
        )
        depth, normals = item["depth"].numpy(), item["normals"].numpy()
        assert depth.shape == (64, 64) and normals.shape == (3, 64, 64)
        surface = depth > 0
        # depth is camera z near the camera distance; the normals are unit, facing the camera
        assert np.all(np.abs(depth[surface] - item["meta"]["camera_distance"]) < 20)
        norm = np.linalg.norm(normals, axis=0)
        assert np.allclose(norm[norm > 0], 1.0, atol=2e-3) and np.all(norm[~surface] < 1.01)
        assert np.median(normals[2][surface]) < 0
        assert np.mean((seg == 0) == ~surface) > 0.98
        assert item["meta"]["image"] == f"{stem}.png" and item["meta"]["variant"] == "full"
    assert ds[-1]["meta"]["index"] == 1
    with pytest.raises(IndexError):
        ds[2]


def test_one_training_step_through_a_dataloader(renders):
    torch = require_torch()
    from torch.utils.data import DataLoader

    from stages.dataset import RenderShardDataset

    torch.manual_seed(0)

    def normalise(item):  # transform: landmarks to [-1, 1]
        item["target"] = item["landmarks"] / 32.0 - 1.0
        return item

    ds = RenderShardDataset(renders / "full", transform=normalise)
    loader = DataLoader(ds, batch_size=2, shuffle=True)
    net = torch.nn.Sequential(
        torch.nn.Conv2d(3, 4, 3, stride=4),
        torch.nn.ReLU(),
        torch.nn.AdaptiveAvgPool2d(2),
        torch.nn.Flatten(),
        torch.nn.Linear(16, 136),
    )
    before = [p.detach().clone() for p in net.parameters()]
    opt = torch.optim.SGD(net.parameters(), lr=0.1)
    batch = next(iter(loader))
    assert batch["image"].shape == (2, 3, 64, 64) and batch["segmentation"].shape == (2, 64, 64)
    assert batch["eyelids"]["upper_L"].shape[0] == 2 and len(batch["meta"]["image"]) == 2
    pred = net(batch["image"]).view(-1, 68, 2)
    vis = batch["visibility"].unsqueeze(-1).float()
    loss = ((pred - batch["target"]).abs() * vis).sum() / vis.sum().clamp(min=1) / 2
    opt.zero_grad()
    loss.backward()
    opt.step()
    assert torch.isfinite(loss)
    assert any(not torch.equal(a, b) for a, b in zip(before, net.parameters(), strict=True))


# ----------------------------------------------------------------------------- export
def test_facesynthetics_round_trip(renders, tmp_path):
    out = tmp_path / "fs"
    res = E.export_facesynthetics([renders / "base", renders / "full"], out)
    assert res["images"] == 4
    folders = [renders / "base/0-of-1"] * 2 + [renders / "full/0-of-1"] * 2
    classes = _manifest_classes(folders[0])
    assert {int(k): v for k, v in json.loads((out / "classes.json").read_text()).items()} == classes
    coco = json.loads((out / "annotations.json").read_text())
    (cat,) = coco["categories"]
    assert len(cat["keypoints"]) == 68 and all(1 <= a <= 68 for e in cat["skeleton"] for a in e)
    assert [im["file_name"] for im in coco["images"]] == [f"{i:06d}.png" for i in range(4)]
    for i, (im, ann) in enumerate(zip(coco["images"], coco["annotations"], strict=True)):
        src = folders[i]
        stem = f"{i % 2:06d}"
        truth = _truth(src, stem)
        lm = np.asarray(truth["landmarks"])
        assert im["source_image"] == f"{stem}.png" and im["variant"] == src.parent.name
        assert (im["width"], im["height"]) == (64, 64) and ann["image_id"] == im["id"] == i
        ldmks = E.read_ldmks(out / f"{i:06d}_ldmks.txt")
        assert ldmks.shape == (68, 2) and np.abs(ldmks - lm).max() <= 1e-6
        kp = np.asarray(ann["keypoints"]).reshape(68, 3)
        assert np.abs(kp[:, :2] - lm).max() <= 1e-6
        assert kp[:, 2].tolist() == [2 if v else 1 for v in truth["landmarks_visible"]]
        assert ann["num_keypoints"] == 68
        x, y, w, h = ann["bbox"]
        inside = lm.clip(0, 64)
        assert np.all(inside >= [x - 1e-9, y - 1e-9]) and np.all(
            inside <= [x + w + 1e-9, y + h + 1e-9]
        )
        assert np.array_equal(_seg(out / f"{i:06d}_seg.png"), _seg(src / f"{stem}_seg.png"))
        assert (out / f"{i:06d}.png").read_bytes() == (src / f"{stem}.png").read_bytes()
    # a second export replaces the first; a foreign non-empty folder is refused
    assert E.export_facesynthetics(renders, out, variant="full")["images"] == 2
    assert not (out / "000002.png").exists()
    with pytest.raises(InputError, match="not empty"):
        E.export_facesynthetics(renders, renders.parent / "tex")
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no partials left


def test_export_command_line(renders, tmp_path, capsys):
    assert E.main(["export", os.fspath(renders), "--out", os.fspath(tmp_path / "a")]) == 0
    assert "exported 4 images" in capsys.readouterr().out
    args = [os.fspath(renders / "full/0-of-1"), "--out", os.fspath(tmp_path / "b")]
    assert E.main(args) == 0  # the word "export" may be left out
    assert len(json.loads((tmp_path / "b/annotations.json").read_text())["images"]) == 2
    with pytest.raises(SystemExit) as exc:
        E.main([os.fspath(renders), "--out", os.fspath(tmp_path / "c"), "--variant", "nope"])
    assert exc.value.code == 2 and "no render shard of variant" in capsys.readouterr().err


def test_console_script_is_the_export_command():
    with open(ROOT / "pyproject.toml", "rb") as fh:
        scripts = tomllib.load(fh)["project"]["scripts"]
    module, func = scripts["tension-wrinkles-export"].split(":")
    __import__(module)
    main = getattr(sys.modules[module], func)
    assert main is E.main
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
