"""``torchrecon train-prior DATASET --out CKPT``: train the hybrid prior on CPU (docs/learning.md).

DATASET is a folder written by ``torchrecon dataset make``. The checkpoint holds the weights,
the training settings, the dataset's fingerprint, the architecture and the format version;
``torchrecon surface --init prior:CKPT`` starts PNC from it. ``settings.json`` (the resolved
settings) is written next to the checkpoint.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from torchrecon.cli._args import add_overrides_option, positive_int, refuse_existing


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train-prior",
        help="train the hybrid prior (starting depths for PNC) on a dataset folder",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("dataset", type=Path, help="dataset folder (torchrecon dataset make)")
    p.add_argument("--out", type=Path, required=True, help="checkpoint file to write")
    p.add_argument("--config", type=Path, help="YAML of PriorTrainConfig fields")
    add_overrides_option(p, "PriorTrainConfig", "epochs=20")
    p.add_argument("--epochs", type=positive_int, help="passes over the training samples")
    p.add_argument("--threads", type=positive_int, default=2, help="torch CPU threads")
    p.add_argument("--overwrite", action="store_true", help="replace an existing checkpoint")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    from tqdm import tqdm

    from torchrecon.config import parse_overrides, write_resolved_settings
    from torchrecon.prior.train import PriorTrainConfig, train_prior

    if args.out.exists() and not args.overwrite:
        refuse_existing(args.out, [args.out])
    overrides = parse_overrides(args.overrides)
    if args.epochs is not None:
        overrides["epochs"] = args.epochs
    cfg = PriorTrainConfig.from_yaml(args.config, overrides)
    torch.set_num_threads(args.threads)
    bar = tqdm(total=cfg.epochs, desc="train-prior", unit="epoch", disable=args.quiet, leave=False)

    def progress(rec: dict) -> None:
        bar.update(1)
        post = {"loss": f"{rec['loss']:.4f}"}
        if "val_height_mae" in rec:
            post["val"] = f"{rec['val_height_mae']:.4f}"
        if "val_ior_mae" in rec:
            post["val_ior"] = f"{rec['val_ior_mae']:.4f}"
        bar.set_postfix(post)

    try:
        rep = train_prior(args.dataset, args.out, cfg, progress)
    finally:
        bar.close()
    write_resolved_settings(
        args.out.parent,
        "train-prior",
        {"dataset": args.dataset, "out": args.out, "threads": args.threads, "config": cfg},
    )
    m = rep.val
    split = "val" if rep.n_val else "train"
    print(
        f"train-prior: {rep.n_train} train + {rep.n_val} val samples, {rep.epochs} epochs, "
        f"{rep.seconds:.1f} s on {args.threads} thread(s); {split} depth RMSE "
        f"{m[split + '_depth_rmse_m'] * 1e3:.3f} mm (inflate start "
        f"{m[split + '_inflate_depth_rmse_m'] * 1e3:.3f} mm)"
        + (
            f", IOR error {m[split + '_ior_mae']:.4f} (the range's middle "
            f"{m[split + '_mid_ior_mae']:.4f})"
            if split + "_ior_mae" in m
            else ", depth only"
        )
        + f" -> {args.out}"
    )
    return 0
