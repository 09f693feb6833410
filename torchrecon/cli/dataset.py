"""``torchrecon dataset``: randomised virtual-lab datasets for learning (docs/learning.md).

``dataset make CONFIG --n N --out DIR`` writes samples 0..N-1 of the dataset settings CONFIG
(a YAML file of DatasetConfig fields, e.g. configs/datasets/default.yaml) as npz shards into
DIR; a run killed half way resumes where it stopped (complete shards are kept). ``dataset check
DIR`` reads every shard back and reports the first one truncated or of another config.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from torchrecon.cli._args import add_overrides_option, positive_int


def add_executor_options(p: argparse.ArgumentParser) -> None:
    """``--executor``, ``--workers``, ``--address``, ``--ray-fallback`` (shared with ``batch``)."""
    p.add_argument("--executor", choices=("local", "ray"), default="local", help="where tasks run")
    p.add_argument(
        "--workers",
        type=positive_int,
        default=1,
        help="local worker processes (1: this process), or the CPUs of a local Ray cluster",
    )
    p.add_argument(
        "--address",
        default="local",
        help="Ray cluster: auto, HOST:PORT, ray://HOST:PORT, or local (start one here)",
    )
    p.add_argument(
        "--ray-fallback",
        choices=("fail", "local"),
        default="fail",
        help="when the Ray address does not answer: fail (default) or run on local workers",
    )


def executor_from_args(args):
    from torchrecon.data.executors import make_executor

    return make_executor(
        args.executor, args.workers, args.address, args.ray_fallback,
        warn=lambda m: print(f"torchrecon: warning: {m}", file=sys.stderr),
    )  # fmt: skip


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "dataset",
        help="randomised virtual-lab datasets (make, check)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    dsub = p.add_subparsers(dest="dataset_command", metavar="ACTION", required=True)
    m = dsub.add_parser("make", help="generate (or resume) a dataset folder")
    m.add_argument("config", type=Path, help="DatasetConfig YAML (configs/datasets/*.yaml)")
    m.add_argument("--n", type=positive_int, required=True, help="number of samples")
    m.add_argument("--out", type=Path, required=True, help="dataset folder")
    add_overrides_option(m, "DatasetConfig", "size=64")
    add_executor_options(m)
    m.add_argument("--overwrite", action="store_true", help="replace a dataset of other settings")
    m.add_argument("--quiet", action="store_true", help="no progress bar")
    m.set_defaults(func=run_make)
    c = dsub.add_parser("check", help="read every shard of a dataset folder back")
    c.add_argument("root", type=Path, help="dataset folder")
    c.set_defaults(func=run_check)


def run_make(args) -> int:
    from tqdm import tqdm

    from torchrecon.config import parse_overrides, write_resolved_settings
    from torchrecon.data.config import DatasetConfig
    from torchrecon.data.make import make_dataset

    cfg = DatasetConfig.from_yaml(args.config, parse_overrides(args.overrides))
    ex = executor_from_args(args)
    bar = tqdm(total=args.n, desc="dataset", unit="sample", disable=args.quiet, leave=False)
    try:
        rep = make_dataset(cfg, args.n, args.out, ex, args.overwrite, progress=bar.update)
    finally:
        bar.close()
        ex.close()
    write_resolved_settings(
        args.out,
        "dataset make",
        {"config_file": args.config, "n": args.n, "executor": rep.executor,
         "workers": rep.workers, "config": cfg},
    )  # fmt: skip
    rate = (
        f"{rep.samples_per_s:.3g} samples/s ({rep.samples_per_s_per_worker:.3g} per worker)"
        if rep.samples_made
        else "nothing to make"
    )
    print(
        f"dataset: {rep.n} samples in {rep.shards} shards ({rep.made} made, {rep.skipped} "
        f"complete already), {rep.seconds:.1f} s on {rep.workers} {rep.executor} worker(s) "
        f"(started in {rep.startup_s:.1f} s before), {rate} -> {args.out}"
    )
    return 0


def run_check(args) -> int:
    from torchrecon.data.datasets import VirtualLabDataset

    ds = VirtualLabDataset(args.root)
    n_shards = ds.check()
    print(f"dataset: {ds.n} samples in {n_shards} shards, all complete ({args.root})")
    return 0
