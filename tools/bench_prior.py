"""Benchmark of learning at scale: dataset throughput, the prior's own error, PNC from the prior.

1. Dataset generation (``--gen-size`` px, ``--gen-n`` samples per run): samples per second on
   1 and on 2 local worker processes (and on a local Ray cluster of 2 CPUs with ``--ray``), the
   speed-up of 2 workers over one (target >= 1.7).
2. The training run of ``CHECKPOINT`` (from its metadata): seconds, samples, threads, and the
   prior's validation error against the inflate start's.
3. Held-out objects (``--objects`` of a dataset seed the training never saw, from ``--first``,
   ``--families`` including the ``harmonic`` family it never saw), ``--size`` px, 0.5 px noise,
   IOR 1.5, the arms of ``--arms``:

   - ``inflate``: today's PNC (default PNCConfig, inflate start);
   - ``prior``: what ``surface --init prior:CKPT`` does: PNC from the prior's depths and IOR,
     the settings from ``prior_config`` (the IOR search narrowed about the prior's IOR, its
     first step from the checkpoint's validation IOR error or ``--width``, the counts cut by
     the default ``PriorSchedule``, or by the fields given with ``--schedule KEY=VALUE``);
   - ``inflate-short``: the prior arm's settings from the inflate start and the default IOR
     start and search step (the control: is it the prior or the shorter schedule?).

   Per object and in the mean: depth RMSE / diameter, IOR error, PNC time (CPU seconds of the
   process, ``time.process_time``: with ``--threads 1`` the ratio of two arms hardly depends on
   the machine's load; wall seconds too) and the CPU seconds per phase (coarse search, levels,
   IOR refinement); the prior's own depth RMSE and IOR error before PNC. Targets: the prior's
   time <= 1/3 of today's at no worse RMSE.

   Every object's arm is written as it finishes to ``OUT/objects/object-III-ARM-HASH.json``
   (HASH of its inputs: the object, the dataset settings, the arm's PNC settings, the
   checkpoint), and the table so far to ``OUT/partial.json``: run it in the background, kill
   it when you like, and run the same command again to go on where it was (what is done is
   read back, not run again; another ``--schedule`` re-runs only the prior arm).

    python tools/bench_prior.py CHECKPOINT --quick                    # 96 px, 4 objects
    nohup python tools/bench_prior.py CHECKPOINT --size 256 --objects 20 --no-gen \
        --threads 1 --out bench_out/prior256 &                        # the issue's setting
    python tools/bench_prior.py CHECKPOINT --size 96 --objects 6 --no-gen --threads 1
    python tools/bench_prior.py CHECKPOINT --objects 0 --gen-size 128 --gen-n 16 --ray \
        --threads 1                                                   # generation scaling
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import torch

from torchrecon.config import parse_overrides
from torchrecon.data import (
    FAMILIES,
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
from torchrecon.prior import DepthPrior, PriorSchedule, prior_config, search_width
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


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _arm_configs(prior: DepthPrior, start, schedule: PriorSchedule, width: float) -> dict:
    """The PNC settings of each arm: ``inflate`` today's default; ``prior`` what ``surface
    --init prior:`` does (``prior_config`` with ``schedule``); ``inflate-short`` the prior's
    schedule from the inflate start and the default IOR start and search width (the control:
    is it the prior or the shorter schedule?)."""
    base = PNCConfig()
    from_prior, info = prior_config(base, start, width, schedule=schedule)
    control = dataclasses.replace(from_prior, ior_init=base.ior_init, search_ior=base.search_ior)
    return {"inflate": (base, None), "prior": (from_prior, info),
            "inflate-short": (control, None)}  # fmt: skip


class PhaseClock:
    """CPU seconds per phase of ``reconstruct``, from its progress records: the time since the
    previous record goes to this record's phase (the coarse search's rounds, each level's
    iterations, the IOR refinement); what follows the last record is the final evaluation."""

    def __init__(self) -> None:
        self.last = time.process_time()
        self.cpu: dict[str, float] = {}

    def __call__(self, rec: dict) -> None:
        now = time.process_time()
        phase = rec.get("phase")
        name = {"IOR search": "search", "depth search": "search"}.get(phase, None)
        if name is None:
            name = f"refine (level {rec['level']})" if phase else f"level {rec['level']}"
        self.cpu[name] = self.cpu.get(name, 0.0) + now - self.last
        self.last = now

    def finish(self) -> dict[str, float]:
        self.cpu["final"] = time.process_time() - self.last
        return {k: round(v, 3) for k, v in self.cpu.items()}


def bench_objects(prior: DepthPrior, args) -> list[dict]:
    """Each object's arms, one JSON per object, arm and inputs under ``args.out/objects``
    (written atomically as each finishes; named by a hash of the inputs: the object, the
    dataset settings, the arm's PNC settings and the checkpoint's hash). A result whose inputs
    match is read back, not run again: a killed run resumes where it was, and another prior
    schedule re-runs the prior arms only (today's PNC is shared)."""
    cfg = DatasetConfig(
        size=args.size, seed=args.seed, families=tuple(args.families), noise_px=(0.5, 0.5),
        ior=(1.5, 1.5), n_march=96,
    )  # fmt: skip
    schedule = PriorSchedule.from_dict(parse_overrides(args.schedule), "--schedule")
    width = search_width(prior) if args.width is None else args.width
    ckpt = _sha256(args.checkpoint)
    objdir = args.out / "objects"
    objdir.mkdir(parents=True, exist_ok=True)
    rows = []
    for i in range(args.first, args.first + args.objects):
        s = make_sample(cfg, i)
        views = sample_views(s, cfg, torch.float32)
        diam = sample_shape(cfg, i).diameter
        gt = {"depth": torch.as_tensor(s["depth"]), "valid": torch.as_tensor(s["valid"]),
              "normal": torch.as_tensor(s["normal"])}  # fmt: skip
        if min(v.n_valid for v in views) < 200:
            print(f"object {i}: skipped ({[v.n_valid for v in views]} valid px)")
            continue
        c0 = time.process_time()
        start = prior.predict_start(views)
        c_prior = time.process_time() - c0
        arms = _arm_configs(prior, start, schedule, width)
        row = {"index": i, "family": FAMILIES[int(s["family"])], "diameter_m": diam,
               "valid_px": [v.n_valid for v in views], "prior_cpu_s": c_prior,
               "prior_rmse_rel": _metrics(start.depths, gt["valid"], gt, diam),
               "prior_ior": start.ior,
               "prior_ior_error": None if start.ior is None else abs(start.ior - 1.5),
               "prior_set": arms["prior"][1]["set"]}  # fmt: skip
        for name in args.arms:
            c, _ = arms[name]
            key = {"object": i, "dataset": cfg.to_dict(), "arm": name,
                   "pnc": PNCConfig().to_dict() if name == "inflate" else c.to_dict(),
                   "checkpoint": None if name == "inflate" else ckpt}  # fmt: skip
            tag = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:10]
            path = objdir / f"object-{i:03d}-{name}-{tag}.json"  # one file per inputs
            if path.is_file():
                done = json.loads(path.read_text())
                if done.get("key") == key:
                    row[name] = done["result"]
                    continue
            init = start.depths if name == "prior" else None
            clock = PhaseClock()
            t0, c0 = time.perf_counter(), time.process_time()
            res = reconstruct(views, c, progress=clock, init_depths=init)
            t, cpu = time.perf_counter() - t0, time.process_time() - c0
            met = surface_metrics(
                res.depth, res.pca_normals, res.snell_normals, res.valid, gt["depth"],
                gt["normal"], gt["valid"], res.ior, 1.5, diam,
            )  # fmt: skip
            extra = c_prior if name == "prior" else 0.0  # the prior's own CPU time counts
            row[name] = {"time_s": t, "cpu_s": cpu + extra, "ior": res.ior,
                         "depth_rmse_rel": met["depth_rmse_rel"], "ior_error": met["ior_error"],
                         "aad_pca_deg": met["aad_pca_deg"], "load": _load(),
                         "phase_cpu_s": clock.finish()}  # fmt: skip
            alone = {k: row[k] for k in ("prior_rmse_rel", "prior_ior", "prior_ior_error")}
            atomic_write_json(path, {"key": key, "result": row[name], "prior_alone": alone})
        rows.append(row)
        # what is done so far, summarised (a killed run keeps its table)
        atomic_write_json(args.out / "partial.json", {
            "objects": rows, "load": _load(), **summary(rows, args.arms)})  # fmt: skip
        pi = "-" if start.ior is None else f"{start.ior:.4f}"
        print(
            f"object {i} ({row['family']}): prior alone {row['prior_rmse_rel']:.4f}, ior {pi}; "
            + "; ".join(
                f"{n} {row[n]['depth_rmse_rel']:.4f} ior err {row[n]['ior_error']:.4f} "
                f"{row[n]['cpu_s']:.1f} cpu s"
                for n in args.arms
            )
            + f" (load {_load()})",
            flush=True,
        )
    return rows


