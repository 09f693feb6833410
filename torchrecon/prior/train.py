"""Training the prior on a dataset folder (``torchrecon train-prior DATASET --out CKPT``), on CPU."""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import torch
import torch.nn.functional as F

from torchrecon.config import Settings, setting
from torchrecon.data import VirtualLabDataset, sample_views
from torchrecon.errors import FormatError
from torchrecon.prior.features import _crop_grid, depths_to_heights, pair_features
from torchrecon.prior.model import DepthPrior


@dataclass
class PriorTrainConfig(Settings):
    """Settings of :func:`train_prior`: AdamW with a one-cycle step, masked L1 loss on the
    normalised heights plus ``ior_weight`` times the L1 error of the IOR head (in units of the
    dataset's IOR range), the last ``val_fraction`` of the samples held out."""

    settings_format: ClassVar[str | None] = "torchrecon.prior_train"

    epochs: int = setting(40, "passes over the training samples", min=1, max=10000)
    batch_size: int = setting(16, "samples per step", min=1, max=4096)
    lr: float = setting(2e-3, "Adam step", gt=0, lt=1)
    weight_decay: float = setting(1e-4, "AdamW weight decay", min=0)
    val_fraction: float = setting(0.1, "share of samples held out for validation", min=0, lt=1)
    channels: tuple[int, ...] = setting((16, 32, 64), "U-Net level widths", min=1, max=512)
    input_size: int = setting(32, "network input size (pixels)", min=8, max=512)
    seed: int = setting(0, "initial weights and shuffling", min=0)
    max_samples: int = setting(0, "use the first this many samples of the dataset (0: all)", min=0)
    ior_weight: float = setting(
        0.5, "weight of the IOR head's loss (0: a depth-only prior; also when the dataset has "
        "one IOR)", min=0
    )  # fmt: skip

    def validate(self) -> None:
        n = 2 ** (len(self.channels) - 1)
        if self.input_size % n:
            raise FormatError(
                f"field 'input_size': expected a multiple of {n} for {len(self.channels)} "
                f"levels, found {self.input_size}"
            )


@dataclass
class TrainReport:
    """Figures of a training run: samples, epochs, seconds, and per split the mean absolute
    height error (in units of the object radius) and the depth RMSE (metres) of the prior and
    of the inflate start it improves on; with an IOR head, the IOR's mean absolute error of the
    prior and of the range's middle (``*_ior_mae``, ``*_mid_ior_mae``)."""

    n_train: int
    n_val: int
    epochs: int
    seconds: float
    features_seconds: float
    train_loss: float
    val: dict[str, float]


def _targets(ds: VirtualLabDataset, idx: list[int], size: int):
    """Features, heights and weights ``(N, 14, S, S)``, ``(N, 2, S, S)`` x2, the radii
    ``(N, 2)`` and the IORs ``(N,)``."""
    xs, hs, ws, Rs, iors = [], [], [], [], []
    for i in idx:
        s = ds[i]
        views = sample_views(s, ds.config, torch.float64)
        f = pair_features(views, size)
        depth = s["depth"].double()
        h = depths_to_heights(depth, f)
        gt = s["object_mask"].double()
        H, W = depth.shape[-2:]
        hc, wc = [], []
        for k in (0, 1):
            g = _crop_grid(f["boxes"][k], H, W, size, k == 1)
            both = torch.stack([h[k] * gt[k], gt[k]])[None]
            c = F.grid_sample(both, g, mode="bilinear", padding_mode="zeros", align_corners=True)
            w = (c[0, 1] > 0.999).double()
            hc.append(torch.where(w > 0, c[0, 0] / c[0, 1].clamp_min(1e-9), 0.0))
            wc.append(w)
        xs.append(f["x"])
        hs.append(torch.stack(hc).float())
        ws.append(torch.stack(wc).float())
        Rs.append(f["R"].float())
        iors.append(float(s["ior"]))
    X, Hh, Wt, R = torch.stack(xs), torch.stack(hs), torch.stack(ws), torch.stack(Rs)
    return X, Hh, Wt, R, torch.tensor(iors, dtype=torch.float64)


def _errors(pred: torch.Tensor, h: torch.Tensor, w: torch.Tensor, R: torch.Tensor) -> dict:
    err = (pred - h) * w
    n = w.sum().clamp_min(1)
    depth_err = err * R[:, :, None, None]
    return {
        "height_mae": float(err.abs().sum() / n),
        "depth_rmse_m": float(torch.sqrt((depth_err**2).sum() / n)),
    }


