"""Benchmark of learning at scale: dataset throughput, the prior's own error, PNC from the prior.

1. Dataset generation (``--gen-size`` px, ``--gen-n`` samples per run): samples per second on
   1 and on 2 local worker processes (and on a local Ray cluster of 2 CPUs with ``--ray``), the
   speed-up of 2 workers over one (target >= 1.7).
2. The training run of ``CHECKPOINT`` (from its metadata): seconds, samples, threads, and the
   prior's validation error against the inflate start's.
3. Held-out objects (``--objects`` of a dataset seed the training never saw, ``--families``
   including the ``harmonic`` family it never saw), ``--size`` px, 0.5 px noise, IOR 1.5:

   - ``inflate``: today's PNC (default PNCConfig, inflate start);
   - ``prior``: PNC started from the prior's depths and IOR with the short schedule
     (``--short-scale`` of the levels' and of the IOR refinement's iterations,
     ``--search-scale`` of the profile search's, ``--short-search`` profile-search rounds, the
     refinement on ``--refine-levels``) and the IOR search narrowed about the prior's IOR as ``surface
     --init prior:`` does (``prior_config``: at most 2 rounds, the first step from the
     checkpoint's validation IOR error, or ``--width``);
   - ``inflate-short``: the prior arm's schedule (its rounds too) from the inflate start and
     the default IOR start (the control: is it the prior or the shorter schedule?).

   Per object and in the mean: depth RMSE / diameter, IOR error, PNC time (CPU seconds of one
   thread, and wall seconds); the prior's own depth RMSE and IOR error before PNC. Targets:
   the prior's time <= 1/3 of today's at no worse RMSE.

    python tools/bench_prior.py CHECKPOINT --quick                    # 96 px, 4 objects
    python tools/bench_prior.py CHECKPOINT --size 96 --objects 6 --no-gen --threads 1 \
        --search-scale 0.5                                            # docs/learning.md
    python tools/bench_prior.py CHECKPOINT --size 256 --objects 20 --search-scale 0.5 \
        --threads 1                                                   # the issue's setting
    python tools/bench_prior.py CHECKPOINT --objects 0 --gen-size 128 --gen-n 16 --ray \
        --threads 1                                                   # generation scaling
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import torch

from torchrecon.data import (
    DatasetConfig,
    LocalExecutor,
    make_dataset,
    make_executor,
    make_sample,
    sample_shape,
    sample_views,
)
from torchrecon.eval.geometry import surface_metrics
from torchrecon.fileio import atomic_write_json
from torchrecon.prior import DepthPrior, prior_config, search_width
from torchrecon.surface.pnc import PNCConfig, reconstruct


def _load() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def bench_generation(size: int, n: int, ray: bool) -> dict:
    cfg = DatasetConfig(size=size, shard_size=1)
    out = {"size": size, "n": n}
    tmp = Path(tempfile.mkdtemp(prefix="bench_prior_"))
    try:
        runs = [("local-1", lambda: LocalExecutor(1)), ("local-2", lambda: LocalExecutor(2))]
        if ray:
            runs += [("ray-2", lambda: make_executor("ray", 2, "local"))]
        for name, mk in runs:
            ex = mk()
            try:  # make_dataset starts the workers before its clock (imports, not work)
                rep = make_dataset(cfg, n, tmp / name, ex)
            finally:
                ex.close()
            out[name] = {"seconds": rep.seconds, "samples_per_s": rep.samples_per_s,
                         "startup_s": rep.startup_s, "load": _load()}  # fmt: skip
            print(f"generation {name}: {rep.samples_per_s:.3f} samples/s ({rep.seconds:.1f} s, "
                  f"workers started in {rep.startup_s:.1f} s before, load {_load()})",
                  flush=True)  # fmt: skip
        one = out["local-1"]["samples_per_s"]
        out["speedup_local_2"] = out["local-2"]["samples_per_s"] / one
        if ray:
            out["speedup_ray_2"] = out["ray-2"]["samples_per_s"] / one
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def _metrics(depth, valid, gt, diameter) -> float:
    m = valid & gt["valid"]
    return float(((depth - gt["depth"])[m]).pow(2).mean().sqrt()) / diameter


def bench_objects(prior: DepthPrior, args) -> list[dict]:
    cfg = DatasetConfig(
        size=args.size, seed=args.seed, families=tuple(args.families), noise_px=(0.5, 0.5),
        ior=(1.5, 1.5), n_march=96,
    )  # fmt: skip
    base = PNCConfig()
    short = dataclasses.replace(
        base,
        iters=tuple(max(1, round(i * args.short_scale)) for i in base.iters),
        search_rounds=args.short_search,
        search_inner=max(1, round(base.search_inner * args.search_scale)),
        refine_inner=max(1, round(base.refine_inner * args.short_scale)),
        refine_levels=tuple(args.refine_levels),
    )
    width = search_width(prior) if args.width is None else args.width
    rows = []
    for i in range(args.objects):
        s = make_sample(cfg, i)
        views = sample_views(s, cfg, torch.float32)
        diam = sample_shape(cfg, i).diameter
        gt = {"depth": torch.as_tensor(s["depth"]), "valid": torch.as_tensor(s["valid"]),
              "normal": torch.as_tensor(s["normal"])}  # fmt: skip
        if min(v.n_valid for v in views) < 200:
            print(f"object {i}: skipped ({[v.n_valid for v in views]} valid px)")
            continue
        t0, c0 = time.perf_counter(), time.process_time()
        start = prior.predict_start(views)
        t_prior, c_prior = time.perf_counter() - t0, time.process_time() - c0
        from_prior, info = prior_config(short, start, width)
        row = {"index": i, "family": int(s["family"]), "diameter_m": diam, "load": _load(),
               "prior_s": t_prior, "valid_px": [v.n_valid for v in views],
               "prior_rmse_rel": _metrics(start.depths, gt["valid"], gt, diam),
               "prior_ior": start.ior,
               "prior_ior_error": None if start.ior is None else abs(start.ior - 1.5),
               "prior_set": info["set"]}  # fmt: skip
        # the control: the prior arm's schedule (rounds included) from the inflate start
        control = dataclasses.replace(short, search_rounds=from_prior.search_rounds)
        for name, c, init in (("inflate", base, None), ("prior", from_prior, start.depths),
                              ("inflate-short", control, None)):  # fmt: skip
            t0, c0 = time.perf_counter(), time.process_time()
            res = reconstruct(views, c, init_depths=init)
            t, cpu = time.perf_counter() - t0, time.process_time() - c0
            met = surface_metrics(
                res.depth, res.pca_normals, res.snell_normals, res.valid, gt["depth"],
                gt["normal"], gt["valid"], res.ior, 1.5, diam,
            )  # fmt: skip
            extra_t, extra_c = (t_prior, c_prior) if name == "prior" else (0.0, 0.0)
            row[name] = {"time_s": t + extra_t, "cpu_s": cpu + extra_c,
                         "depth_rmse_rel": met["depth_rmse_rel"], "ior_error": met["ior_error"],
                         "aad_pca_deg": met["aad_pca_deg"]}  # fmt: skip
        rows.append(row)
        pi = "-" if start.ior is None else f"{start.ior:.4f}"
        print(
            f"object {i} (family {row['family']}): prior alone {row['prior_rmse_rel']:.4f}, ior "
            f"{pi}; "
            + "; ".join(
                f"{n} {row[n]['depth_rmse_rel']:.4f} ior err {row[n]['ior_error']:.4f} "
                f"{row[n]['cpu_s']:.1f} cpu s"
                for n in ("inflate", "prior", "inflate-short")
            )
            + f" (load {_load()})",
            flush=True,
        )
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--objects", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1000, help="dataset seed of the held-out objects")
    ap.add_argument("--families", nargs="+", default=["harmonic", "waves", "superquadric"])
    ap.add_argument("--short-scale", type=float, default=1 / 3)
    ap.add_argument(
        "--short-search",
        type=int,
        default=3,
        help="profile-search rounds of the short schedule (the prior narrows them to at most 2)",
    )
    ap.add_argument(
        "--width",
        type=float,
        help="the narrowed IOR search's first step (default: from the checkpoint)",
    )
    ap.add_argument(
        "--search-scale",
        type=float,
        default=1.0,
        help="scale of the profile search's inner iterations in the short schedule",
    )
    ap.add_argument(
        "--refine-levels",
        type=int,
        nargs="*",
        default=[-1],
        help="the short schedule's IOR refinement levels (-1: the finest)",
    )
    ap.add_argument("--gen-size", type=int, default=128)
    ap.add_argument("--gen-n", type=int, default=8)
    ap.add_argument("--no-gen", action="store_true", help="skip the generation figures")
    ap.add_argument("--ray", action="store_true", help="also time a local Ray cluster")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="96 px, 4 objects, 4 samples")
    ap.add_argument("--out", type=Path, default=Path("bench_out/prior"))
    args = ap.parse_args(argv)
    if args.quick:
        args.size, args.objects, args.gen_n = 96, 4, 4
    torch.set_num_threads(args.threads)
    prior = DepthPrior.load(args.checkpoint)
    result = {
        "machine": platform.processor() or platform.machine(), "python": sys.version.split()[0],
        "torch": torch.__version__, "threads": args.threads, "load_start": _load(),
        "args": {k: str(v) for k, v in vars(args).items()}, "training": prior.meta,
    }  # fmt: skip
    if not args.no_gen:
        result["generation"] = bench_generation(args.gen_size, args.gen_n, args.ray)
    rows = bench_objects(prior, args)
    result["objects"] = rows
    if rows:
        mean = {}
        for name in ("inflate", "prior", "inflate-short"):
            mean[name] = {k: sum(r[name][k] for r in rows) / len(rows)
                          for k in ("time_s", "cpu_s", "depth_rmse_rel", "ior_error")}  # fmt: skip
        mean["prior_alone_rmse_rel"] = sum(r["prior_rmse_rel"] for r in rows) / len(rows)
        ior_errs = [r["prior_ior_error"] for r in rows if r["prior_ior_error"] is not None]
        if ior_errs:
            mean["prior_alone_ior_error"] = sum(ior_errs) / len(ior_errs)
        result["mean"] = mean
        result["search_width"] = search_width(prior) if args.width is None else args.width
        print(f"\n{'figure':<44} {'value':>10}  target")
        t0 = mean["inflate"]["cpu_s"]
        rows_out = [
            ("objects", len(rows), "-"),
            ("today's PNC: depth RMSE / diameter", mean["inflate"]["depth_rmse_rel"], "-"),
            ("today's PNC: IOR error", mean["inflate"]["ior_error"], "-"),
            ("today's PNC: CPU time (s)", t0, "-"),
            ("prior alone: depth RMSE / diameter", mean["prior_alone_rmse_rel"], "-"),
            ("prior alone: IOR error", mean.get("prior_alone_ior_error", math.nan), "-"),
            ("PNC from prior: depth RMSE / diameter", mean["prior"]["depth_rmse_rel"],
             f"<= {mean['inflate']['depth_rmse_rel']:.4g}"),
            ("PNC from prior: IOR error", mean["prior"]["ior_error"], "-"),
            ("PNC from prior: CPU time / today's", mean["prior"]["cpu_s"] / t0, "<= 0.333"),
            ("inflate, short schedule: RMSE / diameter", mean["inflate-short"]["depth_rmse_rel"],
             "- (control)"),
            ("inflate, short schedule: CPU time / today's", mean["inflate-short"]["cpu_s"] / t0,
             "- (control)"),
        ]  # fmt: skip
        if "generation" in result:
            g = result["generation"]
            rows_out += [
                ("generation: samples/s, 1 worker", g["local-1"]["samples_per_s"], "-"),
                ("generation: 2 local workers / 1", g["speedup_local_2"], ">= 1.7"),
            ]
            if "speedup_ray_2" in g:
                rows_out.append(("generation: Ray 2 CPUs / 1 local", g["speedup_ray_2"], ">= 1.7"))
        m = prior.meta.get("metrics", {})
        if "seconds" in m:
            rows_out.append(("training time (s)", m["seconds"], "<= 1800"))
        for name, val, tgt in rows_out:
            print(f"{name:<44} {val:>10.4g}  {tgt}")
    result["load_end"] = _load()
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(args.out / "bench_prior.json", result)
    print(f"wrote {args.out / 'bench_prior.json'} (load {result['load_start']} -> "
          f"{result['load_end']}: a loaded machine's figures are indicative only)")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