def summary(rows: list[dict], arms: list[str]) -> dict:
    """Means over the objects, and the table (figure, value, target) as a list of rows."""
    mean: dict = {}
    for name in arms:
        mean[name] = {k: sum(r[name][k] for r in rows) / len(rows)
                      for k in ("time_s", "cpu_s", "depth_rmse_rel", "ior_error")}  # fmt: skip
    mean["prior_alone_rmse_rel"] = sum(r["prior_rmse_rel"] for r in rows) / len(rows)
    ior_errs = [r["prior_ior_error"] for r in rows if r["prior_ior_error"] is not None]
    if ior_errs:
        mean["prior_alone_ior_error"] = sum(ior_errs) / len(ior_errs)
    table = [("objects", len(rows), "-")]
    if "inflate" in arms:
        t0 = mean["inflate"]["cpu_s"]
        table += [
            ("today's PNC: depth RMSE / diameter", mean["inflate"]["depth_rmse_rel"], "-"),
            ("today's PNC: IOR error", mean["inflate"]["ior_error"], "-"),
            ("today's PNC: CPU s per object", t0, "-"),
        ]
    table += [
        ("prior alone: depth RMSE / diameter", mean["prior_alone_rmse_rel"], "-"),
        ("prior alone: IOR error", mean.get("prior_alone_ior_error", math.nan), "-"),
    ]
    for name, what in (("prior", "PNC from prior"), ("inflate-short", "control (inflate)")):
        if name not in arms:
            continue
        rmse_tgt = "-" if name != "prior" or "inflate" not in arms else (
            f"<= {mean['inflate']['depth_rmse_rel']:.4g}")  # fmt: skip
        table += [
            (f"{what}: depth RMSE / diameter", mean[name]["depth_rmse_rel"], rmse_tgt),
            (f"{what}: IOR error", mean[name]["ior_error"], "-"),
            (f"{what}: CPU s per object", mean[name]["cpu_s"], "-"),
        ]
        if "inflate" in arms:
            tgt = "<= 0.333" if name == "prior" else "-"
            table.append((f"{what}: CPU time / today's", mean[name]["cpu_s"] / t0, tgt))
            if name == "prior":
                ratios = sorted(r["prior"]["cpu_s"] / r["inflate"]["cpu_s"] for r in rows)
                table.append((f"{what}: worst object's time / today's", ratios[-1], "-"))
                better = sum(
                    r["prior"]["depth_rmse_rel"] <= r["inflate"]["depth_rmse_rel"] for r in rows
                )
                table.append((f"{what}: objects no worse than today's", better, "-"))
    return {"mean": mean, "table": table}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--objects", type=int, default=20)
    ap.add_argument("--first", type=int, default=0, help="index of the first held-out object")
    ap.add_argument("--seed", type=int, default=1000, help="dataset seed of the held-out objects")
    ap.add_argument("--families", nargs="+", default=["harmonic", "waves", "superquadric"])
    ap.add_argument(
        "--arms",
        nargs="+",
        default=["inflate", "prior"],
        choices=["inflate", "prior", "inflate-short"],
        help="inflate: today's PNC; prior: surface --init prior:; inflate-short: the control",
    )
    ap.add_argument(
        "--schedule",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a PriorSchedule field of the prior arm (default: the one surface --init uses)",
    )
    ap.add_argument(
        "--width",
        type=float,
        help="the narrowed IOR search's first step (default: from the checkpoint)",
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
    rows = bench_objects(prior, args) if args.objects > 0 else []
    result["objects"] = rows
    table = []
    if rows:
        sm = summary(rows, args.arms)
        result["mean"], table = sm["mean"], sm["table"]
        result["search_width"] = search_width(prior) if args.width is None else args.width
    if "generation" in result:
        g = result["generation"]
        table += [
            ("generation: samples/s, 1 worker", g["local-1"]["samples_per_s"], "-"),
            ("generation: 2 local workers / 1", g["speedup_local_2"], ">= 1.7"),
        ]
        if "speedup_ray_2" in g:
            table.append(("generation: Ray 2 CPUs / 1 local", g["speedup_ray_2"], ">= 1.7"))
    m = prior.meta.get("metrics", {})
    if "seconds" in m:
        table.append(("training time (s)", m["seconds"], "<= 1800"))
    result["table"] = table
    print(f"\n{'figure':<48} {'value':>10}  target")
    for name, val, tgt in table:
        print(f"{name:<48} {val:>10.4g}  {tgt}")
    result["load_end"] = _load()
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(args.out / "bench_prior.json", result)
    print(f"wrote {args.out / 'bench_prior.json'} (load {result['load_start']} -> "
          f"{result['load_end']}: a loaded machine's figures are indicative only)")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