def train_prior(
    dataset: str | os.PathLike,
    out: str | os.PathLike,
    cfg: PriorTrainConfig | None = None,
    progress: Callable[[dict], None] | None = None,
) -> TrainReport:
    """Train a :class:`~torchrecon.prior.DepthPrior` on the dataset folder ``dataset`` and write
    its checkpoint to ``out`` (atomically; the weights of the epoch with the lowest validation
    loss, or of the last epoch without a validation split).

    Deterministic for a seed and a thread count (the initial weights and the shuffling are
    seeded; CPU convolutions may sum in another order on another thread count).
    """
    cfg = cfg or PriorTrainConfig()
    cfg.check()
    ds = VirtualLabDataset(dataset)
    n_all = min(len(ds), cfg.max_samples) if cfg.max_samples else len(ds)
    n_val = int(math.floor(n_all * cfg.val_fraction))
    n_train = n_all - n_val
    if n_train < 1:
        raise FormatError(f"{dataset}: expected training samples, found {n_all} in all")
    t0 = time.perf_counter()
    X, Hh, Wt, R, N = _targets(ds, list(range(n_all)), cfg.input_size)
    t_feat = time.perf_counter() - t0
    lo, hi = (float(x) for x in ds.config.ior)
    ior_range = (lo, hi) if cfg.ior_weight > 0 and hi - lo > 1e-6 else None
    T = ((N - lo) / (hi - lo)).float() if ior_range else None  # the head's targets in [0, 1]
    torch.manual_seed(cfg.seed)
    prior = DepthPrior.new(tuple(cfg.channels), cfg.input_size, ior_range)
    net = prior.net

    def run(x):
        return net.forward_with_ior(x) if ior_range else (net(x), None)

    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = math.ceil(n_train / cfg.batch_size)
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=cfg.lr, total_steps=cfg.epochs * steps_per_epoch, pct_start=0.1
    )
    gen = torch.Generator().manual_seed(cfg.seed)
    tr, va = slice(0, n_train), slice(n_train, n_all)
    best = (math.inf, None)
    loss_epoch = math.nan
    for epoch in range(cfg.epochs):
        net.train()
        perm = torch.randperm(n_train, generator=gen)
        total, count = 0.0, 0.0
        for b in range(steps_per_epoch):
            j = perm[b * cfg.batch_size : (b + 1) * cfg.batch_size]
            pred, t = run(X[tr][j])
            w = Wt[tr][j]
            loss = ((pred - Hh[tr][j]).abs() * w).sum() / w.sum().clamp_min(1)
            if t is not None:
                loss = loss + cfg.ior_weight * (t - T[tr][j]).abs().mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += float(loss.detach()) * len(j)
            count += len(j)
        loss_epoch = total / max(count, 1)
        rec = {"epoch": epoch + 1, "loss": loss_epoch}
        if n_val:
            net.eval()
            with torch.no_grad():
                pred, t = run(X[va])
                val = _errors(pred, Hh[va], Wt[va], R[va])
                score = val["height_mae"]
                if t is not None:
                    rec["val_ior_mae"] = float(prior.ior_of(t.double()).sub(N[va]).abs().mean())
                    score = score + cfg.ior_weight * float((t - T[va]).abs().mean())
            rec["val_height_mae"] = val["height_mae"]
            if score < best[0]:
                best = (score, {k: v.clone() for k, v in net.state_dict().items()})
        if progress is not None:
            progress(rec)
    if best[1] is not None:
        net.load_state_dict(best[1])
    net.eval()
    metrics: dict[str, float] = {}
    with torch.no_grad():
        for name, sl in (("train", tr), ("val", va)):
            if sl.stop - sl.start == 0:
                continue
            pred, t = run(X[sl])
            base = X[sl][:, [2, 9]]
            for k, v in _errors(pred, Hh[sl], Wt[sl], R[sl]).items():
                metrics[f"{name}_{k}"] = v
            for k, v in _errors(base, Hh[sl], Wt[sl], R[sl]).items():
                metrics[f"{name}_inflate_{k}"] = v
            if t is not None:
                metrics[f"{name}_ior_mae"] = float(prior.ior_of(t.double()).sub(N[sl]).abs().mean())
                metrics[f"{name}_mid_ior_mae"] = float((N[sl] - 0.5 * (lo + hi)).abs().mean())
    seconds = time.perf_counter() - t0
    prior.save(
        Path(out),
        settings=cfg.to_dict(),
        dataset={"path": str(dataset), "n": len(ds), "used": n_all, "fingerprint": ds.config.fingerprint(),
                 "config": ds.config.to_dict()},
        metrics={**metrics, "seconds": seconds, "threads": torch.get_num_threads()},
    )  # fmt: skip
    return TrainReport(n_train, n_val, cfg.epochs, seconds, t_feat, loss_epoch, metrics)


__all__ = ["PriorTrainConfig", "TrainReport", "train_prior"]
