"""Training of the landmark CNN (:mod:`stages.evaluate.model`), deterministic on the CPU.

Same seed, same data, same config -> bitwise the same weights: ``torch.manual_seed``,
``torch.use_deterministic_algorithms(True)``, a fixed thread count (config
``evaluate.train.threads``, not Snakemake's ``--cores``), one seeded generator for the batch
order and the augmentation. Augmentation is a random similarity transform of every crop per
epoch (shift, scale, rotation; batched ``affine_grid`` / ``grid_sample``) applied to the
targets too, plus a random contrast gain.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from stages.errors import InputError
from stages.evaluate.eyes import eye_crops, eye_targets
from stages.evaluate.model import (
    LandmarkCNN,
    read_crops,
    resolve_arch,
    save_checkpoint,
    targets,
    to_normalised,
)
from stages.evaluate.samples import LandmarkSet
from stages.schema import defaults

#: Training defaults (config ``evaluate.train``).
DEFAULT_TRAIN = defaults("evaluate", "train")  # the config schema is their one source


def resolve_train(cfg: dict | None = None) -> dict:
    """DEFAULT_TRAIN updated by ``cfg``; unknown keys and bad values raise InputError."""
    cfg = dict(cfg or {})
    unknown = sorted(set(cfg) - set(DEFAULT_TRAIN))
    aug = {**DEFAULT_TRAIN["augment"], **(cfg.pop("augment", None) or {})}
    unknown += sorted(f"augment.{k}" for k in set(aug) - set(DEFAULT_TRAIN["augment"]))
    if unknown:
        raise InputError(f"evaluate.train: unknown keys {unknown}")
    out = {**DEFAULT_TRAIN, **cfg, "augment": aug}
    for k in ("epochs", "batch_size", "threads"):
        if int(out[k]) < 1:
            raise InputError(f"evaluate.train.{k} must be >= 1, got {out[k]}")
    if float(out["learning_rate"]) <= 0 or int(out["max_images"]) < 0:
        raise InputError("evaluate.train: learning_rate must be > 0 and max_images >= 0")
    return out


def set_determinism(seed: int, threads: int) -> None:
    """Seed torch, fix its thread count and require deterministic kernels."""
    torch.manual_seed(int(seed))
    torch.set_num_threads(int(threads))
    torch.use_deterministic_algorithms(True)


def random_similarity(n: int, aug: dict, gen: torch.Generator) -> torch.Tensor:
    """(n, 2, 3) affine_grid thetas: output crop coords -> input crop coords (normalised)."""
    u = torch.rand(n, 4, generator=gen, dtype=torch.float64) * 2 - 1
    scale = 1.0 + aug["scale"] * u[:, 0]
    angle = math.radians(aug["rotate"]) * u[:, 1]
    shift = 2.0 * aug["shift"] * u[:, 2:]
    c, s = torch.cos(angle) * scale, torch.sin(angle) * scale
    return torch.stack(
        [torch.stack([c, -s, shift[:, 0]], 1), torch.stack([s, c, shift[:, 1]], 1)], 1
    )


def augment(x: torch.Tensor, y: torch.Tensor, aug: dict, gen: torch.Generator):
    """Warp crops ``x`` (B, C, S, S) and move targets ``y`` (B, K, 2) with them."""
    theta = random_similarity(x.shape[0], aug, gen)
    grid = F.affine_grid(theta.float(), list(x.shape), align_corners=False)
    xw = F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    a, t = theta[:, :, :2], theta[:, :, 2]
    # input = A out + t  ->  out = A^-1 (input - t)
    yw = torch.linalg.solve(a[:, None], (y.double() - t[:, None]).unsqueeze(-1)).squeeze(-1)
    gain = 1.0 + aug["contrast"] * (torch.rand(x.shape[0], 1, 1, 1, generator=gen) * 2 - 1)
    return xw * gain, yw.float()


def fit(
    crops: np.ndarray,
    y: np.ndarray,
    arch: dict,
    train_cfg: dict | None = None,
    seed: int = 0,
    progress=print,
) -> tuple[LandmarkCNN, list[float]]:
    """Train a :class:`LandmarkCNN`'s face model on crops and normalised targets.

    Parameters
    ----------
    crops : (N, C, S, S) float32
    y : (N, K, 2) float
        Targets in normalised crop coordinates, ``K = n_points(arch)``.

    Returns
    -------
    model : LandmarkCNN (eval mode; its eye model, if any, untrained)
    losses : list of float
        Mean training L1 loss per epoch.
    """
    cfg = resolve_train(train_cfg)
    set_determinism(seed, cfg["threads"])
    model = LandmarkCNN(resolve_arch(arch))
    return model, fit_regressor(model, crops, y, cfg, seed, progress)


def fit_regressor(net, crops, y, cfg: dict, seed: int, progress=print, label="L1") -> list:
    """Train a point regressor (its ``mean_shape`` from ``y``) with the augmentation; losses."""
    x = torch.from_numpy(np.ascontiguousarray(crops, dtype=np.float32))
    t = torch.from_numpy(np.ascontiguousarray(y, dtype=np.float32))
    if x.ndim != 4 or t.ndim != 3 or x.shape[0] != t.shape[0] or x.shape[0] == 0:
        raise ValueError(f"crops (N, C, S, S) {tuple(x.shape)} and y (N, K, 2) {tuple(t.shape)}")
    if t.shape[1] != net.mean_shape.shape[0]:
        raise ValueError(f"y has {t.shape[1]} points, the model predicts {net.mean_shape.shape[0]}")
    net.mean_shape.copy_(t.mean(dim=0))

    def batch_loss(idx, gen):
        xb, yb = augment(x[idx], t[idx], cfg["augment"], gen)
        return F.l1_loss(net(xb), yb)

    schedule = Schedule(
        epochs=int(cfg["epochs"]), batch_size=int(cfg["batch_size"]),
        learning_rate=float(cfg["learning_rate"]), weight_decay=float(cfg["weight_decay"]),
        seed=seed,
    )  # fmt: skip
    return run_epochs(net, len(x), batch_loss, schedule, label=label, progress=progress)


@dataclass(frozen=True)
class Schedule:
    """The optimisation schedule of :func:`run_epochs`.

    Parameters
    ----------
    epochs, batch_size : int
    learning_rate, weight_decay : float
        AdamW's peak learning rate (one-cycle) and weight decay.
    seed : int
        Seeds the generator of the epochs' orders (and of ``batch_loss``'s draws).
    """

    epochs: int
    batch_size: int
    learning_rate: float
    weight_decay: float
    seed: int


def run_epochs(
    model, n: int, batch_loss, schedule: Schedule, *, label: str, progress=print, reports: int = 10
) -> list[float]:
    """The training loop of the evaluation's networks: AdamW with a one-cycle schedule.

    Every epoch visits the ``n`` items in an order drawn from one generator seeded with
    ``schedule.seed``, in mini-batches of ``schedule.batch_size``; ``batch_loss(idx, gen)``
    returns the mean loss of the items ``idx`` (it may draw augmentation from ``gen``, the same
    generator). The model is in training mode during the loop and in eval mode after it.

    Returns
    -------
    list of float
        The mean loss per item of every epoch; ``reports`` of them are printed (``label``).
    """
    epochs, batch_size, learning_rate = (
        schedule.epochs, schedule.batch_size, schedule.learning_rate
    )  # fmt: skip
    weight_decay, seed = schedule.weight_decay, schedule.seed
    opt = torch.optim.AdamW(model.parameters(), lr=learning_rate, weight_decay=weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=learning_rate, total_steps=epochs * math.ceil(n / batch_size)
    )
    gen = torch.Generator().manual_seed(int(seed))
    losses = []
    t0 = time.perf_counter()
    for epoch in range(epochs):
        model.train()
        order = torch.randperm(n, generator=gen)
        total = 0.0
        for start in range(0, n, batch_size):  # mini-batches
            idx = order[start : start + batch_size]
            loss = batch_loss(idx, gen)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            total += float(loss.detach()) * len(idx)
        losses.append(total / n)
        if epoch == 0 or (epoch + 1) % max(1, epochs // reports) == 0 or epoch + 1 == epochs:
            elapsed = time.perf_counter() - t0
            progress(f"epoch {epoch + 1}/{epochs}: {label} {losses[-1]:.4f} ({elapsed:.1f} s)")
    model.eval()
    return losses


def subsample(data: LandmarkSet, max_images: int) -> LandmarkSet:
    """The first ``max_images`` images (all when 0): image counts are a config knob."""
    if max_images and len(data) > max_images:
        return data.subset(np.arange(int(max_images)))
    return data


def train_landmarks(
    data: LandmarkSet,
    out_path,
    arch: dict | None = None,
    train_cfg: dict | None = None,
    seed: int = 0,
    progress=print,
) -> dict:
    """Train on a landmark set (with eyelids) and write the checkpoint; returns a summary
    (set, images, seed, train config, losses per epoch; also the checkpoint's ``meta``)."""
    arch = resolve_arch(arch)
    cfg = resolve_train(train_cfg)
    data = subsample(data, int(cfg["max_images"]))
    if len(data) == 0:
        raise InputError(f"{data.name}: no training images")
    t0 = time.perf_counter()
    crops, frames = read_crops(data, arch)
    y = to_normalised(targets(data, arch), frames)
    progress(f"{data.name}: {len(data)} training crops {crops.shape[1:]} read")
    model, losses = fit(crops, y, arch, cfg, seed=seed, progress=progress)
    # no wall time in the outputs: the same config gives byte-identical files (timings are in
    # the log and in benchmarks/)
    summary = {
        "set": data.name,
        "images": len(data),
        "seed": int(seed),
        "train": cfg,
        "losses": losses,
    }
    if model.eye is not None:
        ecrops, eframes = eye_crops(data, arch, data.landmarks)
        progress(f"{data.name}: {len(ecrops)} eye crops {ecrops.shape[1:]} read")
        set_determinism(seed, cfg["threads"])
        summary["eye_losses"] = fit_regressor(
            model.eye, ecrops, eye_targets(data, arch, eframes), cfg, seed, progress, "eye L1"
        )
    save_checkpoint(out_path, model, meta=summary)
    progress(f"{data.name}: trained in {time.perf_counter() - t0:.1f} s")
    return summary
